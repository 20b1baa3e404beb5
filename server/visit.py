"""A participant's visit to a study: consent, instructions, the blocks with their
questionnaires, the debrief and the completion, in that order, with its position persisted.

A visit is a list of steps made from the protocol (``steps``): ``consent`` (accept or
decline), one ``page`` per instruction page, for each block (in the participant's order) a
``play`` step and, where the block has questions, a ``questions`` step, then ``debrief`` and
``complete``. Where a visit stands is kept in ``RECORDINGS/PARTICIPANT/visit-STUDY.json``
(``VisitRecord``), rewritten atomically (a temporary file, fsync, rename) at every step, at
every trial's start, before its first frame is recorded, and at its end. So after a crash the
same study link resumes at the first trial never started, and no seed is played twice (a trial
cut off by the crash counts as played). A declined consent records only the decline.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError

from herding.files import atomic_write
from server.protocol import Protocol, TrialPlan

__all__ = ["Step", "StudyVisit", "TrialEntry", "VisitRecord", "Visits", "steps", "visit_path"]

StepKind = Literal["consent", "page", "play", "questions", "debrief", "complete"]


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


class VisitRecord(BaseModel):
    """``visit-STUDY.json``: where one participant's visit to a study stands."""

    study: str
    participant: str
    consent: Literal["accepted", "declined"] | None = None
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

    @property
    def played(self) -> set[int]:
        """Plan indices that count as played (started, and not to be played again)."""
        return {t.index for t in self.trials if not t.again}


def visit_path(recordings: Path, study: str, participant: str) -> Path:
    """Where a participant's visit to ``study`` is kept."""
    return recordings / participant / f"visit-{study}.json"


class Visits:
    """The visit records of a recordings folder, read and written one at a time."""

    def __init__(self, recordings: Path) -> None:
        self.recordings = recordings
        self.lock = threading.RLock()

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
        """Write the record atomically."""
        with self.lock:
            atomic_write(visit_path(self.recordings, record.study, record.participant),
                         record.model_dump_json(indent=1))


class StudyVisit:
    """One participant's visit: the protocol, their plan and steps, and their record. It is
    the ``server.session.TrialHooks`` of the sessions that play its blocks."""

    def __init__(self, protocol: Protocol, record: VisitRecord, store: Visits) -> None:
        self.protocol = protocol
        self.record = record
        self.store = store
        self.plan = protocol.plan(record.number or 0)
        self.steps = steps(protocol, self.plan)

    @property
    def step(self) -> Step:
        """Where the participant is now."""
        return self.steps[min(self.record.step, len(self.steps) - 1)]

    def block_trials(self, position: int) -> list[TrialPlan]:
        """The trials of the block at ``position`` not yet played."""
        played = self.record.played
        return [p for p in self.plan if p.block_position == position and p.index not in played]

    def settle(self) -> None:
        """Move past a play step whose trials are all played (and mark the visit complete
        on reaching its end); the record is saved if it changed (or was never saved)."""
        with self.store.lock:
            before = self.record.model_dump()
            while self.step.kind == "play" and not self.block_trials(self.step.item):
                self.record.step += 1
            if self.step.kind == "complete" and self.record.completed_unix is None:
                self.record.completed_unix = time.time()
            if self.record.model_dump() != before or not visit_path(
                    self.store.recordings, self.record.study, self.record.participant).exists():
                self.store.save(self.record)

    def go_on(self, step: int, answers: dict[str, Any] | None = None) -> None:
        """Finish step ``step`` (it must be the current one; ValueError otherwise): read a
        page, or answer a questionnaire (ValueError naming the question in plain words)."""
        with self.store.lock:
            if step != self.record.step:
                raise ValueError("this page was already answered; the study has moved on")
            now = self.step
            if now.kind in ("consent", "play", "complete"):
                raise ValueError("this step cannot be passed this way")
            if now.kind == "questions":
                block = next(p.block for p in self.plan if p.block_position == now.item)
                given = answers or {}
                unknown = set(given) - {q.id for q in block.questions}
                if unknown:
                    raise ValueError(f"no such question: {', '.join(sorted(unknown))}")
                self.record.answers[block.name] = {q.id: q.check(given.get(q.id))
                                                   for q in block.questions}
            self.record.step += 1
            self.settle()

    # ------------------------------------------------------------- TrialHooks
    def started(self, plan: TrialPlan) -> None:
        """Persist the trial as played before its first frame (OSError if it cannot be)."""
        with self.store.lock:
            if plan.index in self.record.played:
                raise RuntimeError(f"trial {plan.index + 1} was played already")
            self.record.trials.append(TrialEntry(index=plan.index, seed=plan.seed,
                                                 block=plan.block.name,
                                                 started_unix=time.time()))
            self.store.save(self.record)

    def ended(self, plan: TrialPlan, outcome: dict[str, Any], again: bool) -> None:
        """Persist how the trial ended."""
        with self.store.lock:
            entry = next(t for t in reversed(self.record.trials) if t.index == plan.index)
            entry.ended = outcome.get("ended")
            entry.again = again
            self.store.save(self.record)
