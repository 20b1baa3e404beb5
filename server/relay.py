"""The viser relay: each browser tab's viser websocket, relayed to the viser server that
listens on 127.0.0.1 only, so that a user opens one port.

viser reports a tab only once the tab has sent its first camera state, and says nothing of how
it came in. The relay notes the local port of each connection it opens to viser; viser's record
of the connection has that port as its remote end (``_viser_peer_port``), which tells the relay
which session and seat the tab belongs to.

Route: ``WS /viser/{session}/{seat}``, seat 0 or 1 with that seat's ``?key=``, or ``view``
with the experimenter's token.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
from typing import TYPE_CHECKING, Annotated

import viser
import websockets
from fastapi import APIRouter, Depends, WebSocket, WebSocketException

from server.auth import key_ok, token_ok
from server.stage import Stage

if TYPE_CHECKING:  # the state module builds the relay
    from server.coplay import CoPlay

__all__ = ["VISER_SUBPROTOCOL", "ViserRelay", "router"]

log = logging.getLogger("herding.server")

VISER_SUBPROTOCOL = f"viser-v{viser.__version__}"
"""The websocket subprotocol viser's client asks for."""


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
        self._pending: dict[int, tuple[Stage, int | None]] = {}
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
        session, seat = entry
        self._client_session[client.client_id] = session
        session.attach_view(client, seat)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        session = self._client_session.pop(client.client_id, None)
        if session is not None:
            session.detach_view(client.client_id)

    def close(self) -> None:
        """Stop the viser server."""
        self.server.stop()

    async def relay(self, ws: WebSocket, session: Stage, seat: int | None) -> None:
        """Relay one accepted browser tab's websocket to viser and back, until either side
        closes. seat: the person's seat the tab draws for, None for a viewer."""
        url = f"ws://127.0.0.1:{self.server.get_port()}"
        try:
            upstream = await websockets.connect(url, subprotocols=[VISER_SUBPROTOCOL],
                                                max_size=None, compression=None)
        except (OSError, TimeoutError, websockets.WebSocketException) as err:
            log.error("session %s: viser did not take the tab: %s", session.id[:6], err)
            await ws.close(code=1011, reason="the scene server is not available")
            return
        port = upstream.local_address[1]
        self._pending[port] = (session, seat)  # before viser can report the tab

        async def down() -> None:
            async for message in upstream:
                session.bytes_out += len(message)
                if isinstance(message, bytes):
                    await ws.send_bytes(message)
                else:
                    await ws.send_text(message)

        async def up() -> None:
            while True:
                raw = await ws.receive()
                if raw["type"] == "websocket.disconnect":
                    return
                if raw.get("bytes") is not None:
                    await upstream.send(raw["bytes"])
                elif raw.get("text") is not None:
                    await upstream.send(raw["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            self._pending.pop(port, None)
            await upstream.close()
            with contextlib.suppress(Exception):
                await ws.close()


router = APIRouter()


def _tab(ws: WebSocket, sid: str, seat: str) -> tuple[Stage, int | None]:
    """The session and seat a relayed tab opens (None: the experimenter's view): 4404 for no
    such session, 4401 for a view without the token, 4403 for a seat without its key."""
    state: CoPlay = ws.app.state.coplay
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
    await ws.accept(subprotocol=VISER_SUBPROTOCOL)
    await ws.app.state.coplay.relay.relay(ws, session, seat)
