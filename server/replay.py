"""Playing a recording back in the browser, and checking it on any machine.

``ReplaySession`` shows a recorded trial in real time in the same play page (Space plays and
pauses; at the end, Space plays it again from the start).

Checking (``herding replay --check``): ``verify`` applies the replay contract of
``herding.verify`` to a live recording: the world re-run from the recorded commands must give
the same frames bit for bit (on any machine), and each driver, rebuilt from its recorded
description (a person from their recorded input events, an agent by ``make_partner``), re-decides
on the recorded states within ``herding.verify.TOLERANCE`` of the recorded commands.
``rerun`` is the strict check (``--strict``): the trial run again headless, closed loop, from
its config and seed, with the recorded human inputs and the recorded agent; ``compare_frames``
says whether the frames are the same, bit for bit, which holds on the platform that recorded it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.drivers import Controller
from herding.dynamics import containment
from herding.errors import InputError
from herding.machine import differences
from herding.measures import inside
from herding.outcome import classify_outcome
from herding.record import Trial
from herding.rollout import run
from herding.verify import TOLERANCE, position_differences, redecide, world_from_commands
from herding.world import WorldState
from policies.human import InputReplayController
from server.clock import sleep_until
from server.stage import Stage
from server.states import SessionState

__all__ = ["ReplaySession", "compare_frames", "rerun", "verify"]


def rerun(trial: Trial, make_partner: Callable[[dict[str, Any]], Controller]) -> Trial:
    """The recorded trial run again headless: same config and seed, the human herders driven
    by their recorded input events, agents rebuilt from their recorded descriptions by
    ``make_partner`` (``policies.registry.make_described``: the name or model path, and the
    arithmetic choices the recording names), for as many frames as the recording holds. Its
    outcome is classified as the live one was (an aborted recording's reason carries over),
    with the re-run's own completion time."""
    if trial.config is None or trial.seed is None:
        raise InputError("only a simulated trial (with its config and seed) can be re-run")
    drivers = [_driver(trial, h, d, make_partner) for h, d in enumerate(trial.drivers)]
    out = run(trial.config, [trial.seed], drivers, max_frames=trial.frames - 1)
    n = out.herder_pos.shape[0]
    reason = trial.outcome.get("abort_reason")
    if reason is None and not out.final.done[0]:
        reason = f"the recording ends at frame {n - 1}, before the trial's end"
    outcome = classify_outcome(out.final, trial.config, reason)
    return Trial(config=trial.config, seed=trial.seed, drivers=trial.drivers,
                 time_s=np.arange(n) * trial.config.dt, herder_pos=out.herder_pos[:, 0],
                 target_pos=out.target_pos[:, 0], herder_vel=out.herder_vel[:, 0],
                 target_vel=out.target_vel[:, 0], outcome={**outcome.to_dict(), "frames": n})


def _driver(trial: Trial, herder: int, described: dict[str, Any],
            make_partner: Callable[[dict[str, Any]], Controller]) -> Controller:
    """The recorded driver of ``herder`` rebuilt: a person's recorded input events replayed,
    or the agent ``make_partner(described)``, refused (ValueError) when its model file is no
    longer the one recorded."""
    if described.get("name") == "human":
        return InputReplayController(e for e in trial.inputs if e.get("herder") == herder)
    partner = make_partner(described)
    now = getattr(partner, "describe", dict)().get("sha256")
    if described.get("sha256") and now != described["sha256"]:
        raise InputError(f"herder {herder} was {described['name']} with model sha256 "
                         f"{described['sha256'][:12]}…, but "
                         f"{described.get('path') or described['name']} is now "
                         f"{str(now)[:12]}…: the re-run would not be the same agent")
    return partner


def verify(trial: Trial, make_partner: Callable[[dict[str, Any]], Controller],
           here: dict[str, Any] | None = None) -> dict[str, Any]:
    """The replay contract (``herding.verify``) on a live recording: the world from its
    commands, every driver's decisions, and the platform it was recorded on against ``here``
    (this machine's, ``policies.netmath.describe_platform``). ``passes``: the world is bit for
    bit and every driver within the tolerance."""
    world, states = world_from_commands(trial)
    decisions = redecide(trial, states,
                         lambda h, d: _driver(trial, h, d, make_partner))
    recorded = trial.meta.get("platform")
    return {"passes": world.identical and all(d.passes for d in decisions),
            "world": world.to_dict(), "decisions": [d.to_dict() for d in decisions],
            "tolerance": TOLERANCE,
            "platform_differs": (None if recorded is None or here is None
                                 else differences(recorded, here))}


def compare_frames(recorded: Trial, rerun_trial: Trial) -> dict[str, Any]:
    """Frames compared bit for bit: how many, the first that differs, the largest gap (m)."""
    same, first, gap = position_differences((recorded.herder_pos, recorded.target_pos),
                                            (rerun_trial.herder_pos, rerun_trial.target_pos))
    return {"frames_recorded": recorded.frames, "frames_rerun": rerun_trial.frames,
            "identical": same and recorded.frames == rerun_trial.frames,
            "first_difference": first, "max_difference_m": gap}


def _hold_counts(target_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
    """(F,) the hold counter at each recorded frame of (F, T, 2) target positions, as the
    world counted it live (``herding.dynamics.containment``; 0 at frame 0)."""
    hold = np.zeros(1, dtype=np.int64)
    success = np.full(1, -1, dtype=np.int64)
    out = [0]
    for k in range(1, target_pos.shape[0]):
        hold, success, _ = containment(target_pos[k][None], np.array([k]), hold, success, config)
        out.append(int(hold[0]))
    return np.array(out, dtype=np.int64)


class ReplaySession(Stage):
    """A recorded trial shown in real time to whoever opens its page."""

    def __init__(self, trial: Trial, name: str) -> None:
        super().__init__()
        if trial.config is None:
            raise InputError("the recording has no task config to draw")
        self.trial = trial
        self.name = name
        self.code = ""
        self.state = SessionState.READY
        self.frame = 0
        self._hold = _hold_counts(trial.target_pos, trial.config)
        self._inside = inside(trial.target_pos, trial.config).sum(-1)
        self._world = self._state_at(0)
        self._own = next((h for h, d in enumerate(trial.drivers) if d.get("name") == "human"),
                         None)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="replay", daemon=True)
        self._thread.start()

    @property
    def config(self) -> TaskConfig:
        assert self.trial.config is not None
        return self.trial.config

    def marked_herders(self, seat: int | None) -> tuple[int, ...]:
        """The recorded human's herder is marked."""
        return () if self._own is None else (self._own,)

    def _state_at(self, k: int) -> WorldState:
        t = self.trial
        one = np.ones(1)
        return WorldState(
            target_pos=t.target_pos[k][None], target_vel=np.zeros_like(t.target_pos[k][None]),
            target_force=np.zeros_like(t.target_pos[k][None]), herder_pos=t.herder_pos[k][None],
            herder_vel=np.zeros((1, 2, 2)), frame=np.array([k]), hold=np.array([self._hold[k]]),
            success_frame=-one.astype(np.int64), done=np.zeros(1, bool),
            seed=np.zeros(1, np.uint64))

    def connect(self, seat: int, send: Callable[[dict[str, Any]], None],
                participant: str | None = None) -> None:
        self.seats[seat].send = send
        self.broadcast_status()

    def disconnect(self, seat: int) -> None:
        self.seats[seat].send = None

    def press_start(self, seat: int) -> None:
        """Space: play, pause, or (at the end) play again from the start."""
        with self._lock:
            if self.state == SessionState.RUNNING:
                self.state = SessionState.READY
            else:
                if self.frame >= self.trial.frames - 1:
                    self.frame = 0
                self.state = SessionState.RUNNING
        self._wake.set()
        self.broadcast_status()

    def status(self) -> dict[str, Any]:
        cfg = self.config
        k = self.frame
        return {
            "type": "status", "state": self.state.value, "replay": self.name, "trial": 1, "of": 1,
            "practice": False, "block": None, "partner": None, "code": None,
            "waiting_for": [], "ready": [], "outcome": self.trial.outcome,
            "time_left_s": round(max(0.0, cfg.trial_length_s - k * cfg.dt), 2),
            "hold_s": round(int(self._hold[k]) * cfg.dt, 2), "hold_goal_s": cfg.success_hold_s,
            "inside": int(self._inside[k]), "targets": cfg.n_targets, "frame": k,
            "frames": self.trial.frames,
        }

    def describe(self) -> dict[str, Any]:
        st = self.status()
        return {"id": self.id, "code": "", "participants": [], "connected": [0],
                "protocol": f"replay of {self.name}", "state": st["state"], "trial": 1, "of": 1,
                "block": None, "partner": None, "created": 0.0, "tick": self.stats.summary(),
                "viser_bytes_out": self.bytes_out, "recordings": []}

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5)

    def _loop(self) -> None:
        dt = self.config.dt
        while not self._stop.is_set():
            if self.state != SessionState.RUNNING:
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            t0 = time.perf_counter() - self.frame * dt
            while self.state == SessionState.RUNNING and not self._stop.is_set():
                if self.frame >= self.trial.frames - 1:
                    with self._lock:
                        self.state = SessionState.FEEDBACK
                    break
                scheduled = t0 + (self.frame + 1) * dt
                sleep_until(scheduled)
                self.stats.add(time.perf_counter() - scheduled, dt)
                self.frame += 1
                with self._lock:
                    self._world = self._state_at(self.frame)
                self._show(self._world)
                if self.frame % 5 == 0:
                    self.broadcast_status()
            self.broadcast_status()
