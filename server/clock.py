"""The real-time clock of the live trials: one tick every ``dt`` on ``time.perf_counter``.

A trial's tick k is scheduled at t0 + k·dt (``TrialClock``). A late tick runs as soon as it
can and the next ones follow at once until the trial is back on schedule, so no frame is ever
dropped and the clock never drifts; a tick more than ``MAX_BEHIND_S`` late moves the schedule
on (by whole periods) instead of catching up. The last ``SPIN_S`` before a deadline are waited
out by polling the clock.

What ticks the trials (``CLOCKS``): by default (``herding serve --clock worker``) one
``WorkerClock`` per server process, a thread that waits once per period and then steps every
live trial that is due as one batch (``herding.rollout.tick_together``), all of them on one
grid; or (``--clock trial``) each trial's own loop on its session's thread,
``TrialClock.run``. Measured side by side (``benchmarks/load.py --clock trial worker``,
docs/operations.md): with 8 sessions on 2 workers the worker clock's p99 lateness is 5.2 ms
against 20 ms, at 14 % less CPU per session-tick; from 16 sessions on, this 2-core machine
falls behind with either.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from herding.rollout import TrialRunner, tick_together
from herding.world import WorldState
from server.loopcalls import held

__all__ = ["CLOCKS", "CLOCK_THREAD", "MAX_BEHIND_S", "SPIN_S", "Steps", "Tick", "TickStats",
           "TrialClock", "WorkerClock", "sleep_until"]

log = logging.getLogger("herding.server")

CLOCKS = ("worker", "trial")
"""What may tick a server's live trials: one ``WorkerClock`` for every trial of the process (the
default), or a ``TrialClock.run`` loop per trial on its session's thread (``herding serve
--clock``)."""
SPIN_S = 0.002
"""The last stretch before a tick's deadline is waited out by polling the clock, s. On these
virtual machines ``time.sleep`` alone wakes up to 3 ms late (p99 3.2 ms for 20 ms sleeps, a
halted virtual CPU is slow to wake); polling the last 2 ms brings the p99 to 0.01 ms, at the
cost of 2 ms of one core per 20 ms tick (measured by ``benchmarks/coplay.py``)."""
MAX_BEHIND_S = 0.2
"""A tick this late, s, does not start a catch-up: the trial's schedule moves on from now
(no frame is dropped; the trial runs that much longer in real time, and its recording says
how much in ``schedule_lost_s``). Catching up a long backlog on an overloaded server only
makes every session later."""
CLOCK_THREAD = "herding-clock"
"""The operating system's name of a ``WorkerClock``'s thread (``top -H``, /proc/PID/task/TID/comm:
``benchmarks/load.py`` tells the ticks' CPU from the network's by it)."""
_running = 0
_running_lock = threading.Lock()


def _spin_s() -> float:
    """How long a running trial polls the clock before its deadline now, s: ``SPIN_S`` while
    it is the only one. With several, polling holds the interpreter lock that the others need
    (measured: 4 sessions' p99 lateness 7.7 ms with polling, 3.0 ms without), and the other
    sessions keep the processor from idling anyway."""
    return SPIN_S if _running <= 1 else 0.0


def _count_running(change: int) -> None:
    global _running
    with _running_lock:
        _running += change


def sleep_until(deadline: float, spin_s: float = SPIN_S) -> None:
    """Wait until ``time.perf_counter()`` reaches ``deadline``: sleep, then poll the clock for
    the last ``spin_s`` seconds."""
    remaining = deadline - time.perf_counter()
    if remaining > spin_s:
        time.sleep(remaining - spin_s)
    while time.perf_counter() < deadline:
        pass


class TickStats:
    """Lateness of the recent ticks (actual − scheduled start), for the experimenter view."""

    def __init__(self, keep: int = 1000) -> None:
        self.recent: deque[float] = deque(maxlen=keep)
        self.ticks = 0
        self.behind = 0
        """Ticks that started more than one period late (caught up, never dropped)."""

    def add(self, lateness_s: float, dt: float) -> None:
        """One tick that started ``lateness_s`` late, of period ``dt``, s."""
        self.recent.append(lateness_s)
        self.ticks += 1
        if lateness_s > dt:
            self.behind += 1

    def summary(self) -> dict[str, Any]:
        """Ticks run, ticks behind, and the recent lateness p50 / p99 / max in ms."""
        lat = np.array(self.recent) * 1e3
        out: dict[str, Any] = {"ticks": self.ticks, "behind": self.behind}
        for name, q in (("p50_ms", 50), ("p99_ms", 99), ("max_ms", 100)):
            out[name] = round(float(np.percentile(lat, q)), 3) if lat.size else None
        return out


Tick = Callable[[int, float, float], "Callable[[], None] | None"]
"""A trial's tick: ``tick(k, scheduled_s, actual_s)`` (times s on the trial's clock) steps the
trial and returns its work that can wait for the other trials' ticks of the same moment (the
frame's recording, the scene update, the status), or None."""


@dataclass(frozen=True)
class Steps:
    """A tick in three parts, so that a ``WorkerClock`` steps many trials' runners as one
    batch (``herding.rollout.tick_together``): ``before(k)`` (what comes before the step:
    the inputs that arrived), the runner's tick, then ``after(k, scheduled_s, actual_s,
    world, commands)``, which returns the tick's later work. Called, it is an ordinary
    ``Tick`` (the three parts in turn)."""

    runner: TrialRunner
    before: Callable[[int], None]
    after: Callable[[int, float, float, WorldState, np.ndarray], Callable[[], None] | None]

    def __call__(self, k: int, scheduled_s: float, actual_s: float) -> Callable[[], None] | None:
        """The whole tick, alone."""
        self.before(k)
        world, cmd = self.runner.tick()
        return self.after(k, scheduled_s, actual_s, world, cmd)


class TrialClock:
    """One trial's schedule: tick k is due at t0 + k·dt, with the lateness of every tick run
    so far (also when a tick raises), for ``summary``.

    ``origin`` is the trial clock's zero, s on ``time.perf_counter``. ``run`` ticks the trial
    on the calling thread (a clock of its own); a ``WorkerClock`` ticks it with every other
    trial of the process instead.
    """

    def __init__(self, dt: float, stats: TickStats, tag: str) -> None:
        """dt: the period, s; stats: the session's tick statistics; tag: names it in logs."""
        self.dt = dt
        self.stats = stats
        self.tag = tag
        self.origin = time.perf_counter()
        self.lateness: list[float] = []
        """Each tick's lateness so far, s (one per tick run)."""
        self.lost_s = 0.0
        self._t0 = self.origin

    @property
    def ticks(self) -> int:
        """Ticks run so far (the next one is tick ``ticks``)."""
        return len(self.lateness)

    def align(self, epoch: float, now: float) -> None:
        """Start at the first point of the grid epoch + j·dt (s on ``time.perf_counter``)
        at or after ``now``; before the first tick."""
        self.origin = self._t0 = epoch + math.ceil((now - epoch) / self.dt) * self.dt

    def due(self) -> float:
        """When the next tick is scheduled, s on ``time.perf_counter``."""
        return self._t0 + self.ticks * self.dt

    def tick_now(self, tick: Tick) -> Callable[[], None] | None:
        """Run the next tick now (its time has come): ``tick(k, scheduled_s, actual_s)``.
        A tick more than ``MAX_BEHIND_S`` late moves the schedule on by whole periods
        (``lost_s``) rather than start a catch-up. Returns what ``tick`` returns; its
        exceptions propagate (the tick counts as run)."""
        return tick(*self.begin())

    def begin(self) -> tuple[int, float, float]:
        """Count the next tick as starting now: its lateness, and the schedule moved on if
        it is more than ``MAX_BEHIND_S`` late. Returns (k, scheduled_s, actual_s), the times
        on the trial's clock, s."""
        scheduled = self.due()
        actual = time.perf_counter()
        late = actual - scheduled
        if late > MAX_BEHIND_S:  # give up the backlog, not frames
            shift = math.floor(late / self.dt) * self.dt
            self.lost_s += shift
            self._t0 += shift
            log.warning("%s: %.0f ms behind; the trial's clock moves on from now",
                        self.tag, late * 1e3)
        k = self.ticks
        self.lateness.append(late)
        self.stats.add(late, self.dt)
        return k, scheduled - self.origin, actual - self.origin

    def run(self, tick: Tick, go_on: Callable[[], bool]) -> None:
        """Tick k = 0, 1, ... at its scheduled time while ``go_on()`` holds, on the calling
        thread (each tick's later work at once). Exceptions from ``tick`` propagate."""
        _count_running(+1)
        try:
            while go_on():
                sleep_until(self.due(), _spin_s())
                later = self.tick_now(tick)
                if later is not None:
                    later()
        finally:
            _count_running(-1)

    def summary(self) -> dict[str, Any]:
        """The recording's timing fields: tick_lateness_ms (p50, p99, max), ticks_behind
        (ticks more than one period late), schedule_lost_s and fell_behind."""
        lat = np.array(self.lateness) * 1e3 if self.lateness else np.zeros(1)
        behind = int(np.sum(lat > self.dt * 1e3))
        out = {"tick_lateness_ms": {"p50": float(np.percentile(lat, 50)),
                                    "p99": float(np.percentile(lat, 99)),
                                    "max": float(lat.max())},
               "ticks_behind": behind,
               "schedule_lost_s": self.lost_s,
               "fell_behind": behind > 0 or self.lost_s > 0}
        if out["fell_behind"]:
            log.warning("%s fell behind: %d tick(s) more than %d ms late, max %.1f ms (caught "
                        "up; no frame lost)", self.tag, behind, round(self.dt * 1e3), lat.max())
        return out


@dataclass(eq=False)
class _Playing:
    """A trial a ``WorkerClock`` ticks: its clock, tick and condition, and how it ended."""

    clock: TrialClock
    tick: Tick
    go_on: Callable[[], bool]
    ended: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None


class WorkerClock:
    """The one clock of a server process: a thread that ticks every live trial of the process.

    Each trial keeps its own schedule, lateness and ``fell_behind`` (its ``TrialClock``), but
    starts on one grid (epoch + j·dt), so every period the thread waits once, polls the clock
    for at most ``spin_s`` once, and then ticks every trial that is due: first their ticks
    (inputs, decisions, the world's step; the trials whose tick is ``Steps`` stepped as one
    batch by ``herding.rollout.tick_together``, each the same bits as alone), then each one's
    later work (recording, scene, status), so no trial's tick waits for another's later
    work. A trial whose partner raises ends alone; the others go on with the bits they would
    have had without it. A trial that is behind is
    caught up a tick per pass, in turn with the others. The sessions stay the owners of their
    trials: ``play`` blocks the session's thread until its trial ends.
    """

    def __init__(self, spin_s: float = SPIN_S) -> None:
        """spin_s: how long before a tick's time the clock is polled rather than slept on."""
        self.spin_s = spin_s
        self._epoch = time.perf_counter()
        self._playing: list[_Playing] = []
        self._lock = threading.Lock()
        self._changed = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None
        self.ticked = 0
        """Ticks run so far, every trial's together."""
        self.batched = 0
        """Passes that stepped more than one trial as one batch (``tick_together``)."""

    @property
    def trials(self) -> int:
        """Trials being ticked now."""
        return len(self._playing)

    def play(self, clock: TrialClock, tick: Tick, go_on: Callable[[], bool]) -> None:
        """Tick ``clock``'s trial on this clock's thread while ``go_on()`` holds (checked
        before each tick and after each pass); returns once it ends. The trial starts at the
        grid's next point (``TrialClock.align``). Exceptions from its tick are raised here."""
        playing = _Playing(clock, tick, go_on)
        with self._lock:
            if self._closed:
                raise RuntimeError("the worker clock is closed")
            clock.align(self._epoch, time.perf_counter())
            self._playing.append(playing)
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="worker-clock",
                                                daemon=True)
                self._thread.start()
        self._changed.set()
        playing.ended.wait()
        if playing.error is not None:
            raise playing.error

    def close(self) -> None:
        """Stop the thread; trials still playing end as if ``go_on()`` failed."""
        with self._lock:
            self._closed = True
            thread = self._thread
        self._changed.set()
        if thread is not None:
            thread.join(timeout=5)
        for playing in list(self._playing):
            self._end(playing)

    @staticmethod
    def _step(steps: list[tuple[_Playing, Steps, tuple[int, float, float]]],
              ) -> list[tuple[WorldState, np.ndarray] | Exception]:
        """Every runner's step, as one batch: each one's new state and commands, or the
        exception that ends its trial alone (``tick_together``)."""
        return tick_together([tick.runner for _, tick, _ in steps]) if steps else []

    def _end(self, playing: _Playing, error: BaseException | None = None) -> None:
        playing.error = playing.error or error
        with self._lock:
            if playing in self._playing:
                self._playing.remove(playing)
        playing.ended.set()

    def _loop(self) -> None:
        with contextlib.suppress(OSError):  # Linux: name the thread for the system's tools
            Path(f"/proc/self/task/{threading.get_native_id()}/comm").write_text(CLOCK_THREAD)
        try:
            self._run()
        except BaseException as err:  # every trial ends, rather than wait for a dead thread
            log.exception("the worker clock stopped")
            with self._lock:
                self._thread = None
                playing = list(self._playing)
            for p in playing:
                self._end(p, RuntimeError(f"the worker clock stopped: {err!r}"))
            raise

    def _run(self) -> None:
        while True:
            self._changed.clear()
            with self._lock:
                if self._closed:
                    return
                playing = list(self._playing)
            if not playing:
                self._changed.wait()
                continue
            due = min(p.clock.due() for p in playing)
            # polling holds the interpreter lock that the network's thread needs to send the
            # frames: only while one trial runs (as ``_spin_s``)
            spin = self.spin_s if len(playing) == 1 else 0.0
            wait = due - time.perf_counter() - spin
            if wait > 0 and self._changed.wait(wait):
                continue  # a trial came or went: look again
            sleep_until(due, spin)
            self._pass(playing)

    def _pass(self, playing: list[_Playing]) -> None:
        """Tick every trial that is due, earliest first (those whose tick is ``Steps``
        stepped as one batch, ``tick_together``), then run their later work."""
        now = time.perf_counter()
        ticked: list[tuple[_Playing, Callable[[], None] | None]] = []
        steps: list[tuple[_Playing, Steps, tuple[int, float, float]]] = []
        for p in sorted((p for p in playing if p.clock.due() <= now),
                        key=lambda p: p.clock.due()):
            try:
                if not p.go_on():
                    self._end(p)
                    continue
                self.ticked += 1
                if isinstance(p.tick, Steps):
                    times = p.clock.begin()
                    p.tick.before(times[0])
                    steps.append((p, p.tick, times))
                else:
                    ticked.append((p, p.clock.tick_now(p.tick)))
            except Exception as err:  # the trial ends here; its session says why
                self._end(p, err)
        self.batched += len(steps) > 1
        with held():  # what the pass sends the pages goes out with one wake-up of the loop
            self._finish(ticked, steps)

    def _finish(self, ticked: list[tuple[_Playing, Callable[[], None] | None]],
                steps: list[tuple[_Playing, Steps, tuple[int, float, float]]]) -> None:
        """A pass after its ticks began: the batch's step, then every trial's later work."""
        for (p, tick, times), result in zip(steps, self._step(steps), strict=True):
            try:
                if isinstance(result, BaseException):
                    raise result
                ticked.append((p, tick.after(*times, *result)))
            except Exception as err:
                self._end(p, err)
        for p, later in ticked:
            try:
                if later is not None:
                    later()
                if not p.go_on():
                    self._end(p)
            except Exception as err:
                self._end(p, err)
