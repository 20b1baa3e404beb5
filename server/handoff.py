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
connection's descriptor and the request head (at most ``MAX_HANDOFF_BYTES``). The front
keeps both ends of each pair, so a worker started again reads what was sent while it was
down. The worker sees the client's own address (the socket's peer); ``X-Forwarded-For`` in
the head is the front's word for it, trusted only from this machine or a trusted proxy, as
for every request (``server.run``), and it agrees with the peer.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
from collections.abc import Callable

from server.limits import MAX_HEADER_BYTES

__all__ = ["MAX_HANDOFF_BYTES", "Adopter", "hand_over", "pair"]

log = logging.getLogger("herding.server")

MAX_HANDOFF_BYTES = MAX_HEADER_BYTES + 4096
"""The largest message of a handoff, bytes: a request head within the front's limit, with
the few headers the front adds."""


def pair() -> tuple[socket.socket, socket.socket]:
    """A (front's, worker's) pair of connected Unix sockets for handing connections over:
    the front's end does not block, the worker's is inheritable (``pass_fds``)."""
    front, worker = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    front.setblocking(False)
    os.set_inheritable(worker.fileno(), True)
    return front, worker


def hand_over(channel: socket.socket, connection: int, head: bytes) -> None:
    """Send the descriptor ``connection`` (a client's socket; the caller closes its own copy
    after) and ``head`` (what the worker reads first on it) down ``channel``. OSError if it
    cannot be sent now (BlockingIOError: the worker has not read what was sent before),
    ValueError if ``head`` is too long."""
    if len(head) > MAX_HANDOFF_BYTES:
        raise ValueError(f"a handoff of {len(head)} bytes (at most {MAX_HANDOFF_BYTES})")
    socket.send_fds(channel, [head], [connection])


class Adopter:
    """The worker's side: every connection that arrives on ``channel`` is adopted into this
    event loop with a protocol from ``factory`` (uvicorn's, for an accepted connection),
    which is then given the head as its first data. ``close`` stops taking them."""

    def __init__(self, channel: socket.socket,
                 factory: Callable[[], asyncio.Protocol]) -> None:
        self._channel = channel
        self._factory = factory
        self._loop = asyncio.get_running_loop()
        self._tasks: set[asyncio.Task[None]] = set()
        channel.setblocking(False)
        self._loop.add_reader(channel.fileno(), self._take)

    def _take(self) -> None:
        """Read the handoffs that have come (called when the channel is readable)."""
        while True:
            try:
                data, fds, flags, _ = socket.recv_fds(self._channel, MAX_HANDOFF_BYTES, 1)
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
            transport, protocol = await self._loop.connect_accepted_socket(self._factory, sock)
        except OSError:
            with contextlib.suppress(OSError):
                sock.close()
            return
        if not transport.is_closing():  # a connection the protocol refused is closing
            protocol.data_received(head)

    def close(self) -> None:
        """Stop taking connections (those taken are the server's)."""
        with contextlib.suppress(ValueError, OSError):
            self._loop.remove_reader(self._channel.fileno())
