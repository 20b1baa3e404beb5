"""The real-time clock of a live trial: one tick every ``dt`` on ``time.perf_counter``.

Tick k is scheduled at t0 + k·dt. A late tick runs as soon as it can and the next ones follow at
once until the loop is back on schedule, so no frame is ever dropped and the clock never drifts;
a tick more than ``MAX_BEHIND_S`` late moves the schedule on instead of catching up. The last
``SPIN_S`` before each deadline are waited out by polling the clock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["MAX_BEHIND_S", "SPIN_S", "TickStats", "TrialClock", "sleep_until"]

log = logging.getLogger("herding.server")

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


class TrialClock:
    """One trial's ticks: ``run`` calls ``tick`` every ``dt`` s while ``go_on()`` holds.

    ``origin`` is the trial clock's zero, s on ``time.perf_counter``. The lateness of every
    tick run so far is kept (also when a tick raises), for ``summary``.
    """

    def __init__(self, dt: float, stats: TickStats, tag: str) -> None:
        """dt: the period, s; stats: the session's tick statistics; tag: names it in logs."""
        self.dt = dt
        self.stats = stats
        self.tag = tag
        self.origin = time.perf_counter()
        self.lateness: list[float] = []
        self.lost_s = 0.0

    def run(self, tick: Callable[[int, float, float], None], go_on: Callable[[], bool]) -> None:
        """Tick k = 0, 1, ... at its scheduled time: ``tick(k, scheduled_s, actual_s)``, both
        times s on the trial's clock. Exceptions from ``tick`` propagate."""
        t0 = self.origin
        k = 0
        _count_running(+1)
        try:
            while go_on():
                scheduled = t0 + k * self.dt
                sleep_until(scheduled, _spin_s())
                actual = time.perf_counter()
                if actual - scheduled > MAX_BEHIND_S:  # give up the backlog, not frames
                    self.lost_s += actual - scheduled
                    t0 += actual - scheduled
                    log.warning("%s: %.0f ms behind; the trial's clock moves on from now",
                                self.tag, (actual - scheduled) * 1e3)
                tick(k, scheduled - self.origin, actual - self.origin)
                k += 1
                late = actual - scheduled
                self.lateness.append(late)
                self.stats.add(late, self.dt)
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
