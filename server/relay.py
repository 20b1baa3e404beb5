"""The viser relay: each browser tab's viser websocket, relayed to the viser server that
listens on 127.0.0.1 only, so that a user opens one port.

viser reports a tab only once the tab has sent its first camera state, and says nothing of how
it came in. The relay notes the local port of each connection it opens to viser; viser's record
of the connection has that port as its remote end (``_viser_peer_port``), which tells the relay
which session and seat the tab belongs to.

What a tab sends goes to viser only if it is on ``ALLOWED``, the one message the scene needs
(viser 1.1's client → server messages are listed in ``viser._messages``): the camera state,
by which viser learns of the tab and its view. Everything else, a ``ShareUrlRequest`` (which
would make viser open a public tunnel to itself) among it, and text frames, messages over
``MAX_UP_BYTES`` and more than ``server.stage.VISER_RATE`` a second for the seat, are
dropped, counted and logged (a few lines a tab, ``_LOG_EVERY_S`` apart).

What viser sends a tab is forwarded as it is; a live trial's frames, each one websocket
message in viser's own form that moves the discs (``server.scene.FieldView.frame``), are sent
by the relay itself, in one order with viser's (``TabLine``), skipping viser's message
machinery and the websocket between viser and the relay.

A seat has one viser tab, its newest page's (``server.stage.Stage.take_seat``); the tab it
replaces is closed (4409), and a replaced page's tab is refused (403).

Route: ``WS /viser/{session}/{seat}?key=K&tab=T``, seat 0 or 1 with that seat's key, or
``view`` with the experimenter's token.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import threading
from typing import Annotated

import viser
import viser._messages as viser_messages
import websockets
from fastapi import APIRouter, Depends, WebSocket, WebSocketException

from server.auth import key_ok, live, token_ok
from server.loopcalls import loop_calls
from server.ratelimit import TokenBucket
from server.stage import REPLACED, VISER_RATE, Stage, page_tab
from server.viser_wire import ADDS, node_changes

__all__ = ["ALLOWED", "MAX_UP_BYTES", "VISER_SUBPROTOCOL", "TabLine", "ViserRelay", "router",
           "screen"]

log = logging.getLogger("herding.server")

VISER_SUBPROTOCOL = f"viser-v{viser.__version__}"
"""The websocket subprotocol viser's client asks for."""
ALLOWED: frozenset[type[viser_messages.Message]] = frozenset({
    viser_messages.ViewerCameraMessage,
})
"""The client → server viser messages relayed: the camera state (viser reports a tab once it
has sent one). The page has no viser GUI, no pointer or drag events, no uploads, no share
button and no render or storage requests, so every other client message is dropped."""
MAX_UP_BYTES = 4096
"""Largest message from a tab relayed to viser, bytes (a camera state is about 200)."""
_LOG_EVERY_S = 10.0
"""A tab's dropped messages are logged at most this often, s (with the count so far)."""


def screen(raw: bytes | str) -> str | None:
    """Why a tab's message must not reach viser, or None if it may (an ``ALLOWED`` message,
    decoded as viser would decode it)."""
    if not isinstance(raw, bytes):
        return "a text frame"
    if len(raw) > MAX_UP_BYTES:
        return f"a message of {len(raw)} bytes"
    try:
        message = viser_messages.Message.deserialize(raw)
    except Exception:  # anything viser could not read
        return "a message that is not viser's"
    if type(message) not in ALLOWED:
        return type(message).__name__
    return None


def _viser_peer_port(server: viser.ViserServer, client_id: int) -> int | None:
    """The remote port of viser's connection for ``client_id`` (viser 1.1's own record of
    its live connections; ``pyproject.toml`` pins viser to 1.1.x for it)."""
    try:
        return int(server._websock_server._live_connections[client_id].remote_address[1])
    except (AttributeError, KeyError, TypeError, IndexError):
        return None


class ViserRelay:
    """The viser server, and which session and seat each relayed connection belongs to."""

    def __init__(self) -> None:
        logging.getLogger("websockets").setLevel(logging.WARNING)
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own (internal) URL
            self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.server.gui.configure_theme(show_logo=False, show_share_button=False)
        self.server.gui.main_panel.float(x=-10, y=-10)  # viser's own panel: a small bar in
        self.server.gui.main_panel.minimize()           # the corner, the field fills the page
        self._pending: dict[int, tuple[Stage, int | None, TabLine]] = {}
        """Relayed connections viser has not reported yet, by their local port."""
        self._client_session: dict[int, Stage] = {}
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        """viser reports a tab (in its thread pool): draw its session's scene in it."""
        entry = self._pending.pop(_viser_peer_port(self.server, client.client_id), None)
        if entry is None:
            log.warning("viser client %d came in by no known relay; it gets no scene",
                        client.client_id)
            return
        session, seat, line = entry
        self._client_session[client.client_id] = session
        session.attach_view(client, seat, line.send)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        session = self._client_session.pop(client.client_id, None)
        if session is not None:
            session.detach_view(client.client_id)

    def close(self) -> None:
        """Stop the viser server."""
        self.server.stop()

    async def relay(self, ws: WebSocket, session: Stage, seat: int | None,
                    tab: str = "") -> None:
        """Relay one browser tab's websocket (accepted here) to viser and back, until either
        side closes. seat: the person's seat the tab draws for, None for a viewer; tab: the
        page it belongs to (a seat has one tab: the newest page's)."""
        loop = asyncio.get_running_loop()
        ending: list[int] = []
        ended = asyncio.Event()

        def end(code: int, message: str) -> None:  # a newer page took the seat over
            loop_calls(loop).post(lambda: (ending.append(code), ended.set()))

        if seat is not None and not session.take_seat(seat, "viser", tab, end):
            raise WebSocketException(REPLACED, "a newer page has this seat")
        await ws.accept(subprotocol=VISER_SUBPROTOCOL)
        url = f"ws://127.0.0.1:{self.server.get_port()}"
        try:
            upstream = await websockets.connect(url, subprotocols=[VISER_SUBPROTOCOL],
                                                max_size=None, compression=None)
        except (OSError, TimeoutError, websockets.WebSocketException) as err:
            log.error("session %s: viser did not take the tab: %s", session.id[:6], err)
            if seat is not None:
                session.leave_seat(seat, "viser", end)
            await ws.close(code=1011, reason="the scene server is not available")
            return
        port = upstream.local_address[1]
        line = TabLine(ws, session, loop)
        self._pending[port] = (session, seat, line)  # before viser can report the tab
        allowance = (session.seats[seat].viser_allowance if seat is not None
                     else TokenBucket(VISER_RATE, VISER_RATE))
        tag = f"session {session.id[:6]} viser tab of seat {'view' if seat is None else seat}"

        async def down() -> None:
            async for message in upstream:
                await line.forward(message)

        async def up() -> None:
            dropped = 0
            logged = -_LOG_EVERY_S
            while True:
                raw = await ws.receive()
                if raw["type"] == "websocket.disconnect":
                    return
                data = raw.get("bytes")
                data = data if data is not None else raw.get("text", "")
                why = screen(data) if allowance.allow() else "over the seat's message rate"
                if why is None:
                    await upstream.send(data)
                    continue
                dropped += 1
                session.viser_dropped += 1
                now = loop.time()
                if now - logged >= _LOG_EVERY_S:
                    logged = now
                    log.warning("%s: dropped %s (%d dropped so far)", tag, why, dropped)

        tasks = [asyncio.create_task(down()), asyncio.create_task(up()),
                 asyncio.create_task(line.send_frames()), asyncio.create_task(ended.wait())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            line.close()
            for t in tasks:
                t.cancel()
            if seat is not None:
                session.leave_seat(seat, "viser", end)
            self._pending.pop(port, None)
            await upstream.close()
            with contextlib.suppress(Exception):
                await ws.close(code=ending[0] if ending else 1000)


class TabLine:
    """A relayed tab's websocket as the relay writes to it: viser's own messages, forwarded,
    and a live trial's frames, sent straight (``server.scene.FieldView.frame``), in one order.

    A frame goes out only for a node the tab has: one whose adding the line has forwarded and
    whose removal it has not (``server.viser_wire.node_changes``), so that no frame reaches
    the tab before its drawing or after a reset; a frame that comes first waits for its node.
    A frame not yet sent when a newer one comes is replaced by it: a slow tab skips frames
    rather than fall behind. Frames come from the
    trials' threads; one wake-up of the event loop takes each tab all that came meanwhile
    (``server.loopcalls``: one wake-up for every tab of a worker clock's pass)."""

    def __init__(self, ws: WebSocket, session: Stage, loop: asyncio.AbstractEventLoop) -> None:
        self._ws = ws
        self._session = session
        self._nodes: set[str] = set()
        """The nodes the tab has that frames move (added, not removed since)."""
        self._newest: tuple[str, bytes] | None = None
        self._due = threading.Lock()
        """Guards ``_newest`` and ``_waking`` (a trial's thread and the event loop)."""
        self._waking = False
        self._closed = False
        self._unreadable = False
        """Whether a message of viser's could not be read (logged once)."""
        self._wake = asyncio.Event()
        self._sending = asyncio.Lock()
        self._calls = loop_calls(loop)

    def send(self, node: str, data: bytes) -> None:
        """A frame for the tab: the node it moves and its websocket message (any thread)."""
        with self._due:
            if self._closed:
                return
            self._newest = (node, data)
            if self._waking:
                return
            self._waking = True
        try:
            self._calls.post(self._wake.set)
        except RuntimeError:  # the event loop has closed: the tab is gone
            self.close()

    async def forward(self, message: bytes | str) -> None:
        """Send the tab a message of viser's, noting the nodes it adds and removes."""
        async with self._sending:
            if isinstance(message, bytes):
                for kind, name in self._changes(message):
                    if kind == ADDS:
                        self._nodes.add(name)
                    else:
                        self._nodes.discard(name)
                await self._ws.send_bytes(message)
            else:
                await self._ws.send_text(message)
        self._session.bytes_out += len(message)
        with self._due:
            waiting = self._newest is not None and self._newest[0] in self._nodes
        if waiting:  # a frame that came before its node did
            self._wake.set()

    def _changes(self, message: bytes) -> list[tuple[str, str]]:
        """The nodes a message of viser's adds and removes; none, logged once, if it cannot be
        read (it is forwarded all the same; frames then wait for a drawing the line can
        read)."""
        try:
            return list(node_changes(message))
        except Exception:  # a viser whose format this module does not know
            if not self._unreadable:
                self._unreadable = True
                log.exception("session %s: a message of viser's could not be read",
                              self._session.id[:6])
            return []

    async def send_frames(self) -> None:
        """Send the tab each newest frame, until the connection ends (then it raises). A frame
        for a node the tab does not have yet waits for it (``forward`` wakes it), unless a
        newer frame comes first."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            async with self._sending:  # the newest as of now, not as of before a long send
                with self._due:
                    frame, self._waking = self._newest, False
                    if frame is None or frame[0] not in self._nodes:
                        continue
                    self._newest = None
                await self._ws.send_bytes(frame[1])
            self._session.bytes_out += len(frame[1])

    def close(self) -> None:
        """The connection ended: frames from now on are dropped."""
        with self._due:
            self._closed = True
            self._newest = None


router = APIRouter()


def _tab(ws: WebSocket, sid: str, seat: str) -> tuple[Stage, int | None]:
    """The session and seat a relayed tab opens (None: the experimenter's view): 4404 for no
    such session, 4401 for a view without the token, 4403 for a seat without its key."""
    state = live(ws)
    session = state.sessions.get(sid)
    if session is None or seat not in ("0", "1", "view"):
        raise WebSocketException(4404, "no such session")
    if seat == "view":
        if not token_ok(state.options.token, ws.headers, ws.query_params):
            raise WebSocketException(4401, "this needs the experimenter's token")
        return session, None
    if not key_ok(session, int(seat), ws.query_params.get("key", "")):
        raise WebSocketException(4403, "this seat's key is missing or wrong")
    return session, int(seat)


@router.websocket("/viser/{sid}/{seat}")
async def viser_tab(ws: WebSocket, tab: Annotated[tuple[Stage, int | None], Depends(_tab)]
                    ) -> None:
    """A browser tab's viser websocket (seat 0, 1 or ``view``), relayed to viser."""
    session, seat = tab
    await ws.app.state.coplay.relay.relay(ws, session, seat, page_tab(ws))
