"""The play and watch websockets.

- ``WS /ws/play/{session}?seat=N&key=K``: a person's page. Input in (``server.messages``),
  status out. Each input message becomes its typed event once, on arrival, and goes to the
  seat's ``HumanController``. One page drives a seat: a newer one takes over, and the older
  is sent ``{"type": "replaced"}`` and closed with code ``REPLACED`` (its input is ignored
  from then on).
- ``WS /ws/watch/{session}?token=T``: the experimenter's watch page; status out, its pings
  answered and its view's shape (``hello``) fitted, and nothing else it sends is acted on.

Bad input (not JSON, unknown ``type``, wrong types, NaN, out of range, larger than
``MAX_MESSAGE_BYTES``, binary, or more than ``RATE_LIMIT`` messages/s) is answered with an
``{"type": "error"}`` message (at most ``ERROR_REPLIES`` a second), logged, and dropped; the
session's loop and the other sessions never wait on it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, WebSocket, WebSocketDisconnect, WebSocketException
from pydantic import ValidationError

from server.auth import experimenter, seated
from server.coplay import CoPlay, coplay
from server.messages import INPUT_MESSAGES, parse_client_message
from server.ratelimit import ERROR_REPLIES, RATE_LIMIT, TokenBucket
from server.session import Session
from server.stage import Stage

__all__ = ["MAX_MESSAGE_BYTES", "REPLACED", "router"]

log = logging.getLogger("herding.server")

MAX_MESSAGE_BYTES = 1024
"""Largest play-socket message accepted, bytes; the largest valid one is under 150."""

REPLACED = 4409
"""Close code of a play page whose seat a newer page of the same person took over."""

router = APIRouter()


class _Outbox:
    """Messages to one page, queued so that the session's loop never waits on the network."""

    def __init__(self, ws: WebSocket) -> None:
        self.ws = ws
        self.loop = asyncio.get_running_loop()
        self.queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=256)
        self.task = asyncio.create_task(self._run())

    def put(self, msg: dict[str, Any]) -> None:
        """Queue a message (in the event loop's thread)."""
        if self.queue.full():  # a page that does not read: drop its oldest status
            self.queue.get_nowait()
            self.queue.task_done()
        self.queue.put_nowait(msg)

    def send(self, msg: dict[str, Any]) -> None:
        """Queue a message from any thread."""
        self.loop.call_soon_threadsafe(self.put, msg)

    async def _run(self) -> None:
        while True:
            await self.ws.send_json(await self.queue.get())
            self.queue.task_done()


def _describe_error(err: ValidationError) -> str:
    """The first three faults of a message, each with where it is."""
    parts = []
    for e in err.errors()[:3]:
        where = ".".join(str(x) for x in e.get("loc", ())) or "message"
        parts.append(f"{where}: {e.get('msg')}")
    return "; ".join(parts)


@router.websocket("/ws/watch/{sid}", dependencies=[Depends(experimenter)])
async def watch_socket(ws: WebSocket, sid: str,
                       state: Annotated[CoPlay, Depends(coplay)]) -> None:
    """A watch page's socket: the session's status out; a ping is answered with its pong,
    a hello's aspect fits the camera, and nothing else it sends is acted on."""
    session = state.sessions.get(sid)
    if session is None:
        await ws.close(code=4404, reason="no such session")
        return
    await ws.accept()
    outbox = _Outbox(ws)
    session.watchers.add(outbox.send)
    outbox.put({**session.status(), "seat": None})
    try:
        while (raw := await ws.receive())["type"] != "websocket.disconnect":
            text = raw.get("text")
            if text is None or len(text) > MAX_MESSAGE_BYTES:
                continue
            with contextlib.suppress(ValidationError):
                msg = parse_client_message(text)
                if msg.type == "ping":
                    outbox.put({"type": "pong", "t": msg.t})
                elif msg.type == "hello":  # its view's shape: the camera fits the field to it
                    session.set_aspect(None, msg.aspect)
    except WebSocketDisconnect:
        pass
    finally:
        session.watchers.discard(outbox.send)
        outbox.task.cancel()


@router.websocket("/ws/play/{sid}")
async def play_socket(ws: WebSocket, sid: str, seat: int = 0, key: str = "") -> None:
    """One page's play socket: status out (queued, never blocking the loop), input in. A
    link that opens no seat is accepted and then closed with its code (4404, 4403), so that
    the page learns why (a refused handshake tells a browser nothing) and can say so."""
    try:
        session, seat = seated(ws, sid, seat, key)
    except WebSocketException as err:
        await ws.accept()
        await ws.close(code=err.code, reason=err.reason)
        return
    await ws.accept()
    await _play(ws, session, seat)


async def _play(ws: WebSocket, session: Stage, seat: int) -> None:
    outbox = _Outbox(ws)
    put, send = outbox.put, outbox.send
    messages = TokenBucket(RATE_LIMIT, RATE_LIMIT)
    replies = TokenBucket(ERROR_REPLIES, ERROR_REPLIES)
    rejected = 0
    tag = f"session {session.id[:6]} seat {seat}"

    def reject(reason: str) -> None:
        nonlocal rejected
        rejected += 1
        if replies.allow():  # a flood is logged and answered at a bounded rate
            log.warning("%s: bad input (%d so far): %s", tag, rejected, reason)
            put({"type": "error", "message": reason})

    replaced = asyncio.Event()
    leaving: list[asyncio.Task[None]] = []

    async def let_go() -> None:
        put({"type": "replaced"})
        with contextlib.suppress(asyncio.TimeoutError, RuntimeError):
            await asyncio.wait_for(outbox.queue.join(), 2.0)
        with contextlib.suppress(RuntimeError):
            await ws.close(code=REPLACED, reason="this seat was opened in another tab")

    def kick() -> None:  # from any thread: a newer page took the seat
        def go() -> None:
            replaced.set()
            leaving.append(asyncio.ensure_future(let_go()))
        outbox.loop.call_soon_threadsafe(go)

    session.connect(seat, send, kick=kick)
    human = session.seats[seat].human
    takes_input = isinstance(session, Session)  # a replay has no one to steer
    try:
        while True:
            raw = await ws.receive()
            if raw["type"] == "websocket.disconnect":
                break
            if replaced.is_set():
                continue
            text = raw.get("text")
            if text is None:
                reject("binary messages are not accepted; send JSON text")
                continue
            size = len(text.encode("utf-8", "surrogatepass"))
            if size > MAX_MESSAGE_BYTES:
                reject(f"message of {size} bytes refused (limit {MAX_MESSAGE_BYTES})")
                continue
            if not messages.allow():
                reject(f"too many messages: over {RATE_LIMIT:.0f}/s, "
                       f"{messages.dropped} dropped so far")
                continue
            try:
                msg = parse_client_message(text)
            except ValidationError as err:
                reject(f"invalid message: {_describe_error(err)}")
                continue
            if isinstance(msg, INPUT_MESSAGES):
                if takes_input:
                    human.push(msg.to_event(time.perf_counter()))
            elif msg.type == "start":  # may check the disk: off the event loop
                await asyncio.to_thread(session.press_start, seat)
            elif msg.type == "hello":
                session.set_aspect(seat, msg.aspect)
                put({**session.status(), "seat": seat})
            elif msg.type == "ping":
                put({"type": "pong", "t": msg.t})
    except WebSocketDisconnect:
        pass
    finally:
        outbox.task.cancel()
        if session.seats[seat].send is send:
            session.disconnect(seat)
