"""The connection measured: the play page's round trips recorded in its trial (and shown in
``recordings.csv``), and a study's connection check (``max_rtt_ms``) before the consent, which
turns away, in plain words, a participant whose link is too slow.

A slow link is made by ``DelayingProxy``: a TCP proxy that holds every chunk, either way, for
100 ms, so each round trip through it takes at least 200 ms. The Chromium tests are skipped
where no Chromium is installed, except in CI (``CI=true``).
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import io
import json
import socket
import threading
import time
import urllib.parse
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from herding.record import read_trial
from server.app import create_app
from server.run import bind, serving
from server.visit import VisitRecord, visit_path
from tests.serverkit import (
    TOKEN,
    WAIT_S,
    Player,
    options,
    protocol,
    request,
    start_session,
    wait_until,
)

DELAY_S = 0.1
"""How long the proxy holds each chunk, each way, s: a round trip through it takes >= 0.2 s."""
LONG = protocol("dpmp", 1, 3600.0)
"""A protocol whose trial outlasts any test: each test ends it (``Session.close``)."""
STUDY = """
name = "online"
consent = "consent.md"
max_rtt_ms = 150
[[block]]
name = "agent"
partner = "dpmp"
trials = 1
seed = 31
set = { trial_length_s = 1.0 }
"""


class DelayingProxy:
    """A TCP proxy on 127.0.0.1 (its own thread and event loop) to ``port``, holding every
    chunk, either way, ``delay_s`` before it passes it on (in order; the bytes are not
    throttled, only late)."""

    def __init__(self, port: int, delay_s: float) -> None:
        self.target, self.delay_s = port, delay_s
        self.loop = asyncio.new_event_loop()
        self.port = 0
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> DelayingProxy:
        self._thread.start()
        assert self._ready.wait(WAIT_S), "the proxy did not start"
        return self

    def __exit__(self, *exc: object) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(timeout=10)

    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        server = self.loop.run_until_complete(
            asyncio.start_server(self._connection, "127.0.0.1", 0))
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        self.loop.run_forever()
        server.close()
        tasks = asyncio.all_tasks(self.loop)
        for task in tasks:
            task.cancel()
        self.loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
        self.loop.close()

    async def _connection(self, reader: asyncio.StreamReader,
                          writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target)
        except OSError:
            writer.close()
            return
        try:
            await asyncio.gather(self._pipe(reader, up_writer), self._pipe(up_reader, writer),
                                 return_exceptions=True)
        except asyncio.CancelledError:  # the proxy stops: its connections end with it
            pass
        finally:
            for w in (writer, up_writer):
                w.close()

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def deliver() -> None:
            while True:
                due, chunk = await queue.get()
                await asyncio.sleep(max(0.0, due - self.loop.time()))
                if not chunk:
                    with contextlib.suppress(OSError, RuntimeError):
                        writer.write_eof()
                    return
                writer.write(chunk)
                await writer.drain()

        task = asyncio.create_task(deliver())
        try:
            while chunk := await reader.read(65536):
                queue.put_nowait((self.loop.time() + self.delay_s, chunk))
        except OSError:
            pass
        queue.put_nowait((self.loop.time() + self.delay_s, b""))
        await task


def port_of(base: str) -> int:
    return urllib.parse.urlsplit(base).port or 80


def round_trips(player: Player, n: int) -> None:
    """Ping as the play page does, echoing each pong's id at once, until ``n`` were echoed;
    then one more ping's pong: the server has taken every echo before it."""
    echoed = 0
    while echoed < n:
        player.send({"type": "ping", "t": time.time() * 1e3})
        pong = player.wait(lambda m: m.get("type") == "pong")
        if "id" in pong:
            player.send({"type": "echo", "id": pong["id"]})
            echoed += 1
        else:  # ids come at most every RTT_EVERY_S: ask again at the next status
            player.wait(lambda m: m.get("type") == "status")
    player.send({"type": "ping", "t": time.time() * 1e3})
    player.wait(lambda m: m.get("type") == "pong")


def session_of(app: Any, participant: str) -> Any:
    (session,) = [s for s in app.state.coplay.sessions.values()
                  if s.seats[0].participant == participant]
    return session


def csv_rows(base: str) -> dict[str, dict[str, str]]:
    """The recordings table as CSV, by participant."""
    status, raw = request(base, "/api/recordings?format=csv", token=TOKEN)
    assert status == 200
    return {r["participant"]: r for r in csv.DictReader(io.StringIO(raw.decode()))}


def test_the_pages_round_trips_are_recorded_and_shown_in_the_csv(tmp_path):
    app = create_app(options(tmp_path, [LONG]))
    with serving(app) as base, DelayingProxy(port_of(base), DELAY_S) as proxy:
        players = {"NEAR": Player(base, start_session(base, participant="NEAR",
                                                      protocol="short")),
                   "FAR": Player(proxy.base, start_session(base, participant="FAR",
                                                           protocol="short"))}
        for p in players.values():
            p.state("ready")
        near = players["NEAR"]
        near.send({"type": "echo", "id": "0123456789abcdef"})  # never given: refused
        assert "not given" in near.wait(lambda m: m.get("type") == "error")["message"]
        for p in players.values():
            p.send({"type": "start"})
            p.state("running")
        with ThreadPoolExecutor(2) as pool:
            list(pool.map(lambda p: round_trips(p, 3), players.values()))
        for who in players:
            session_of(app, who).close()  # ends the trial (kept, aborted)
        for p in players.values():
            p.close()
        rows = csv_rows(base)
        listed = {r["participant"]: r for r in request(base, "/api/recordings", token=TOKEN)[1]}
    trials = {who: read_trial(next((tmp_path / "recordings" / who).glob("*.jsonl.gz")))
              for who in players}
    for who, trial in trials.items():
        assert len(trial.rtt) == 3 and {r["person"] for r in trial.rtt} == {0}
        assert [r["k"] for r in trial.rtt] == sorted(r["k"] for r in trial.rtt)
        assert trial.outcome["rtt_pings"] == 3
        assert float(rows[who]["rtt_median_ms"]) == trial.outcome["rtt_median_ms"]
        assert float(rows[who]["rtt_p95_ms"]) == trial.outcome["rtt_p95_ms"]
        assert rows[who]["fell_behind"] in ("True", "False")
        assert float(rows[who]["tick_lateness_max_ms"]) >= float(
            rows[who]["tick_lateness_p99_ms"]) >= 0
        assert float(rows[who]["schedule_lost_s"]) >= 0
        assert listed[who]["rtt_median_ms"] == trial.outcome["rtt_median_ms"]
    far = trials["FAR"]
    assert all(r["ms"] >= 2 * DELAY_S * 1e3 - 5 for r in far.rtt), far.rtt
    assert float(rows["FAR"]["rtt_median_ms"]) >= 150
    assert trials["NEAR"].outcome["rtt_median_ms"] < far.outcome["rtt_median_ms"]


def test_a_slow_link_is_turned_away_before_the_consent(tmp_path):
    (tmp_path / "consent.md").write_text("Do you agree to take part?", encoding="utf-8")
    opts = options(tmp_path, [STUDY])
    with serving(create_app(opts)) as base, DelayingProxy(port_of(base), DELAY_S) as proxy:
        def check(via: str, who: str) -> dict[str, Any]:
            status, view = request(via, "/api/study/online/visit", {"participant": who})
            assert status == 200 and view["kind"] == "connection" and view["median_ms"] is None
            assert view["limit_ms"] == 150
            # no consent (nor a decline) before the check
            assert request(via, "/api/study/online/consent",
                           {"participant": who, "accept": True})[0] == 409
            echo = None
            while True:
                status, r = request(via, "/api/study/online/connection",
                                    {"participant": who, "echo": echo})
                assert status == 200, r
                if r["done"]:
                    return r
                echo = r["id"]  # echoed at once; with none, wait as the server says
                if echo is None:
                    time.sleep(r["wait_ms"] / 1e3)

        with ThreadPoolExecutor(2) as pool:
            near, far = pool.map(check, (base, proxy.base), ("NEAR", "FAR"))
        assert near["passed"] and near["median_ms"] < 150
        assert not far["passed"] and far["median_ms"] >= 150 and far["pings"] == 10
        assert request(base, "/api/study/online/visit", {"participant": "NEAR"})[1]["kind"] \
            == "consent"
        view = request(base, "/api/study/online/visit", {"participant": "FAR"})[1]
        assert view["kind"] == "connection" and view["median_ms"] == far["median_ms"]
        assert request(base, "/api/study/online/consent",
                       {"participant": "FAR", "accept": True})[0] == 409
        # a check that is not needed is refused
        assert request(base, "/api/study/online/connection", {"participant": "NEAR"})[0] == 409
    record = VisitRecord.model_validate(json.loads(
        visit_path(opts.recordings, "online", "FAR").read_text(encoding="utf-8")))
    (checked,) = record.connection
    assert record.consent is None and record.step == 0 and not checked.passed
    assert len(checked.rtt_ms) == 10 and min(checked.rtt_ms) >= 2 * DELAY_S * 1e3 - 5
    assert checked.limit_ms == 150 and checked.median_ms == far["median_ms"]


# ---------------------------------------------------------------------------- in Chromium
try:  # its Chromium, flags and browser fixture (it skips itself where there is none)
    from tests.web.test_browser import browser  # noqa: F401  (a fixture of the tests below)
    HAS_BROWSER = True
except pytest.skip.Exception:
    HAS_BROWSER = False
browser_test = pytest.mark.skipif(not HAS_BROWSER, reason="no /usr/bin/chromium or playwright")


@browser_test
def test_a_real_pages_trial_over_a_slow_link_has_its_round_trips(browser, tmp_path):
    app = create_app(options(tmp_path, [LONG], countdown_s=0.5))
    with serving(app) as base, DelayingProxy(port_of(base), DELAY_S) as proxy:
        session = start_session(base, participant="P01", protocol="short")
        page = browser.new_page(viewport={"width": 900, "height": 520})
        page.goto(proxy.base + session["play_url"] + "&fixedDpr=0.25")
        page.wait_for_function("window.herding && window.herding.status && "
                               "window.herding.status.state === 'ready'", timeout=WAIT_S * 1e3)
        page.keyboard.press("Space")
        live = session_of(app, "P01")
        wait_until(lambda: live.state == "running", "the trial's start")
        # the page pings once a second and echoes at once: wait until the trial's recording
        # holds 2 of its round trips (the page's event loop is slow on a loaded machine)
        wait_until(lambda: live._trial is not None and len(live._trial.writer._rtts) >= 2,
                   "2 round trips recorded")
        assert page.evaluate("window.herding.rtt") >= 2 * DELAY_S * 1e3 - 5
        live.close()
        page.close()
        rows = csv_rows(base)
    (path,) = (tmp_path / "recordings" / "P01").glob("*.jsonl.gz")
    trial = read_trial(path)
    assert len(trial.rtt) >= 2 and all(r["ms"] >= 2 * DELAY_S * 1e3 - 5 for r in trial.rtt)
    assert trial.outcome["rtt_median_ms"] >= 150
    assert float(rows["P01"]["rtt_median_ms"]) == trial.outcome["rtt_median_ms"] >= 150


@browser_test
def test_a_real_visit_page_over_a_slow_link_is_turned_away_in_plain_words(browser, tmp_path):
    (tmp_path / "consent.md").write_text("Do you agree to take part?", encoding="utf-8")
    opts = options(tmp_path, [STUDY])
    with serving(create_app(opts)) as base, DelayingProxy(port_of(base), DELAY_S) as proxy:
        page = browser.new_page()
        page.goto(proxy.base + "/study/online?PROLIFIC_PID=SLOW1")
        page.wait_for_function("window.visit.view && window.visit.view.kind === 'connection' "
                               "&& window.visit.view.median_ms !== null",
                               timeout=WAIT_S * 1e3)
        said = page.inner_text("#content")
        assert "too slow" in said and "no fault of yours" in said
        assert "Return submission" in said and "Do you agree" not in said
        assert page.locator("button", has_text="Check my connection again").is_visible()
        page.close()
    record = VisitRecord.model_validate(json.loads(
        visit_path(opts.recordings, "online", "SLOW1").read_text(encoding="utf-8")))
    assert record.consent is None and not record.connection[-1].passed
    assert record.connection[-1].median_ms >= 150


def test_the_connections_a_server_accepts_send_small_messages_at_once():
    """On a listening socket of ``bind``, asyncio (as uvicorn serves it) turns Nagle's
    algorithm off for every connection it accepts: a frame is not held back until the
    page acknowledges the one before it."""
    sock = bind("127.0.0.1", 0)

    async def accept_one() -> int:
        loop = asyncio.get_running_loop()
        accepted: asyncio.Future[int] = loop.create_future()

        class Note(asyncio.Protocol):
            def connection_made(self, transport: asyncio.BaseTransport) -> None:
                raw = transport.get_extra_info("socket")
                accepted.set_result(raw.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))

        server = await loop.create_server(Note, sock=sock)
        async with server:
            _, writer = await asyncio.open_connection(*sock.getsockname()[:2])
            try:
                return await asyncio.wait_for(accepted, WAIT_S)
            finally:
                writer.close()

    with ThreadPoolExecutor(1) as pool:  # a thread of its own: no other test's loop in it
        assert pool.submit(asyncio.run, accept_one()).result(WAIT_S) != 0
