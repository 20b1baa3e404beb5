"""The co-play server: one FastAPI app on one port, with viser running beside it.

Routes (participants):

- ``GET /``: the start page (participant id; a partner or an experiment protocol; join by code).
- ``POST /api/sessions`` → ``{"id", "key", "code", "play_url"}``; ``POST /api/join`` (by
  code) → seat 1's ``{"id", "key", "play_url"}``.
- ``GET /play/{session}?seat=0|1&key=K``: the play page (each seat has its own key): viser's
  own client with our input script and heads-up display added; ``GET /end``: the end page.
- ``GET /watch/{session}``: the same view without input, for the experimenter.
- ``WS /ws/play/{session}?seat=N&key=K``: input in, status out (``server.messages``).
- ``WS /ws/watch/{session}``: status out, for the watch page.
- ``WS /viser/{session}/{seat}`` (seat 0, 1 or ``view``): viser's websocket, proxied to the
  viser server that listens on 127.0.0.1 only, so that a user opens one port.

Routes (experimenter, with the token as ``?token=`` or ``Authorization: Bearer``):
``GET /experimenter`` (live sessions with their tick health, and the recordings),
``GET /api/sessions``, ``GET /api/recordings`` (JSON, or ``?format=csv``),
``GET /api/recordings/{path}`` (download), ``GET /api/protocols``, ``GET /watch/{session}``.
``GET /api/options`` (partners, presets, protocol names) is the start page's, and public.
No CORS headers are sent: other sites' pages cannot read any of it.

Bad websocket input (not JSON, unknown ``type``, wrong types, NaN, out of range, larger than
``MAX_MESSAGE_BYTES``, binary, or more than ``RATE_LIMIT`` messages/s) is answered with an
``{"type": "error"}`` message, logged, and dropped; the loop and the other sessions never wait
on it.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import secrets
import time
import urllib.parse
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import viser
import websockets
from fastapi import Depends, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, HTMLResponse, PlainTextResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from pydantic import ValidationError

from herding.config import PRESETS
from herding.drivers import Controller
from server.messages import JoinRequest, SessionRequest, parse_client_message
from server.protocol import Protocol, ProtocolError, quick_protocol
from server.session import Session, SessionSettings, Stage
from server.store import (
    FolderLock,
    Participants,
    check_writable,
    list_recordings,
    recording_path,
    recordings_csv,
    recover_partials,
)

__all__ = [
    "IDLE_S", "MAX_MESSAGE_BYTES", "MAX_SESSIONS", "RATE_LIMIT", "CoPlay", "ServerOptions",
    "create_app",
]

log = logging.getLogger("herding.server")

WEB = Path(__file__).resolve().parent.parent / "web"
"""The pages (``web/``)."""
VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
"""viser's built client, one HTML file."""
VISER_SUBPROTOCOL = f"viser-v{viser.__version__}"
MAX_MESSAGE_BYTES = 1024
"""Largest play-socket message accepted, bytes; the largest valid one is under 150."""
RATE_LIMIT = 240.0
"""Play-socket messages per second a page may send (a burst of as many is allowed); a page
sends at most 60 pointer or stick updates a second plus its key events."""
POSTS_PER_MINUTE = 30
"""New-session and join requests a client (by address) may make per minute."""
MAX_SESSIONS = 64
"""Live sessions a server holds at once; a new participant beyond that gets 503."""
IDLE_S = 3600.0
"""A session nobody has been connected to for this long, s, is closed when room is needed."""
ERROR_REPLIES = 20.0
"""Error replies per second a connection may get (a flood of bad messages gets this many,
and the rest are only counted and logged)."""


@dataclass
class ServerOptions:
    """How ``herding serve`` was started."""

    recordings: Path
    check_partner: Callable[[str], None]
    """Raises ValueError for a partner name the registry does not know."""
    make_partner: Callable[[str], Controller]
    partner: str = "ts"
    """Quick play's default partner."""
    trials: int = 3
    """Quick play's default trial count."""
    preset: str = "paper"
    protocols: list[Protocol] = field(default_factory=list)
    countdown_s: float = 3.0
    max_trials: int = 4
    """Trials that run at once (0: no limit); participants beyond it wait their turn."""
    partners: list[str] = field(default_factory=list)
    """Partner names offered on the start page."""
    token: str = field(default_factory=lambda: secrets.token_urlsafe(18))
    """The experimenter's token: the live sessions, the recordings, the protocols and the
    watch pages need it (``Authorization: Bearer TOKEN`` or ``?token=TOKEN``)."""


class CoPlay:
    """The server's state: its sessions, the viser server, where recordings go."""

    def __init__(self, options: ServerOptions) -> None:
        self.options = options
        check_writable(options.recordings)
        self.folder_lock = FolderLock(options.recordings)  # one server per folder, from here
        for path, what in recover_partials(options.recordings):
            log.warning("%s: %s", path, what)
        self.participants = Participants(options.recordings)
        self.settings = SessionSettings(options.recordings, options.make_partner,
                                        options.countdown_s, options.max_trials)
        self.sessions: dict[str, Stage] = {}
        logging.getLogger("websockets").setLevel(logging.WARNING)
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own (internal) URL
            self.viser = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.viser.gui.configure_theme(show_logo=False, show_share_button=False)
        self.viser.gui.main_panel.float(x=-10, y=-10)  # viser's own panel: a small bar in
        self.viser.gui.main_panel.minimize()           # the corner, the field fills the page
        # viser reports a tab only once the tab has sent its first camera state, and says
        # nothing of how it came in. The relay notes the local port of each connection it
        # opens to viser; viser's record of the connection has that port as its remote end.
        self._pending_views: dict[int, tuple[Stage, int | None]] = {}
        self._client_session: dict[int, Stage] = {}
        self.viser.on_client_connect(self._on_viser_connect)
        self.viser.on_client_disconnect(self._on_viser_disconnect)
        self.front: str | None = None
        """A session the start page hands straight to (``herding replay``), or None."""

    def _on_viser_connect(self, client: viser.ClientHandle) -> None:
        """viser reports a tab (in its thread pool): draw its session's scene in it."""
        entry = self._pending_views.pop(_viser_peer_port(self.viser, client.client_id), None)
        if entry is None:
            log.warning("viser client %d came in by no known relay; it gets no scene",
                        client.client_id)
            return
        session, seat = entry
        self._client_session[client.client_id] = session
        session.attach_view(client, seat)

    def _on_viser_disconnect(self, client: viser.ClientHandle) -> None:
        session = self._client_session.pop(client.client_id, None)
        if session is not None:
            session.detach_view(client.client_id)


    def close(self) -> None:
        """End every session (running trials are kept as aborted) and stop viser."""
        for s in list(self.sessions.values()):
            s.close()
        self.viser.stop()
        self.folder_lock.release()

    def protocol(self, name: str) -> Protocol:
        for p in self.options.protocols:
            if p.name == name:
                return p
        known = ", ".join(p.name for p in self.options.protocols) or "none"
        raise HTTPException(404, f"no protocol {name!r} on this server (known: {known})")

    def session(self, sid: str) -> Stage:
        try:
            return self.sessions[sid]
        except KeyError:
            raise HTTPException(404, "no such session (it may have ended with a restart)")\
                from None

    def _evict(self) -> None:
        """Close the sessions nobody will come back to: over, or unattended for
        ``IDLE_S``, with nobody connected (their recordings are all kept)."""
        now = time.time()
        for sid, s in list(self.sessions.items()):
            if not isinstance(s, Session) or any(x.send for x in s.seats) or s.watchers:
                continue
            if s.state == "done" or now - s.last_activity > IDLE_S:
                self.sessions.pop(sid, None)
                s.close()

    def new_session(self, req: SessionRequest) -> Session:
        if req.protocol and req.partner:
            raise HTTPException(422, "give a protocol or a partner, not both")
        if req.protocol:
            protocol = self.protocol(req.protocol)
        else:
            partner = req.partner or self.options.partner
            offered = {*self.options.partners, self.options.partner}
            if partner not in offered:  # a participant never names a file to load
                raise HTTPException(422, f"partner {partner!r} is not offered here; choose "
                                    f"one of {', '.join(sorted(offered))}")
            if req.preset not in PRESETS:
                raise HTTPException(422, f"unknown preset {req.preset!r}; choose one of "
                                    f"{', '.join(sorted(PRESETS))}")
            try:
                protocol = quick_protocol(partner, req.trials, req.preset, int(time.time()),
                                          self.options.check_partner)
            except ProtocolError as err:
                raise HTTPException(422, str(err).removeprefix("quick play: ")) from None
        self._evict()
        if len(self.sessions) >= MAX_SESSIONS:
            raise HTTPException(503, f"the server is full ({MAX_SESSIONS} sessions); try "
                                "again when a session has ended")
        number = self.participants.number(protocol.name, req.participant)
        session = Session(protocol, req.participant, number, self.settings)
        self.sessions[session.id] = session
        log.info("session %s: participant %s, protocol %s (participant #%d)",
                 session.id[:6], req.participant, protocol.name, number)
        return session


def _token_ok(expected: str, headers: Any, query: Any) -> bool:
    """Whether a request carries the experimenter's token (header or query parameter)."""
    given = query.get("token") or ""
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        given = auth[7:].strip()
    return secrets.compare_digest(given.encode(), expected.encode())


def _viser_peer_port(server: viser.ViserServer, client_id: int) -> int | None:
    """The remote port of viser's connection for ``client_id`` (viser 1.1's own record of
    its live connections; ``pyproject.toml`` pins viser to 1.1.x for it)."""
    try:
        return int(server._websock_server._live_connections[client_id].remote_address[1])
    except (AttributeError, KeyError, TypeError, IndexError):
        return None


def _key_ok(session: Stage, seat: int, key: str) -> bool:
    """Whether ``key`` is the seat's own key."""
    return secrets.compare_digest(key.encode(), session.seats[seat].key.encode())


def _viser_page(request: Request, path: str, viser_path: str,
                **params: Any) -> HTMLResponse | RedirectResponse:
    """viser's client page with our script and style at the top of <head> (before viser's
    scripts, so our capture-phase listeners run first). Without a ``websocket`` parameter it
    redirects to itself with one pointing at ``viser_path`` on this host, keeping the other
    parameters (viser reads ``?websocket=`` to know where to connect)."""
    if "websocket" not in request.query_params:
        scheme = "wss" if request.url.scheme == "https" else "ws"
        host = request.headers.get("host", request.url.netloc)
        query = urllib.parse.urlencode({**request.query_params, **params,
                                        "websocket": f"{scheme}://{host}{viser_path}"})
        return RedirectResponse(f"{path}?{query}", status_code=307)
    html = VISER_CLIENT.read_text(encoding="utf-8")
    return HTMLResponse(html.replace("<head>", "<head>\n"
                                     '<link rel="stylesheet" href="/web/play.css">\n'
                                     '<script src="/web/play.js"></script>\n', 1))


def create_app(options: ServerOptions) -> FastAPI:
    """The co-play app (its CoPlay state is ``app.state.coplay``)."""
    coplay = CoPlay(options)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        yield
        await asyncio.to_thread(coplay.close)

    app = FastAPI(title="Herding co-play", lifespan=lifespan,
                  description="Human–AI herding in the browser: sessions, input, recordings.")
    app.state.coplay = coplay
    app.mount("/web", StaticFiles(directory=WEB), name="web")

    def experimenter(request: Request) -> None:
        """Refuse a request without the experimenter's token (401)."""
        if not _token_ok(options.token, request.headers, request.query_params):
            raise HTTPException(401, "this needs the experimenter's token (printed when the "
                                "server started): ?token=... or Authorization: Bearer ...",
                                headers={"WWW-Authenticate": "Bearer"})

    staff = [Depends(experimenter)]
    buckets: dict[str, _Limiter] = {}

    def paced(request: Request) -> None:
        """At most ``POSTS_PER_MINUTE`` session or join requests a minute per client (429):
        a flood can neither fill the server nor guess join codes."""
        host = request.client.host if request.client else "?"
        bucket = buckets.setdefault(host, _Limiter(POSTS_PER_MINUTE / 60.0, POSTS_PER_MINUTE))
        if not bucket.allow():
            raise HTTPException(429, f"too many requests: at most {POSTS_PER_MINUTE} a minute")

    # ------------------------------------------------------------------ pages
    @app.get("/", response_model=None, include_in_schema=False)
    def start_page() -> FileResponse | RedirectResponse:
        if coplay.front is not None:
            front = coplay.sessions[coplay.front]
            return RedirectResponse(f"/play/{coplay.front}?seat=0&key={front.seats[0].key}",
                                    status_code=307)
        return FileResponse(WEB / "index.html")

    @app.get("/end", response_class=FileResponse, include_in_schema=False)
    def end_page() -> FileResponse:
        return FileResponse(WEB / "end.html")

    @app.get("/experimenter", response_class=FileResponse, include_in_schema=False,
             dependencies=staff)
    def experimenter_page() -> FileResponse:
        return FileResponse(WEB / "experimenter.html")

    @app.get("/play/{sid}", response_class=HTMLResponse, include_in_schema=False)
    def play_page(request: Request, sid: str, seat: int = 0, key: str = "") -> Any:
        session = coplay.session(sid)
        if seat not in session.people_seats():
            raise HTTPException(404, f"this session has no seat {seat}")
        if not _key_ok(session, seat, key):
            raise HTTPException(403, "this link lacks its seat's key; use the link you were "
                                "given")
        return _viser_page(request, f"/play/{sid}", f"/viser/{sid}/{seat}?key={key}",
                           seat=seat)

    # ------------------------------------------------------------------ REST
    @app.get("/api/options")
    def api_options() -> dict[str, Any]:
        """What the start page offers."""
        return {
            "partners": options.partners,
            "default_partner": options.partner,
            "trials": options.trials,
            "presets": sorted(PRESETS),
            "default_preset": options.preset,
            "protocols": [{"name": p.name, "description": p.description,
                           "trials": len(p.plan(0)), "partners": list(p.partners)}
                          for p in options.protocols],
        }

    @app.get("/api/protocols", dependencies=staff)
    def api_protocols() -> list[dict[str, Any]]:
        """The protocols this server runs, each block with its partner, task and seeds."""
        return [{"name": p.name, "description": p.description, "order": p.order,
                 "source": p.source,
                 "blocks": [{"name": b.name, "partner": b.partner, "trials": b.trials,
                             "seeds": list(b.seeds), "practice": b.practice, "seat": b.seat,
                             "config": b.config.to_dict()} for b in p.blocks]}
                for p in options.protocols]

    @app.post("/api/sessions", status_code=201, dependencies=[Depends(paced)])
    def api_new_session(req: SessionRequest) -> dict[str, Any]:
        """Start a participant's run."""
        session = coplay.new_session(req)
        key = session.seats[0].key
        return {"id": session.id, "key": key,
                "code": session.code if session.two_people else None,
                "play_url": f"/play/{session.id}?seat=0&key={key}"}

    @app.post("/api/join", dependencies=[Depends(paced)])
    def api_join(req: JoinRequest) -> dict[str, Any]:
        """A second person joins a human–human session by its code."""
        code = req.code.upper()
        for session in list(coplay.sessions.values()):
            if session.code == code and session.two_people:
                seat = session.seats[1]
                if seat.send is not None and seat.participant != req.participant:
                    raise HTTPException(409, "this session already has its second person")
                seat.participant = req.participant
                return {"id": session.id, "key": seat.key,
                        "play_url": f"/play/{session.id}?seat=1&key={seat.key}"}
        raise HTTPException(404, f"no session waiting for a partner with code {code}")

    @app.get("/api/sessions", dependencies=staff)
    def api_sessions() -> list[dict[str, Any]]:
        """Live sessions with their state and tick health."""
        return [s.describe() for s in list(coplay.sessions.values())]

    @app.get("/api/sessions/{sid}", dependencies=staff)
    def api_session(sid: str) -> dict[str, Any]:
        return coplay.session(sid).describe()

    @app.get("/api/recordings", response_model=None, dependencies=staff)
    def api_recordings(format: str = "json") -> Any:
        """Every recording with its outcome: JSON (default) or ``?format=csv``."""
        rows = list_recordings(options.recordings)
        live = {w.resolve() for w in (s.writing for s in list(coplay.sessions.values()))
                if w is not None}
        for row in rows:  # a trial still being written is not a cut-off one
            if (options.recordings / row["path"]).resolve() in live:
                row["status"] = "recording"
        if format == "csv":
            return PlainTextResponse(recordings_csv(rows), media_type="text/csv")
        if format != "json":
            raise HTTPException(422, "format must be json or csv")
        return rows

    @app.get("/api/recordings/{name:path}", response_class=FileResponse, dependencies=staff)
    def api_recording(name: str) -> FileResponse:
        """Download one recording (its path as listed)."""
        try:
            path = recording_path(options.recordings, name)
        except ValueError as err:
            raise HTTPException(400, str(err)) from None
        except FileNotFoundError:
            raise HTTPException(404, f"no recording {name!r}") from None
        return FileResponse(path, media_type="application/gzip", filename=path.name)

    # ------------------------------------------------------------------ websockets
    @app.get("/watch/{sid}", response_class=HTMLResponse, include_in_schema=False,
             dependencies=staff)
    def watch_page(request: Request, sid: str) -> Any:
        """The experimenter watches a live session (no input)."""
        coplay.session(sid)
        token = urllib.parse.quote(options.token)
        return _viser_page(request, f"/watch/{sid}", f"/viser/{sid}/view?token={token}")

    @app.websocket("/ws/watch/{sid}")
    async def watch_socket(ws: WebSocket, sid: str) -> None:
        session = coplay.sessions.get(sid)
        if not _token_ok(options.token, ws.headers, ws.query_params):
            await ws.close(code=4401, reason="this needs the experimenter's token")
            return
        if session is None:
            await ws.close(code=4404, reason="no such session")
            return
        await ws.accept()
        await _watch(ws, session)

    @app.websocket("/ws/play/{sid}")
    async def play_socket(ws: WebSocket, sid: str, seat: int = 0, key: str = "") -> None:
        session = coplay.sessions.get(sid)
        if session is None or seat not in session.people_seats():
            await ws.close(code=4404, reason="no such session or seat")
            return
        if not _key_ok(session, seat, key):
            await ws.close(code=4403, reason="this seat's key is missing or wrong")
            return
        await ws.accept()
        await _play(ws, session, seat)

    @app.websocket("/viser/{sid}/{seat}")
    async def viser_proxy(ws: WebSocket, sid: str, seat: str) -> None:
        session = coplay.sessions.get(sid)
        if session is None or seat not in ("0", "1", "view"):
            await ws.close(code=4404, reason="no such session")
            return
        if seat == "view" and not _token_ok(options.token, ws.headers, ws.query_params):
            await ws.close(code=4401, reason="this needs the experimenter's token")
            return
        if seat != "view" and not _key_ok(session, int(seat), ws.query_params.get("key", "")):
            await ws.close(code=4403, reason="this seat's key is missing or wrong")
            return
        await ws.accept(subprotocol=VISER_SUBPROTOCOL)
        await _proxy(coplay, ws, session, None if seat == "view" else int(seat))

    return app


class _Limiter:
    """A token bucket (``rate`` per second, bursts of ``burst``), and the pacing of error
    replies."""

    def __init__(self, rate: float = RATE_LIMIT, burst: float = RATE_LIMIT) -> None:
        self.rate, self.burst = rate, burst
        self.tokens = burst
        self.last = time.monotonic()
        self.last_error = self.last
        self.error_tokens = ERROR_REPLIES
        self.dropped = 0
        self.rejected = 0

    def allow(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.dropped += 1
        return False

    def may_report(self) -> bool:
        """Whether an error reply may go out (at most ``ERROR_REPLIES`` a second)."""
        now = time.monotonic()
        self.error_tokens = min(ERROR_REPLIES, self.error_tokens
                                + (now - self.last_error) * ERROR_REPLIES)
        self.last_error = now
        if self.error_tokens >= 1.0:
            self.error_tokens -= 1.0
            return True
        return False


def _describe_error(err: ValidationError) -> str:
    parts = []
    for e in err.errors()[:3]:
        where = ".".join(str(x) for x in e.get("loc", ())) or "message"
        parts.append(f"{where}: {e.get('msg')}")
    return "; ".join(parts)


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
        self.queue.put_nowait(msg)

    def send(self, msg: dict[str, Any]) -> None:
        """Queue a message from any thread."""
        self.loop.call_soon_threadsafe(self.put, msg)

    async def _run(self) -> None:
        while True:
            await self.ws.send_json(await self.queue.get())


async def _watch(ws: WebSocket, session: Stage) -> None:
    """A watch page's socket: the session's status out; nothing it sends is acted on."""
    outbox = _Outbox(ws)
    session.watchers.add(outbox.send)
    outbox.put({**session.status(), "seat": None})
    try:
        while (await ws.receive())["type"] != "websocket.disconnect":
            pass
    except WebSocketDisconnect:
        pass
    finally:
        session.watchers.discard(outbox.send)
        outbox.task.cancel()


async def _play(ws: WebSocket, session: Stage, seat: int) -> None:
    """One page's play socket: status out (queued, never blocking the loop), input in."""
    outbox = _Outbox(ws)
    put, send = outbox.put, outbox.send
    limiter = _Limiter()
    tag = f"session {session.id[:6]} seat {seat}"

    def reject(reason: str) -> None:
        limiter.rejected += 1
        if limiter.may_report():  # a flood is logged and answered at a bounded rate
            log.warning("%s: bad input (%d so far): %s", tag, limiter.rejected, reason)
            put({"type": "error", "message": reason})

    session.connect(seat, send)
    human = session.seats[seat].human
    takes_input = isinstance(session, Session)  # a replay has no one to steer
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
            if not limiter.allow():
                reject(f"too many messages: over {RATE_LIMIT:.0f}/s, "
                       f"{limiter.dropped} dropped so far")
                continue
            try:
                msg = parse_client_message(text)
            except ValidationError as err:
                reject(f"invalid message: {_describe_error(err)}")
                continue
            kind = msg.type
            if kind in ("key", "pointer", "gamepad", "release") and not takes_input:
                continue
            if kind == "key":
                human.push({"kind": "key", "key": msg.key, "down": msg.down, "t_page": msg.t})
            elif kind == "pointer":
                if (msg.x is None) != (msg.y is None):
                    reject("invalid message: pointer x and y must both be numbers or both null")
                    continue
                human.push({"kind": "pointer", "x": msg.x, "y": msg.y, "t_page": msg.t})
            elif kind == "gamepad":
                human.push({"kind": "gamepad", "x": msg.x, "y": msg.y, "t_page": msg.t})
            elif kind == "release":
                human.push({"kind": "release", "t_page": msg.t})
            elif kind == "start":  # may check the disk: off the event loop
                await asyncio.to_thread(session.press_start, seat)
            elif kind == "hello":
                session.set_aspect(seat, msg.aspect)
                put({**session.status(), "seat": seat})
            elif kind == "ping":
                put({"type": "pong", "t": msg.t})
    except WebSocketDisconnect:
        pass
    finally:
        outbox.task.cancel()
        if session.seats[seat].send is send:
            session.disconnect(seat)


async def _proxy(coplay: CoPlay, ws: WebSocket, session: Stage, seat: int | None) -> None:
    """Relay one browser tab's viser websocket to the viser server and back."""
    url = f"ws://127.0.0.1:{coplay.viser.get_port()}"
    try:
        upstream = await websockets.connect(url, subprotocols=[VISER_SUBPROTOCOL],
                                            max_size=None, compression=None)
    except (OSError, TimeoutError, websockets.WebSocketException) as err:
        log.error("session %s: viser did not take the tab: %s", session.id[:6], err)
        await ws.close(code=1011, reason="the scene server is not available")
        return
    port = upstream.local_address[1]
    coplay._pending_views[port] = (session, seat)  # before viser can report the tab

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
        coplay._pending_views.pop(port, None)
        await upstream.close()
        with contextlib.suppress(Exception):
            await ws.close()
