"""The REST API, with a typed response model for every route (the OpenAPI schema lists them,
and ``tests/server/test_fuzz.py`` checks the answers against it).

Participants: ``POST /api/join`` (a second person joins by code, paced per client), and the
study routes of ``server.study``. The experimenter, with the token: ``GET /api/options`` (what
the start page's quick play offers), ``POST /api/sessions`` (start a run: quick play, or a
protocol without its visit, which goes on where it stopped: ``RunRequest``),
``GET /api/sessions``, ``GET /api/sessions/{id}``,
``GET /api/recordings`` (JSON, or ``?format=csv``), ``GET /api/recordings/{path}`` (download)
and ``GET /api/protocols``. No CORS headers are sent: other sites' pages cannot read any of it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import FileResponse, PlainTextResponse
from pydantic import BaseModel

from herding.config import PRESETS
from server.auth import experimenter
from server.coplay import CoPlay, coplay
from server.messages import JoinRequest, SessionRequest
from server.ratelimit import paced
from server.session import ProtocolRun, Session, lost_notice
from server.store import list_recordings, recording_path, recordings_csv, worker_holds

__all__ = ["router"]

router = APIRouter(prefix="/api")
staff = [Depends(experimenter)]
State = Annotated[CoPlay, Depends(coplay)]


class Problem(BaseModel):
    """Why a request was refused: a sentence, or pydantic's list of faults in the request."""

    detail: str | list[dict[str, Any]]


def _refusals(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` of a route that may refuse with these status codes."""
    return {code: {"model": Problem} for code in codes}


class ProtocolOption(BaseModel):
    """A protocol as the start page offers it."""

    name: str
    description: str
    trials: int
    partners: list[str]


class Options(BaseModel):
    """What the start page offers."""

    partners: list[str]
    default_partner: str
    trials: int
    presets: list[str]
    default_preset: str
    protocols: list[ProtocolOption]


class RunRequest(SessionRequest):
    """``POST /api/sessions``: a participant starts a run, with a protocol or a partner.

    A run of a protocol is identified by the protocol and the participant. Started again,
    after a restart of the server too, it goes on at the participant's first trial never
    started (kept in ``RECORDINGS/PARTICIPANT/run-PROTOCOL.json``,
    ``server.session.ProtocolRun``): a trial counts as played from before its first frame,
    however it ended (a trial cut off by a crash too), unless the protocol plays a stopped
    trial again (``interrupted = "repeat"``); so no seed of an unfinished run is played twice.
    A run whose every trial was played, or one started with ``restart``, starts afresh from
    its first trial (the earlier trials stay recorded, and listed in the run's record once
    the new run's first trial starts). Each request makes a new session: two sessions of one
    run live at once each play the trials that were still to play when it was made, so a
    run is started once at a time. Quick play (a partner) always starts afresh."""

    restart: bool = False
    """Start the protocol's run afresh at its first trial instead of going on with it."""


class NewSession(BaseModel):
    """A participant's run: seat 0's key and link, the code for a second person, and the
    trial the session starts at."""

    id: str
    key: str
    code: str | None
    play_url: str
    trial: int
    """The trial the session plays first (1 for a run that starts afresh), of ``of``."""
    of: int
    """The trials of the participant's run."""


class Joined(BaseModel):
    """Seat 1 of a human–human session: its key and link."""

    id: str
    key: str
    play_url: str


class TickHealth(BaseModel):
    """Ticks run, ticks more than a period late, and the recent lateness, ms."""

    ticks: int
    behind: int
    p50_ms: float | None
    p99_ms: float | None
    max_ms: float | None


class SessionInfo(BaseModel):
    """A live session, for the experimenter."""

    id: str
    code: str
    participants: list[str]
    connected: list[int]
    protocol: str
    state: str
    trial: int
    of: int
    block: str | None
    partner: str | None
    created: float
    """s since the epoch."""
    tick: TickHealth
    viser_bytes_out: int
    recordings: list[str]
    idle_s: float | None = None
    """How long nobody has been connected to it, s (None: someone is); it is closed after
    ``server.coplay.IDLE_S`` so, a study's between trials after ``UNJOINED_S``."""


class Recording(BaseModel):
    """One recording's summary (``server.store.CSV_COLUMNS``)."""

    path: str
    status: Literal["complete", "aborted", "incomplete", "recording"]
    participant: str | None
    participants: list[str]
    session: str | None
    protocol: str | None
    block: str | None
    trial: int | None
    of: int | None
    practice: bool | None
    predict: bool | None = None
    partner: str | None
    partner_sha256: str | None
    seed: int | None
    success: bool | None
    completion_time_s: float | None
    ended: str | None
    abort_reason: str | None
    frames: int | None
    fell_behind: bool | None = None
    ticks_behind: int | None = None
    tick_lateness_p99_ms: float | None = None
    tick_lateness_max_ms: float | None = None
    schedule_lost_s: float | None = None
    rtt_median_ms: float | None = None
    rtt_p95_ms: float | None = None
    rtt_pings: int | None = None
    bytes: int
    modified_unix: float


class BlockInfo(BaseModel):
    """A protocol block: its partner, its task and its seeds."""

    name: str
    partner: str
    trials: int
    seeds: list[int]
    practice: bool
    herder: int
    """The herder the participant drives: 0 (bottom) or 1 (top)."""
    config: dict[str, Any]
    """The task (``herding.config.TaskConfig.to_dict``)."""


class ProtocolInfo(BaseModel):
    """A protocol this server runs."""

    name: str
    description: str
    order: str
    source: str
    blocks: list[BlockInfo]


@router.get("/options", dependencies=staff, responses=_refusals(401))
def api_options(state: State) -> Options:
    """What the start page offers."""
    options = state.options
    return Options(
        partners=options.partners, default_partner=options.partner, trials=options.trials,
        presets=sorted(PRESETS), default_preset=options.preset,
        protocols=[ProtocolOption(name=p.name, description=p.description,
                                  trials=len(p.plan(0)), partners=list(p.partners))
                   for p in options.protocols])


@router.get("/protocols", dependencies=staff, responses=_refusals(401))
def api_protocols(state: State) -> list[ProtocolInfo]:
    """The protocols this server runs, each block with its partner, task and seeds."""
    return [ProtocolInfo(
        name=p.name, description=p.description, order=p.order, source=p.source,
        blocks=[BlockInfo(name=b.name, partner=b.partner, trials=b.trials, seeds=list(b.seeds),
                          practice=b.practice, herder=b.herder, config=b.config.to_dict())
                for b in p.blocks]) for p in state.options.protocols]


@router.post("/sessions", status_code=201, dependencies=[*staff, Depends(paced)],
             responses=_refusals(401, 404, 422, 429, 503))
def api_new_session(req: RunRequest, state: State, request: Request) -> NewSession:
    """Start a participant's run, or go on with it (``RunRequest``)."""
    client = request.client.host if request.client else ""
    if req.protocol and not req.partner:
        session = _protocol_run(req, state, client)
    else:
        session = state.new_session(req, client)
    key = session.seats[0].key
    return NewSession(id=session.id, key=key, code=session.code if session.two_people else None,
                      play_url=f"/play/{session.id}?seat=0&key={key}",
                      trial=session.plan[0].index + 1, of=session.plan[0].total)


def _protocol_run(req: RunRequest, state: CoPlay, client: str) -> Session:
    """A new session of the participant's run of the protocol ``req`` names, from its first
    trial not yet played (``RunRequest``; 404: no such protocol; 503: its record cannot be
    read)."""
    protocol = state.protocol(req.protocol or "")
    number = state.participants.number(protocol.name, req.participant)
    run = ProtocolRun(state.options.recordings, protocol, req.participant, number,
                      restart=req.restart)
    try:
        plan = run.to_play()
        notice = None if run.fresh else lost_notice(run.load().trials, plan)
    except OSError as err:
        raise HTTPException(503, f"the run cannot go on: {err}") from None
    return state.add_session(lambda: Session(protocol, req.participant, number, state.settings,
                                             plan=plan, hooks=run, notice=notice), client)


@router.post("/join", dependencies=[Depends(paced)], responses=_refusals(404, 409, 422, 429))
def api_join(req: JoinRequest, state: State) -> Joined:
    """A second person joins a human–human session by its code (once: the seat is then
    theirs, reached with their own link)."""
    session = state.join(req.code, req.participant)
    key = session.seats[1].key
    return Joined(id=session.id, key=key, play_url=f"/play/{session.id}?seat=1&key={key}")


@router.get("/sessions", dependencies=staff, responses=_refusals(401))
def api_sessions(state: State) -> list[SessionInfo]:
    """Live sessions with their state and tick health."""
    return [SessionInfo.model_validate(s.describe()) for s in list(state.sessions.values())]


class Load(BaseModel):
    """How busy the server is: what a front (``server.front``) places new sessions by."""

    worker: str
    """Its worker name ("" for a server alone)."""
    live: int
    """Live sessions (not done)."""
    running: int
    """Trials running now."""


@router.get("/load", dependencies=staff, responses=_refusals(401))
def api_load(state: State) -> Load:
    """This server's load."""
    return Load.model_validate(state.load())


@router.get("/sessions/{sid}", dependencies=staff, responses=_refusals(401, 404))
def api_session(sid: str, state: State) -> SessionInfo:
    """One live session."""
    return SessionInfo.model_validate(state.session(sid).describe())


@router.get("/recordings", dependencies=staff, response_model=list[Recording],
            responses={200: {"content": {"text/csv": {}},
                             "description": "JSON rows, or CSV with ?format=csv"},
                       **_refusals(401, 422)})
def api_recordings(state: State, format: Literal["json", "csv"] = "json") -> Any:
    """Every recording with its outcome: JSON (default) or ``?format=csv``."""
    folder = state.options.recordings
    rows = list_recordings(folder)
    live = {w.resolve() for w in (s.writing for s in list(state.sessions.values()))
            if w is not None}
    for row in rows:  # a trial still being written, here or by another live worker of the
        # folder, is not a cut-off one
        session = str(row["session"] or "")
        if (folder / row["path"]).resolve() in live or (
                row["path"].endswith(".partial") and row["status"] == "incomplete"
                and not session.startswith(f"{state.options.worker}.")
                and worker_holds(folder, session)):
            row["status"] = "recording"
    if format == "csv":
        return PlainTextResponse(recordings_csv(rows), media_type="text/csv")
    return [Recording.model_validate(row) for row in rows]


@router.get("/recordings/{name:path}", response_class=FileResponse, dependencies=staff,
            responses={200: {"content": {"application/gzip": {}}}, **_refusals(400, 401, 404)})
def api_recording(name: str, state: State) -> FileResponse:
    """Download one recording (its path as listed)."""
    try:
        path = recording_path(state.options.recordings, name)
    except ValueError as err:
        raise HTTPException(400, str(err)) from None
    except FileNotFoundError:
        raise HTTPException(404, f"no recording {name!r}") from None
    return FileResponse(path, media_type="application/gzip", filename=path.name)
