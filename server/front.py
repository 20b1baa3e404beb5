"""The front of a server with several workers: one public port, each request sent on to the
worker that should answer it.

``herding serve --workers N`` runs N worker processes (``server.workers``), each a whole
co-play server (its own sessions, simulation threads, viser server) on a port of its own on
127.0.0.1, all writing to one recordings folder; and this front on the public port. For a
multi-host deployment the workers run on other machines (``--remote NAME=URL``) and a reverse
proxy sends each session's traffic straight to its host (``server.proxyconf``); the front
still places new sessions and gathers what the experimenter sees.

A worker's session ids lead with its name (``w2.SECRET``, ``server.stage.new_session_id``),
so every path that names a session is sent to its worker:

==========================================================  ====================================
request                                                     goes to
==========================================================  ====================================
``/play/ID``, ``/watch/ID``, ``/ws/play/ID``, ``/ws/watch/ID``,  the worker named in ``ID``
``/viser/ID/..``, ``/api/sessions/ID``
``POST /api/sessions`` (a new session)                      the least loaded worker (fewest
                                                            running trials, then live sessions)
``GET /api/sessions`` (the experimenter's list)             every worker; the lists joined
``POST /api/join`` (a join code)                            each worker in turn, until one
                                                            knows the code
``/study/NAME?participant=ID``, ``POST /api/study/NAME/..``,  the participant's worker (a hash
``/api/studies/NAME/visits/ID/..`` (the experimenter's)     of their id: one worker per visit,
                                                            ``server.owners``)
anything else (pages, files, recordings, studies, export)   any worker that is up (they share
                                                            the recordings folder)
==========================================================  ====================================

The front parses each request head as its workers do (h11, which uvicorn uses) and more
strictly: a head that two parsers could read differently (a bare LF or CR, a folded line, a
NUL, a repeated Content-Length or Host, any Transfer-Encoding, a path with ``.`` or ``..``
segments) is refused, and the paths are routed as the worker will see them (percent-decoded,
as uvicorn does). The worker gets a head written anew from what the front parsed, never the
client's bytes, with the request's body (read whole by the front) and ``Connection: close``;
then only the worker's answer is copied back. Bytes a client sends after its request (a
pipelined second request) never reach a worker: the connection closes after the first answer,
which says so. A websocket upgrade bound for a local worker is handed over to it, the client's
connection itself with the head written anew (``server.handoff``), so its messages never pass
through the front; one for a remote worker is spliced both ways once routed. The front bounds what a
client can hold, as a worker does (``server.limits``): a request head within
``HEAD_TIMEOUT_S`` and ``MAX_HEADER_BYTES``, a body within ``MAX_BODY_BYTES``, at most
``max_connections`` connections (below the file-descriptor limit), of which one client address
holds at most ``address_cap`` (a trusted proxy's are not counted); a websocket handed over is
counted from then on by its worker, against the same address (``server.limits``). It tells
the workers the client's address in ``X-Forwarded-For`` (replacing any the client sent, unless
the connection comes from a trusted proxy).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import re
import socket
import urllib.parse
from dataclasses import dataclass
from http import HTTPStatus

import h11

from herding.errors import InputError
from server.handoff import Channel
from server.ids import WORKER_NAME
from server.limits import ACCEPT_BURST, MAX_BODY_BYTES, MAX_HEADER_BYTES, address_cap
from server.owners import (
    STUDY_PAGE,
    VISIT_PATH,
    VISIT_STEP,
    WORKERS_HEADER,
    owner,
    participant_of_body,
    participant_of_query,
)
from server.plain import MESSAGES, plain_page

__all__ = ["HEAD_TIMEOUT_S", "SESSION_PATHS", "Front", "HeadLines", "Request", "Worker",
           "frame", "head_end", "parse_head", "route"]

log = logging.getLogger("herding.server")

HEAD_TIMEOUT_S = 10.0
"""A connection that has not sent a whole request head (or a body the front must read) this
long after it opened, s, is closed."""
WORKER_TIMEOUT_S = 10.0
"""A worker's answer to a request the front reads whole (a list, a load, a join), s."""
MAX_ANSWER_BYTES = 8 << 20
"""The largest answer of a worker the front reads whole, bytes."""
SESSION_PATHS = "play|watch|ws/play|ws/watch|viser|api/sessions"
"""The path prefixes whose next part is a session id (``/play/ID``, ``/viser/ID/0``, ...)."""
SESSION_PATH = re.compile(rf"/(?:{SESSION_PATHS})/({WORKER_NAME.pattern})\.")
"""A path naming a session of a worker; group 1 is the worker's name."""
_TOKEN = re.compile(rb"[!#$%&'*+.^_`|~0-9A-Za-z-]+")
_HOP = {"connection", "keep-alive", "proxy-connection", "te", "trailer", "upgrade",
        "transfer-encoding", "expect"}
"""Hop-by-hop headers: never sent on as they came (``transfer-encoding`` is refused; the front
reads every body itself, so it answers ``Expect: 100-continue`` here)."""
_FORWARDED = {"x-forwarded-for", "x-forwarded-proto", "x-forwarded-host", "forwarded"}
_CONTROL = re.compile(rb"[\x00-\x08\x0a-\x1f\x7f]")
"""Control bytes a request head may not hold (a tab may be between words of a value)."""
_ONCE = ("content-length", "host")
"""Headers a request may have at most once (a repeated one is read differently by parsers)."""


@dataclass
class Worker:
    """A worker the front sends requests to."""

    name: str
    host: str
    port: int
    up: bool = False
    """Whether it is answering: started and ready (a local one), or last reached (remote)."""
    handoff: Channel | None = None
    """A local worker's channel for websockets (the front's end, ``server.handoff``): a
    websocket bound for it is handed over, not spliced."""


@dataclass
class Request:
    """A parsed request head."""

    method: str
    target: str
    version: str
    headers: list[tuple[str, str]]

    @property
    def path(self) -> str:
        """The path as the worker sees it: percent-decoded, as uvicorn decodes it."""
        return urllib.parse.unquote(self.target.partition("?")[0])

    @property
    def query(self) -> str:
        return self.target.partition("?")[2]

    @property
    def content_length(self) -> int:
        """The body's length, bytes (0 without a Content-Length: a request has no body
        then)."""
        return int(self.header("content-length") or "0")

    def header(self, name: str) -> str | None:
        """The first value of header ``name`` (any case), or None."""
        name = name.lower()
        return next((v for k, v in self.headers if k.lower() == name), None)

    @property
    def upgrade(self) -> bool:
        """Whether it asks for a websocket."""
        tokens = {t.strip().lower() for t in (self.header("connection") or "").split(",")}
        return "upgrade" in tokens and (self.header("upgrade") or "").lower() == "websocket"


class BadRequest(ValueError):
    """A request the front refuses: its status and a sentence."""

    def __init__(self, status: int, text: str) -> None:
        super().__init__(text)
        self.status = status


class HeadLines:
    """A request head taken line by line, as the front reads one: every line ends in CRLF
    and holds no other CR or LF (h11 ends a line at a bare LF too, so a header value holding
    one would be two requests to a worker) and no other control byte than a tab, within
    ``MAX_HEADER_BYTES``."""

    def __init__(self) -> None:
        self.lines: list[bytes] = []
        self.size = 0
        """Bytes taken, with the line ends."""

    def add(self, line: bytes) -> bool:
        """Take the next line (with its end); whether it is the blank line that ends the
        head. BadRequest: 431 beyond ``MAX_HEADER_BYTES``, 400 for a line that is not
        clean."""
        self.size += len(line)
        if self.size > MAX_HEADER_BYTES:
            raise BadRequest(431, "the request's headers are too large")
        if not line.endswith(b"\r\n") or b"\r" in line[:-2] or b"\n" in line[:-2]:
            raise BadRequest(400, "a line of the request head does not end in CRLF")
        if _CONTROL.search(line, 0, len(line) - 2):
            raise BadRequest(400, "a control byte (such as NUL) in the request head")
        self.lines.append(line)
        return line == b"\r\n"

    @property
    def head(self) -> bytes:
        return b"".join(self.lines)


def head_end(data: bytes) -> int | None:
    """Where the request head at the start of ``data`` ends (the offset just after its blank
    line), or None if it has not all come; BadRequest as ``HeadLines.add``."""
    lines = HeadLines()
    start = 0
    while end := data.find(b"\n", start) + 1:
        if lines.add(data[start:end]):
            return end
        start = end
    if lines.size + len(data) - start > MAX_HEADER_BYTES:
        raise BadRequest(431, "the request's headers are too large")
    return None


def frame(data: bytes) -> tuple[Request, int] | None:
    """The request at the start of ``data`` and where it ends (its head and the body its
    Content-Length gives), or None if it has not all come; BadRequest if the front refuses
    it. The front reads each request so (``Front``); h11 must agree (tests/server/test_front.py)."""
    end = head_end(data)
    if end is None:
        return None
    request = parse_head(data[:end])
    total = end + request.content_length
    return (request, total) if len(data) >= total else None


def parse_head(head: bytes) -> Request:
    """The request in ``head`` (its bytes up to and with the blank line), parsed by h11 as a
    worker parses it; BadRequest (400) if it is not a well-formed HTTP/1 request head or one
    that parsers could read differently (see the module docstring), 411 if it has a
    Transfer-Encoding (the front takes a body only with a Content-Length)."""
    if head_end(head) != len(head):
        raise BadRequest(400, "not one request head")
    lines = head[:-2].split(b"\r\n")[:-1]
    if not lines or not lines[0]:
        raise BadRequest(400, "not an HTTP/1 request line")
    seen: dict[bytes, int] = {}
    for line in lines[1:]:
        if line[:1] in (b" ", b"\t"):
            raise BadRequest(400, "a folded header line")
        name, colon, value = line.partition(b":")
        if not colon or not _TOKEN.fullmatch(name):
            raise BadRequest(400, "a malformed header line")
        low = name.lower()
        seen[low] = seen.get(low, 0) + 1
        if low == b"content-length" and b"," in value:
            raise BadRequest(400, "a Content-Length with more than one value")
    for name in _ONCE:
        if seen.get(name.encode(), 0) > 1:
            raise BadRequest(400, f"more than one {name} header")
    if seen.get(b"transfer-encoding"):
        raise BadRequest(411, "send the request body with a Content-Length")
    conn = h11.Connection(h11.SERVER, max_incomplete_event_size=MAX_HEADER_BYTES)
    conn.receive_data(head)
    try:
        event = conn.next_event()
    except h11.RemoteProtocolError:
        raise BadRequest(400, "not a well-formed HTTP/1 request head") from None
    if not isinstance(event, h11.Request) or event.http_version not in (b"1.0", b"1.1") \
            or not event.target.startswith(b"/") or not event.target.isascii():
        raise BadRequest(400, "not an HTTP/1 request line")
    request = Request(event.method.decode("ascii"), event.target.decode("ascii"),
                      f"HTTP/{event.http_version.decode('ascii')}",
                      [(k.decode("latin-1"), v.decode("latin-1"))
                       for k, v in event.headers.raw_items()])
    if any(part in (".", "..") for part in request.path.split("/")):
        raise BadRequest(400, "a path with . or .. segments")
    return request


def route(request: Request) -> tuple[str, str | None]:
    """Where ``request`` goes: ("worker", NAME), or ("place" | "gather" | "join" | "visit" |
    "study" | "any", None); see the module's table. It goes by the path as the worker will
    see it (``Request.path``)."""
    path, method = request.path, request.method
    if m := SESSION_PATH.match(path):
        return "worker", m.group(1)
    if path == "/api/sessions":
        return ("place" if method == "POST" else "gather"), None
    if path == "/api/join" and method == "POST":
        return "join", None
    if (method == "POST" and VISIT_STEP.fullmatch(path)) or VISIT_PATH.fullmatch(path):
        return "visit", None
    if method == "GET" and STUDY_PAGE.fullmatch(path):
        return "study", None
    return "any", None


def _status_line(status: int) -> str:
    return f"HTTP/1.1 {status} {HTTPStatus(status).phrase}"


class Front:
    """The front: ``serve`` answers connections on a listening socket until told to stop."""

    def __init__(self, workers: list[Worker], token: str,
                 trusted_proxies: frozenset[str] = frozenset(),
                 max_connections: int = 512) -> None:
        """workers: in a fixed order (a participant's worker is chosen by their id's hash
        over it); token: the experimenter's (the front asks the workers for their load with
        it); trusted_proxies: addresses whose ``X-Forwarded-*`` headers are kept."""
        self.workers = {w.name: w for w in workers}
        self.order = list(workers)
        self.token = token
        self.trusted = trusted_proxies
        self.max_connections = max_connections
        self.per_address = address_cap(max_connections)
        self.open = 0
        self.by_address: collections.Counter[str] = collections.Counter()
        self._next = 0

    async def serve(self, sock: socket.socket, stopped: asyncio.Event) -> None:
        """Answer connections on the listening socket ``sock`` until ``stopped`` is set."""
        # At most ACCEPT_BURST connections accepted per wake-up: their descriptors are open
        # before the cap can refuse any, and the descriptor reserve holds one burst.
        server = await asyncio.start_server(self._connection, sock=sock,
                                            limit=MAX_HEADER_BYTES, backlog=ACCEPT_BURST)
        async with server:
            await stopped.wait()

    async def _connection(self, reader: asyncio.StreamReader,
                          writer: asyncio.StreamWriter) -> None:
        peer = (writer.get_extra_info("peername") or ("?",))[0]
        self.open += 1
        counted = peer not in self.trusted
        if counted:
            self.by_address[peer] += 1
        try:
            if self.open > self.max_connections:
                await self._reply(writer, 503, "the server is full; try again in a minute")
                return
            if counted and self.by_address[peer] > self.per_address:
                await self._reply(writer, 429, "too many connections from one address; close "
                                  "some pages or try again in a minute")
                return
            try:
                request = parse_head(await asyncio.wait_for(_read_head(reader), HEAD_TIMEOUT_S))
                await self._dispatch(request, peer, reader, writer)
            except (asyncio.IncompleteReadError, TimeoutError, OSError):
                return  # the client went away, was too slow, or the worker's socket failed
            except asyncio.LimitOverrunError:
                await self._reply(writer, 431, "the request's headers are too large")
            except BadRequest as err:
                await self._reply(writer, err.status, str(err))
        finally:
            self.open -= 1
            if counted:
                self.by_address[peer] -= 1
                if not self.by_address[peer]:
                    del self.by_address[peer]
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _dispatch(self, request: Request, peer: str, reader: asyncio.StreamReader,
                        writer: asyncio.StreamWriter) -> None:
        """Send ``request`` (its body read first; a websocket's connection spliced after it)
        where ``route`` says."""
        kind, name = route(request)
        if request.upgrade and request.content_length:
            raise BadRequest(400, "a websocket request with a body")
        body = b"" if request.upgrade else await self._body(request, reader, writer)
        head = self._head_for_worker(request, peer)
        if kind == "gather":
            await self._gather(head, body, writer)
            return
        if kind == "join":
            await self._join(head, body, writer)
            return
        if kind == "worker":
            worker = self.workers.get(name or "") or self._any()
        elif kind == "study":
            worker = self._of(participant_of_query(request.query))
        elif kind == "visit":
            named = VISIT_PATH.fullmatch(request.path)
            worker = self._of(named.group(1) if named else participant_of_body(body))
        elif kind == "place":
            worker = await self._least_loaded()
        else:
            worker = self._any()
        if request.upgrade and worker.handoff is not None:
            await self._hand_over(worker, head, reader, writer)
            return
        await self._splice(worker, head, body, reader if request.upgrade else None, writer)

    @staticmethod
    async def _hand_over(worker: Worker, head: bytes, reader: asyncio.StreamReader,
                         writer: asyncio.StreamWriter) -> None:
        """Give the client's connection to ``worker`` with ``head`` (``server.handoff``); the
        front's own copy is closed after (``_connection``). BadRequest 400 if the client sent
        more than its request before the answer (a websocket client waits for it), 503 if
        the worker is down or cannot take it in time."""
        if not worker.up:
            raise BadRequest(503, f"worker {worker.name} is starting again")
        transport = writer.transport
        assert isinstance(transport, asyncio.ReadTransport)
        transport.pause_reading()  # what the client sends next is the worker's
        if reader._buffer:  # type: ignore[attr-defined]  # (what asyncio read past the head)
            raise BadRequest(400, "data sent before the websocket was accepted")
        try:
            assert worker.handoff is not None
            await worker.handoff.send(transport.get_extra_info("socket").fileno(), head)
        except (OSError, ValueError) as err:
            log.warning("worker %s cannot take a websocket: %s", worker.name, err)
            raise BadRequest(503, f"worker {worker.name} cannot take the connection now"
                             ) from None

    def _head_for_worker(self, request: Request, peer: str) -> bytes:
        """The request head as the worker gets it, written anew from what was parsed:
        hop-by-hop headers dropped, the client's address in ``X-Forwarded-For``, one request
        per connection (or the upgrade)."""
        keep_forwarded = peer in self.trusted
        lines = [f"{request.method} {request.target} {request.version}"]
        for k, v in request.headers:
            low = k.lower()
            if low in _HOP or (low in _FORWARDED and not keep_forwarded):
                continue
            lines.append(f"{k}: {v}")
        if not (keep_forwarded and request.header("x-forwarded-for")):
            lines.append(f"X-Forwarded-For: {peer}")
        if request.upgrade:
            lines += ["Connection: Upgrade", "Upgrade: websocket"]
        else:
            lines.append("Connection: close")
        return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")

    async def _body(self, request: Request, reader: asyncio.StreamReader,
                    writer: asyncio.StreamWriter) -> bytes:
        """The request's body (BadRequest: too large, or not sent in time); a client that
        waits to be told to send it (``Expect: 100-continue``) is told."""
        length = request.content_length  # h11 checked it is digits
        if length > MAX_BODY_BYTES:
            raise BadRequest(413, "the request's body is too large")
        if (request.header("expect") or "").lower() == "100-continue" and length:
            writer.write(b"HTTP/1.1 100 Continue\r\n\r\n")
            await writer.drain()
        try:
            return await asyncio.wait_for(reader.readexactly(length), HEAD_TIMEOUT_S)
        except TimeoutError:
            raise BadRequest(408, "the request's body did not arrive in time") from None

    def _up(self) -> list[Worker]:
        return [w for w in self.order if w.up]

    def _any(self) -> Worker:
        """A worker that is up, in turn (BadRequest 503 if none is)."""
        up = self._up()
        if not up:
            raise BadRequest(503, "no worker is up")
        self._next += 1
        return up[self._next % len(up)]

    def _of(self, participant: str) -> Worker:
        """The participant's worker: their id's hash over every worker (503 while it is
        down, e.g. being started again)."""
        if not participant:
            return self._any()
        worker = self.workers[owner(participant, [w.name for w in self.order])]
        if not worker.up:
            raise BadRequest(503, f"worker {worker.name} is starting again")
        return worker

    async def load(self, worker: Worker) -> dict[str, object] | None:
        """The worker's ``/api/load`` answer, or None if it does not give one. The probe
        tells the worker the workers' order (``server.owners``)."""
        names = ",".join(w.name for w in self.order)
        head = (f"GET /api/load HTTP/1.1\r\nHost: front\r\nAuthorization: Bearer "
                f"{self.token}\r\n{WORKERS_HEADER}: {names}\r\nConnection: close\r\n\r\n"
                ).encode("latin-1")
        status, _, body = await self._exchange(worker, head, b"")
        if status != 200:
            return None
        try:
            load = json.loads(body)
        except ValueError:
            return None
        return load if isinstance(load, dict) else None

    async def _least_loaded(self) -> Worker:
        """The up worker with the fewest running trials, then live sessions, then the one
        after the last chosen."""
        best: tuple[int, int, int] | None = None
        choice = None
        for i, w in enumerate(self._up()):
            load = await self.load(w)
            if load is None:
                continue
            key = (int(str(load.get("running", 0))), int(str(load.get("live", 0))),
                   (i - self._next) % len(self.order))
            if best is None or key < best:
                best, choice = key, w
        if choice is None:
            raise BadRequest(503, "no worker is up")
        self._next = self.order.index(choice) + 1
        return choice

    async def _gather(self, head: bytes, body: bytes, writer: asyncio.StreamWriter) -> None:
        """Every up worker's answer joined into one list (the first refusal, if one refuses)."""
        rows: list[object] = []
        for w in self._up():
            status, raw, answer = await self._exchange(w, head, body)
            if status == 0:
                continue  # it went down since: its sessions are gone
            if status != 200:
                writer.write(raw)
                return
            rows += json.loads(answer)
        data = json.dumps(rows).encode()
        writer.write((f"{_status_line(200)}\r\nContent-Type: application/json\r\n"
                      f"Content-Length: {len(data)}\r\nConnection: close\r\n\r\n"
                      ).encode() + data)
        await writer.drain()

    async def _join(self, head: bytes, body: bytes, writer: asyncio.StreamWriter) -> None:
        """Try the code on each worker until one knows it (its answer, else the last 404)."""
        answer = b""
        for w in self._up():
            status, raw, _ = await self._exchange(w, head, body)
            if status == 0:
                continue
            answer = raw
            if status != 404:
                break
        if not answer:
            raise BadRequest(503, "no worker is up")
        writer.write(answer)
        await writer.drain()

    async def _exchange(self, worker: Worker, head: bytes,
                        body: bytes) -> tuple[int, bytes, bytes]:
        """Send one request to ``worker`` and read its whole answer: (status, the answer's
        bytes, its body); status 0 if the worker cannot be reached (it is marked down)."""
        try:
            r, w = await asyncio.wait_for(asyncio.open_connection(worker.host, worker.port),
                                          WORKER_TIMEOUT_S)
        except (OSError, TimeoutError):
            worker.up = False
            log.warning("worker %s cannot be reached", worker.name)
            return 0, b"", b""
        try:
            w.write(head + body)
            raw = await asyncio.wait_for(_read_all(r), WORKER_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError):
            return 0, b"", b""
        finally:
            w.close()
        top, _, rest = raw.partition(b"\r\n\r\n")
        try:
            status = int(top.split(b" ", 2)[1])
        except (IndexError, ValueError):
            return 0, b"", b""
        if b"transfer-encoding: chunked" in top.lower():
            try:
                rest = _unchunk(rest)
            except ValueError:
                return 0, b"", b""
        return status, raw, rest

    async def _splice(self, worker: Worker, head: bytes, body: bytes,
                      reader: asyncio.StreamReader | None,
                      writer: asyncio.StreamWriter) -> None:
        """Send the request to ``worker``, then copy its answer back until it closes; with
        ``reader`` (a websocket), the client's bytes to the worker meanwhile."""
        loop = asyncio.get_running_loop()
        try:
            _, upstream = await asyncio.wait_for(loop.create_connection(
                lambda: _WorkerSide(writer), worker.host, worker.port), WORKER_TIMEOUT_S)
        except (OSError, TimeoutError):
            log.warning("worker %s cannot be reached", worker.name)
            raise BadRequest(503, f"worker {worker.name} cannot be reached") from None
        upstream.write(head + body)
        to_worker = None if reader is None else asyncio.ensure_future(_feed(reader, upstream))
        try:
            await upstream.done
        finally:
            if to_worker is not None:
                to_worker.cancel()
            upstream.close()

    async def _reply(self, writer: asyncio.StreamWriter, status: int, text: str) -> None:
        """Answer with a plain page (and close): the front's own refusals."""
        title, sentence = MESSAGES.get(status, ("Something went wrong", text))
        page = plain_page(status, title, sentence).body
        log.info("front: %d %s", status, text)
        with contextlib.suppress(ConnectionError):
            writer.write((f"{_status_line(status)}\r\nContent-Type: text/html; charset=utf-8"
                          f"\r\nContent-Length: {len(page)}\r\nConnection: close\r\n\r\n"
                          ).encode() + page)
            await writer.drain()


class _WorkerSide(asyncio.Protocol):
    """The front's connection to a worker for one request: what the worker sends is written
    straight to the client's transport as it comes (no stream between them: a live trial's
    hundred or so messages a second each cost the front one write), its reading paused
    while the client's write buffer is over its high-water mark; ``write`` sends the worker
    the client's bytes. ``done`` is set once the worker's side has closed."""

    def __init__(self, client: asyncio.StreamWriter) -> None:
        self._client = client
        self._transport: asyncio.Transport | None = None
        self._writable = asyncio.Event()
        self._writable.set()
        self._resuming: asyncio.Future[None] | None = None
        self.done: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport

    def data_received(self, data: bytes) -> None:
        assert self._transport is not None
        client = self._client.transport
        if client.is_closing():  # the client has gone: nothing more to copy
            self._transport.close()
            return
        client.write(data)
        if (self._resuming is None
                and client.get_write_buffer_size() > client.get_write_buffer_limits()[1]):
            self._transport.pause_reading()  # a slow client: wait for it
            self._resuming = asyncio.ensure_future(self._resume())

    async def _resume(self) -> None:
        assert self._transport is not None
        try:
            await self._client.drain()
        except (ConnectionError, OSError, RuntimeError):  # the client has gone
            self._transport.close()
            return
        finally:
            self._resuming = None
        self._transport.resume_reading()

    def connection_lost(self, exc: Exception | None) -> None:
        self._writable.set()
        if self._resuming is not None:
            self._resuming.cancel()
        if not self.done.done():
            self.done.set_result(None)

    def pause_writing(self) -> None:
        self._writable.clear()

    def resume_writing(self) -> None:
        self._writable.set()

    def write(self, data: bytes) -> None:
        """Send the worker ``data`` (``writable`` says when it has room for more)."""
        assert self._transport is not None
        if not self._transport.is_closing():
            self._transport.write(data)

    async def writable(self) -> None:
        """Wait until the worker's write buffer is under its high-water mark (or closed)."""
        await self._writable.wait()

    def write_eof(self) -> None:
        """Half-close: the client sends nothing more."""
        assert self._transport is not None
        if not self._transport.is_closing() and self._transport.can_write_eof():
            self._transport.write_eof()

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


async def _feed(src: asyncio.StreamReader, worker: _WorkerSide) -> None:
    """Send the worker what ``src`` (the client) sends, until it ends; then half-close."""
    with contextlib.suppress(ConnectionError, OSError):
        while data := await src.read(1 << 16):
            worker.write(data)
            await worker.writable()
        worker.write_eof()


async def _read_all(src: asyncio.StreamReader) -> bytes:
    """Everything ``src`` sends until it closes (ValueError beyond ``MAX_ANSWER_BYTES``)."""
    out = bytearray()
    while data := await src.read(1 << 16):
        out += data
        if len(out) > MAX_ANSWER_BYTES:
            raise InputError("the answer is too large")
    return bytes(out)


async def _read_head(reader: asyncio.StreamReader) -> bytes:
    """A request head from ``reader``, line by line (``HeadLines``): a bad line is refused as
    it comes, and nothing after the blank line is read."""
    lines = HeadLines()
    while not lines.add(await reader.readuntil(b"\n")):
        pass
    return lines.head


def _unchunk(data: bytes) -> bytes:
    """A chunked body's bytes."""
    out = bytearray()
    while data:
        size_line, _, data = data.partition(b"\r\n")
        size = int(size_line.split(b";")[0] or b"0", 16)
        if size == 0:
            break
        out += data[:size]
        data = data[size + 2:]
    return bytes(out)
