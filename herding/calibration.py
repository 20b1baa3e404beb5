"""The physics check against real humans (MODEL.md §2): replay the human herders, compare targets.

For each recorded trial the simulator starts from the frame at which the recorded targets were
released (``release_frame``: some of the lab's software holds the targets still for the first
second; the others release them at once), with the targets at rest where the recording has them
and the herders where the humans were. Both herders replay the recorded paths
(``ReplayController``) and the world runs exactly as many frames as were recorded from there,
over several seeds of the target noise. Times are counted from the release on both sides. The
same statistics of target speed are then computed, by the same functions, on the simulated and
on the recorded frames:

- target speed of frame k ≥ 1 = |x_k − x_{k−1}| / dt, m/s, dated at the frame's time t_k;
- a target is free in frame k when no herder is within FREE_DISTANCE of it in that frame;
- ``free_p50``, ``free_p95``: percentiles of free-target speeds with t_k > CRUISE_AFTER_S;
- ``ramp_0_1``, ``ramp_1_2``: the median speed of all targets with 0 < t_k ≤ 1 s and
  1 < t_k ≤ 2 s (the ramp-up from rest).

Samples are pooled over all frames, targets and trials (and seeds, for the simulation). A
statistic with no samples is NaN. The expected human figures (all 49 expert trials) are free
p50 0.080, p95 0.090, ramp 0.002 (0–1 s) and 0.025 m/s (1–2 s).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, NamedTuple, cast

import numpy as np

from herding.config import TaskConfig
from herding.drivers import ReplayController
from herding.errors import InputError
from herding.record import Trial
from herding.rollout import run
from herding.world import WorldState, reset

__all__ = [
    "CRUISE_AFTER_S",
    "FREE_DISTANCE",
    "RAMP_WINDOWS",
    "STATISTICS",
    "SpeedSamples",
    "calibrate",
    "format_table",
    "release_frame",
    "replay_config",
    "replay_start",
    "speed_statistics",
    "target_speeds",
]

FREE_DISTANCE = 0.15
"""A target is free when no herder is within this distance, m (MODEL.md §2)."""
CRUISE_AFTER_S = 4.0
"""Free-target speeds count only after this time into the trial, s (past the ramp-up)."""
RAMP_WINDOWS: dict[str, tuple[float, float]] = {"ramp_0_1": (0.0, 1.0), "ramp_1_2": (1.0, 2.0)}
"""Time windows (lo, hi], s, of the ramp-up medians."""
STATISTICS = ("free_p50", "free_p95", "ramp_0_1", "ramp_1_2")
"""The statistics ``calibrate`` reports, all in m/s."""


class SpeedSamples(NamedTuple):
    """Per-frame target speeds of one trial, frames 1 .. F − 1.

    speed: (F − 1, T) m/s. free: (F − 1, T) no herder within FREE_DISTANCE. time_s: (F − 1,) s.
    """

    speed: np.ndarray
    free: np.ndarray
    time_s: np.ndarray


def target_speeds(
    target_pos: np.ndarray, herder_pos: np.ndarray, time_s: np.ndarray, dt: float
) -> SpeedSamples:
    """Target speeds of one trial: target_pos (F, T, 2), herder_pos (F, 2, 2) in m, time_s (F,)
    in s, dt the frame step in s."""
    target_pos = np.asarray(target_pos, dtype=np.float64)
    herder_pos = np.asarray(herder_pos, dtype=np.float64)
    speed = np.linalg.norm(np.diff(target_pos, axis=0), axis=-1) / dt
    gap = target_pos[1:, :, None, :] - herder_pos[1:, None, :, :]  # (F − 1, T, 2 herders, 2)
    free = np.all(np.linalg.norm(gap, axis=-1) > FREE_DISTANCE, axis=-1)
    return SpeedSamples(speed, free, np.asarray(time_s, dtype=np.float64)[1:])


def _percentile(values: np.ndarray, q: float) -> float:
    """The q-th percentile of values, NaN when there are none."""
    return float(np.percentile(values, q)) if values.size else float("nan")


def speed_statistics(samples: Sequence[SpeedSamples]) -> dict[str, float]:
    """The STATISTICS (m/s) of the pooled samples of several trials."""
    speed = np.concatenate([s.speed.ravel() for s in samples])
    free = np.concatenate([s.free.ravel() for s in samples])
    t = np.concatenate([np.broadcast_to(s.time_s[:, None], s.speed.shape).ravel()
                        for s in samples])
    cruise = speed[free & (t > CRUISE_AFTER_S)]
    out = {"free_p50": _percentile(cruise, 50), "free_p95": _percentile(cruise, 95)}
    for name, (lo, hi) in RAMP_WINDOWS.items():
        out[name] = _percentile(speed[(t > lo) & (t <= hi)], 50)
    return out


def release_frame(trial: Trial) -> int:
    """The last frame before any recorded target first moves (0 if one moves at once)."""
    moved = np.any(np.diff(trial.target_pos, axis=0) != 0.0, axis=(1, 2))
    return int(np.argmax(moved)) if moved.any() else 0


def replay_config(trial: Trial, start_frame: int = 0) -> TaskConfig:
    """The trial's config set to run exactly its frames from ``start_frame`` on: no end at
    success, trial length (F − 1 − start_frame)·dt s (at the nominal rate), and the success
    hold shortened to the trial length where it is longer (success does not change the
    physics)."""
    if trial.config is None:
        raise InputError(f"trial {trial.meta.get('file', '')!r} has no config to simulate")
    if trial.frames - start_frame < 2:
        raise InputError("a trial needs at least 2 frames to be replayed")
    length = (trial.frames - 1 - start_frame) * trial.config.dt
    return trial.config.replace(
        end_on_success=False,
        trial_length_s=length,
        success_hold_s=min(trial.config.success_hold_s, length),
    )


def replay_start(
    trial: Trial, config: TaskConfig, seeds: np.ndarray, start_frame: int = 0
) -> WorldState:
    """``reset(config, seeds)`` with the targets at rest and the herders where the trial had
    them at ``start_frame`` (m)."""
    state = reset(config, seeds)
    return dataclasses.replace(
        state,
        target_pos=np.broadcast_to(trial.target_pos[start_frame], state.target_pos.shape).copy(),
        herder_pos=np.broadcast_to(trial.herder_pos[start_frame], state.herder_pos.shape).copy(),
    )


def calibrate(
    trials: list[Trial], seeds_per_trial: int = 4, base_seed: int = 0
) -> dict[str, Any]:
    """Simulated vs recorded target-speed statistics over ``trials`` (see the module docstring).

    Trial i runs with seeds base_seed + i·seeds_per_trial + (0 .. seeds_per_trial − 1).
    Returns {statistic: {"simulated": m/s, "recorded": m/s}} for each of STATISTICS, and
    "n_trials".
    """
    if not trials:
        raise InputError("calibrate needs at least one trial")
    if seeds_per_trial < 1:
        raise InputError(f"seeds_per_trial must be >= 1, got {seeds_per_trial}")
    simulated: list[SpeedSamples] = []
    recorded: list[SpeedSamples] = []
    for i, trial in enumerate(trials):
        k = release_frame(trial)
        config = replay_config(trial, k)
        time_s = trial.time_s[k:] - trial.time_s[k]
        seeds = base_seed + i * seeds_per_trial + np.arange(seeds_per_trial)
        replay = [ReplayController(trial.herder_pos[k:, h]) for h in range(2)]
        roll = run(config, seeds, replay, start=replay_start(trial, config, seeds, k))
        # run records the frames by default (record=True): the arrays are there.
        target_pos = cast(np.ndarray, roll.target_pos)
        herder_pos = cast(np.ndarray, roll.herder_pos)
        for b in range(seeds_per_trial):
            simulated.append(target_speeds(
                target_pos[:, b], herder_pos[:, b], time_s, config.dt))
        recorded.append(target_speeds(trial.target_pos[k:], trial.herder_pos[k:], time_s,
                                      config.dt))
    sim, rec = speed_statistics(simulated), speed_statistics(recorded)
    result: dict[str, Any] = {k: {"simulated": sim[k], "recorded": rec[k]} for k in STATISTICS}
    result["n_trials"] = len(trials)
    return result


def format_table(result: dict[str, Any]) -> str:
    """``calibrate``'s result as a plain aligned text table, speeds in m/s."""
    head = ("statistic", "recorded", "simulated", "difference", "unit")
    rows = [head]
    for name in STATISTICS:
        rec, sim = result[name]["recorded"], result[name]["simulated"]
        rows.append((name, f"{rec:.4f}", f"{sim:.4f}", f"{sim - rec:+.4f}", "m/s"))
    widths = [max(len(r[c]) for r in rows) for c in range(len(head))]
    lines = ["  ".join(cell.ljust(w) if c == 0 else cell.rjust(w)
                       for c, (cell, w) in enumerate(zip(row, widths, strict=True))).rstrip()
             for row in rows]
    lines.append(f"trials: {result['n_trials']}; difference = simulated − recorded")
    return "\n".join(lines)
