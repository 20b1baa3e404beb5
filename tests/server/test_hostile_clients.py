"""Two holes benchmarks/attack20.py found (issue 20's attack tried again on its fixes), now
closed: a hostile JSON body is a 422, and one address holds only a share of the connections.

A JSON body holding ``NaN`` or ``Infinity`` (Python's ``json.loads`` accepts both), or a
lone surrogate (``"\\ud800"``), is a 422 for the routes' models, but the 422's answer quotes
the input, which Starlette's JSON encoder (``allow_nan=False``, then UTF-8) cannot write:
the participant's page, a visit step or the experimenter's ``POST /api/sessions`` get a
bare ``500 Internal Server Error`` (text/plain), and the worker logs a traceback for each
(300 such requests through the front: 860 log lines, 55 KB, past the log's rate limit).
The rule: "never a bare 500"; ``server.plain.invalid_request`` answers 422 without the input.

One address can hold every connection the front allows (no per-address cap): with the
front's ``max_connections`` idle connections from 127.0.0.1 (each reopened when the front
closes it after ``HEAD_TIMEOUT_S``), a participant from any other address got 503. Now one
address holds at most ``server.limits.address_cap`` of them, at the front and at a lone server.
"""

from __future__ import annotations

import asyncio
import contextlib
import http.client
import socket
import threading
import urllib.error
import urllib.request

from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from fastapi.responses import PlainTextResponse

from server.app import create_app
from server.front import Front, Worker
from server.limits import address_cap
from server.run import serving
from tests.serverkit import TOKEN, options, wait_until

STUDY = '''name = "s"
completion_code = "C"

[[block]]
name = "main"
partner = "still"
trials = 1
seed = 1
set = { trial_length_s = 1.0 }
'''


def _post(base: str, path: str, raw: bytes) -> tuple[int, str]:
    """(status, content type) of a POST of the bytes ``raw`` as JSON."""
    req = urllib.request.Request(base + path, data=raw, headers={
        "Content-Type": "application/json", "Authorization": f"Bearer {TOKEN}"})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.headers.get("content-type", "")
    except urllib.error.HTTPError as err:
        return err.code, err.headers.get("content-type", "")


def test_a_body_with_nan_or_infinity_is_refused_not_a_bare_500(tmp_path):
    opts = options(tmp_path, [STUDY], partners=["still"])
    with serving(create_app(opts)) as base:
        got = [_post(base, path, raw) for path, raw in (
            ("/api/study/s/visit", b'{"participant": NaN}'),
            ("/api/study/s/next", b'{"participant": "P1", "step": Infinity}'),
            ("/api/sessions", b'{"participant": "P1", "trials": -Infinity}'),
            ("/api/study/s/visit", b'{"participant": "\\ud800"}'),  # a lone surrogate
        )]
    assert all(status == 422 and "json" in kind for status, kind in got), got


def test_one_address_cannot_hold_every_connection_of_the_front():
    app = FastAPI()
    app.add_api_route("/", lambda: PlainTextResponse("ok"))
    with serving(app) as base:
        worker = Worker("w1", "127.0.0.1", int(base.rstrip("/").rsplit(":", 1)[1]), up=True)
        front = Front([worker], TOKEN, max_connections=8)
        sock = socket.create_server(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        loop_box: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []
        started = threading.Event()

        async def main() -> None:
            loop_box.append((asyncio.get_running_loop(), asyncio.Event()))
            started.set()
            await front.serve(sock, loop_box[0][1])

        thread = threading.Thread(target=asyncio.run, args=(main(),), daemon=True)
        thread.start()
        assert started.wait(30)
        idle = []
        try:
            for _ in range(front.per_address):  # one at a time, each counted before the next
                idle.append(socket.create_connection(("127.0.0.1", port), timeout=10))
                wait_until(lambda: front.open >= len(idle), "the front took the connection")
            refused = _first_status(socket.create_connection(("127.0.0.1", port), timeout=10))
            status = _get_from(port, "127.0.0.2")
        finally:
            for s in idle:
                s.close()
            loop, stopped = loop_box[0]
            loop.call_soon_threadsafe(stopped.set)
            thread.join(30)
            sock.close()
    assert status == 200  # another address is answered; the one holding 8 is the one refused
    assert refused == 429


def _first_status(conn: socket.socket) -> int:
    """The status of the answer a connection gets before it sends anything (then closed)."""
    with conn:
        return int(conn.recv(64).split(b" ", 2)[1])


def _get_from(port: int, source: str) -> int:
    """The status of ``GET /`` from the address ``source``."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10,
                                      source_address=(source, 0))
    try:
        conn.request("GET", "/")
        return conn.getresponse().status
    finally:
        conn.close()


def test_one_address_cannot_hold_every_connection_of_a_lone_server():
    app = FastAPI()
    app.add_api_route("/", lambda: PlainTextResponse("ok"))
    with serving(app, max_connections=32) as base:
        port = int(base.rsplit(":", 1)[1])
        idle = []
        try:
            for _ in range(address_cap(32)):  # from 127.0.0.3: 127.0.0.1 forwards for others
                idle.append(socket.create_connection(("127.0.0.1", port), timeout=10,
                                                     source_address=("127.0.0.3", 0)))
            assert _get_from(port, "127.0.0.2") == 200
            extra = socket.create_connection(("127.0.0.1", port), timeout=10,
                                             source_address=("127.0.0.3", 0))
            assert _first_status(extra) == 429
            assert _get_from(port, "127.0.0.2") == 200
            assert _get_from(port, "127.0.0.1") == 200  # the front's own address is not counted
        finally:
            for s in idle:
                s.close()


def _websocket_from(port: int, source: str) -> socket.socket:
    """A websocket to ``/ws`` from the address ``source``, its 101 read (AssertionError if
    another answer comes)."""
    conn = socket.create_connection(("127.0.0.1", port), timeout=10, source_address=(source, 0))
    conn.sendall(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                 b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                 b"Sec-WebSocket-Version: 13\r\n\r\n")
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = conn.recv(4096)
        assert chunk, head
        head += chunk
    assert head.startswith(b"HTTP/1.1 101"), head
    return conn


def test_an_open_websocket_counts_against_its_address_until_it_closes():
    """A websocket holds its connection for a whole trial; a front now hands its worker the
    client's own connection (``server.handoff``), so the worker is the one that counts it:
    an address holding its share in websockets is refused another connection until one
    closes."""
    app = FastAPI()
    app.add_api_route("/", lambda: PlainTextResponse("ok"))

    @app.websocket("/ws")
    async def held(websocket: WebSocket) -> None:
        await websocket.accept()
        with contextlib.suppress(WebSocketDisconnect):
            while True:
                await websocket.receive_bytes()

    with serving(app, max_connections=32) as base:
        port = int(base.rsplit(":", 1)[1])
        held_open = [_websocket_from(port, "127.0.0.3") for _ in range(address_cap(32))]
        try:
            extra = socket.create_connection(("127.0.0.1", port), timeout=10,
                                             source_address=("127.0.0.3", 0))
            assert _first_status(extra) == 429
            assert _get_from(port, "127.0.0.2") == 200
            held_open.pop().close()

            def answered() -> bool:
                try:
                    return _get_from(port, "127.0.0.3") == 200
                except ConnectionError:
                    return False

            wait_until(answered, "the closed websocket's share given back")
        finally:
            for s in held_open:
                s.close()
