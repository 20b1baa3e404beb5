"""One live trial as the server plays it: its world and drivers, and its recording.

``LiveTrial`` wraps a ``herding.rollout.TrialRunner`` with what only a live trial has: the
people's input events (drained from their ``HumanController`` before each tick and recorded
with the frame that applied them), the recording written while the trial runs, and its end
line (the runner's outcome plus the tick timing). The session (``server.session``) decides
when it starts and ends; the clock (``server.clock``) when each tick runs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from herding.drivers import Controller
from herding.record import RecordingError, RecordingWriter
from herding.rollout import TrialRunner
from herding.world import WorldState
from policies.human import HumanController
from server.ids import short_id
from server.protocol import TrialPlan
from server.store import recover_partial

__all__ = ["FLUSH_EVERY", "SHUTDOWN", "Abort", "LiveTrial", "recording_path", "trial_drivers"]

log = logging.getLogger("herding.server")

FLUSH_EVERY = 5
"""A live recording is flushed to its file every this many frames (0.1 s): a crash loses at
most that much."""


@dataclass(frozen=True)
class Abort:
    """Why a live trial was stopped before its end: what the code acts on (``kind``, ``seat``)
    apart from what people read (``text``, the recording's ``abort_reason``)."""

    kind: Literal["lost", "shutdown", "error"]
    """"lost": a person's page stayed away longer than the grace period (``seat``: whose);
    "shutdown": the server stopped, or closed the session; "error": the server failed (the
    trial's tick, or its recording)."""
    text: str
    """The sentence for the recording, the logs and the experimenter."""
    seat: int | None = None
    """The seat whose page was lost ("lost")."""


SHUTDOWN = Abort("shutdown", "the server shut down")
"""A trial stopped because the server stopped or closed its session."""


def trial_drivers(plan: TrialPlan, people: list[tuple[HumanController, str | None]],
                  partner: Callable[[str], Controller],
                  ) -> tuple[list[Controller], list[dict[str, Any]]]:
    """Both herders' drivers and their descriptions for the recording.

    people: each seat's (input controller, participant id). The participant (person 0) drives
    herder ``block.herder``; the other herder is the agent ``partner(name)``, or person 1 in a
    human–human block.
    """
    block = plan.block
    drivers: list[Controller] = []
    described: list[dict[str, Any]] = []
    for h in range(2):
        person = 0 if h == block.herder else 1 if block.partner == "human" else None
        if person is not None:
            human, participant = people[person]
            drivers.append(human)
            described.append({"name": "human", "participant": participant, "person": person})
        else:
            agent = partner(block.partner)
            drivers.append(agent)
            describe = getattr(agent, "describe", None)
            described.append(describe() if describe else {"name": block.partner})
    return drivers, described


def recording_path(folder: Path, session_id: str, plan: TrialPlan) -> Path:
    """Where the trial's recording goes: DATE-TIME-SESSION-tNNN-BLOCK-PARTNER.jsonl.gz."""
    partner = Path(plan.block.partner).stem.replace(".", "-")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return folder / (f"{stamp}-{short_id(session_id)}-t{plan.index + 1:03d}-{plan.block.name}-"
                     f"{partner}.jsonl.gz")


class LiveTrial:
    """A trial's runner, the humans among its drivers, and its recording.

    plan: where it sits in the protocol; runner: its world and drivers (reset, at frame 0);
    drivers: each herder's description for the recording; path: the recording's final name;
    meta: the recording's metadata.
    """

    def __init__(self, plan: TrialPlan, runner: TrialRunner, drivers: list[dict[str, Any]],
                 path: Path, meta: dict[str, Any]) -> None:
        self.plan = plan
        self.runner = runner
        self.drivers = drivers
        self.path = path
        self.meta = meta
        self.humans = [(h, c) for h, c in enumerate(runner.controllers)
                       if isinstance(c, HumanController)]
        """(herder, its person's controller) for each herder a person drives."""
        self.writer: RecordingWriter | None = None
        self.write_error: OSError | None = None
        """Why the recording could not be written (e.g. the disk filled), once it could not."""
        self._rtts: list[tuple[int, float]] = []
        """Round trips (person, ms) measured since the last tick, to record with its frame."""
        self._rtt_lock = threading.Lock()
        self._events: list[tuple[int, Any]] = []
        """The inputs (herder, event) the coming step applies (``take_inputs``)."""
        self._unwritten: tuple[int, list[tuple[int, Any]], WorldState, np.ndarray] | None = None
        """The last tick (k, the inputs it applied by herder, the world, the commands), until
        ``write_frame`` records it."""

    def note_rtt(self, person: int, ms: float) -> None:
        """A round trip of ``person``'s page, ms (from the network's thread): recorded by
        the next tick."""
        with self._rtt_lock:
            self._rtts.append((person, ms))

    def _write_rtts(self, k: int) -> None:
        """Record the round trips noted since the last time, with frame ``k``."""
        assert self.writer is not None
        with self._rtt_lock:
            rtts, self._rtts = self._rtts, []
        for person, ms in rtts:
            self.writer.add_rtt(k, person, ms)

    @property
    def world(self) -> WorldState:
        """The world now (batch of one)."""
        return self.runner.state

    def start(self) -> Path:
        """Open the recording: frame 0 and each person's held input. Inputs from before the
        start only set the held state. Returns the partial file being written."""
        world = self.runner.state
        self.writer = RecordingWriter(self.path, self.runner.config, self.plan.seed,
                                      self.drivers, self.meta, flush_every=FLUSH_EVERY)
        self.writer.append(0.0, world.herder_pos[0], world.target_pos[0], world.herder_vel[0],
                           world.target_vel[0], np.zeros((2, 2)), (0.0, 0.0))
        for h, human in self.humans:
            human.drain()
            self.writer.add_input(human.input.snapshot().to_record(0, h))
        return self.writer.partial_path

    def tick(self, k: int) -> WorldState:
        """Tick k: apply the inputs that arrived, step the world (to frame k + 1). Its
        recording is ``write_frame``'s, next. The same as ``take_inputs(k)``, the runner's
        tick and ``stepped(k, ...)``, which a worker clock calls with many trials' runners
        stepped between (``server.clock.Steps``)."""
        self.take_inputs(k)
        return self.stepped(k, *self.runner.tick())

    def take_inputs(self, k: int) -> None:
        """Before tick k's step: apply the inputs that arrived since the last tick."""
        self._events = [(h, e) for h, human in self.humans for e in human.drain()]

    def stepped(self, k: int, world: WorldState, cmd: np.ndarray) -> WorldState:
        """After tick k's step: the world it reached (frame k + 1) and the commands, kept
        for ``write_frame``. Returns the world."""
        self._unwritten = (k, self._events, world, cmd)
        self._events = []
        return world

    def write_frame(self, scheduled_s: float, actual_s: float, origin: float) -> None:
        """Record the last tick: the inputs it applied, the round trips noted since the one
        before, and frame k + 1. scheduled_s, actual_s: the tick's times on the trial's clock,
        s; origin: that clock's zero on ``time.perf_counter``, s."""
        assert self.writer is not None and self._unwritten is not None
        k, events, world, cmd = self._unwritten
        self._unwritten = None
        try:
            for h, event in events:
                self.writer.add_input(event.to_record(k, h, origin))
            self._write_rtts(k)
            self.writer.append((k + 1) * self.runner.config.dt, world.herder_pos[0],
                               world.target_pos[0], world.herder_vel[0], world.target_vel[0],
                               cmd[0], (scheduled_s, actual_s))
        except OSError as err:  # the trial cannot go on unrecorded: it ends here
            self.write_error = err
            raise

    def finish(self, abort_reason: str | None, timing: dict[str, Any]) -> tuple[dict[str, Any],
                                                                              str | None]:
        """Close the recording with its end line: the runner's outcome (``abort_reason``: why
        it stopped early, if it did) and the tick ``timing``. Returns (the outcome, an error).

        When the recording cannot be written or closed (e.g. the disk filled), the outcome is
        still returned, with an error that says so: the frames flushed so far are published
        at once as an incomplete recording whose end line says why and holds the outcome
        (``live_outcome``), or, if even that fails, left as the partial file for the next
        start's recovery (``server.store.recover_partials``)."""
        assert self.writer is not None
        outcome = {**self.runner.outcome(abort_reason).to_dict(), **timing}
        if self.write_error is None:
            try:  # the round trips timed since the last tick go with the last frame
                self._write_rtts(self.writer.frames - 1)
                self.writer.close(outcome)
                return outcome, None
            except OSError as err:
                self.write_error = err
        err = self.write_error
        log.error("trial %d: the recording could not be written: %s", self.plan.index + 1, err)
        self.writer.abandon()
        reason = f"the recording could not be written: {err.strerror or err}"
        live = {**{k: outcome.get(k) for k in ("success", "completion_time_s", "ended",
                                               "abort_reason")}, "frames": self.writer.frames}
        try:
            path, what = recover_partial(self.writer.partial_path,
                                         {"abort_reason": reason, "live_outcome": live})
            log.warning("%s: %s", path, what)
        except (RecordingError, OSError) as again:
            log.error("%s stays for the next start's recovery: %s", self.writer.partial_path,
                      again)
        return outcome, (f"{reason}. The trial counts as played; its frames so far are kept. "
                         "Tell the experimenter.")
