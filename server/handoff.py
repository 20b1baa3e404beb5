"""A client's websocket handed from the front to a local worker: the worker then owns the
socket, and the front copies none of its messages.

A front (``server.front``) reads a request's head and decides which worker answers it. For
an ordinary request it sends the worker a head written anew and copies the answer back. A
live trial's websocket carries about a hundred messages a second each way; copying them
through a third process cost the front about 90 µs of CPU per session-tick and woke it for
every message (``benchmarks/load.py``). So for a websocket bound for a worker on this
machine the front passes the client's connection itself (its file descriptor, over a Unix
socket pair made for that worker: ``SCM_RIGHTS``) with the head it wrote and nothing else.
The worker's uvicorn takes the connection up as if it had accepted it (``Adopter``), and the
front closes its copy.

One message per connection, on a ``SOCK_SEQPACKET`` pair (its boundaries kept): the
connection's descriptor and the request head (at most ``MAX_HANDOFF_BYTES``). Each start of
a worker gets a pair of its own, and the front keeps only its end (``Channel``): a worker
that has died cannot be handed anything (the send fails and the client is answered 503), and
what it had not read dies with it. A channel the worker is slow to read is waited on for
``HANDOFF_WAIT_S``. The worker takes at most ``ACCEPT_BURST`` connections a wake-up, as it
accepts them (``server.limits``), and gives each its head before anything the client sends,
on any event loop (``Adopter``). The worker sees the client's own address (the socket's
peer); ``X-Forwarded-For`` in the head is the front's word for it, trusted only from this
machine or a trusted proxy, as for every request (``server.run``), and it agrees with the
peer.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
from collections.abc import Callable

from server.limits import ACCEPT_BURST, MAX_HEADER_BYTES

__all__ = ["HANDOFF_WAIT_S", "MAX_HANDOFF_BYTES", "Adopter", "Channel", "pair"]

log = logging.getLogger("herding.server")

MAX_HANDOFF_BYTES = MAX_HEADER_BYTES + 4096
"""The largest message of a handoff, bytes: a request head within the front's limit, with
the few headers the front adds."""
HANDOFF_WAIT_S = 2.0
"""How long the front waits for room in a worker's channel, s (its queue holds about 10 to
150 heads, by their size; a worker's loop busy for a moment empties it after), before it
answers the client 503."""


def pair() -> tuple[socket.socket, socket.socket]:
    """A (front's, worker's) pair of connected Unix sockets for handing connections over:
    the front's end does not block, the worker's is inheritable (``pass_fds``)."""
    front, worker = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    front.setblocking(False)
    os.set_inheritable(worker.fileno(), True)
    return front, worker


class Channel:
    """The front's end of a worker's channel (``pair``): ``send`` hands a connection over."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._lock = asyncio.Lock()  # one handoff waits for room at a time, in order
        self._closing = False

    async def send(self, connection: int, head: bytes) -> None:
        """Send the descriptor ``connection`` (a client's socket; the caller closes its own
        copy after) and ``head`` (what the worker reads first on it), waiting up to
        ``HANDOFF_WAIT_S`` for room. OSError if it cannot be sent (BlockingIOError: no room
        in time; a broken pipe: the worker has gone), ValueError if ``head`` is too long."""
        if len(head) > MAX_HANDOFF_BYTES:
            raise ValueError(f"a handoff of {len(head)} bytes (at most {MAX_HANDOFF_BYTES})")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + HANDOFF_WAIT_S
        try:
            async with self._lock:
                while True:
                    try:
                        socket.send_fds(self.sock, [head], [connection])
                        return
                    except BlockingIOError:
                        left = deadline - loop.time()
                        if left <= 0:
                            raise
                        await _writable(loop, self.sock, left)
        finally:
            if self._closing and not self._lock.locked():
                self.sock.close()

    def close(self) -> None:
        """Close it now, or once the handoffs waiting on it have given up (a closed channel
        refuses every later one)."""
        self._closing = True
        if not self._lock.locked():
            self.sock.close()


async def _writable(loop: asyncio.AbstractEventLoop, sock: socket.socket, within_s: float
                    ) -> None:
    """Wait until ``sock`` has room to write, or ``within_s`` has passed."""
    ready: asyncio.Future[None] = loop.create_future()
    fd = sock.fileno()

    def room() -> None:
        if not ready.done():
            ready.set_result(None)

    loop.add_writer(fd, room)
    try:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ready, within_s)
    finally:
        loop.remove_writer(fd)


class _FirstData(asyncio.Protocol):
    """Gives the transport to ``inner`` and ``head`` to it as its first data, in
    ``connection_made``: before anything the client sends, on any event loop (they read a
    new transport only after its ``connection_made``)."""

    def __init__(self, inner: asyncio.Protocol, head: bytes) -> None:
        self._inner = inner
        self._head = head

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        transport.set_protocol(self._inner)
        self._inner.connection_made(transport)
        if transport.is_closing():  # refused (the server is full, say)
            return
        try:
            self._inner.data_received(self._head)
        except Exception:
            assert isinstance(transport, asyncio.Transport)
            transport.abort()
            raise


class Adopter:
    """The worker's side: every connection that arrives on ``channel`` is adopted into this
    event loop with a protocol from ``factory`` (uvicorn's, for an accepted connection),
    which is given the head as its first data. ``close`` stops taking them and drops those
    not yet taken up."""

    def __init__(self, channel: socket.socket,
                 factory: Callable[[], asyncio.Protocol]) -> None:
        self._channel = channel
        self._factory = factory
        self._loop = asyncio.get_running_loop()
        self._tasks: set[asyncio.Task[None]] = set()
        self._closed = False
        channel.setblocking(False)
        self._loop.add_reader(channel.fileno(), self._take)

    def _take(self) -> None:
        """Read the handoffs that have come, at most ``ACCEPT_BURST`` (the channel is read
        again while it has more)."""
        for _ in range(ACCEPT_BURST):
            try:
                data, fds, flags, _ = socket.recv_fds(self._channel, MAX_HANDOFF_BYTES, 1,
                                                      socket.MSG_CMSG_CLOEXEC)
            except BlockingIOError:
                return
            except OSError as err:  # the front's end is gone: the worker dies with it
                log.warning("handoff channel: %s", err)
                self.close()
                return
            if not data and not fds:  # the other end closed
                self.close()
                return
            truncated = flags & (socket.MSG_TRUNC | socket.MSG_CTRUNC)
            if truncated or len(fds) != 1:
                for fd in fds:
                    os.close(fd)
                log.warning("handoff refused: %s", "truncated" if truncated
                            else f"{len(fds)} descriptors")
                continue
            task = self._loop.create_task(self._adopt(socket.socket(fileno=fds[0]), data))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _adopt(self, sock: socket.socket, head: bytes) -> None:
        if sock.type != socket.SOCK_STREAM:
            sock.close()
            return
        try:
            transport, _ = await self._loop.connect_accepted_socket(
                lambda: _FirstData(self._factory(), head), sock)
        except OSError:
            with contextlib.suppress(OSError):
                sock.close()
            return
        except asyncio.CancelledError:  # closed meanwhile
            with contextlib.suppress(OSError):
                sock.close()
            raise
        if self._closed:
            transport.close()

    def close(self) -> None:
        """Stop taking connections; those being taken up are closed (those taken are the
        server's, which closes them as it stops)."""
        self._closed = True
        with contextlib.suppress(ValueError, OSError):
            self._loop.remove_reader(self._channel.fileno())
        for task in self._tasks:
            task.cancel()

    async def closed(self) -> None:
        """``close``, then wait until every connection being taken up is closed."""
        self.close()
        await asyncio.gather(*self._tasks, return_exceptions=True)
