"""Studies: the participant's study link and the visit it leads through (``server.visit``).

- ``GET /study/{name}?participant=ID`` (or a crowd platform's ``?PROLIFIC_PID=ID&STUDY_ID=..
  &SESSION_ID=..``): the visit page. The same link always brings the participant back to where
  they are (after a reload, a closed tab, or a server restart).
- ``GET /study/{name}/files/{picture}``: a picture of the study's pages (beside the protocol).
- ``POST /api/study/{name}/visit``: start or resume the visit; its current step.
- ``POST /api/study/{name}/consent``, ``POST /api/study/{name}/next``: answer a step.
- The experimenter (token): ``GET /api/studies`` (each study's links and visits) and
  ``GET /api/studies/{name}/export.zip`` (recordings, visits, answers.csv, the protocol with
  its pages, the participant register).

A play step starts (or finds) the live session that plays the block's remaining trials, and
its page comes back to the study link when they are played.
"""

from __future__ import annotations

import json
import logging
import os
import re
import tempfile
import urllib.parse
import zipfile
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.background import BackgroundTask

from server.api import Problem
from server.auth import experimenter
from server.coplay import CoPlay
from server.export import PLATFORM_IDS, answers_csv
from server.pages import WEB
from server.plain import plain_page
from server.protocol import NAME_PATTERN, PICTURES, Protocol
from server.ratelimit import paced
from server.session import Session
from server.states import SessionState
from server.store import list_recordings, recordings_csv
from server.visit import StudyVisit, VisitRecord, Visits

__all__ = ["PLATFORM_IDS", "Studies", "attach", "router", "study_link"]

log = logging.getLogger("herding.server")


def study_link(name: str, participant: str) -> str:
    """The participant's study link (a path on this server)."""
    return f"/study/{name}?" + urllib.parse.urlencode({"participant": participant})


class Studies:
    """The visits of this server's studies, and the sessions playing their blocks."""

    def __init__(self, state: CoPlay) -> None:
        self.state = state
        self.store = Visits(state.options.recordings)
        self.visits: dict[tuple[str, str], StudyVisit] = {}
        self.sessions: dict[tuple[str, str], Session] = {}

    def protocol(self, name: str) -> Protocol:
        """The study ``name`` (404 if this server does not run it)."""
        for p in self.state.options.protocols:
            if p.name == name:
                return p
        raise HTTPException(404, "no such study")

    def visit(self, protocol: Protocol, participant: str, platform: dict[str, str] | None = None,
              create: bool = False) -> StudyVisit:
        """The participant's visit (404 if they never came, unless ``create``)."""
        key = (protocol.name, participant)
        with self.store.lock:
            if key in self.visits:
                return self.visits[key]
            record = self.store.load(protocol.name, participant)
            if record is None:
                if not create:
                    raise HTTPException(404, "this visit has not started")
                record = VisitRecord(study=protocol.name, participant=participant,
                                     platform=platform or {})
                if not protocol.visit.consent:
                    record.number = self.state.participants.number(protocol.name, participant)
            visit = StudyVisit(protocol, record, self.store)
            if record.consent != "declined":
                visit.settle()
            self.visits[key] = visit
            return visit

    def consent(self, visit: StudyVisit, accept: bool) -> None:
        """Accept (the participant gets their number) or decline (only that is kept)."""
        with self.store.lock:
            record = visit.record
            if visit.step.kind != "consent" or record.consent is not None:
                raise HTTPException(409, "consent was already answered")
            if accept:
                record.consent = "accepted"
                record.number = self.state.participants.number(record.study, record.participant)
                fresh = StudyVisit(visit.protocol, record, self.store)  # its plan by number
                record.step += 1
                fresh.settle()
                self.visits[(record.study, record.participant)] = fresh
            else:
                declined = VisitRecord(study=record.study, participant=record.participant,
                                       consent="declined", created_unix=record.created_unix)
                self.store.save(declined)
                visit.record = declined

    def live(self, visit: StudyVisit) -> Session | None:
        """The session still playing (or showing the outcome of) the visit's current block."""
        live = self.sessions.get((visit.record.study, visit.record.participant))
        if live is not None and live.id in self.state.sessions \
                and live.state != SessionState.DONE and visit.step.kind == "play" \
                and live.plan[0].block_position == visit.step.item:
            return live
        return None

    def session(self, visit: StudyVisit) -> Session:
        """The live session playing the visit's current block (made if there is none)."""
        live = self.live(visit)
        if live is not None:
            return live
        key = (visit.record.study, visit.record.participant)
        trials = visit.block_trials(visit.step.item)
        record = visit.record
        session = self.state.add_session(lambda: Session(
            visit.protocol, record.participant, record.number or 0, self.state.settings,
            plan=trials, hooks=visit, after=study_link(record.study, record.participant)),
            client=f"study {record.study} {record.participant}")  # its own, not an address
        self.sessions[key] = session
        return session


def _refusals(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` of a route that may refuse with these status codes."""
    return {code: {"model": Problem} for code in codes}


def studies(request: Request) -> Studies:
    """The app's studies (a FastAPI dependency)."""
    return request.app.state.studies


router = APIRouter()
StudiesDep = Annotated[Studies, Depends(studies)]
_Id = Annotated[str, Field(pattern=NAME_PATTERN.pattern)]


@router.get("/study/{name}", include_in_schema=False, response_model=None)
def study_page(name: str, request: Request, state: StudiesDep) -> Any:
    """The visit page, for a link that names a study this server runs and a participant."""
    state.protocol(name)
    query = request.query_params
    participant = query.get("PROLIFIC_PID") or query.get("participant") or ""
    if not NAME_PATTERN.match(participant):
        return plain_page(400, "This link is not complete",
                          "It lacks your participant id. Open the full link you were given.")
    return FileResponse(WEB / "visit.html")


@router.get("/study/{name}/files/{picture}", include_in_schema=False)
def study_picture(name: str, picture: str, state: StudiesDep) -> FileResponse:
    """A picture shown on the study's pages (only pictures beside the protocol file)."""
    folder = state.protocol(name).visit.folder
    if folder is None or not re.fullmatch(r"[A-Za-z0-9_.-]+", picture) \
            or not picture.lower().endswith(PICTURES) or not (folder / picture).is_file():
        raise HTTPException(404, "no such picture")
    return FileResponse(folder / picture)


class VisitRequest(BaseModel):
    """``POST /api/study/{name}/visit``: the participant's id and their platform's ids."""

    model_config = ConfigDict(extra="forbid")

    participant: _Id
    platform: dict[Annotated[str, Field(max_length=32)],
                   Annotated[str, Field(max_length=128)]] = Field(default_factory=dict,
                                                                  max_length=4)


class ConsentRequest(BaseModel):
    """``POST /api/study/{name}/consent``."""

    model_config = ConfigDict(extra="forbid")

    participant: _Id
    accept: bool


class NextRequest(BaseModel):
    """``POST /api/study/{name}/next``: step ``step`` is done (with a questionnaire's
    answers: question id → a Likert point or text)."""

    model_config = ConfigDict(extra="forbid")

    participant: _Id
    step: int
    answers: dict[_Id, int | str | None] = Field(default_factory=dict, max_length=50)


class QuestionView(BaseModel):
    """A question as the page shows it."""

    id: str
    text: str
    kind: Literal["likert", "text"]
    points: int
    low: str
    high: str
    required: bool


class StepView(BaseModel):
    """Where the visit stands, and what its page shows."""

    kind: Literal["consent", "page", "play", "questions", "debrief", "complete", "declined"]
    step: int
    steps: int
    page: int | None = None
    """The instruction page's number (1-based) and how many there are."""
    pages: int | None = None
    html: str | None = None
    questions: list[QuestionView] = Field(default_factory=list)
    play_url: str | None = None
    completion_code: str | None = None
    redirect: str | None = None


def _view(state: Studies, visit: StudyVisit) -> StepView:
    record, protocol = visit.record, visit.protocol
    steps = len(visit.steps)
    if record.consent == "declined":
        return StepView(kind="declined", step=record.step, steps=steps)
    if state.live(visit) is None:  # a block played to its end since the last look
        visit.settle()
    step = visit.step
    out = StepView(kind=step.kind, step=record.step, steps=steps)
    if step.kind == "consent":
        out.html = protocol.visit.consent
    elif step.kind == "page":
        out.html = protocol.visit.instructions[step.item]
        out.page, out.pages = step.item + 1, len(protocol.visit.instructions)
    elif step.kind == "debrief":
        out.html = protocol.visit.debrief
    elif step.kind == "questions":
        block = next(p.block for p in visit.plan if p.block_position == step.item)
        out.questions = [QuestionView(id=q.id, text=q.text, kind=q.kind, points=q.points,
                                      low=q.low, high=q.high, required=q.required)
                         for q in block.questions]
    elif step.kind == "play":
        session = state.session(visit)
        key = session.seats[0].key
        back = study_link(record.study, record.participant)
        out.play_url = f"/play/{session.id}?" + urllib.parse.urlencode(
            {"seat": 0, "key": key, "back": back})
    else:
        out.completion_code = protocol.visit.completion_code
        out.redirect = protocol.visit.redirect
    return out


@router.post("/api/study/{name}/visit", dependencies=[Depends(paced)],
             responses=_refusals(404, 422, 429, 503))
def api_visit(name: str, req: VisitRequest, state: StudiesDep) -> StepView:
    """Start or resume the participant's visit; where it stands."""
    protocol = state.protocol(name)
    platform = {k: v for k, v in req.platform.items() if k in PLATFORM_IDS}
    return _view(state, state.visit(protocol, req.participant, platform, create=True))


@router.post("/api/study/{name}/consent", responses=_refusals(404, 409, 422, 503))
def api_consent(name: str, req: ConsentRequest, state: StudiesDep) -> StepView:
    """Accept or decline the consent."""
    visit = state.visit(state.protocol(name), req.participant)
    state.consent(visit, req.accept)
    return _view(state, state.visit(state.protocol(name), req.participant))


@router.post("/api/study/{name}/next", responses=_refusals(404, 422, 503))
def api_next(name: str, req: NextRequest, state: StudiesDep) -> StepView:
    """Step ``step`` is done (an instruction page read, a questionnaire answered, the
    debrief read): the next one."""
    visit = state.visit(state.protocol(name), req.participant)
    try:
        visit.go_on(req.step, req.answers)
    except ValueError as err:
        raise HTTPException(422, str(err)) from None
    return _view(state, visit)


def attach(app: Any, state: CoPlay) -> None:
    """Give the app its studies (``app.state.studies``) and their routes."""
    app.state.studies = Studies(state)
    app.include_router(router)



class StudyInfo(BaseModel):
    """A study this server runs, for the experimenter: its links and its visits."""

    name: str
    description: str
    link: str
    """The study link with a participant id (``ID``) to fill in, relative to this server."""
    prolific_link: str
    """The same with Prolific's placeholders, for Prolific's study settings."""
    visits: list[dict[str, Any]]
    """Each participant's consent, step, trials played and completion."""


def _records(state: Studies, name: str) -> list[VisitRecord]:
    folder = state.store.recordings
    out = []
    for path in sorted(folder.glob(f"*/visit-{name}.json")) if folder.is_dir() else []:
        try:
            record = state.store.load(name, path.parent.name)
        except OSError as err:
            log.warning("%s", err)
            continue
        if record is not None:
            out.append(record)
    return out


@router.get("/api/studies", dependencies=[Depends(experimenter)], responses=_refusals(401))
def api_studies(state: StudiesDep) -> list[StudyInfo]:
    """The studies, their links, and where each participant's visit stands."""
    return [StudyInfo(
        name=p.name, description=p.description, link=study_link(p.name, "ID"),
        prolific_link=f"/study/{p.name}?PROLIFIC_PID={{{{%PROLIFIC_PID%}}}}"
        "&STUDY_ID={{%STUDY_ID%}}&SESSION_ID={{%SESSION_ID%}}",
        visits=[{"participant": r.participant, "consent": r.consent, "step": r.step,
                 "trials_played": len(r.played), "completed_unix": r.completed_unix}
                for r in _records(state, p.name)])
        for p in state.state.options.protocols]


@router.get("/api/studies/{name}/export.zip", dependencies=[Depends(experimenter)],
            response_class=FileResponse,
            responses={200: {"content": {"application/zip": {}}}, **_refusals(401, 404)})
def api_export(name: str, state: StudiesDep) -> FileResponse:
    """One zip of the study's data: its recordings (and their table), every visit record and
    the answers as CSV, the protocol with its pages and pictures, and the participant
    register's entry for it."""
    protocol = state.protocol(name)
    folder = state.store.recordings
    rows = [r for r in list_recordings(folder) if r["protocol"] == name]
    records = _records(state, name)
    handle, tmp = tempfile.mkstemp(suffix=".zip")
    os.close(handle)
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for row in rows:
            z.write(folder / row["path"], f"recordings/{row['path']}")
        z.writestr("recordings.csv", recordings_csv(rows))
        for r in records:
            z.writestr(f"visits/{r.participant}.json", r.model_dump_json(indent=1))
        z.writestr("answers.csv", answers_csv(records))
        source = Path(protocol.source)
        z.write(source, f"protocol/{source.name}")
        extra = [*protocol.visit.files,
                 *(p.name for p in source.parent.iterdir() if p.suffix.lower() in PICTURES)]
        for file in sorted(set(extra)):
            z.write(source.parent / file, f"protocol/{file}")
        register = folder / "participants.json"
        if register.is_file():
            numbers = json.loads(register.read_text(encoding="utf-8")).get(name, [])
            z.writestr("participants.json", json.dumps({name: numbers}, indent=1))
    return FileResponse(tmp, media_type="application/zip", filename=f"{name}-data.zip",
                        background=BackgroundTask(os.unlink, tmp))
