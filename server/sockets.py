"""The play and watch websockets.

- ``WS /ws/play/{session}?seat=N&key=K&tab=T``: a person's page (``tab``: the page's own
  random id). Input in (``server.messages``), status out. Each input message becomes its
  typed event once, on arrival, and goes to the seat's ``HumanController``. A seat has one
  play socket, the newest page's (``server.stage.Stage.take_seat``): the one it replaces
  gets ``{"type": "ended", "code": 4409, "message": ...}`` and is closed with that code, as
  is every page of a session that expired (4410).
- ``WS /ws/watch/{session}?token=T``: the experimenter's watch page; status out, its pings
  answered and its view's shape (``hello``) fitted, and nothing else it sends is acted on.

A play page's ping is answered with a pong that carries, at most every ``RTT_EVERY_S``, a
random ``id`` (``RoundTrips``); the page's ``echo`` of it gives the round trip on the server's
clock, which a running trial records for the seat (``Session.note_rtt``). An echo of an id
this socket never gave, or gave already, is bad input; one later than ``RTT_TIMEOUT_S`` is
dropped.

Bad input (not JSON, unknown ``type``, wrong types, NaN, out of range, larger than
``MAX_MESSAGE_BYTES``, binary, or more than ``RATE_LIMIT`` messages/s for the seat, whichever
of its sockets they come from) is answered with an ``{"type": "error"}`` message (at most
``ERROR_REPLIES`` a second for the seat), logged, and dropped; the session's loop and the
other sessions never wait on it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import secrets
import time
from typing import Annotated, Any

from fastapi import APIRouter, Depends, WebSocket, WebSocketDisconnect, WebSocketException
from pydantic import ValidationError

from herding.inputs import page_schema
from server.auth import experimenter, seated
from server.coplay import CoPlay, coplay
from server.loopcalls import loop_calls
from server.messages import INPUT_MESSAGES, parse_client_message
from server.ratelimit import RATE_LIMIT
from server.scene import colour_words
from server.session import Session
from server.stage import REPLACED, REPLACED_TEXT, Stage, page_tab

__all__ = ["MAX_MESSAGE_BYTES", "RTT_EVERY_S", "RTT_TIMEOUT_S", "RoundTrips", "router"]

log = logging.getLogger("herding.server")

MAX_MESSAGE_BYTES = 1024
"""Largest play-socket message accepted, bytes; the largest valid one is under 150."""

router = APIRouter()

RTT_EVERY_S = 0.5
"""A page's round trips are timed at most this often, s (its page pings once a second)."""
RTT_TIMEOUT_S = 10.0
"""An echo later than this, s, is no round trip: dropped."""
_RTT_PENDING = 4
"""Ids a page may leave unanswered; a newer one forgets the oldest."""


class RoundTrips:
    """One page's round trips, timed on the server's clock (``time.perf_counter``): an id
    given out (``give``), echoed back (``answer``). The page cannot make a round trip shorter
    than it was: an id is random, answered once, and timed from when the server gave it."""

    def __init__(self) -> None:
        self.pending: dict[str, float] = {}
        """Ids given and not yet echoed: when each was given, s."""
        self.last = -math.inf

    def give(self, now: float) -> str | None:
        """A fresh id to time, given at ``now`` (s), or None within ``RTT_EVERY_S`` of the
        last one."""
        if now - self.last < RTT_EVERY_S:
            return None
        self.last = now
        rid = secrets.token_hex(8)
        self.pending[rid] = now
        while len(self.pending) > _RTT_PENDING:
            self.pending.pop(next(iter(self.pending)))
        return rid

    def answer(self, rid: str, now: float) -> float | None:
        """The round trip of the id ``rid`` echoed at ``now`` (s), ms; None if it is later
        than ``RTT_TIMEOUT_S``; KeyError for an id not given (or answered already)."""
        ms = (now - self.pending.pop(rid)) * 1e3
        return ms if ms <= RTT_TIMEOUT_S * 1e3 else None


class _Outbox:
    """Messages to one page, queued so that the session's loop never waits on the network."""

    def __init__(self, ws: WebSocket) -> None:
        self.ws = ws
        self.calls = loop_calls(asyncio.get_running_loop())
        self.queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=256)
        self.closing: int | None = None
        """The close code once ``end`` was called."""
        self.task = asyncio.create_task(self._run())

    def put(self, msg: dict[str, Any]) -> None:
        """Queue a message (in the event loop's thread); nothing more once it is ending."""
        if self.closing is not None:
            return
        if self.queue.full():  # a page that does not read: drop its oldest status
            self.queue.get_nowait()
        self.queue.put_nowait(msg)

    def send(self, msg: dict[str, Any]) -> None:
        """Queue a message from any thread (``server.loopcalls``: a worker clock's pass wakes
        the event loop once for all its pages)."""
        self.calls.post(self.put, msg)

    def end(self, code: int, message: str) -> None:
        """Tell the page why, then close its socket with ``code`` (from any thread)."""
        self.calls.post(self._end, code, message)

    def _end(self, code: int, message: str) -> None:
        if self.closing is None:
            self.put({"type": "ended", "code": code, "message": message})
            self.closing = code
            if self.queue.full():
                self.queue.get_nowait()
            self.queue.put_nowait(_CLOSE)

    async def _run(self) -> None:
        while (msg := await self.queue.get()) is not _CLOSE:
            await self.ws.send_json(msg)
        with contextlib.suppress(Exception):  # the page may be gone already
            await self.ws.close(code=self.closing or 1000)


_CLOSE: dict[str, Any] = {}
"""Queued after a page's last message: close its socket."""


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
    session.watch_ends.add(outbox.end)  # told when the session is closed (``end_links``)
    outbox.put({**session.status(), "seat": None})
    outbox.put({"type": "view", "colours": colour_words()})  # the words its display names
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
        session.watch_ends.discard(outbox.end)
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
    if not session.take_seat(seat, "play", page_tab(ws), outbox.end):
        outbox.end(REPLACED, REPLACED_TEXT)
        await outbox.task
        return
    messages, replies = session.seats[seat].allowance, session.seats[seat].replies
    rejected = 0
    tag = f"session {session.id[:6]} seat {seat}"

    def reject(reason: str) -> None:
        nonlocal rejected
        rejected += 1
        if replies.allow():  # a flood is logged and answered at a bounded rate
            log.warning("%s: bad input (%d so far): %s", tag, rejected, reason)
            put({"type": "error", "message": reason})

    put({"type": "input", **page_schema()})  # the game keys and bounds, before anything
    session.connect(seat, send)
    human = session.seats[seat].human
    takes_input = isinstance(session, Session)  # a replay has no one to steer
    trips = RoundTrips()
    try:
        while True:
            raw = await ws.receive()
            if raw["type"] == "websocket.disconnect":
                break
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
                rid = trips.give(time.perf_counter()) if takes_input else None
                put({"type": "pong", "t": msg.t, **({"id": rid} if rid else {})})
            elif msg.type == "echo":
                try:
                    ms = trips.answer(msg.id, time.perf_counter())
                except KeyError:
                    reject("an echo of an id this page was not given, or echoed already")
                    continue
                if ms is not None and isinstance(session, Session):
                    session.note_rtt(seat, ms)
    except WebSocketDisconnect:
        pass
    finally:
        outbox.task.cancel()
        session.leave_seat(seat, "play", outbox.end)
        if session.seats[seat].send is send:
            session.disconnect(seat)
