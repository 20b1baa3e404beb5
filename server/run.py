"""Running the app: bind the port, print the URL, serve until interrupted.

``serve`` is what ``herding serve`` and ``herding replay`` call; ``serving`` runs the same in a
background thread (tests and benchmarks) and yields the base URL. Both serve the app behind
``server.limits``: request bodies, header sizes, idle and slow connections, the number of
connections (checked against the file-descriptor limit at start) and repeated log lines are
all bounded.
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import socket
import sys
import threading
import time
from collections.abc import Iterator

import uvicorn
from fastapi import FastAPI

from server.handoff import Adopter
from server.limits import (
    ACCEPT_BURST,
    MAX_CONNECTIONS,
    MAX_HEADER_BYTES,
    REQUEST_TIMEOUT_S,
    BodyLimit,
    connection_cap,
    guarded_protocol,
    limit_log_repeats,
)

__all__ = ["KEEP_ALIVE_S", "bind", "serve", "serving", "show_url"]

log = logging.getLogger("herding.server")

SWITCH_INTERVAL_S = 0.0005
"""Python's thread switch interval while serving, s (default 0.005): a session's loop thread
waiting for the interpreter lock is never held up by more than this."""


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on (host, port); OSError with a readable message if it is taken.

    Made with its protocol named (``IPPROTO_TCP``), so that asyncio sets ``TCP_NODELAY`` on
    every connection it accepts: with the protocol left 0, asyncio does not know the socket
    for TCP's and leaves Nagle's algorithm on, which holds a small message back while an
    earlier one is unacknowledged (up to a delayed acknowledgement, 40 ms here: a websocket
    answer in two messages took 44 ms a round, ``benchmarks/ws_floor.py --nagle``)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        raise OSError(f"cannot listen on {host}:{port}: {err.strerror or err} "
                      "(is another server running there? choose another --port)") from None
    sock.listen(ACCEPT_BURST)
    return sock


PING_INTERVAL_S = 2.0
"""Every websocket is pinged this often, s; browsers answer pings in their network stack,
however busy the page's script is."""
PING_TIMEOUT_S = 3.0
"""A websocket whose pong is this late, s, is closed: a dropped network ends its trial within
about PING_INTERVAL_S + PING_TIMEOUT_S (the trial is kept, marked aborted)."""


WS_DEFLATE = False
"""Whether websockets offer per-message compression (uvicorn's default is to). Off: the
messages are small (a viser frame of the scene is about 150 bytes of float32 positions, a
status a few hundred of JSON) and compress little, while compressing and decompressing each
one took a few per cent of a loaded worker's interpreter time (py-spy, ``benchmarks/load.py``)."""
KEEP_ALIVE_S = 5
"""A connection idle after its response is closed after this long, s (uvicorn's keep-alive
timeout)."""


class _Server(uvicorn.Server):
    """uvicorn's server, which also takes up the connections its front hands over on
    ``handoff`` (``server.handoff``), if given."""

    def __init__(self, config: uvicorn.Config, handoff: socket.socket | None = None) -> None:
        super().__init__(config)
        self._handoff = handoff
        self._adopter: Adopter | None = None

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self._handoff is not None and not self.should_exit:
            config = self.config
            self._adopter = Adopter(self._handoff, lambda: config.http_protocol_class(  # type: ignore[call-arg]
                config=config, server_state=self.server_state, app_state=self.lifespan.state))

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        if self._adopter is not None:
            await self._adopter.closed()
        await super().shutdown(sockets)


def _server(app: FastAPI, max_connections: int, request_timeout_s: float,
            trusted_proxies: tuple[str, ...] = (),
            handoff: socket.socket | None = None) -> uvicorn.Server:
    """The uvicorn server of ``app`` behind ``server.limits`` (its log lines rate-limited).
    The client address and scheme come from ``X-Forwarded-For`` and ``-Proto`` only when the
    connection is from this machine or from one of ``trusted_proxies`` (a front or reverse
    proxy in front of it). handoff: the worker's end of its front's handoff channel."""
    config = uvicorn.Config(
        BodyLimit(app), log_level="warning", ws_max_size=1 << 20, lifespan="on",
        ws_per_message_deflate=WS_DEFLATE,
        forwarded_allow_ips=["127.0.0.1", *trusted_proxies], proxy_headers=True,
        backlog=ACCEPT_BURST,
        ws_ping_interval=PING_INTERVAL_S, ws_ping_timeout=PING_TIMEOUT_S,
        http=guarded_protocol(connection_cap(max_connections), request_timeout_s,
                              frozenset({"127.0.0.1", *trusted_proxies})),
        h11_max_incomplete_event_size=MAX_HEADER_BYTES, timeout_keep_alive=KEEP_ALIVE_S)
    limit_log_repeats()  # after uvicorn.Config, which sets up uvicorn's log handlers
    return _Server(config, handoff)


def _url(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


def serve(app: FastAPI, host: str, port: int, banner: str | None = "",
          experimenter: str | None = None, max_connections: int = MAX_CONNECTIONS,
          open_path: str = "", sock: socket.socket | None = None,
          trusted_proxies: tuple[str, ...] = (), handoff: socket.socket | None = None) -> None:
    """Serve ``app`` on host:port (or on the listening socket ``sock``, e.g. one a front
    handed over) in this thread until Ctrl-C or SIGTERM; prints the URL first (with
    ``open_path`` after it: the page to open) and the experimenter's page (``experimenter``
    relative to it, if given), nothing if ``banner`` is None. handoff: a local worker's end
    of the channel its front hands websockets over on (``server.handoff``). OSError if the
    port is taken or the file-descriptor limit is too low for a useful number of
    connections."""
    server = _server(app, max_connections, REQUEST_TIMEOUT_S, trusted_proxies, handoff)
    sock = sock or bind(host, port)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if banner is not None:
        show_url(sock, host, banner, experimenter, open_path)
    server.run(sockets=[sock])


def show_url(sock: socket.socket, host: str, banner: str, experimenter: str | None,
             open_path: str) -> None:
    """Print the banner, the experimenter's page and the URL to open (and a warning when
    ``host`` is reachable from other machines)."""
    if host != "localhost" and not ipaddress.ip_address(sock.getsockname()[0]).is_loopback:
        print(f"warning: listening on {host}, not only this machine: anyone who can reach "
              "it can open the start page and play", file=sys.stderr)
    url = _url(sock)
    print(banner, flush=True)
    if experimenter:
        print(f"Experimenter view: {url}{experimenter}", flush=True)
    print(f"Open {url}{open_path} in a browser (Ctrl-C stops the server).", flush=True)


@contextlib.contextmanager
def serving(app: FastAPI, host: str = "127.0.0.1", port: int = 0,
            max_connections: int = MAX_CONNECTIONS,
            request_timeout_s: float = REQUEST_TIMEOUT_S) -> Iterator[str]:
    """Run ``app`` in a background thread; yields its base URL (``http://host:port``).
    max_connections and request_timeout_s: as ``server.limits.guarded_protocol``'s."""
    server = _server(app, max_connections, request_timeout_s)
    sock = bind(host, port)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 120  # a fresh install compiles the kernels first
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the server did not start")
        time.sleep(0.01)
    try:
        yield _url(sock).rstrip("/")
    finally:
        server.should_exit = True
        thread.join(timeout=15)
        sock.close()
