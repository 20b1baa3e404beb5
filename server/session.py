"""One co-play session: its people, its run through the protocol, and its state machine.

A session belongs to one participant (and, for human–human blocks, a second person who joined
by the session's code, or, for a study's pair, the participant it was paired with:
``server.pairs``). It walks through the participant's trial plan in the states of
``server.states`` (waiting, ready, countdown, queued, running, feedback, done), each change
checked against that module's table of transitions.

The session's own thread plays the trials (``server.trial.LiveTrial``) on the real-time clock
(``server.clock.TrialClock``): within each tick the human inputs that arrived since the last
tick are applied and recorded, both controllers give their command (an agent decides inside the
tick at its own rate), the world steps (``herding.rollout.TrialRunner``), the frame is
recorded, and every tab of the session gets the new positions (one viser atomic batch, flushed).

Nothing a person does with their tabs breaks a trial: a newer tab on a seat takes over (the
older one is told and closed), and a page that goes away mid-trial (a reload, a network blip)
has ``SessionSettings.grace_s`` (``herding serve --grace``) to come back before the trial is
stopped. A stopped trial is then played again or skipped, as the protocol says
(``interrupted``), and the people are told which. Every trial's outcome is shown, the last
one's too, before the session is done.

A run of a protocol started with ``POST /api/sessions`` (not a study's visit) keeps which of
its trials were played in ``RECORDINGS/PARTICIPANT/run-PROTOCOL.json`` (``ProtocolRun``, the
session's ``TrialHooks``), as a visit does in its record: each trial counts as played from
before its first frame, so a run started again after a restart goes on at its first trial
never started, and no seed is played twice.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from typing import Protocol as Interface

import numpy as np
from pydantic import BaseModel, Field

from herding.config import TaskConfig
from herding.drivers import Controller
from herding.errors import InputError
from herding.files import atomic_write
from herding.inputs import ReleaseEvent
from herding.measures import inside, inside_xy
from herding.rollout import TrialRunner
from herding.world import WorldState, reset
from policies.netmath import describe_platform
from server.clock import Steps, TrialClock, WorkerClock
from server.joining import new_code
from server.protocol import Protocol, TrialPlan
from server.serve_config import DEFAULTS
from server.stage import Stage
from server.states import PLAYING, TRANSITIONS, SessionState
from server.store import check_writable, locked
from server.trial import SHUTDOWN, Abort, LiveTrial, recording_path, trial_drivers
from server.visit import TrialEntry

__all__ = ["ProtocolRun", "RunRecord", "Session", "SessionSettings", "TrialHooks",
           "lost_notice"]

log = logging.getLogger("herding.server")

S = SessionState

_STATUS_EVERY = 5
"""Send the heads-up display's status every this many ticks (10 Hz at 50 Hz)."""


class TrialHooks(Interface):
    """What a study's visit (``server.visit``), or a protocol's run (``ProtocolRun``), hears
    of its trials, to keep its position."""

    def started(self, plan: TrialPlan) -> None:
        """The trial is about to record its first frame (its seed counts as played)."""

    def ended(self, plan: TrialPlan, outcome: dict[str, Any], again: bool,
              abort: Abort | None) -> None:
        """The trial ended (``again``: it was stopped and will be played again; ``abort``:
        why it was stopped, if it was)."""


@dataclass
class SessionSettings:
    """What every session of a server shares (``server.coplay.CoPlay`` builds it from the
    server's options; the defaults are ``herding serve``'s, ``server.serve_config``, but for
    ``max_trials``)."""

    recordings: Path
    """Folder the recordings are written to (one sub-folder per participant)."""
    make_partner: Callable[[str], Controller]
    """Builds an agent partner by name (``policies.registry.make``)."""
    countdown_s: float = DEFAULTS.countdown_s
    """Seconds the start layout is shown before a trial runs."""
    max_trials: int = 0
    """Trials that may run at once on this server (0, the default of a session made alone:
    no limit; a server's is ``ServeConfig.max_trials``). A participant beyond it waits, told
    so, until a trial ends (docs/operations.md's load table shows what one process keeps up
    with)."""
    grace_s: float = DEFAULTS.grace_s
    """How long a page that went away mid-trial has to come back, s (a reload takes 1 to
    3 s)."""
    worker: str = ""
    """The name of the worker this server is (it leads the session ids), "" alone."""
    clock: WorkerClock | None = None
    """The clock that ticks every trial of the process together (``herding serve --clock
    worker``), or None: each trial ticks on its session's thread (the default)."""
    slots: threading.BoundedSemaphore | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if self.max_trials < 0:
            raise InputError(f"max_trials must be >= 0, got {self.max_trials}")
        if self.max_trials:
            self.slots = threading.BoundedSemaphore(self.max_trials)


class Session(Stage):
    """A participant's run through a protocol, with its loop thread."""

    def __init__(self, protocol: Protocol, participant: str, participant_number: int,
                 settings: SessionSettings, plan: list[TrialPlan] | None = None,
                 hooks: TrialHooks | None = None, after: str = "/end",
                 second: str | None = None, notice: str | None = None) -> None:
        """plan: the trials to play (default: the participant's whole run of the protocol);
        hooks: told of each trial's start and end; after: where the pages go once every
        trial is played (a path on this server); second: the second person, known from the
        start (a study's pair: no join code); notice: what the pages say first (a trial a
        crash cut off: ``lost_notice``)."""
        super().__init__(settings.worker)
        self.code = new_code()
        """The code by which a second person joins (human–human blocks), once
        (``server.joining``)."""
        self.protocol = protocol
        self.participant_number = participant_number
        self.settings = settings
        self.plan = plan if plan is not None else protocol.plan(participant_number)
        if not self.plan:
            raise InputError("a session needs at least one trial to play")
        self.hooks = hooks
        self.after = after
        self.played: TrialPlan | None = None
        """The trial whose outcome is shown (the last one played)."""
        self.seats[0].participant = participant
        self.seats[1].participant = second
        self.by_code = second is None
        """Whether a second person joins by the code (not a study's pair)."""
        self.two_people = any(p.block.partner == "human" for p in self.plan)
        self.state = S.WAITING
        self.trial_index = 0
        self.created = time.time()
        self.last_outcome: dict[str, Any] | None = None
        self.last_activity = time.time()
        """When a person last connected or left, s since the epoch (for closing idle ones)."""
        self.notice: str | None = notice
        """A problem the participant must hear of (e.g. a trial that cannot be recorded)."""
        self._countdown_until = 0.0
        """When the countdown of the trial about to start ends, monotonic s."""
        self._world = reset(self.config, [self.plan[0].seed])
        self._partners: dict[str, Controller] = {}
        self._abort: Abort | None = None
        """Why the running trial is to stop before its end, once it is."""
        self._trial: LiveTrial | None = None
        """The trial running now, if one is (its round trips are recorded)."""
        self._away: dict[int, float] = {}
        """Seats whose page went away mid-trial: until when they may come back, monotonic s."""
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"session-{self.id[:6]}",
                                        daemon=True)
        """Started when the first person connects: a session nobody opens costs no thread."""

    def _go(self, state: SessionState) -> None:
        """Change state (under the lock); RuntimeError for a change ``TRANSITIONS`` lacks."""
        if state not in TRANSITIONS[self.state]:
            raise RuntimeError(f"session {self.id[:6]}: no transition {self.state} → {state}")
        if state == S.COUNTDOWN:  # its length from now (the trial's own counts from its set-up)
            self._countdown_until = time.monotonic() + self.settings.countdown_s
        self.state = state

    def _next_or_done(self, state: SessionState) -> None:
        """Go to ``state`` while trials are left, else to done."""
        self._go(state if self.trial_index < len(self.plan) else S.DONE)

    # ------------------------------------------------------------------ people
    @property
    def config(self) -> TaskConfig:
        """The task of the current trial (the last one's once the run is over)."""
        return self.plan[min(self.trial_index, len(self.plan) - 1)].block.config

    def connect(self, seat: int, send: Callable[[dict[str, Any]], None],
                participant: str | None = None) -> None:
        """A person's page connected to ``seat`` (the newest page of a seat takes it over:
        ``Stage.take_seat``); a page that comes back mid-trial within the grace period goes
        on with the running trial."""
        with self._lock:
            if not self._thread.is_alive() and not self._stop.is_set():
                self._thread.start()
            self.last_activity = time.time()
            s = self.seats[seat]
            s.send = send
            if participant:
                s.participant = participant
            self._away.pop(seat, None)
            if self.state != S.RUNNING:
                s.ready = False
            if self.state == S.WAITING and all(self.seats[i].send for i in self.people_seats()):
                self._next_or_done(S.READY)
        self._wake.set()
        self.broadcast_status()

    def disconnect(self, seat: int) -> None:
        """A person's page went away: their input is let go; a running trial goes on for
        ``settings.grace_s`` and is stopped if they do not come back by then."""
        with self._lock:
            self.last_activity = time.time()
            s = self.seats[seat]
            s.send = None
            s.ready = False
            s.human.push(ReleaseEvent(arrival_s=time.perf_counter()))
            if self.state == S.RUNNING:
                self._away[seat] = time.monotonic() + self.settings.grace_s
            elif self.state in (S.READY, S.QUEUED, S.COUNTDOWN):
                self._go(S.WAITING)  # a trial not yet started stays to be played
                self.notice = None
        self._wake.set()
        self.broadcast_status()

    def note_rtt(self, seat: int, ms: float) -> None:
        """A round trip of ``seat``'s page to the server, ms: recorded if a trial runs."""
        trial = self._trial
        if trial is not None:
            trial.note_rtt(seat, ms)

    def press_start(self, seat: int) -> None:
        """A person asked to go on (start the trial, or continue after feedback)."""
        with self._lock:
            if self.state == S.FEEDBACK:
                self.notice = None
                everyone = all(self.seats[i].send for i in self.people_seats())
                self._next_or_done(S.READY if everyone else S.WAITING)
                for s in self.seats:
                    s.ready = False
            if self.state == S.READY:
                self.seats[seat].ready = True
                if all(self.seats[i].ready for i in self.people_seats()):
                    try:  # refuse a trial that could not be saved, and say why
                        check_writable(self._folder())
                        self.notice = None
                        self._abort = None
                        self._go(S.COUNTDOWN)
                    except OSError as err:
                        log.error("session %s: trial refused: %s", self.id[:6], err)
                        self.notice = f"The trial cannot start: {err}. Tell the experimenter."
                        for s in self.seats:
                            s.ready = False
        self._wake.set()
        self.broadcast_status()

    # ------------------------------------------------------------------ status
    def status(self) -> dict[str, Any]:
        """The state the pages and the experimenter see."""
        with self._lock:
            plan = self.plan[self.trial_index] if self.trial_index < len(self.plan) else None
            shown = self.played if self.state in (S.FEEDBACK, S.DONE) else plan
            shown = shown or self.plan[-1]
            world = self._world
            out: dict[str, Any] = {
                "type": "status",
                "state": self.state.value,
                "trial": shown.index + 1,
                "of": shown.total,
                "block": plan.block.name if plan else None,
                "practice": shown.block.practice,
                "partner": plan.block.partner if plan else None,
                "last": plan is None,
                "after": self.after,
                "grace_s": self.settings.grace_s,
                "away": sorted(self._away),
                "waiting_for": [i for i in self.people_seats() if self.seats[i].send is None],
                "ready": [i for i in self.people_seats() if self.seats[i].ready],
                "code": self.code if self.two_people and self.by_code else None,
                "outcome": self.last_outcome,
                "notice": self.notice,
            }
            if plan is not None and world is not None and self.state in PLAYING:
                cfg = plan.block.config
                frame = int(world.frame[0])
                out["time_left_s"] = round(max(0.0, cfg.trial_length_s - frame * cfg.dt), 2)
                out["hold_s"] = round(int(world.hold[0]) * cfg.dt, 2)
                out["hold_goal_s"] = cfg.success_hold_s
                out["inside"] = sum(inside_xy(world.target_pos[0].tolist(), cfg))
                out["targets"] = cfg.n_targets
                out["frame"] = frame
            if self.state == S.COUNTDOWN:
                out["countdown_s"] = max(1, math.ceil(self._countdown_until - time.monotonic()))
        return out

    def describe(self) -> dict[str, Any]:
        """For the experimenter's list of live sessions."""
        st = self.status()
        return {
            "id": self.id,
            "code": self.code,
            "participants": [s.participant for s in self.seats if s.participant],
            "connected": [s.index for s in self.seats if s.send is not None],
            "protocol": self.protocol.name,
            "state": st["state"],
            "trial": st["trial"],
            "of": st["of"],
            "block": st["block"],
            "partner": st["partner"],
            "created": self.created,
            "tick": self.stats.summary(),
            "viser_bytes_out": self.bytes_out,
            "recordings": list(self.recordings),
            "idle_s": None if any(s.send for s in self.seats)
            else round(time.time() - self.last_activity, 1),
        }

    # ------------------------------------------------------------------ the loop
    def close(self) -> None:
        """Stop the loop (a running trial is aborted and kept); waits for the thread."""
        with self._lock:
            if self.state == S.RUNNING:
                self._abort = SHUTDOWN
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                go = self.state == S.COUNTDOWN
                if go:
                    plan = self.plan[self.trial_index]
            if not go:
                for seat in self.seats:  # input between trials only sets the held state
                    seat.human.drain()
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            try:
                self._run_trial(plan)
            except Exception as err:  # it could not start (a partner, the disk): try again
                log.exception("session %s: trial %d could not start", self.id[:6],
                              plan.index + 1)
                with self._lock:
                    if self.state in (S.COUNTDOWN, S.QUEUED, S.RUNNING):
                        self._go(S.READY)
                    self.notice = f"The trial could not start: {err}. Tell the experimenter."
                    for s in self.seats:
                        s.ready = False
                self.broadcast_status()

    def _gone(self) -> bool:
        """Whether a person's page has been away longer than the grace period (the trial is
        stopped: ``_abort`` says why)."""
        now = time.monotonic()
        for seat, until in list(self._away.items()):
            if now > until:
                who = self.seats[seat].participant
                self._abort = Abort("lost", f"lost the connection to seat {seat} ({who}) for "
                                    f"more than {self.settings.grace_s:g} s", seat)
                return True
        return False

    def _partner(self, name: str) -> Controller:
        """The agent partner ``name``, loaded once per session."""
        if name not in self._partners:
            self._partners[name] = self.settings.make_partner(name)
        return self._partners[name]

    def marked_herders(self, seat: int | None) -> tuple[int, ...]:
        """The herder person ``seat`` drives in the current block; for a viewer (None), every
        herder a person drives."""
        block = self.plan[min(self.trial_index, len(self.plan) - 1)].block
        own = block.herder
        if seat is None:
            return (own, 1 - own) if block.partner == "human" else (own,)
        return (own,) if seat == 0 else (1 - own,)

    def predicted(self, seat: int | None) -> bool:
        """Whether the page of ``seat`` draws its own herder ahead of the frames (the current
        block's ``predict``); never for a viewer."""
        block = self.plan[min(self.trial_index, len(self.plan) - 1)].block
        return seat is not None and block.predict

    def _folder(self) -> Path:
        """The participant's recordings folder."""
        return self.settings.recordings / (self.seats[0].participant or "anonymous")

    def _run_trial(self, plan: TrialPlan) -> None:
        """Set up the trial's world, drivers and recording metadata; wait for a place; play."""
        people = [(s.human, s.participant) for s in self.seats]
        drivers, described = trial_drivers(plan, people, self._partner)
        runner = TrialRunner(plan.block.config, drivers, seeds=[plan.seed])
        folder = self._folder()
        folder.mkdir(parents=True, exist_ok=True)
        meta = {
            "source": "herding serve",
            "session": self.id,
            "participant": self.seats[0].participant,
            "participants": [d["participant"] for d in described if d["name"] == "human"],
            "participant_number": self.participant_number,
            "protocol": self.protocol.name,
            "protocol_source": self.protocol.source,
            "position": plan.describe(),
            "partner": plan.block.partner,
            "predict": plan.block.predict,
            "created_unix": time.time(),
            "platform": describe_platform(),
        }
        trial = LiveTrial(plan, runner, described, recording_path(folder, self.id, plan), meta)
        if not self._take_slot():
            return
        try:
            self._play_trial(trial)
        finally:
            if self.settings.slots is not None:
                self.settings.slots.release()

    def _take_slot(self) -> bool:
        """Wait (state "queued") for a place among the server's running trials; False if
        the participant left or the server stops meanwhile."""
        slots = self.settings.slots
        if slots is None or slots.acquire(blocking=False):
            return True
        with self._lock:
            self._go(S.QUEUED)
            self.notice = (f"Waiting for a free place: this server runs "
                           f"{self.settings.max_trials} trials at once.")
        self.broadcast_status()
        while not self._stop.is_set():
            if slots.acquire(timeout=0.2):
                with self._lock:
                    if self.state == S.QUEUED:
                        self._go(S.COUNTDOWN)
                        self.notice = None
                        return True
                slots.release()
                return False
            if self.state != S.QUEUED:
                with self._lock:
                    self.notice = None
                return False
        return False

    def _play_trial(self, trial: LiveTrial) -> None:
        """The countdown, the ticks, and the recording's end."""
        plan = trial.plan
        with self._lock:
            self._world = trial.world
        self._redraw()
        self.broadcast_status()
        deadline = self._countdown_until = time.monotonic() + self.settings.countdown_s
        shown = math.ceil(self.settings.countdown_s)
        while time.monotonic() < deadline and self.state == S.COUNTDOWN:
            if self._stop.is_set():
                return
            left = math.ceil(deadline - time.monotonic())
            if left < shown:  # the pages show the seconds left
                shown = left
                self.broadcast_status()
            time.sleep(0.01)

        with self._lock:  # from here on, every input is an event of the recording
            missing = [i for i in self.people_seats() if self.seats[i].send is None]
            if self.state != S.COUNTDOWN or missing or self._stop.is_set():
                if self.state == S.COUNTDOWN:  # someone left at the last moment
                    self._go(S.WAITING)
                return  # nothing was recorded; the same trial is played next
            if self.hooks is not None:  # its seed counts as played before a frame exists
                self.hooks.started(plan)
            self.writing = trial.start()
            self._trial = trial
            self._abort = None
            self._go(S.RUNNING)
        self.broadcast_status()
        tag = f"session {self.id[:6]} trial {plan.index + 1}"
        clock = TrialClock(plan.block.config.dt, self.stats, tag)

        def after(k: int, scheduled_s: float, actual_s: float, world: WorldState,
                  cmd: np.ndarray) -> Callable[[], None]:
            trial.stepped(k, world, cmd)

            def later() -> None:  # after the other trials' ticks of this moment
                trial.write_frame(scheduled_s, actual_s, clock.origin)
                with self._lock:
                    self._world = world
                self._show(world)
                if (k + 1) % _STATUS_EVERY == 0:
                    self.broadcast_status()
            return later

        def go_on() -> bool:
            return (not trial.runner.done and self._abort is None and not self._stop.is_set()
                    and not self._gone())

        tick = Steps(trial.runner, trial.take_inputs, after)

        failed = False
        try:
            if self.settings.clock is None:
                clock.run(tick, go_on)
            else:
                self.settings.clock.play(clock, tick, go_on)
        except Exception as err:  # keep every frame so far; the trial ends as aborted
            log.exception("%s failed", tag)
            failed = True
            self._abort = Abort("error", f"server error: {type(err).__name__}: {err}")
        if self._abort is None and not trial.runner.done:  # stopped between ticks
            self._abort = SHUTDOWN
        self._trial = None
        outcome, error = trial.finish(self._abort and self._abort.text, clock.summary())
        if error is not None:
            failed = True
            self._abort = Abort("error", error)
        self.writing = None
        with self._lock:
            self.recordings.append(str(trial.path))
            self.last_outcome = {k: outcome[k] for k in ("success", "completion_time_s", "ended")}
            cfg = plan.block.config  # how close it got: the targets inside at the end
            self.last_outcome["inside"] = int(inside(self._world.target_pos[0], cfg).sum()) \
                if self._world is not None else None
            self.last_outcome["targets"] = cfg.n_targets
            self.played = plan
            lost = self._abort is not None and self._abort.kind == "lost"
            again = lost and self.protocol.visit.interrupted == "repeat"
            self._away.clear()
            if failed and self._abort is not None:
                self.last_outcome["error"] = self._abort.text
            elif lost:
                self.notice = (f"The connection was lost for more than "
                               f"{self.settings.grace_s:g} s, so trial {plan.index + 1} "
                               + ("was stopped; it will be played again from the start."
                                  if again else "was stopped; the study goes on with the next "
                                  "trial." if plan is not self.plan[-1] else
                                  "(the last one) was stopped."))
            if not again:
                self.trial_index += 1
            self._go(S.FEEDBACK)
            for s in self.seats:
                s.ready = False
        if self.hooks is not None:
            self.hooks.ended(plan, outcome, again, self._abort)
        log.info("session %s: trial %d of %d %s (%s)", self.id[:6], plan.index + 1,
                 plan.total, outcome["ended"], trial.path.name)  # of the whole run
        self.broadcast_status()


def lost_notice(entries: list[TrialEntry], plan: list[TrialPlan]) -> str | None:
    """What a new session tells the participant whose last trial started (``entries``, as
    the run's or the visit's record has them) and never ended: the server stopped (a crash,
    a kill) while it ran. It counts as played; ``plan`` is what the new session plays."""
    if not entries or entries[-1].ended is not None or not plan:
        return None
    lost = entries[-1].index + 1
    return (f"The server stopped while you played trial {lost}, so trial {lost} was lost: "
            f"it is not played again. You go on with trial {plan[0].index + 1}.")


class RunRecord(BaseModel):
    """``RECORDINGS/PARTICIPANT/run-PROTOCOL.json``: the trials of one participant's run of a
    protocol started with ``POST /api/sessions``."""

    protocol: str
    participant: str
    trials: list[TrialEntry] = Field(default_factory=list)
    """The trials of the run that started, in order (one stopped and played again is listed
    each time it started)."""
    earlier: list[TrialEntry] = Field(default_factory=list)
    """The trials of the runs before the run was last started afresh (``restart``)."""
    restarted_unix: list[float] = Field(default_factory=list)
    """When the run was started afresh, s since the epoch."""

    @property
    def played(self) -> set[int]:
        """Plan indices that count as played (started, and not to be played again)."""
        return {t.index for t in self.trials if not t.again}


class ProtocolRun:
    """One participant's run of a protocol, kept on disk: the ``TrialHooks`` of its session.

    Its record (``RunRecord``) is read and rewritten, atomically, holding its lock
    (``server.store.locked``: no two writers, on two workers too, lose each other's trials)
    at each trial's start, before the first frame, and at its end; a trial that started
    counts as played (unless it is to be played again). A session of the run plays the
    trials that were still to play when it was made (``to_play``)."""

    def __init__(self, recordings: Path, protocol: Protocol, participant: str, number: int,
                 restart: bool = False) -> None:
        """number: the participant's number in the protocol (their plan); restart: start
        the run afresh (its earlier trials move to the record's ``earlier`` when the first
        trial of the new run starts)."""
        self.path = recordings / participant / f"run-{protocol.name}.json"
        self.protocol = protocol
        self.participant = participant
        self.plan = protocol.plan(number)
        self.fresh = restart
        """Whether the record's trials are still to be moved to ``earlier``."""

    def load(self) -> RunRecord:
        """The run's record (empty if it never started a trial, or there is no folder it could
        be in; OSError if unreadable)."""
        try:
            return RunRecord.model_validate_json(self.path.read_text(encoding="utf-8"))
        except (FileNotFoundError, NotADirectoryError):  # a trial would be refused: no folder
            return RunRecord(protocol=self.protocol.name, participant=self.participant)
        except ValueError as err:  # pydantic's ValidationError is one
            raise OSError(f"{self.path}: unreadable run record: {err}") from None

    def to_play(self) -> list[TrialPlan]:
        """The trials of the participant's plan a new session of the run plays, in order:
        those still to play; all of them for a run whose every trial was played, which then
        starts afresh, as one asked to (``restart``) does. OSError if the record is
        unreadable."""
        if not self.fresh:
            played = self.load().played
            left = [p for p in self.plan if p.index not in played]
            if left:
                return left
            self.fresh = True
        return list(self.plan)

    def started(self, plan: TrialPlan) -> None:
        """Persist the trial as played before its first frame (OSError if it cannot be)."""
        with locked(self.path):
            record = self.load()
            if self.fresh:
                record.earlier += record.trials
                record.trials = []
                record.restarted_unix.append(time.time())
            record.trials.append(TrialEntry(index=plan.index, seed=plan.seed,
                                            block=plan.block.name, started_unix=time.time()))
            atomic_write(self.path, record.model_dump_json(indent=1))
            self.fresh = False

    def ended(self, plan: TrialPlan, outcome: dict[str, Any], again: bool,
              abort: Abort | None = None) -> None:
        """Persist how the trial ended; a record that cannot be written is logged (the
        trial then stays played, even one to be played again)."""
        try:
            with locked(self.path):
                record = self.load()
                entry = next((t for t in reversed(record.trials) if t.index == plan.index),
                             None)
                if entry is None:  # another session of the run started it afresh meanwhile
                    return
                entry.ended = outcome.get("ended")
                entry.again = again
                atomic_write(self.path, record.model_dump_json(indent=1))
        except OSError as err:
            log.error("%s: trial %d's end not recorded: %s", self.path, plan.index + 1, err)
