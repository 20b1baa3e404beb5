"""What one client can cost the server, bounded before anything is read or kept.

- ``BodyLimit``: an ASGI middleware that refuses a request body over ``MAX_BODY_BYTES`` (413),
  by its ``Content-Length`` before a byte of it is read, or while it streams (chunked), and a
  body that does not arrive within ``BODY_TIMEOUT_S`` (408). It runs before any route, so
  before the app's rate limiter or its JSON parser have read anything.
- ``guarded_protocol``: uvicorn's h11 protocol with a cap on the connections open at once
  (beyond it a new one is answered 503 and closed as it is accepted, so the process never runs
  out of file descriptors) and a deadline for a connection with no request in progress (idle,
  or its headers arriving slowly: a slow-header attack), which uvicorn does not have.
- ``connection_cap``: the connection cap that fits under the file-descriptor limit (raising
  the soft limit towards the hard one first), checked when the server starts.
- ``RepeatFilter``: a logging filter that lets a message through at most ``LOG_REPEATS``
  times per ``LOG_WINDOW_S`` and then says how many similar ones it suppressed, so that no
  flood of connections or bad input can fill the disk with log lines.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import resource
import threading
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = [
    "ADDRESS_SHARE",
    "BODY_TIMEOUT_S",
    "FDS_PER_CONNECTION",
    "FD_RESERVE",
    "LOG_REPEATS",
    "LOG_WINDOW_S",
    "MAX_BODY_BYTES",
    "MAX_CONNECTIONS",
    "MAX_HEADER_BYTES",
    "MIN_CONNECTIONS",
    "REQUEST_TIMEOUT_S",
    "BodyLimit",
    "RepeatFilter",
    "address_cap",
    "connection_cap",
    "guarded_protocol",
    "limit_log_repeats",
]

log = logging.getLogger("herding.server")

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MAX_BODY_BYTES = 64 * 1024
"""Largest request body accepted, bytes; the API's largest valid body is under 1 KiB."""
BODY_TIMEOUT_S = 10.0
"""A request body must have arrived this long after the app first asks for it, s (408)."""
MAX_HEADER_BYTES = 16 * 1024
"""Largest request line plus headers accepted, bytes (h11 answers 400 beyond it)."""
REQUEST_TIMEOUT_S = 10.0
"""A connection with no request in progress is closed after this long, s: one that sends
nothing, one whose headers trickle in, and one left open after its response (uvicorn's own
keep-alive timeout, ``KEEP_ALIVE_S`` in ``server.run``, closes the last sooner)."""
MAX_CONNECTIONS = 512
"""Connections (HTTP and websocket) open at once, at most; the file-descriptor limit may
lower it (``connection_cap``)."""
ADDRESS_SHARE = 0.5
"""The share of the connection cap one client address may hold (``address_cap``): enough for
a lab whose computers reach the server through one address, never all of it, so one address
cannot lock every other out. The addresses a server trusts to forward for others (a front,
a reverse proxy) are exempt."""
MIN_CONNECTIONS = 32
"""The server refuses to start if the file-descriptor limit leaves fewer connections."""
FDS_PER_CONNECTION = 3
"""File descriptors one connection may hold: a viser tab holds its own socket, the relay's
socket to viser and viser's end of it."""
ACCEPT_BURST = 32
"""Connections accepted in one go when the listening socket is ready (the listen backlog, which
asyncio also uses as the most it accepts per wake-up): their descriptors are open before the
cap can refuse any of them, so the reserve below must hold a burst."""
FD_RESERVE = 128
"""File descriptors kept out of the connection budget: one accept burst (``ACCEPT_BURST``),
recordings being written, model files, viser's and the server's listening sockets, the log,
the interpreter's own."""
LOG_REPEATS = 5
"""The same message (logger, level and text before its arguments) is logged this many times
per ``LOG_WINDOW_S`` at most."""
LOG_WINDOW_S = 10.0
"""The window of ``LOG_REPEATS``, s."""

_BUSY_TEXT = b"the server has too many connections open; try again in a moment\n"
_BUSY = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: text/plain; charset=utf-8\r\n"
         b"connection: close\r\ncontent-length: %d\r\n\r\n%s" % (len(_BUSY_TEXT), _BUSY_TEXT))
"""What a connection beyond the cap is told before it is closed (raw HTTP/1.1)."""
_ADDRESS_TEXT = b"too many connections from one address; close some pages or try again soon\n"
_BUSY_ADDRESS = (b"HTTP/1.1 429 Too Many Requests\r\ncontent-type: text/plain; charset=utf-8"
                 b"\r\nconnection: close\r\ncontent-length: %d\r\n\r\n%s"
                 % (len(_ADDRESS_TEXT), _ADDRESS_TEXT))
"""What a connection beyond its address's share is told before it is closed."""


async def _refuse(send: Send, status: int, text: str) -> None:
    """Answer with a short plain-text error that closes the connection."""
    body = text.encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


class BodyLimit:
    """ASGI middleware: request bodies of at most ``max_bytes``, arriving within
    ``timeout_s`` (see the module docstring). Websockets and the lifespan pass through."""

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_BODY_BYTES,
                 timeout_s: float = BODY_TIMEOUT_S) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_large = f"request body over {self.max_bytes} bytes refused\n"
        for name, value in scope["headers"]:
            if name == b"content-length" and int(value) > self.max_bytes:  # h11 checked it
                await _refuse(send, 413, too_large)
                return
        received = 0
        more = True
        deadline: float | None = None
        started = refused = False

        async def limited_receive() -> Message:
            nonlocal received, more, deadline, refused
            if refused:
                return {"type": "http.disconnect"}
            if not more:  # the body is in; now only a disconnect can come, whenever
                return await receive()
            loop = asyncio.get_running_loop()
            deadline = deadline or loop.time() + self.timeout_s
            try:
                message = await asyncio.wait_for(receive(), max(0.0, deadline - loop.time()))
            except TimeoutError:
                status = 408
            else:
                if message["type"] != "http.request":
                    return message
                received += len(message.get("body", b""))
                more = bool(message.get("more_body", False))
                status = 413 if received > self.max_bytes else 0
            if status:
                refused = True
                if not started:
                    await _refuse(send, status, too_large if status == 413 else
                                  f"request body not received within {self.timeout_s:g} s\n")
                return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refused:
                return  # the refusal has answered; what the app says after it is dropped
            started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except Exception:
            if not refused:
                raise


def connection_cap(requested: int = MAX_CONNECTIONS) -> int:
    """The connections the server may hold open at once: ``requested``, or fewer where the
    file-descriptor limit (``RLIMIT_NOFILE``) leaves less than ``FDS_PER_CONNECTION`` each
    beyond ``FD_RESERVE``. The soft limit is raised towards the hard one first. OSError, saying
    what to do, if fewer than ``MIN_CONNECTIONS`` would fit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    wanted = FD_RESERVE + requested * FDS_PER_CONNECTION
    if soft != resource.RLIM_INFINITY and soft < wanted:
        raised = wanted if hard == resource.RLIM_INFINITY else min(wanted, hard)
        if raised > soft:
            resource.setrlimit(resource.RLIMIT_NOFILE, (raised, hard))
            soft = raised
    if soft == resource.RLIM_INFINITY:
        return requested
    cap = min(requested, (soft - FD_RESERVE) // FDS_PER_CONNECTION)
    if cap < MIN_CONNECTIONS:
        raise OSError(f"the file-descriptor limit (ulimit -n) is {soft}, which leaves room for "
                      f"only {max(cap, 0)} connections (at least {MIN_CONNECTIONS} are needed); "
                      f"raise it, e.g. ulimit -n {FD_RESERVE + requested * FDS_PER_CONNECTION}")
    if cap < requested:
        log.warning("at most %d connections at once (not %d): the file-descriptor limit "
                    "(ulimit -n) is %d", cap, requested, soft)
    return cap


def address_cap(max_connections: int) -> int:
    """Connections one client address may hold at once (``ADDRESS_SHARE`` of the cap, at
    least 1)."""
    return max(1, int(max_connections * ADDRESS_SHARE))


def guarded_protocol(max_connections: int,
                     request_timeout_s: float = REQUEST_TIMEOUT_S,
                     exempt: frozenset[str] = frozenset()) -> type[H11Protocol]:
    """uvicorn's h11 protocol with a connection cap, a cap per client address
    (``address_cap``; a websocket counts until it closes; the addresses in ``exempt``, which
    forward for others, are not counted)
    and a deadline for a connection with no request in progress (see the module docstring);
    pass it as ``uvicorn.Config(http=...)``."""
    per_address = address_cap(max_connections)
    by_address: collections.Counter[str] = collections.Counter()

    def release(address: str) -> None:
        by_address[address] -= 1
        if not by_address[address]:
            del by_address[address]

    def count_until_lost(protocol: asyncio.BaseProtocol, address: str) -> None:
        """Keep ``address``'s count until ``protocol`` (a websocket's, which took the
        connection over) loses its connection."""
        lost = protocol.connection_lost

        def connection_lost(exc: Exception | None) -> None:
            release(address)
            lost(exc)

        protocol.connection_lost = connection_lost  # type: ignore[method-assign]

    class GuardedH11Protocol(H11Protocol):
        _timer: asyncio.TimerHandle | None = None
        _address: str | None = None

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            if len(self.connections) > max_connections:
                log.warning("connection refused: %d open, the most the server holds",
                            max_connections)
                transport.write(_BUSY)
                transport.close()
                return
            peer = (transport.get_extra_info("peername") or ("?",))[0]
            if peer not in exempt:
                self._address = peer
                by_address[peer] += 1
                if by_address[peer] > per_address:
                    log.warning("connection refused: one address holds %d, its most",
                                per_address)
                    transport.write(_BUSY_ADDRESS)
                    transport.close()
                    return
            self._arm()

        def _arm(self) -> None:
            self._disarm()
            self._timer = self.loop.call_later(request_timeout_s, self._expire)

        def _disarm(self) -> None:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None

        def _expire(self) -> None:
            """Close the connection unless a request is being answered (the response's end
            arms the deadline again)."""
            self._timer = None
            if self.transport.is_closing():
                return
            if self.cycle is None or self.cycle.response_complete:
                self.transport.close()

        def _uncount(self) -> None:
            if self._address is not None:
                release(self._address)
                self._address = None

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            self._uncount()
            super().connection_lost(exc)

        def handle_websocket_upgrade(self, event: h11.Request) -> None:
            self._disarm()  # the websocket protocol takes the connection over (pings) ...
            address, self._address = self._address, None
            try:
                super().handle_websocket_upgrade(event)
            except BaseException:
                self._address = address  # still this protocol's, released as it closes
                raise
            if address is not None:  # ... and its client's count, until it closes
                count_until_lost(self.transport.get_protocol(), address)

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()

    return GuardedH11Protocol


class RepeatFilter(logging.Filter):
    """Lets each message (logger, level, text before its arguments) through ``repeats`` times
    per ``window_s``; the first one let through after a suppression says how many similar ones
    were suppressed. Thread-safe; the count of distinct messages kept is bounded too."""

    MAX_KEYS = 1024
    """Distinct messages tracked at once; the oldest window is forgotten beyond it."""

    def __init__(self, repeats: int = LOG_REPEATS, window_s: float = LOG_WINDOW_S) -> None:
        super().__init__()
        self.repeats = repeats
        self.window_s = window_s
        self._lock = threading.Lock()
        self._seen: dict[tuple[str, int, str], list[float | int]] = {}
        """(logger, level, message text) → [window start (monotonic s), let through,
        suppressed]."""

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, record.levelno, str(record.msg)[:200])
        now = time.monotonic()
        with self._lock:
            entry = self._seen.get(key)
            if entry is None or now - entry[0] >= self.window_s:
                suppressed = int(entry[2]) if entry else 0
                if entry is None and len(self._seen) >= self.MAX_KEYS:
                    del self._seen[next(iter(self._seen))]
                self._seen.pop(key, None)
                self._seen[key] = [now, 1, 0]
                if suppressed:
                    record.msg = f"{record.msg} [{suppressed} similar messages suppressed]"
                return True
            if entry[1] < self.repeats:
                entry[1] += 1
                return True
            entry[2] += 1
            return False


def limit_log_repeats(filt: RepeatFilter | None = None) -> RepeatFilter:
    """Put one ``RepeatFilter`` on every handler of the root logger and of uvicorn's loggers
    (once; a handler that has one keeps it); returns the filter in use."""
    filt = filt or RepeatFilter()
    for name in ("", "uvicorn", "uvicorn.error", "uvicorn.access"):
        for handler in logging.getLogger(name).handlers:
            if not any(isinstance(f, RepeatFilter) for f in handler.filters):
                handler.addFilter(filt)
    return filt
