"""A participant's visit to a study: consent, instructions, the blocks with their
questionnaires, the debrief and the completion, in that order, with its position persisted.

A visit is a list of steps made from the protocol (``steps``): ``consent`` (accept or
decline), one ``page`` per instruction page, for each block (in the participant's order) a
``play`` step and, where the block has questions, a ``questions`` step, then ``debrief`` and
``complete``. Where a visit stands is kept in ``RECORDINGS/PARTICIPANT/visit-STUDY.json``
(``VisitRecord``). The file is the truth: every change reads it afresh, holding
``Visits.held`` (a lock of this process's threads and an ``flock`` shared with the other
workers on the folder), changes that copy, and writes it atomically (a temporary file, fsync,
rename) before anything is acknowledged: at consent, at every instruction page, answer and
the debrief, at every trial's start (before its first frame is recorded) and at its end. A
write that fails leaves both the file and the visit in memory as they were (``StudyVisit.
change``). So after a crash the same study link resumes where the disk says, at the first
trial never started, and no seed is played twice (a trial cut off by the crash counts as
played). A declined consent records only the decline.

A visit belongs to one browser (``owner``): the SHA-256 of a secret the server gave that
browser in a cookie (``cookie_name``). It is bound when consent is given (at the first visit
for a study without a consent step); before that, and after a decline, there is nothing of a
participant to protect, so any browser with the link may open it. The experimenter can
release a bound visit, and the next browser to open the link takes it.

A study with ``max_rtt_ms`` checks the participant's connection before its consent (or its
first step, without one): the visit page's round trips to the server, timed on the server's
clock (``server.study``), are kept in the record (``connection``, each check written before
it is answered), and a median over the limit turns the participant away; the visit goes on
only once a check passed (``StudyVisit.needs_check``).

A trial stopped because the participant's page stayed away longer than the grace period is
*interrupted*: the protocol's ``interrupted`` says whether it is skipped or played again, and
after ``max_interrupted`` of them the visit ends (``stopped``) without the completion code.

A block with ``partner = "human"`` pairs the visit with another participant's
(``server.pairs``): each wait for a partner, the pairing (the partner, the shared session and
the seat) and a wait that ran out are kept in ``pairs`` (``PairEntry``), each written before
it is answered, and each trial entry names the session that played it (``TrialEntry.session``,
which the recordings' names hold): both people's records name the trials they shared. Their
session's hooks are ``PairVisits``: every trial's start and end is written to both records.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import secrets
import threading
import time
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field, ValidationError

from herding.errors import InputError
from herding.files import atomic_write
from server.export import ANSWER_COLUMNS, csv_table
from server.protocol import PER_PARTICIPANT, Protocol, TrialPlan
from server.stage import EXPIRED, Stage
from server.store import locked
from server.trial import Abort

__all__ = ["ELSEWHERE", "MAX_CHECKS", "SECRET", "VISIT_COOKIE_S", "ConnectionCheck",
           "PairEntry", "PairVisits", "Step", "StudyVisit", "TrialEntry",
           "VisitRecord", "Visits", "answers_csv", "cookie_name", "new_secret", "secret_hash",
           "steps", "study_link", "visit_path"]

StepKind = Literal["consent", "page", "play", "questions", "debrief", "complete"]

VISIT_COOKIE_S = 90 * 24 * 3600
"""How long a browser keeps its visit's cookie, s (a study link resumes for that long)."""
SECRET = re.compile(r"[A-Za-z0-9_-]{43}")
"""A visit's secret as the server makes it (32 random bytes, URL-safe base64)."""
ELSEWHERE = ("This study was started in another browser or on another device, and your "
             "progress is kept there. To go on here, contact the experimenter and give them "
             "your participant id: they can move your visit to this browser. (If you have "
             "not used another browser, this one may be refusing cookies: allow them for "
             "this site, then tell the experimenter.)")
"""What a browser is told that opens a visit another browser holds."""


def study_link(name: str, participant: str) -> str:
    """The participant's study link (a path on this server)."""
    return f"/study/{name}?" + urllib.parse.urlencode({"participant": participant})


def new_secret() -> str:
    """A visit's new secret for a browser (``SECRET``)."""
    return secrets.token_urlsafe(32)


def secret_hash(secret: str) -> str:
    """What the visit record keeps of a browser's secret: its SHA-256, hex."""
    return hashlib.sha256(secret.encode("ascii")).hexdigest()


def cookie_name(study: str, participant: str) -> str:
    """The name of the cookie that holds the browser's secret for this visit: one per study
    and participant, so that several participants can take part on one lab computer."""
    digest = hashlib.sha256(f"{study}/{participant}".encode()).hexdigest()[:16]
    return f"herding-visit-{digest}"


@dataclass(frozen=True)
class Step:
    """One step of a visit; ``item``: the page's number, or the block's position."""

    kind: StepKind
    item: int = 0


def steps(protocol: Protocol, plan: list[TrialPlan]) -> list[Step]:
    """The steps of a visit to ``protocol`` with the participant's trial ``plan``."""
    visit = protocol.visit
    out = [Step("consent")] if visit.consent else []
    out += [Step("page", i) for i in range(len(visit.instructions))]
    positions = sorted({p.block_position for p in plan})
    for position in positions:
        block = next(p.block for p in plan if p.block_position == position)
        out.append(Step("play", position))
        if block.questions:
            out.append(Step("questions", position))
    if visit.debrief:
        out.append(Step("debrief"))
    return [*out, Step("complete")]


class TrialEntry(BaseModel):
    """A trial of the visit that started: its place, its seed, and how it ended (None while it
    runs, or if the server stopped before its end)."""

    index: int
    seed: int
    block: str
    started_unix: float
    ended: str | None = None
    again: bool = False
    """It was stopped and is played again (``interrupted = "repeat"``)."""
    interrupted: bool = False
    """It was stopped because the participant's page stayed away longer than the grace
    period (it counts towards the protocol's ``max_interrupted``)."""
    session: str | None = None
    """The session that played it (a pair's is in both people's records; the recording's
    name holds its first characters)."""


class PairEntry(BaseModel):
    """One wait for a partner at a human–human block, and how it ended: paired (the partner,
    the session they share, this participant's seat in it) or run out (``unpaired_unix``)."""

    block: str
    waiting_unix: float
    """When the participant began to wait, s since the epoch (the wait runs from here)."""
    paired_unix: float | None = None
    partner: str | None = None
    session: str | None = None
    seat: int | None = None
    unpaired_unix: float | None = None
    """When the wait ran out with no partner (the protocol's ``pair_timeout`` then)."""


MAX_CHECKS = 20
"""Connection checks a visit record keeps (the latest ones)."""


class ConnectionCheck(BaseModel):
    """One connection check of the visit page: its round trips to the server, ms."""

    checked_unix: float
    rtt_ms: list[float]
    """Each round trip, in order, ms (on the server's clock)."""
    median_ms: float
    p95_ms: float
    limit_ms: float
    """The protocol's ``max_rtt_ms`` then."""
    passed: bool
    """Whether the median was within the limit."""


class VisitRecord(BaseModel):
    """``visit-STUDY.json``: where one participant's visit to a study stands."""

    study: str
    participant: str
    consent: Literal["accepted", "declined"] | None = None
    device: str | None = None
    """The kind of device the visit page said it ran on when consent was given
    (``server.protocol.DEVICES``; None: not said)."""
    platform: dict[str, str] = Field(default_factory=dict)
    """The crowd platform's ids from the link (e.g. STUDY_ID, SESSION_ID)."""
    number: int | None = None
    """The participant's number in the study (for counterbalancing), once consent is given."""
    step: int = 0
    trials: list[TrialEntry] = Field(default_factory=list)
    answers: dict[str, dict[str, int | str | None]] = Field(default_factory=dict)
    """Each questionnaire's answers, by block name then question id."""
    created_unix: float = Field(default_factory=time.time)
    completed_unix: float | None = None
    completion_code: str | None = None
    """The participant's own completion code (``completion_code = "per-participant"``), made
    in the same write that completes the visit."""
    owner: str | None = None
    """The SHA-256 (hex) of the secret of the browser the visit is bound to, or None while
    it is bound to none (before consent, after a decline, after the experimenter released
    it)."""
    declined: int = 0
    """How often consent was declined (a browser that declined, then another that opened the
    link again: the decline was that browser's)."""
    released: list[float] = Field(default_factory=list)
    """When the experimenter released the visit from its browser, s since the epoch."""
    stopped: str | None = None
    """Why the visit ended without its completion code (too many interrupted trials)."""
    connection: list[ConnectionCheck] = Field(default_factory=list)
    """The connection checks before the consent (the latest ``MAX_CHECKS``), in order."""
    pairs: list[PairEntry] = Field(default_factory=list)
    """The waits for a partner at human–human blocks, in order."""

    @property
    def played(self) -> set[int]:
        """Plan indices that count as played (started, and not to be played again)."""
        return {t.index for t in self.trials if not t.again}


def answers_csv(records: list[VisitRecord]) -> str:
    """Every answer of every visit, one row each (a visit with none still has a row), cells
    ``neutral`` (the raw answers are in the visit records)."""
    rows = []
    for r in records:
        base = {"participant": r.participant, "study": r.study, "consent": r.consent,
                "completed_unix": r.completed_unix, **r.platform}
        rows += [{**base, "block": block, "question": q, "answer": a}
                 for block, answers in r.answers.items() for q, a in answers.items()] or [base]
    return csv_table(ANSWER_COLUMNS, rows)


def visit_path(recordings: Path, study: str, participant: str) -> Path:
    """Where a participant's visit to ``study`` is kept."""
    return recordings / participant / f"visit-{study}.json"


class Visits:
    """The visit records of a recordings folder, read and written one change at a time."""

    def __init__(self, recordings: Path) -> None:
        self.recordings = recordings
        self.lock = threading.RLock()
        self._depth = 0
        """How deep this process's holder is in ``held`` (the flock is taken once)."""

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """Hold the folder's visit records: no other thread of this process, and no other
        process on the folder (a worker of the same server), changes one meanwhile
        (``flock`` on ``RECORDINGS/.visits.lock``). Re-entrant within a thread."""
        with self.lock:
            if self._depth:
                self._depth += 1
                try:
                    yield
                finally:
                    self._depth -= 1
                return
            with locked(self.recordings / ".visits"):
                self._depth = 1
                try:
                    yield
                finally:
                    self._depth = 0

    def load(self, study: str, participant: str) -> VisitRecord | None:
        """The participant's record, or None if they never came (OSError if unreadable)."""
        path = visit_path(self.recordings, study, participant)
        try:
            return VisitRecord.model_validate(json.loads(path.read_text(encoding="utf-8")))
        except FileNotFoundError:
            return None
        except (ValueError, ValidationError) as err:
            raise OSError(f"{path}: unreadable visit record: {err}") from None

    def save(self, record: VisitRecord) -> None:
        """Write the record atomically (OSError if it cannot be: the file stays as it was)."""
        with self.lock:
            atomic_write(visit_path(self.recordings, record.study, record.participant),
                         record.model_dump_json(indent=1))


class StudyVisit:
    """One participant's visit: the protocol, their plan and steps, and their record (as the
    disk has it). It is the ``server.session.TrialHooks`` of the session that plays its
    current block."""

    def __init__(self, protocol: Protocol, record: VisitRecord, store: Visits) -> None:
        self.protocol = protocol
        self.record = record
        self.store = store
        self.session: Stage | None = None
        """The session playing the visit's current block, if one is (its pages are closed
        when the visit stops)."""
        self.seat = 0
        """The participant's seat in that session (1: the second of a pair)."""
        self._plan: tuple[int, list[TrialPlan], list[Step]] | None = None

    def _made(self) -> tuple[int, list[TrialPlan], list[Step]]:
        """The plan and the steps of the participant's number (made again when it changes)."""
        number = self.record.number or 0
        if self._plan is None or self._plan[0] != number:
            plan = self.protocol.plan(number)
            self._plan = (number, plan, steps(self.protocol, plan))
        return self._plan

    @property
    def plan(self) -> list[TrialPlan]:
        """The participant's trials (by their number; number 0 until consent gives one)."""
        return self._made()[1]

    @property
    def steps(self) -> list[Step]:
        """The visit's steps."""
        return self._made()[2]

    @property
    def step(self) -> Step:
        """Where the participant is now."""
        return self.steps[min(self.record.step, len(self.steps) - 1)]

    def block_at(self, position: int) -> TrialPlan:
        """The first trial of the block at ``position`` in the participant's order."""
        return next(p for p in self.plan if p.block_position == position)

    def block_trials(self, position: int) -> list[TrialPlan]:
        """The trials of the block at ``position`` not yet played."""
        played = self.record.played
        return [p for p in self.plan if p.block_position == position and p.index not in played]

    @property
    def needs_check(self) -> bool:
        """Whether the visit waits for a connection check that passes: the protocol sets
        ``max_rtt_ms``, none passed, and the visit has not begun (no consent answered, no
        step taken)."""
        r = self.record
        return self.protocol.visit.max_rtt_ms is not None and r.consent is None \
            and r.step == 0 and not r.trials and not any(c.passed for c in r.connection)

    def checked(self, rtt_ms: list[float]) -> ConnectionCheck:
        """Keep a connection check of these round trips (ms), written before it returns
        (OSError if it cannot be); ValueError if the visit needs none."""
        limit = self.protocol.visit.max_rtt_ms
        with self.change() as record:
            if limit is None or not self.needs_check:
                raise InputError("this visit needs no connection check now")
            median = float(np.median(rtt_ms))
            check = ConnectionCheck(checked_unix=time.time(),
                                    rtt_ms=[round(x, 1) for x in rtt_ms],
                                    median_ms=round(median, 1),
                                    p95_ms=round(float(np.percentile(rtt_ms, 95)), 1),
                                    limit_ms=limit, passed=median <= limit)
            record.connection = [*record.connection, check][-MAX_CHECKS:]
        return check

    def owned_by(self, secret: str | None) -> bool:
        """Whether the browser holding ``secret`` is the one the visit is bound to."""
        owner = self.record.owner
        return owner is not None and secret is not None and SECRET.fullmatch(secret) is not None \
            and secrets.compare_digest(owner, secret_hash(secret))

    def reload(self) -> None:
        """Read the record again from the disk (OSError if it cannot be read)."""
        with self.store.held():
            record = self.store.load(self.record.study, self.record.participant)
        if record is not None:
            self.record = record

    @contextlib.contextmanager
    def change(self) -> Iterator[VisitRecord]:
        """Change the record as the disk has it now (``self.record``, which the block may
        also replace), holding the records: on leaving, it is written (if it changed, or was
        never written) before anything else happens. If the block raises, or the write fails
        (OSError), the visit is left as the disk has it, in memory too."""
        with self.store.held():
            disk = self.store.load(self.record.study, self.record.participant)
            saved = disk is not None
            before = disk if disk is not None else self.record
            self.record = before.model_copy(deep=True)
            try:
                yield self.record
                if not saved or self.record != before:
                    self.store.save(self.record)
            except BaseException:
                self.record = before
                raise

    def settle(self) -> None:
        """Move past a play step whose trials are all played (and mark the visit complete
        on reaching its end), writing it if that changed it."""
        with self.change():
            self._settle()

    def _settle(self) -> None:
        """``settle`` inside ``change``."""
        record = self.record
        if record.stopped is not None:
            return
        while self.step.kind == "play" and not self.block_trials(self.step.item):
            record.step += 1
        if self.step.kind == "complete" and record.completed_unix is None:
            record.completed_unix = time.time()
            if self.protocol.visit.completion_code == PER_PARTICIPANT:
                record.completion_code = secrets.token_hex(5).upper()

    def go_on(self, step: int, answers: dict[str, Any] | None, secret: str | None) -> None:
        """Finish step ``step`` (it must be the current one; ValueError otherwise): read a
        page, or answer a questionnaire (ValueError naming the question in plain words), in
        the browser holding ``secret`` (PermissionError unless the visit is bound to it)."""
        with self.change() as record:
            if not self.owned_by(secret):
                raise PermissionError("this visit is another browser's")
            if self.needs_check:
                raise InputError("the connection check comes first: reload this page")
            if step != record.step:
                raise InputError("this page was already answered; the study has moved on")
            now = self.step
            if now.kind in ("consent", "play", "complete") or record.stopped is not None:
                raise InputError("this step cannot be passed this way")
            if now.kind == "questions":
                block = next(p.block for p in self.plan if p.block_position == now.item)
                given = answers or {}
                unknown = set(given) - {q.id for q in block.questions}
                if unknown:
                    raise InputError(f"no such question: {', '.join(sorted(unknown))}")
                record.answers[block.name] = {q.id: q.check(given.get(q.id))
                                              for q in block.questions}
            record.step += 1
            self._settle()

    # ------------------------------------------------------------- TrialHooks
    def started(self, plan: TrialPlan) -> None:
        """Persist the trial as played before its first frame (OSError if it cannot be;
        RuntimeError if it was played already, or the visit has ended)."""
        with self.change() as record:
            if record.stopped is not None:
                raise RuntimeError(f"the study has ended for you: {record.stopped}")
            if plan.index in record.played:
                raise RuntimeError(f"trial {plan.index + 1} was played already")
            record.trials.append(TrialEntry(
                index=plan.index, seed=plan.seed, block=plan.block.name,
                started_unix=time.time(),
                session=self.session.id if self.session is not None else None))

    def ended(self, plan: TrialPlan, outcome: dict[str, Any], again: bool,
              abort: Abort | None = None) -> None:
        """Persist how the trial ended; past the protocol's ``max_interrupted`` interrupted
        trials, the visit stops (without its code) and the session's pages go back to the
        study link, which says so."""
        limit = self.protocol.visit.max_interrupted
        with self.change() as record:
            entry = next(t for t in reversed(record.trials) if t.index == plan.index)
            entry.ended = outcome.get("ended")
            entry.again = again
            entry.interrupted = (abort is not None and abort.kind == "lost"
                                 and abort.seat == self.seat)
            count = sum(t.interrupted for t in record.trials)
            if count > limit and record.stopped is None:
                record.stopped = (f"{count} trials were stopped because your page was away "
                                  f"too long (at most {limit} may be)")
        if record.stopped is not None and self.session is not None:
            self.session.end_links(EXPIRED, "The study has ended. Going back to the study "
                                   "page…")


class PairVisits:
    """The ``server.session.TrialHooks`` of a pair's session: each trial's start and end is
    written to both people's visits, first's then second's. The session plays seat 0's plan
    (``first``); seat 1's trial is the one at the same place of the same block in their own
    plan (its index may differ: the blocks may come in another order for them)."""

    def __init__(self, first: StudyVisit, second: StudyVisit) -> None:
        self.visits = (first, second)
        """Seat 0's visit and seat 1's."""

    @staticmethod
    def _theirs(visit: StudyVisit, plan: TrialPlan) -> TrialPlan:
        """The trial of ``visit``'s plan that is ``plan`` (same block, same place in it)."""
        return next(p for p in visit.plan if p.block.name == plan.block.name
                    and p.trial_in_block == plan.trial_in_block)

    def started(self, plan: TrialPlan) -> None:
        """Persist the trial as played in both visits before its first frame (OSError or
        RuntimeError as ``StudyVisit.started``: then it does not start)."""
        for visit in self.visits:
            visit.started(self._theirs(visit, plan))

    def ended(self, plan: TrialPlan, outcome: dict[str, Any], again: bool,
              abort: Abort | None = None) -> None:
        """Persist how the trial ended in both visits."""
        for visit in self.visits:
            visit.ended(self._theirs(visit, plan), outcome, again, abort)
