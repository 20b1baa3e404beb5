"""The front of a server with several workers (``server.front``, ``server.owners``) as an
attacker meets it: one owner per study visit however its path is written, a front that
parses request heads as its workers do (and refuses what they could read otherwise),
pipelined requests, and the front's log and connections under a flood and a low
file-descriptor limit. Issue 20, findings 2, 4, 8 and 9 (pipelining)."""

from __future__ import annotations

import asyncio
import json
import queue
import resource
import socket
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import h11
import pytest
from fastapi import FastAPI
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server import handoff
from server.app import create_app
from server.front import BadRequest, Front, Worker, frame, parse_head, route
from server.limits import LOG_REPEATS, MAX_HEADER_BYTES, Receive, Scope, Send
from server.owners import owner, participant_of_query
from server.run import serving
from tests.server.test_study import _study
from tests.server.test_workers import _protocols
from tests.serverkit import TOKEN, WAIT_S, options, request, serve_in_subprocess, wait_until


def _head(line: str, *headers: str) -> bytes:
    return ("\r\n".join([line, *headers]) + "\r\n\r\n").encode("latin-1")


@contextmanager
def running_front(workers: list[Worker]) -> Iterator[tuple[str, Front]]:
    """A front on 127.0.0.1 in a thread of its own, its workers probed (and so told their
    order) first: (base URL, the front)."""
    front = Front(workers, TOKEN)
    sock = socket.create_server(("127.0.0.1", 0))
    ready = threading.Event()
    running: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []

    async def main() -> None:
        running.append((asyncio.get_running_loop(), asyncio.Event()))
        for w in workers:
            w.up = await front.load(w) is not None
        ready.set()
        await front.serve(sock, running[0][1])

    thread = threading.Thread(target=asyncio.run, args=(main(),), daemon=True)
    thread.start()
    assert ready.wait(60), "the front did not start"
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}", front
    finally:
        loop, stopped = running[0]
        loop.call_soon_threadsafe(stopped.set)
        thread.join(30)  # asyncio.run ends the connections still open
        sock.close()


def _exchange(base: str, data: bytes, timeout: float = 30) -> bytes:
    """Send ``data`` in one write on one connection; everything the server answers until it
    closes."""
    host, port = base.removeprefix("http://").rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=timeout) as s:
        s.sendall(data)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    return out


class Seen:
    """An ASGI app's wrapper that keeps the path of every HTTP request the app was sent."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.paths: list[str] = []

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            self.paths.append(scope["path"])
        await self.app(scope, receive, send)


@pytest.fixture(scope="module")
def workers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, tuple[str, Seen]]]:
    """Two in-process workers, w1 and w2, on one recordings folder, running the study
    "visit" (consent first): name → (base URL, what it was sent)."""
    tmp = tmp_path_factory.mktemp("owners")
    study = _study(tmp)
    apps = {name: Seen(create_app(options(tmp, [study], worker=name))) for name in ("w1", "w2")}
    with serving(apps["w1"]) as b1, serving(apps["w2"]) as b2:  # type: ignore[arg-type]
        yield {"w1": (b1, apps["w1"]), "w2": (b2, apps["w2"])}


@pytest.fixture(scope="module")
def front(workers) -> Iterator[tuple[str, Front]]:
    """A front over ``workers``."""
    made = [Worker(name, "127.0.0.1", int(base.rsplit(":", 1)[1]))
            for name, (base, _) in workers.items()]
    with running_front(made) as running:
        yield running


def _of(worker: str, n: int = 3) -> list[str]:
    """``n`` participant ids whose visits w1 or w2 (``worker``) holds."""
    return [p for p in (f"P{i}" for i in range(200)) if owner(p, ["w1", "w2"]) == worker][:n]


# Finding 2: one visit served by two workers.

def test_visit_paths_are_routed_as_the_worker_decodes_them():
    """The front routed ``/api/study/NAME/%76isit`` (``c%6fnsent``, ``n%65xt``) on the raw
    path (to any worker) while the worker decodes it; now it routes the decoded path, and a
    path with dot segments is refused."""
    for step in ("%76isit", "c%6fnsent", "n%65xt", "visit"):
        assert route(parse_head(_head(f"POST /api/study/s1/{step} HTTP/1.1", "Host: x"))) \
            == ("visit", None), step
    assert route(parse_head(_head("GET /study/s%31?participant=P HTTP/1.1", "Host: x"))) \
        == ("study", None)
    assert route(parse_head(_head("GET /pl%61y/w%32.abc HTTP/1.1", "Host: x"))) \
        == ("worker", "w2")
    assert route(parse_head(_head("POST /api/studies/s1/visits/P%31/rel%65ase HTTP/1.1",
                                  "Host: x"))) == ("visit", None)  # the experimenter's
    for path in ("/api/study/s1/../s1/visit", "/api/study/s1/%2e%2E/visit", "/./x", "/x/."):
        with pytest.raises(BadRequest) as err:
            parse_head(_head(f"POST {path} HTTP/1.1", "Host: x"))
        assert err.value.status == 400, path
    # the participant is read from the query as the study page reads it
    assert participant_of_query("participant=A&PROLIFIC_PID=B") == "B"
    assert participant_of_query("participant=A&participant=B") == "B"


def test_one_owner_per_visit_through_the_front_and_at_each_worker(workers, front):
    """Before, a visit step written ``c%6fnsent`` reached the other worker, which read a
    stale record (a completed visit replaced by "declined"; a block played on both). Now
    every spelling reaches the participant's own worker, and a worker refuses (421) a visit
    it does not own, however it is reached."""
    base, _ = front
    for name in workers:
        other = "w2" if name == "w1" else "w1"
        for pid in _of(name):
            for _, seen in workers.values():
                seen.paths.clear()
            for step in ("%76isit", "visit"):
                status, view = request(base, f"/api/study/visit/{step}", {"participant": pid},
                                       timeout=60)
                assert status == 200 and view["kind"] == "consent", view
            status, view = request(base, "/api/study/visit/n%65xt",
                                   {"participant": pid, "step": 0})
            assert status not in (421, 503), view  # its owner answers (consent comes first)
            status, _ = request(base, f"/study/visit?participant={pid}")
            assert status == 200
            assert len(workers[name][1].paths) == 4 and workers[other][1].paths == [], pid
            # straight to the other worker (as a smuggled request would come): refused
            other_base = workers[other][0]
            for step in ("visit", "c%6fnsent", "n%65xt"):
                status, body = request(other_base, f"/api/study/visit/{step}",
                                       {"participant": pid, "accept": False, "step": 0})
                assert status == 421 and "another worker" in body["detail"], (step, body)
            status, page = request(other_base, f"/study/visit?participant={pid}")
            assert status == 421 and b"wrong server" in page
            status, _ = request(other_base, f"/api/studies/visit/visits/{pid}/release", {},
                                token=TOKEN)
            assert status == 421


def test_a_worker_refuses_visits_until_its_front_says_the_order(tmp_path):
    """A worker that was never told its place (no probe with the token) cannot tell its own
    participants from another worker's: it refuses visits (503) rather than guess."""
    app = create_app(options(tmp_path, [_study(tmp_path)], worker="w1"))
    with serving(app) as base:
        pid = _of("w1", 1)[0]
        status, body = request(base, "/api/study/visit/visit", {"participant": pid})
        assert status == 503 and "not been told" in body["detail"]
        # a probe without the token teaches it nothing
        request(base, "/api/load", headers={"X-Herding-Workers": "w1"})
        assert request(base, "/api/study/visit/visit", {"participant": pid})[0] == 503
        request(base, "/api/load", token=TOKEN, headers={"X-Herding-Workers": "w1,w2"})
        assert request(base, "/api/study/visit/visit", {"participant": pid})[0] == 200
        assert request(base, "/api/study/visit/visit",
                       {"participant": _of("w2", 1)[0]})[0] == 421


# Finding 4: request smuggling through the front by a bare LF.

AMBIGUOUS = {
    "a bare LF in a value": _head("GET / HTTP/1.1", "Host: x", "X: a\n\nGET /y HTTP/1.1"),
    "bare LF line ends": b"GET / HTTP/1.1\nHost: x\n\n",
    "a bare CR": _head("GET / HTTP/1.1", "Host: x", "X: a\rb"),
    "an obs-fold": _head("GET / HTTP/1.1", "Host: x", "X: a", " b"),
    "a NUL": _head("GET / HTTP/1.1", "Host: x", "X: a\0b"),
    "two Content-Lengths": _head("POST / HTTP/1.1", "Host: x", "Content-Length: 2",
                                 "Content-Length: 2"),
    "a listed Content-Length": _head("POST / HTTP/1.1", "Host: x", "Content-Length: 2, 2"),
    "conflicting Content-Lengths": _head("POST / HTTP/1.1", "Host: x", "Content-Length: 2",
                                         "content-length: 3"),
    "two Hosts": _head("GET / HTTP/1.1", "Host: x", "Host: y"),
    "no Host": _head("GET / HTTP/1.1"),
    "a control byte": _head("GET / HTTP/1.1", "Host: x", "X: a\x01b"),
    "a space before the colon": _head("GET / HTTP/1.1", "Host: x", "X : a"),
    "a non-ASCII target": _head("GET /\xe9 HTTP/1.1", "Host: x"),
    "a blank first line": b"\r\n" + _head("GET / HTTP/1.1", "Host: x"),
}


def test_heads_two_parsers_could_read_differently_are_refused():
    for what, head in AMBIGUOUS.items():
        with pytest.raises(BadRequest) as err:
            frame(head + b"xx")
        assert err.value.status == 400, what
    for te in ("chunked", "gzip, chunked", "identity"):  # no body without a length
        with pytest.raises(BadRequest) as err:
            parse_head(_head("POST / HTTP/1.1", "Host: x", f"Transfer-Encoding: {te}"))
        assert err.value.status == 411


class Upstream:
    """A stand-in worker on 127.0.0.1: it answers each connection's first request with a
    small 200, and keeps every byte the front sent on it (``received``: one entry per
    connection, once the front has closed it)."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.received: queue.Queue[bytes] = queue.Queue()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with conn:
                conn.settimeout(WAIT_S)
                data = b""
                while not _complete(data) and (chunk := conn.recv(65536)):
                    data += chunk
                conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\nConnection: close"
                             b"\r\n\r\nok")
                conn.shutdown(socket.SHUT_WR)
                while chunk := conn.recv(65536):  # whatever else the front sends, until it closes
                    data += chunk
                self.received.put(data)

    def got(self) -> bytes:
        """What the front sent on its next connection."""
        return self.received.get(timeout=WAIT_S)

    def worker(self) -> Worker:
        return Worker("w1", "127.0.0.1", self.sock.getsockname()[1])


def _complete(data: bytes) -> bool:
    """Whether ``data`` holds a whole request head and the body its Content-Length gives."""
    if b"\r\n\r\n" not in data:
        return False
    head, _, body = data.partition(b"\r\n\r\n")
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            return len(body) >= int(value)
    return True


@pytest.fixture()
def upstream() -> Iterator[tuple[str, Upstream]]:
    """A front whose only worker is an ``Upstream``: (base URL, the upstream)."""
    up = Upstream()
    try:
        # a probe is answered 200 "ok", not a load: the worker is marked up by hand
        w = up.worker()
        with running_front([w]) as (base, _):
            w.up = True
            up.got()  # the probe
            yield base, up
    finally:
        up.sock.close()


def test_a_smuggled_request_never_reaches_a_worker(upstream):
    """Before, ``X: a\\n\\nPOST /api/study/..`` was one request to the front and two to the
    worker (40 of 40 smuggled visits accepted past the rate limit, each with its own
    X-Forwarded-For); now such a head is refused, and the worker gets a head written anew."""
    base, up = upstream
    visit = json.dumps({"participant": "P1"}).encode()
    smuggled = (b"GET / HTTP/1.1\r\nHost: x\r\nX: a\n\nPOST /api/study/visit/visit HTTP/1.1\n"
                b"Host: x\nX-Forwarded-For: 10.9.9.9\nContent-Type: application/json\n"
                b"Content-Length: %d\n\n%s\r\n\r\n" % (len(visit), visit))
    for payload in [smuggled, *AMBIGUOUS.values()]:
        answer = _exchange(base, payload)
        assert answer.startswith(b"HTTP/1.1 400 "), (payload, answer[:80])
    assert up.received.empty()
    answer = _exchange(base, b"GET /a%20b?c=1 HTTP/1.1\r\nhost:   x  \r\nX-Forwarded-For: 10.1.1.1"
                             b"\r\nX-Other: v\r\nConnection: keep-alive\r\n\r\n")
    assert answer.endswith(b"\r\n\r\nok")
    assert up.got() == (b"GET /a%20b?c=1 HTTP/1.1\r\nhost: x\r\nX-Other: v\r\n"
                        b"X-Forwarded-For: 127.0.0.1\r\nConnection: close\r\n\r\n")
    assert up.received.empty()


# Finding 9: two pipelined requests in one write.

def test_pipelined_requests_reach_no_worker_beyond_the_first(upstream):
    """Before, the bytes after a request were copied raw to the worker (a request the front
    never parsed); now the worker gets the first request alone and the connection closes
    after its answer (which says so)."""
    base, up = upstream
    body = b'{"participant": "P1"}'
    second = b"POST /api/study/visit/consent HTTP/1.1\r\nHost: x\r\nContent-Length: 2\r\n\r\n{}"
    first = (b"POST /api/study/visit/visit HTTP/1.1\r\nHost: x\r\nContent-Length: %d\r\n\r\n%s"
             % (len(body), body))
    for payload, tail in ((first + second, b"Connection: close\r\n\r\n" + body),
                          (_head("GET / HTTP/1.1", "Host: x") + second,
                           b"Connection: close\r\n\r\n")):
        answer = _exchange(base, payload)
        assert answer.count(b"HTTP/1.1 ") == 1 and answer.endswith(b"ok"), answer
        sent = up.got()
        assert sent.endswith(tail) and b"consent" not in sent, sent
    assert up.received.empty()


def test_pipelined_requests_to_a_real_worker_answer_the_first(front):
    """As found: the first of two pipelined requests got 400 in 2 of 6 tries (the worker read
    the second after ``Connection: close``). Now the first is answered every time."""
    base, _ = front
    two = _head("GET / HTTP/1.1", "Host: x") * 2  # the start page, twice
    for _ in range(20):  # before: 400 in 4 of 12 tries here
        answer = _exchange(base, two)
        assert answer.startswith(b"HTTP/1.1 200 ") and answer.count(b"HTTP/1.1 ") == 1, \
            answer[:200]


# Finding 4, as a property: the front and h11 agree on where every request ends.

def _h11_ends(data: bytes) -> tuple[list[tuple[int, h11.Request]], bool]:
    """The requests h11 (a worker's parser) reads in ``data`` on one connection (fed a byte
    at a time), each with the offset where it ends, until it errs or waits for more; and
    whether it stopped because the connection must close after the last."""
    conn = h11.Connection(h11.SERVER, max_incomplete_event_size=MAX_HEADER_BYTES)
    out: list[tuple[int, h11.Request]] = []
    request = None
    for i in range(len(data)):
        conn.receive_data(data[i:i + 1])
        while True:
            try:
                event = conn.next_event()
            except h11.RemoteProtocolError:
                return out, False
            if event in (h11.NEED_DATA, h11.PAUSED):
                break
            if isinstance(event, h11.Request):
                request = event
            elif isinstance(event, h11.EndOfMessage):
                assert request is not None
                out.append((i + 1, request))
                conn.send(h11.Response(status_code=200, headers=[("content-length", "0")]))
                conn.send(h11.EndOfMessage())
                if conn.our_state is not h11.DONE or conn.their_state is not h11.DONE:
                    return out, True
                conn.start_next_cycle()
    return out, False


def _mostly(good: list[bytes], bad: list[bytes], weight: int = 12) -> st.SearchStrategy[bytes]:
    """One of ``good`` (each ``weight`` times as likely) or of ``bad``."""
    return st.sampled_from(good * weight + bad)


_LINE_ENDS = _mostly([b"\r\n"], [b"\n", b"\r", b"\r\r\n", b"\n\r"], 150)
_NAMES = _mostly([b"X-A", b"Connection", b"Accept", b"X-Forwarded-For"],
                 [b"Transfer-Encoding", b"content-length", b"Host", b"X B", b"", b"Host ",
                  b"X\x00"], 8)
_VALUES = _mostly([b"x", b"0", b"3", b" 3 ", b"close", b"keep-alive", b"a b", b""],
                  [b"3, 3", b"+3", b"-1", b"chunked", b"a\nb", b"a\rb", b"\tv", b"a\x00b",
                   b"\xe9", b"a\x01b"], 8)
_LINES = _mostly([b"GET / HTTP/1.1", b"POST /api/study/s/%76isit HTTP/1.1", b"GET /a?b HTTP/1.0",
                  b"GET /%zz%2e/x HTTP/1.1"],
                 [b"GET  / HTTP/1.1", b"GET / HTTP/1.2", b"GET * HTTP/1.1", b"G(T / HTTP/1.1",
                  b"GET / HTTP/1.1 ", b"", b"GET http://h/ HTTP/1.1", b"GET /x/../y HTTP/1.1"], 4)


@st.composite
def _requests(draw: st.DrawFn) -> bytes:
    """Bytes that look like one request, or a few (a body as long as the Content-Length
    says, or not), with what parsers disagree on mixed in now and then."""
    out = b""
    for _ in range(draw(st.integers(1, 3))):
        out += draw(_LINES) + draw(_LINE_ENDS)
        if draw(_mostly([True], [False], 9)):
            out += b"Host: x" + draw(_LINE_ENDS)
        body = draw(st.binary(max_size=6))
        if body or draw(st.booleans()):
            length = len(body) + draw(_mostly([0], [-1, 1, 5], 4))
            out += b"Content-Length: %d" % length + draw(_LINE_ENDS)
        for _ in range(draw(st.integers(0, 3))):
            fold = draw(_mostly([b""], [b" ", b"\t"], 30))
            out += fold + draw(_NAMES) + b":" + draw(_VALUES) + draw(_LINE_ENDS)
        out += draw(_LINE_ENDS) + body
    if draw(_mostly([False], [True], 7)):  # and one byte anywhere
        at = draw(st.integers(0, len(out)))
        out = out[:at] + draw(st.binary(min_size=1, max_size=1)) + out[at:]
    return out


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_requests())
def test_the_front_and_h11_agree_on_where_every_request_ends(data):
    """For any bytes, each request the front accepts ends where h11 ends it, and h11 reads it
    as the front does (method, target, headers); the head the worker gets (written anew)
    reads the same again. Where the front refuses, nothing is sent on."""
    ends, closed = _h11_ends(data)
    offset = 0
    for k in range(len(ends) + 1):
        if k == len(ends) and closed:
            return  # h11 reads no further on this connection (the front never does)
        try:
            framed = frame(data[offset:])
        except BadRequest:
            return  # the front refuses: that connection ends here
        if framed is None:
            assert k == len(ends), (data, ends)
            return
        request, end = framed
        assert k < len(ends) and ends[k][0] == offset + end, (data, ends, end)
        theirs = ends[k][1]
        assert (theirs.method.decode(), theirs.target.decode()) == (request.method,
                                                                     request.target)
        assert [(n.decode("latin-1"), v.decode("latin-1")) for n, v in theirs.headers
                .raw_items()] == request.headers
        sent = Front([], TOKEN)._head_for_worker(request, "127.0.0.1")
        again, _ = _h11_ends(sent + data[offset + end - request.content_length:offset + end])
        assert len(again) == 1 and again[0][0] == len(sent) + request.content_length
        offset += end


# Finding 8: the front's log and its connections under a flood and a low descriptor limit.

@pytest.fixture
def low_limit_front(tmp_path):
    """`herding serve` as a front alone under ``ulimit -n 256``, its one worker a server in
    this process (``--workers 0 --remote``: no agents to load): (base URL, its output). One
    for each test: the front's log allows each message a few times per 10 s, so a test's
    lines must not count against another's."""
    tmp = tmp_path

    def low_limit() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (256, 256))

    with serving(create_app(options(tmp, []))) as worker:
        proc, base, lines = serve_in_subprocess(_protocols(tmp), tmp / "rec", "--workers", "0",
                                                "--remote", f"w1={worker}",
                                                preexec_fn=low_limit)
        try:
            yield base, lines
        finally:
            proc.terminate()
            proc.wait(60)


def _front_lines(lines: list[str], since: int) -> list[str]:
    return [line for line in lines[since:] if " front " in line]


def test_a_flood_of_bad_requests_logs_a_few_lines(low_limit_front):
    """As found: 5,000 bad requests made 5,000 lines (333 KB). Now the front's log is rate
    limited as a worker's is (``server.limits.limit_log_repeats``)."""
    base, lines = low_limit_front
    since = len(lines)
    kinds = [b"GARBAGE\r\n\r\n", _head("GET / HTTP/1.1", "Host: x", "Transfer-Encoding: x"),
             AMBIGUOUS["a bare LF in a value"], _head("GET / HTTP/1.1", "bad header")]
    for i in range(1000):
        assert _exchange(base, kinds[i % 4]).startswith(b"HTTP/1.1 4")
    logged = _front_lines(lines, since)
    assert 0 < len(logged) <= 2 * LOG_REPEATS, logged


def test_under_a_low_descriptor_limit_the_front_refuses_beyond_its_cap_and_answers(
        low_limit_front):
    """As found: under ``ulimit -n 256`` 300 idle connections made the front log 70
    ``accept() Too many open files`` and answer 503 until they timed out. Now its cap fits
    under the limit (``server.limits.connection_cap``): a connection beyond it is answered
    503 at once, nothing runs out, and once the idle ones go it answers again."""
    base, lines = low_limit_front
    since = len(lines)
    host, port = base.removeprefix("http://").rsplit(":", 1)
    def connect(i: int) -> socket.socket | None:
        try:  # from 20 addresses, each within its share (server.limits.address_cap)
            return socket.create_connection((host, int(port)), timeout=5,
                                            source_address=(f"127.0.1.{1 + i % 20}", 0))
        except OSError:
            return None  # the backlog was full for a moment

    with ThreadPoolExecutor(50) as pool:  # a dropped SYN waits 1 s: side by side
        flood = [s for s in pool.map(connect, range(300)) if s is not None]
    try:
        assert len(flood) > 200
        with socket.create_connection((host, int(port)), timeout=10) as late:
            assert late.recv(12) == b"HTTP/1.1 503"  # at once, before it sends anything
    finally:
        for s in flood:
            s.close()
    deadline = time.monotonic() + 30
    while not _exchange(base, _head("GET / HTTP/1.1", "Host: x")).startswith(b"HTTP/1.1 200"):
        assert time.monotonic() < deadline, "the front did not answer again"
        time.sleep(0.05)
    text = "".join(lines[since:])
    assert "Too many open files" not in text and "out of system resource" not in text, text
    assert len(_front_lines(lines, since)) <= 2 * LOG_REPEATS


def _head_and_rest(conn: socket.socket) -> tuple[bytes, bytes]:
    """Read ``conn`` up to the end of a head: (the head, the bytes that came after it); an
    empty head if the connection closed first."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = conn.recv(65536)
        if not chunk:
            return b"", data
        data += chunk
    head, _, rest = data.partition(b"\r\n\r\n")
    return head, rest


class _EchoWorker:
    """A worker that answers a websocket upgrade with 101 and then echoes every byte back
    (any other request: 200 "ok"), one thread per connection."""

    def __init__(self) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            head, rest = _head_and_rest(conn)
            if not head:
                return
            if b"upgrade: websocket" not in head.lower():
                conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\nConnection: close"
                             b"\r\n\r\nok")
                return
            conn.sendall(b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n"
                         b"Connection: Upgrade\r\n\r\n" + rest)
            while chunk := conn.recv(65536):
                conn.sendall(chunk)


def test_a_spliced_websocket_carries_every_byte_in_order_through_back_pressure():
    """8 MiB each way through the front, the client reading slowly at first: the front
    pauses the side that sends faster than the other reads (never buffering it all), and
    every byte comes back once, in order."""
    echo = _EchoWorker()
    w = Worker("w1", "127.0.0.1", echo.sock.getsockname()[1])
    data = bytes(range(256)) * (8 << 12)  # 8 MiB
    try:
        with running_front([w]) as (base, _):
            w.up = True
            host, port = base.removeprefix("http://").rsplit(":", 1)
            with socket.create_connection((host, int(port)), timeout=WAIT_S) as s:
                s.sendall(_head("GET /ws/play/w1.abcdef HTTP/1.1", "Host: x",
                                "Upgrade: websocket", "Connection: Upgrade",
                                "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
                                "Sec-WebSocket-Version: 13"))
                head, got = _head_and_rest(s)
                assert head.startswith(b"HTTP/1.1 101"), head
                sender = threading.Thread(target=s.sendall, args=(data,), daemon=True)
                sender.start()
                out = bytearray(got)
                while len(out) < len(data):
                    if len(out) < len(data) // 8:
                        time.sleep(0.001)  # a slow reader at first: the front must pause
                    chunk = s.recv(4096 if len(out) < len(data) // 8 else 1 << 16)
                    assert chunk, f"the connection closed after {len(out)} bytes"
                    out += chunk
                sender.join(WAIT_S)
                assert not sender.is_alive()
                assert bytes(out) == data
    finally:
        echo.sock.close()


class _AdoptingWorker:
    """A local worker's side of a handoff channel (``server.handoff.Adopter``) in a loop of
    its own (from ``start``: a channel can be filled before anyone reads it): each
    connection handed over is answered 101 and then echoed, and closed on ``bye``; what it
    saw is kept (``heads``: the first data of each; ``peers``: each socket's peer)."""

    def __init__(self, start: bool = True) -> None:
        front_end, self.worker_end = handoff.pair()
        self.channel = handoff.Channel(front_end)
        self.heads: queue.Queue[bytes] = queue.Queue()
        self.peers: queue.Queue[tuple[str, int]] = queue.Queue()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        if start:
            self.start()

    def start(self) -> None:
        ready = threading.Event()
        worker = self

        class Echo(asyncio.Protocol):
            transport: asyncio.Transport
            answered = False

            def connection_made(self, transport: asyncio.BaseTransport) -> None:
                assert isinstance(transport, asyncio.Transport)
                self.transport = transport
                worker.peers.put(transport.get_extra_info("peername"))

            def data_received(self, data: bytes) -> None:
                if not self.answered:
                    self.answered = True
                    worker.heads.put(data)
                    self.transport.write(b"HTTP/1.1 101 Switching Protocols\r\n\r\n")
                elif data == b"bye":
                    self.transport.close()
                else:
                    self.transport.write(data)

        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            adopter = handoff.Adopter(self.worker_end, Echo)
            ready.set()
            await self._stop.wait()
            await adopter.closed()

        self._thread = threading.Thread(target=asyncio.run, args=(main(),), daemon=True)
        self._thread.start()
        assert ready.wait(WAIT_S)

    def close(self) -> None:
        if self._thread is not None:
            assert self._loop is not None
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(WAIT_S)
        self.channel.sock.close()
        self.worker_end.close()


_UPGRADE = ("Upgrade: websocket", "Connection: Upgrade",
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version: 13")
_WS_REQUEST = _head("GET /ws/play/w1.abcdef HTTP/1.1", "Host: x", *_UPGRADE)


def _recv_exactly(s: socket.socket, n: int) -> bytes:
    got = b""
    while len(got) < n:
        chunk = s.recv(65536)
        assert chunk, "the connection closed"
        got += chunk
    return got


def test_a_websocket_for_a_local_worker_is_handed_over_not_spliced():
    """The client's connection itself goes to the worker, with the head the front wrote
    (the client's X-Forwarded-For replaced by its address): the worker sees the client as
    its peer, the bytes go both ways without the front, and when the worker closes, the
    client sees the end (the front kept no copy of the connection)."""
    worker = _AdoptingWorker()
    w = Worker("w1", "127.0.0.1", 9, handoff=worker.channel)  # no port: never connected to
    try:
        with running_front([w]) as (base, front):
            w.up = True
            host, port = base.removeprefix("http://").rsplit(":", 1)
            with socket.create_connection((host, int(port)), timeout=WAIT_S,
                                          source_address=("127.0.0.2", 0)) as s:
                s.sendall(_head("GET /ws/play/w1.abcdef HTTP/1.1", "Host: x",
                                "X-Forwarded-For: 10.9.9.9", *_UPGRADE))
                head, rest = _head_and_rest(s)
                assert head.startswith(b"HTTP/1.1 101") and not rest
                seen = worker.heads.get(timeout=WAIT_S)
                assert seen.startswith(b"GET /ws/play/w1.abcdef HTTP/1.1\r\n")
                assert b"X-Forwarded-For: 127.0.0.2\r\n" in seen and b"10.9.9.9" not in seen
                assert seen.endswith(b"\r\n\r\n")
                assert worker.peers.get(timeout=WAIT_S) == s.getsockname()
                wait_until(lambda: front.open == 0, "the front let the connection go")
                for n in (1, 1000, 100_000):
                    data = (bytes(range(256)) * (n // 256 + 1))[:n]
                    s.sendall(data)
                    assert _recv_exactly(s, n) == data
                s.sendall(b"bye")
                assert s.recv(1) == b""  # the worker's close ends it: no other copy held
    finally:
        worker.close()


def test_a_handed_over_websocket_refuses_data_before_its_answer_and_a_gone_worker():
    """A websocket client waits for the 101 before it sends: bytes after the head in the
    front's hands are refused (400), never passed on. A worker marked down, or one whose
    process has gone (its end of the channel closed), is a 503; the front goes on."""
    worker = _AdoptingWorker()
    w = Worker("w1", "127.0.0.1", 9, handoff=worker.channel)
    try:
        with running_front([w]) as (base, _):
            w.up = True
            assert _exchange(base, _WS_REQUEST + b"\x81\x05hello").startswith(b"HTTP/1.1 400")
            assert worker.heads.empty()
            w.up = False
            assert _exchange(base, _WS_REQUEST).startswith(b"HTTP/1.1 503")
            assert worker.heads.empty()
            w.up = True
            worker.worker_end.close()
            assert _exchange(base, _WS_REQUEST).startswith(b"HTTP/1.1 503")
    finally:
        worker.close()


def test_a_full_channel_is_waited_on_then_a_503(monkeypatch):
    """A worker slow to read its channel: the front waits for room (``HANDOFF_WAIT_S``),
    and hands the connection over once the worker reads; a channel still full after the
    wait is a 503."""
    monkeypatch.setattr(handoff, "HANDOFF_WAIT_S", 0.3)
    worker = _AdoptingWorker(start=False)
    w = Worker("w1", "127.0.0.1", 9, handoff=worker.channel)
    filler = b"x" * 16_000
    try:
        while True:  # fill the channel while no one reads it
            try:
                worker.channel.sock.send(filler)
            except BlockingIOError:
                break
        with running_front([w]) as (base, _):
            w.up = True
            assert _exchange(base, _WS_REQUEST).startswith(b"HTTP/1.1 503")
            monkeypatch.setattr(handoff, "HANDOFF_WAIT_S", WAIT_S)
            host, port = base.removeprefix("http://").rsplit(":", 1)
            with socket.create_connection((host, int(port)), timeout=WAIT_S) as s:
                s.sendall(_WS_REQUEST)
                worker.start()  # the worker reads: the fillers refused, then the connection
                head, _ = _head_and_rest(s)
                assert head.startswith(b"HTTP/1.1 101"), head
                assert worker.heads.get(timeout=WAIT_S).startswith(b"GET /ws/play/w1.")
    finally:
        worker.close()
