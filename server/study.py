"""Studies: the participant's study link and the visit it leads through (``server.visit``).

- ``GET /study/{name}?participant=ID`` (or a crowd platform's ``?PROLIFIC_PID=ID&STUDY_ID=..
  &SESSION_ID=..``): the visit page. The same link always brings the participant back to where
  they are (after a reload, a closed tab, or a server restart).
- ``GET /study/{name}/files/{picture}``: a picture of the study's pages (beside the protocol).
- ``POST /api/study/{name}/visit``: start or resume the visit; its current step.
- ``POST /api/study/{name}/connection``: the connection check before the consent of a study
  with ``max_rtt_ms`` (``Studies.check``): ``CHECK_PINGS`` round trips, timed on the server's
  clock, the result written to the visit record before it is answered.
- ``POST /api/study/{name}/consent``, ``POST /api/study/{name}/next``: answer a step.
  The visit page says what kind of device it runs on (``device``, ``server.protocol.DEVICES``)
  with ``visit`` and ``consent``: a device the protocol's ``devices`` does not admit is told so
  before the consent (a ``device`` step, ``device_refusal``), and its consent is refused (409),
  nothing written; an accepted consent keeps the device in the visit record.
- ``POST /api/study/{name}/pair``: at a human–human block, wait for a partner, asked every
  ``server.pairs.POLL_S`` (``server.pairs``: the waiting room, its timeout).
- The experimenter (token): ``GET /api/studies`` (each study's links and visits),
  ``GET /api/studies/{name}/export.zip`` (recordings, visits, answers.csv, the protocol with
  its pages, the participant register) and ``POST /api/studies/{name}/visits/{id}/release``
  (a visit's browser let go).

A play step starts (or finds) the live session that plays the block's remaining trials, and
its page comes back to the study link when they are played.

Every step is on disk before it is answered: a record that cannot be written (a full disk) is
a 507 (503 for another failure) with a sentence the visit page shows, and nothing moves on.
A visit is its browser's: the first answer gives the browser a secret in a cookie
(``server.visit``), and a second browser with the same id is told (403) to contact the
experimenter, who can release it. The cookie, rather than a token the page keeps in its
storage: it is HttpOnly, so no script on the page (the study's own pages are HTML the
experimenter wrote) can read it; it reaches the play page with no script to carry it; and
it outlives the tab (a closed tab, a browser restarted). Only its hash is kept. New visits
count against their address as sessions do: at most ``unstarted_per_client`` in
``UNSTARTED_S`` from one address (then 429), and their sessions against its sessions not yet
started.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import math
import os
import re
import tempfile
import threading
import time
import urllib.parse
import zipfile
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Request, Response
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.background import BackgroundTask

from server.api import Problem
from server.auth import experimenter
from server.coplay import UNSTARTED_S, CoPlay
from server.export import PLATFORM_IDS
from server.pages import WEB
from server.pairs import POLL_S, WaitingRoom, open_wait, pair
from server.plain import plain_page
from server.protocol import NAME_PATTERN, PER_PARTICIPANT, PICTURES, Device, Protocol
from server.ratelimit import MAX_CLIENTS, paced
from server.session import Session, lost_notice
from server.sockets import RTT_EVERY_S, RTT_TIMEOUT_S, RoundTrips
from server.states import SessionState
from server.store import list_recordings, recordings_csv
from server.visit import (
    ELSEWHERE,
    SECRET,
    VISIT_COOKIE_S,
    PairVisits,
    StudyVisit,
    VisitRecord,
    Visits,
    answers_csv,
    cookie_name,
    new_secret,
    secret_hash,
    study_link,
    visit_path,
)

__all__ = ["PLATFORM_IDS", "Studies", "attach", "router", "study_link"]

log = logging.getLogger("herding.server")


DISK_FAILED = ("Your progress could not be saved on the server (its disk is full or failing), "
               "so this step was not taken; everything before it is kept. Please tell the "
               "experimenter, then try again in a few minutes.")
"""What a participant is told when their visit's record cannot be written or read."""
CHECK_PINGS = 10
"""Round trips a connection check times, at most ``RTT_EVERY_S`` apart: about 5 s."""
MAX_CHECKING = 1000
"""Connection checks this worker keeps going at once; a newer one forgets the oldest."""
ID_RULE = ("The participant id in this link is not valid. An id has 1 to 64 characters, each a "
           "letter (A-Z, a-z, without accents), a digit (0-9), \"_\" or \"-\": no spaces or "
           "other signs. Check the link you were given (or the id you typed into it) and open "
           "it again; if it still does not work, tell the experimenter.")
"""What a study link whose participant id breaks ``NAME_PATTERN`` is told."""
NO_COOKIES = ("This study needs a cookie to keep your place: allow cookies for this site, then "
              "reload this page.")
"""What a participant is told whose browser does not keep the visit's cookie."""


@contextlib.contextmanager
def _disk() -> Iterator[None]:
    """Turn a visit record that cannot be written or read (OSError) into a refusal in plain
    words: 507 for a full disk, 503 otherwise; never a 200, never a bare 500."""
    try:
        yield
    except OSError as err:
        log.error("a visit record could not be saved or read: %s", err)
        full = err.errno in (errno.ENOSPC, errno.EDQUOT)
        raise HTTPException(507 if full else 503, DISK_FAILED) from None


class Studies:
    """The visits of this server's studies, and the sessions playing their blocks. A visit's
    record on disk is the truth: every request reads it afresh (``server.visit``)."""

    def __init__(self, state: CoPlay) -> None:
        self.state = state
        self.store = Visits(state.options.recordings)
        self.sessions: dict[tuple[str, str], Session] = {}
        """The session last made for each visit, by (study, participant)."""
        self.arrivals: dict[str, deque[float]] = {}
        """When each client address made its recent new visits, monotonic s."""
        self.making = threading.Lock()
        """Guards the sessions and the waiting room (never taken with the visit records
        held: a session's thread takes those while a closing session is waited for)."""
        self.room = WaitingRoom()
        """Who waits for a partner at a human–human block (``server.pairs``)."""
        self._arrivals_lock = threading.Lock()
        self.checking: dict[tuple[str, str], tuple[RoundTrips, list[float]]] = {}
        """The connection checks under way, by (study, participant): their ids given out
        and the round trips timed so far, ms."""
        self._checking_lock = threading.Lock()

    def protocol(self, name: str) -> Protocol:
        """The study ``name`` (404 if this server does not run it)."""
        for p in self.state.options.protocols:
            if p.name == name:
                return p
        raise HTTPException(404, "no such study")

    def open(self, protocol: Protocol, participant: str) -> StudyVisit:
        """The participant's visit as the disk has it (404 if they never came; OSError if
        its record cannot be read)."""
        with self.store.held():
            record = self.store.load(protocol.name, participant)
        if record is None:
            raise HTTPException(404, "this visit has not started: open your study link again")
        return StudyVisit(protocol, record, self.store)

    def arrive(self, protocol: Protocol, participant: str, platform: dict[str, str],
               secret: str, client: str) -> StudyVisit:
        """The visit the browser holding ``secret`` opens from the address ``client``: made
        if the participant never came (429 past the address's new visits), resumed if it is
        this browser's, taken by this browser if it is bound to none where consent was given
        (released by the experimenter), opened afresh where another browser declined, and
        refused (403) where another browser holds it. Saved before it is answered."""
        with self.store.held():
            record = self.store.load(protocol.name, participant)
            if record is None:
                self._arrival(client)
                record = VisitRecord(study=protocol.name, participant=participant,
                                     platform=platform)
            visit = StudyVisit(protocol, record, self.store)
            with visit.change() as record:
                if not visit.owned_by(secret):
                    if record.consent == "declined":  # that browser's decline, not this one's
                        visit.record = record = _reopened(record, platform)
                    elif record.owner is not None:
                        raise HTTPException(403, ELSEWHERE)
                    if record.consent == "accepted" or not protocol.visit.consent:
                        record.owner = secret_hash(secret)
                        if record.number is None:
                            record.number = self.state.participants.number(protocol.name,
                                                                           participant)
        return visit

    def _arrival(self, client: str) -> None:
        """Count a new visit from the address ``client``: 429 when it has made
        ``unstarted_per_client`` of them in the last ``UNSTARTED_S`` (as many as the sessions
        not yet started it may hold; ``herding serve --unstarted-per-client`` raises both)."""
        cap = self.state.options.unstarted_per_client
        now = time.monotonic()
        with self._arrivals_lock:
            if client not in self.arrivals and len(self.arrivals) >= MAX_CLIENTS:
                for host, times in list(self.arrivals.items()):
                    if not times or now - times[-1] > UNSTARTED_S:
                        del self.arrivals[host]
            times = self.arrivals.setdefault(client, deque())
            while times and now - times[0] > UNSTARTED_S:
                times.popleft()
            if len(times) >= cap:
                wait = math.ceil((UNSTARTED_S - (now - times[0])) / 60)
                raise HTTPException(429, f"{len(times)} new visits were started from your "
                                    f"network in the last {UNSTARTED_S / 60:g} minutes (at "
                                    f"most {cap}): please try again in {wait} minutes, or "
                                    "tell the experimenter")
            times.append(now)

    def consent(self, visit: StudyVisit, accept: bool, secret: str | None,
                device: Device | None = None) -> None:
        """Accept (the participant gets their number, the visit is bound to this browser and
        keeps the ``device`` the page said it runs on) or decline (only that is kept, bound to
        this browser); saved first. A visit another browser declined is this browser's to
        answer afresh. 403 for a visit another browser holds, or a browser without the
        cookie; 409 if consent was answered, or is given on a device the protocol does not
        admit (nothing is written)."""
        with visit.change() as record:
            if record.consent == "declined" and not visit.owned_by(secret):
                visit.record = record = _reopened(record, record.platform)
            if record.owner is not None and not visit.owned_by(secret):
                raise HTTPException(403, ELSEWHERE)
            if visit.step.kind != "consent" or record.consent is not None:
                raise HTTPException(409, "consent was already answered")
            if visit.needs_check:
                raise HTTPException(409, "the connection check comes first")
            if secret is None:
                raise HTTPException(403, NO_COOKIES)
            if accept and device is not None and device not in visit.protocol.devices:
                raise HTTPException(409, device_refusal(device, visit.protocol.devices))
            if accept:
                record.consent = "accepted"
                record.device = device
                record.owner = secret_hash(secret)
                record.number = self.state.participants.number(record.study, record.participant)
                record.step += 1
                visit._settle()
            else:
                visit.record = VisitRecord(study=record.study, participant=record.participant,
                                           consent="declined", created_unix=record.created_unix,
                                           owner=secret_hash(secret),
                                           declined=record.declined + 1)

    def check(self, visit: StudyVisit, echo: str | None, now: float) -> ConnectionView:
        """One request of the visit page's connection check, arrived at ``now``
        (``time.perf_counter``, s): the echo of an id given earlier is a round trip (one
        later than ``RTT_TIMEOUT_S`` counts as that long; an id not given counts as
        nothing); after ``CHECK_PINGS`` of them the check is written to the visit record
        (``StudyVisit.checked``) and answered; before, a new id to echo at once, or none and
        how long to wait, ms. 409 if the visit needs no check."""
        if not visit.needs_check:
            raise HTTPException(409, "this visit needs no connection check now")
        key = (visit.record.study, visit.record.participant)
        with self._checking_lock:
            trips, rtts = self.checking.pop(key, None) or (RoundTrips(), [])
            if echo is not None and echo in trips.pending:
                ms = trips.answer(echo, now)
                rtts.append(RTT_TIMEOUT_S * 1e3 if ms is None else ms)
            if len(rtts) < CHECK_PINGS:
                self.checking[key] = (trips, rtts)
                while len(self.checking) > MAX_CHECKING:
                    self.checking.pop(next(iter(self.checking)))
                rid = trips.give(now)
                wait = 0.0 if rid else (RTT_EVERY_S - (now - trips.last)) * 1e3
                return ConnectionView(id=rid, wait_ms=round(max(0.0, wait), 1),
                                      pings=len(rtts), of=CHECK_PINGS)
        try:
            done = visit.checked(rtts)
        except ValueError as err:  # another page's check passed meanwhile
            raise HTTPException(409, str(err)) from None
        log.info("study %s: %s's connection: median %.0f ms (limit %g): %s", key[0], key[1],
                 done.median_ms, done.limit_ms, "passed" if done.passed else "turned away")
        return ConnectionView(done=True, passed=done.passed, median_ms=done.median_ms,
                              limit_ms=done.limit_ms, pings=len(rtts), of=CHECK_PINGS)

    def live(self, visit: StudyVisit) -> Session | None:
        """The session still playing (or showing the outcome of) the visit's current block
        (a pair's while neither visit has stopped)."""
        live = self.sessions.get((visit.record.study, visit.record.participant))
        if live is not None and live.id in self.state.sessions \
                and live.state != SessionState.DONE and visit.step.kind == "play" \
                and live.plan[0].block.name == visit.block_at(visit.step.item).block.name \
                and not (isinstance(live.hooks, PairVisits)
                         and any(v.record.stopped for v in live.hooks.visits)):
            return live
        return None

    def session(self, visit: StudyVisit, client: str) -> Session:
        """The live session playing the visit's current block, made (counted against the
        address ``client``, as every session is) if there is none."""
        with self.making:
            live = self.live(visit)
            if live is not None:
                return live
            key = (visit.record.study, visit.record.participant)
            trials = visit.block_trials(visit.step.item)
            record = visit.record
            session = self.state.add_session(lambda: Session(
                visit.protocol, record.participant, record.number or 0, self.state.settings,
                plan=trials, hooks=visit, after=study_link(record.study, record.participant),
                notice=lost_notice(record.trials, trials)), client=client)
            visit.session = session
            self.sessions[key] = session
            return session


def _reopened(declined: VisitRecord, platform: dict[str, str]) -> VisitRecord:
    """A visit another browser declined, opened afresh for this one (at its consent, bound
    to no browser yet; the declines are counted)."""
    return VisitRecord(study=declined.study, participant=declined.participant,
                       platform=platform, created_unix=declined.created_unix,
                       declined=declined.declined)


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
    if not participant:
        return plain_page(400, "This link is not complete",
                          "It lacks your participant id. Open the full link you were given.")
    if not NAME_PATTERN.match(participant):  # escaped by plain_page, but not echoed at all
        return plain_page(400, "This participant id is not valid", ID_RULE)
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
    device: Device | None = None
    """The kind of device the page runs on, as it tells (None: not said, not checked)."""


class ConsentRequest(BaseModel):
    """``POST /api/study/{name}/consent``."""

    model_config = ConfigDict(extra="forbid")

    participant: _Id
    accept: bool
    device: Device | None = None
    """The kind of device the page runs on, as it tells (None: not said, not checked)."""


class NextRequest(BaseModel):
    """``POST /api/study/{name}/next``: step ``step`` is done (with a questionnaire's
    answers: question id → a Likert point or text)."""

    model_config = ConfigDict(extra="forbid")

    participant: _Id
    step: int
    answers: dict[_Id, int | str | None] = Field(default_factory=dict, max_length=50)


class PairRequest(BaseModel):
    """``POST /api/study/{name}/pair``: the participant waits for a partner."""

    model_config = ConfigDict(extra="forbid")

    participant: _Id


class ConnectionRequest(BaseModel):
    """``POST /api/study/{name}/connection``: a step of the connection check, with the echo
    of the id the last answer gave (at once), if it gave one."""

    model_config = ConfigDict(extra="forbid")

    participant: _Id
    echo: Annotated[str, Field(pattern=r"^[0-9a-f]{16}$")] | None = None


class ConnectionView(BaseModel):
    """The connection check's answer: an id to echo at once (or none, and how long to wait
    before asking again, ms), or, once ``done``, whether it passed."""

    id: str | None = None
    wait_ms: float = 0.0
    pings: int
    """Round trips timed so far, of ``of``."""
    of: int
    done: bool = False
    passed: bool | None = None
    median_ms: float | None = None
    limit_ms: float | None = None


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

    kind: Literal["connection", "consent", "device", "page", "pair", "play", "questions",
                  "debrief", "complete", "declined", "stopped"]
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
    message: str | None = None
    """Why the visit ended without its completion code ("stopped"), or why it cannot begin
    on this device ("device")."""
    devices: list[str] = Field(default_factory=list)
    """The kinds of device the study admits ("device")."""
    limit_ms: float | None = None
    """The connection check's limit, ms ("connection")."""
    median_ms: float | None = None
    """The median round trip, ms, of the last connection check, which turned the participant
    away ("connection"; None before the first check)."""
    wait_s: float | None = None
    """How much longer the participant waits for a partner at most, s ("pair")."""
    poll_s: float | None = None
    """How soon the page asks again, s ("pair")."""
    notice: str | None = None
    """What the participant is told above the step (their wait for a partner ran out)."""


DEVICE_WORDS = {"desktop": "a computer (a desktop or a laptop)", "tablet": "a tablet",
                "phone": "a phone"}
"""How the pages name each kind of device."""


def device_refusal(device: str, devices: tuple[Device, ...]) -> str:
    """What a participant on a ``device`` the study does not admit is told, in plain words."""
    words = [DEVICE_WORDS[d] for d in devices]
    needs = words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]
    return (f"This study cannot be done on {DEVICE_WORDS.get(device, 'this device')}: the game "
            f"needs {needs}. Please open the same study link there. Nothing has been recorded "
            "about you, and you have not agreed to anything yet. If you cannot, please return "
            "the study (on Prolific: \"Return submission\") or close this tab.")


def _view(state: Studies, visit: StudyVisit, client: str,
          device: Device | None = None) -> StepView:
    """What the visit's page shows now (a block played to its end since the last look is
    passed, and saved, first); a page on a ``device`` the study does not admit is told so,
    before the consent."""
    if visit.record.consent != "declined" and state.live(visit) is None:
        visit.settle()
    record, protocol = visit.record, visit.protocol
    steps = len(visit.steps)
    if record.consent == "declined":
        return StepView(kind="declined", step=record.step, steps=steps)
    if record.stopped is not None:
        return StepView(kind="stopped", step=record.step, steps=steps, message=record.stopped)
    if device is not None and device not in protocol.devices and record.consent is None \
            and record.step == 0:
        return StepView(kind="device", step=record.step, steps=steps,
                        devices=list(protocol.devices),
                        message=device_refusal(device, protocol.devices))
    if visit.needs_check:
        last = record.connection[-1] if record.connection else None
        return StepView(kind="connection", step=record.step, steps=steps,
                        limit_ms=protocol.visit.max_rtt_ms,
                        median_ms=last.median_ms if last else None)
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
    elif step.kind == "play" and visit.block_at(step.item).block.partner == "human" \
            and state.live(visit) is None:  # the pair is not made yet: wait (``pair``)
        entry = open_wait(visit)
        waited = time.time() - entry.waiting_unix if entry is not None else 0.0
        out.kind, out.poll_s = "pair", 0.0  # the page asks at once, then every POLL_S
        out.wait_s = round(max(0.0, protocol.visit.pair_wait_s - waited), 1)
    elif step.kind == "play":
        _play(out, state.session(visit, client), visit)
    else:  # complete: the disk says so (``settle`` wrote it)
        code = protocol.visit.completion_code
        out.completion_code = record.completion_code if code == PER_PARTICIPANT else code
        out.redirect = protocol.visit.redirect
    return out


def _play(out: StepView, session: Session, visit: StudyVisit) -> None:
    """The play step's link: the participant's own seat of ``session`` (seat 1 for the
    second of a pair), coming back to their own study link."""
    record = visit.record
    seat = next(i for i, s in enumerate(session.seats) if s.participant == record.participant)
    back = study_link(record.study, record.participant)
    out.play_url = f"/play/{session.id}?" + urllib.parse.urlencode(
        {"seat": seat, "key": session.seats[seat].key, "back": back})


def _secret(request: Request, name: str, participant: str) -> str | None:
    """The secret the browser holds for this visit (its cookie), if it holds a well-formed
    one."""
    value = request.cookies.get(cookie_name(name, participant), "")
    return value if SECRET.fullmatch(value) else None


def _cookie(request: Request, name: str, participant: str, secret: str) -> str:
    """The ``Set-Cookie`` value that gives the browser its secret for the visit: HttpOnly (no
    script of a page, the study's own pages included, can read it), SameSite=Strict (no
    other site can make the browser send it), for every path (the visit's steps and its
    play page), Secure over HTTPS, kept ``VISIT_COOKIE_S``."""
    out = Response()
    out.set_cookie(cookie_name(name, participant), secret, max_age=VISIT_COOKIE_S, path="/",
                   secure=request.url.scheme == "https", httponly=True, samesite="strict")
    return out.headers["set-cookie"]


def _client(request: Request) -> str:
    """The client's address (the front's or a trusted proxy's ``X-Forwarded-For``)."""
    return request.client.host if request.client else "?"


@router.post("/api/study/{name}/visit", dependencies=[Depends(paced)],
             responses=_refusals(403, 404, 422, 429, 503, 507))
def api_visit(name: str, req: VisitRequest, request: Request, response: Response,
              state: StudiesDep) -> StepView:
    """Start or resume the participant's visit in this browser (which gets, or keeps, the
    visit's cookie); where it stands. 403 if another browser holds it."""
    protocol = state.protocol(name)
    platform = {k: v for k, v in req.platform.items() if k in PLATFORM_IDS}
    secret = _secret(request, name, req.participant) or new_secret()
    cookie = _cookie(request, name, req.participant, secret)
    client = _client(request)
    with _disk():
        visit = state.arrive(protocol, req.participant, platform, secret, client)
        try:
            view = _view(state, visit, client, req.device)
        except HTTPException as err:  # the visit is this browser's all the same
            raise HTTPException(err.status_code, err.detail,
                                {**(err.headers or {}), "set-cookie": cookie}) from None
    response.headers["set-cookie"] = cookie
    return view


@router.post("/api/study/{name}/consent", responses=_refusals(403, 404, 409, 422, 503, 507))
def api_consent(name: str, req: ConsentRequest, request: Request,
                state: StudiesDep) -> StepView:
    """Accept or decline the consent (the visit is then this browser's)."""
    protocol = state.protocol(name)
    with _disk():
        visit = state.open(protocol, req.participant)
        state.consent(visit, req.accept, _secret(request, name, req.participant), req.device)
        return _view(state, visit, _client(request), req.device)


@router.post("/api/study/{name}/next", responses=_refusals(403, 404, 422, 503, 507))
def api_next(name: str, req: NextRequest, request: Request, state: StudiesDep) -> StepView:
    """Step ``step`` is done (an instruction page read, a questionnaire answered, the
    debrief read): the next one. 403 if another browser holds the visit."""
    protocol = state.protocol(name)
    with _disk():
        visit = state.open(protocol, req.participant)
        try:
            visit.go_on(req.step, req.answers, _secret(request, name, req.participant))
        except PermissionError:
            raise HTTPException(403, ELSEWHERE) from None
        except ValueError as err:
            raise HTTPException(422, str(err)) from None
        return _view(state, visit, _client(request))


@router.post("/api/study/{name}/pair", responses=_refusals(403, 404, 409, 422, 429, 503, 507))
def api_pair(name: str, req: PairRequest, request: Request, state: StudiesDep) -> StepView:
    """At a human–human block, wait for a partner (``server.pairs``; the page asks every
    ``poll_s``): the play step once paired, "pair" with the time left while waiting, or,
    once the wait ran out, the step the visit went on to, with a ``notice`` saying so. 409
    if the visit is not at such a block (the page then asks where it is); 403 if another
    browser holds it."""
    protocol = state.protocol(name)
    client = _client(request)
    with _disk():
        visit = state.open(protocol, req.participant)
        if visit.record.stopped is not None or visit.needs_check \
                or visit.record.consent == "declined" or visit.step.kind != "play" \
                or visit.block_at(visit.step.item).block.partner != "human":
            raise HTTPException(409, "this step of the study is not played with a partner")
        if not visit.owned_by(_secret(request, name, req.participant)):
            raise HTTPException(403, ELSEWHERE)
        got = pair(state, visit, client)
        if isinstance(got, Session):
            out = StepView(kind="play", step=visit.record.step, steps=len(visit.steps))
            _play(out, got, visit)
            return out
        if isinstance(got, str):
            view = _view(state, visit, client)
            view.notice = got
            return view
        return StepView(kind="pair", step=visit.record.step, steps=len(visit.steps),
                        wait_s=round(got, 1), poll_s=POLL_S)


@router.post("/api/study/{name}/connection", responses=_refusals(404, 409, 422, 503, 507))
def api_connection(name: str, req: ConnectionRequest, state: StudiesDep) -> ConnectionView:
    """A step of the connection check before the consent (a study with ``max_rtt_ms``): the
    page echoes each id at once, and the server times the round trips on its own clock
    (``Studies.check``). 404 for a study without the check, or a visit never started; 409 if
    the visit needs no check now."""
    now = time.perf_counter()
    protocol = state.protocol(name)
    if protocol.visit.max_rtt_ms is None:
        raise HTTPException(404, "this study has no connection check")
    with _disk():
        return state.check(state.open(protocol, req.participant), req.echo, now)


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
    """Each visit as ``_summary`` gives it."""
    consent: dict[str, int]
    """The visits by their consent answer: ``agreed``, ``declined`` and ``unanswered`` (a
    visitor who opened the link and has not answered yet)."""
    completed: int
    """The visits that reached their completion."""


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


HOST = re.compile(r"(?:[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]"
                  r"{0,61}[A-Za-z0-9])?)*|\[[0-9A-Fa-f:.]{2,45}\])(?::[0-9]{1,5})?")
"""A ``Host`` header the study links may be built on: a host name, an IPv4 address or a
bracketed IPv6 one, and a port; nothing else (no path, no space, no line break)."""


def _origin(request: Request) -> str:
    """The scheme and host the experimenter's own request used (``Host``, validated against
    ``HOST``; the server's own address where the header is missing or malformed), so the
    study links shown are the ones that reached this page: under ``--host 0.0.0.0`` the
    address the experimenter typed, never 0.0.0.0 or 127.0.0.1 unless they typed it."""
    host = request.headers.get("host", "")
    if not HOST.fullmatch(host):  # the address the connection came to (never the header)
        address, port = request.scope.get("server") or ("127.0.0.1", 80)
        host = f"[{address}]:{port}" if ":" in address else f"{address}:{port}"
    scheme = "https" if request.url.scheme == "https" else "http"
    return f"{scheme}://{host}"


@router.get("/api/studies", dependencies=[Depends(experimenter)], responses=_refusals(401))
def api_studies(state: StudiesDep, request: Request) -> list[StudyInfo]:
    """The studies, their links (absolute, on the host this request came to: ``_origin``),
    each visit as ``_summary`` gives it, and the visits counted by their consent answer."""
    origin = _origin(request)
    out = []
    for p in state.state.options.protocols:
        records = _records(state, p.name)
        answers = [r.consent for r in records]
        out.append(StudyInfo(
            name=p.name, description=p.description, link=origin + study_link(p.name, "ID"),
            prolific_link=f"{origin}/study/{p.name}?PROLIFIC_PID={{{{%PROLIFIC_PID%}}}}"
            "&STUDY_ID={{%STUDY_ID%}}&SESSION_ID={{%SESSION_ID%}}",
            visits=[_summary(state, p, r) for r in records],
            consent={"agreed": answers.count("accepted"), "declined": answers.count("declined"),
                     "unanswered": answers.count(None)},
            completed=sum(1 for r in records if r.completed_unix is not None)))
    return out


def _summary(state: Studies, protocol: Protocol, r: VisitRecord) -> dict[str, Any]:
    """A visit as the experimenter's list shows it: consent, step (its number, 0-based, and
    ``step_kind``: consent, page, play, questions, debrief, complete), trials played of the
    participant's ``trials_planned``, the ``device`` the page ran on, the ``partner`` of its
    last pairing (a human–human block), completion, whether a browser holds it (``bound``),
    why it stopped, if it did, its last connection check (``connection``: median and limit,
    ms, and whether it passed), if it had one, and its ``last_unix``: when its record was
    last written (a step taken, a trial started or ended), s since the epoch."""
    last = r.connection[-1] if r.connection else None
    visit = StudyVisit(protocol, r, state.store)
    paired = [p.partner for p in r.pairs if p.partner is not None]
    try:
        written: float | None = visit_path(state.store.recordings, r.study,
                                           r.participant).stat().st_mtime
    except OSError:
        written = None
    return {"participant": r.participant, "consent": r.consent, "step": r.step,
            "step_kind": visit.step.kind if r.consent != "declined" else "declined",
            "steps": len(visit.steps), "trials_played": len(r.played),
            "trials_planned": len(visit.plan), "device": r.device,
            "partner": paired[-1] if paired else None, "last_unix": written,
            "completed_unix": r.completed_unix,
            "bound": r.owner is not None, "stopped": r.stopped,
            "connection": None if last is None else {
                "median_ms": last.median_ms, "limit_ms": last.limit_ms, "passed": last.passed}}


@router.post("/api/studies/{name}/visits/{participant}/release",
             dependencies=[Depends(experimenter)], responses=_refusals(401, 404, 503, 507))
def api_release(name: str, participant: str, state: StudiesDep) -> dict[str, Any]:
    """Release the visit from the browser that holds it (a participant who changed browser
    or device, and asked): the next browser to open its study link takes it, and goes on
    where it stands. Its summary, as ``GET /api/studies`` lists it."""
    protocol = state.protocol(name)
    if not NAME_PATTERN.match(participant):
        raise HTTPException(404, "no such participant")
    with _disk():
        visit = state.open(protocol, participant)
        with visit.change() as record:
            record.owner = None
            record.released.append(time.time())
    log.info("study %s: visit of %s released from its browser", name, participant)
    return _summary(state, protocol, visit.record)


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
