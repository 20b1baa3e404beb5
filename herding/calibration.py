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

A whole trial replayed open loop loses the targets (the recorded herders do not react to the
simulated ones), so contained targets are checked on short windows instead
(``contained_windows``): from every recorded frame at which all targets are inside (one
window every ``CONTAINED_HORIZON_S``), the simulator starts from the recorded state (the
targets where they were, at their recorded velocity, the herders where they were) and runs
``CONTAINED_HORIZON_S`` with the herders replaying their recorded paths; the recording's own
frames of the same windows are the other side.

- ``contained_p50``, ``contained_p95``: percentiles of target speed over the windows' frames
  in which every target is inside (each side judged on its own frames).

Samples are pooled over all frames, targets and trials (and seeds, for the simulation). A
statistic with no samples is NaN. The expected human figures (all 49 expert trials) are free
p50 0.080, p95 0.090, ramp 0.002 (0–1 s) and 0.025 m/s (1–2 s), and with all targets
contained p50 0.017, p95 0.064 m/s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple, cast

import numpy as np

from herding.config import TaskConfig
from herding.drivers import ReplayController
from herding.errors import InputError
from herding.measures import inside
from herding.record import Trial
from herding.rollout import run
from herding.world import WorldState, reset

__all__ = [
    "CONTAINED_HORIZON_S",
    "CONTAINED_STATISTICS",
    "CRUISE_AFTER_S",
    "FREE_DISTANCE",
    "RAMP_WINDOWS",
    "REPLAY_FIELDS",
    "SPEED_STATISTICS",
    "STATISTICS",
    "ContainedSamples",
    "SpeedSamples",
    "calibrate",
    "contained_samples",
    "contained_speeds",
    "contained_windows",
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
CONTAINED_HORIZON_S = 2.0
"""How long each contained window is simulated from the recorded state, s: a compromise. The
speed a window starts with persists (no drag), so short windows lean on the recorded
velocity (started at rest instead, the experts' windows read a p50 0.010 m/s over 1 s and
0.013 over 2 s, against the recorded 0.018), and long ones let the replayed herders drift
from the simulated targets. The result depends on it: today's world reads +0.0024, +0.0033
and +0.0042 m/s over the experts' recorded p50 at 1, 2 and 4 s (docs/results.md)."""
SPEED_STATISTICS = ("free_p50", "free_p95", "ramp_0_1", "ramp_1_2")
"""The statistics of whole replayed trials (``speed_statistics``), m/s."""
CONTAINED_STATISTICS = ("contained_p50", "contained_p95")
"""The statistics of the contained windows, m/s."""
STATISTICS = SPEED_STATISTICS + CONTAINED_STATISTICS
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
    """The SPEED_STATISTICS (m/s) of the pooled samples of several trials."""
    speed = np.concatenate([s.speed.ravel() for s in samples])
    free = np.concatenate([s.free.ravel() for s in samples])
    t = np.concatenate([np.broadcast_to(s.time_s[:, None], s.speed.shape).ravel()
                        for s in samples])
    cruise = speed[free & (t > CRUISE_AFTER_S)]
    out = {"free_p50": _percentile(cruise, 50), "free_p95": _percentile(cruise, 95)}
    for name, (lo, hi) in RAMP_WINDOWS.items():
        out[name] = _percentile(speed[(t > lo) & (t <= hi)], 50)
    return out


def contained_speeds(target_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
    """The speeds, m/s, of the targets of ``target_pos`` (F, T, 2), m, in each frame k ≥ 1
    (from frame k − 1) in which every target is inside, pooled (1-D)."""
    target_pos = np.asarray(target_pos, dtype=np.float64)
    speed = np.linalg.norm(np.diff(target_pos, axis=0), axis=-1) / config.dt
    held = np.all(inside(target_pos[1:], config), axis=-1)
    return cast(np.ndarray, speed[held].ravel())


def contained_windows(trial: Trial, config: TaskConfig, start_frame: int,
                      horizon: int) -> np.ndarray:
    """The first frames of the contained windows of ``trial``: frames k > start_frame with
    every target inside, at least ``horizon`` frames apart, each with ``horizon`` recorded
    frames after it."""
    held = np.all(inside(trial.target_pos, config), axis=-1)
    starts: list[int] = []
    k = start_frame + 1
    while k + horizon < trial.frames:
        if held[k]:
            starts.append(k)
            k += horizon
        else:
            k += 1
    return np.array(starts, dtype=np.int64)


def _contained_replays(trial: Trial, config: TaskConfig, starts: np.ndarray, horizon: int,
                       seeds: np.ndarray) -> np.ndarray:
    """Simulated target positions (horizon + 1, W·S, T, 2), m, of the windows at ``starts``
    (W), each run once per seed of ``seeds`` (S), window-major: from the recorded targets
    (at the velocity of their last recorded frame) and herders, the herders replaying their
    recorded paths. A window counts its frames (and draws its target noise) from 0; its
    random-walk force starts at 0 (a recording has none)."""
    window = config.replace(trial_length_s=horizon * config.dt,
                            success_hold_s=min(config.success_hold_s, horizon * config.dt))
    k = np.repeat(starts, seeds.size)
    state = reset(window, np.tile(seeds, starts.size))
    velocity = (trial.target_pos[k] - trial.target_pos[k - 1]) / config.dt
    state = dataclasses.replace(
        state, target_pos=trial.target_pos[k].copy(), target_vel=velocity,
        herder_pos=trial.herder_pos[k].copy())
    paths = trial.herder_pos[k[:, None] + np.arange(horizon + 1)]  # (W·S, horizon + 1, 2, 2)
    replay = [ReplayController(paths[:, :, h]) for h in range(2)]
    roll = run(window, state.seed, replay, start=state)
    return cast(np.ndarray, roll.target_pos)


class ContainedSamples(NamedTuple):
    """One trial's contained-window speeds, m/s, pooled (1-D): ``simulated`` (every seed's)
    and ``recorded``, from ``windows`` windows."""

    simulated: np.ndarray
    recorded: np.ndarray
    windows: int


def contained_samples(trial: Trial, config: TaskConfig, start_frame: int, seeds: np.ndarray,
                      horizon_s: float = CONTAINED_HORIZON_S) -> ContainedSamples:
    """The contained windows of ``trial`` after ``start_frame``, each simulated once per seed
    with ``config`` (the trial's, ``replay_config``, or a physics change of it), and the
    recording's own frames of the same windows (module docstring), of ``horizon_s`` s each.
    What counts as contained is the recording's own task's rule on both sides, whatever
    ``config`` changes."""
    if trial.config is None:
        raise InputError(f"trial {trial.meta.get('file', '')!r} has no config to simulate")
    judge = trial.config
    horizon = round(horizon_s / config.dt)
    if horizon < 1:
        raise InputError(f"a contained window of {horizon_s} s is shorter than a frame")
    starts = contained_windows(trial, judge, start_frame, horizon)
    if not starts.size:
        return ContainedSamples(np.zeros(0), np.zeros(0), 0)
    windows = _contained_replays(trial, config, starts, horizon, seeds)
    sim = [contained_speeds(windows[:, w], judge) for w in range(windows.shape[1])]
    rec = [contained_speeds(trial.target_pos[s:s + horizon + 1], judge) for s in starts]
    return ContainedSamples(np.concatenate(sim), np.concatenate(rec), int(starts.size))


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


REPLAY_FIELDS = ("dt", "trial_length_s", "success_hold_s", "end_on_success", "n_targets",
                 "n_herders")
"""Task fields a replay takes from the recording itself, which ``calibrate``'s ``changes``
may not set."""


def calibrate(
    trials: list[Trial], seeds_per_trial: int = 4, base_seed: int = 0,
    changes: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Simulated vs recorded target-speed statistics over ``trials`` (see the module docstring).

    Trial i runs with seeds base_seed + i·seeds_per_trial + (0 .. seeds_per_trial − 1).
    changes: task fields to simulate with instead of the recording's (e.g.
    ``{"contact_friction": 0.6}``, to see what a physics change does); not the REPLAY_FIELDS.
    Returns {statistic: {"simulated": m/s, "recorded": m/s}} for each of STATISTICS,
    "n_trials" and "n_contained_windows".
    """
    if not trials:
        raise InputError("calibrate needs at least one trial")
    if seeds_per_trial < 1:
        raise InputError(f"seeds_per_trial must be >= 1, got {seeds_per_trial}")
    changes = dict(changes or {})
    fixed = sorted(set(changes) & set(REPLAY_FIELDS))
    if fixed:
        raise InputError(f"calibrate replays the recording's own {', '.join(fixed)}: "
                         "they cannot be changed")
    simulated: list[SpeedSamples] = []
    recorded: list[SpeedSamples] = []
    held_sim: list[np.ndarray] = []
    held_rec: list[np.ndarray] = []
    windows = 0
    for i, trial in enumerate(trials):
        k = release_frame(trial)
        config = replay_config(trial, k).replace(**changes)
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
        held = contained_samples(trial, config, k, seeds)
        held_sim.append(held.simulated)
        held_rec.append(held.recorded)
        windows += held.windows
    sim, rec = speed_statistics(simulated), speed_statistics(recorded)
    for name, q in zip(CONTAINED_STATISTICS, (50, 95), strict=True):
        sim[name] = _percentile(np.concatenate(held_sim), q)
        rec[name] = _percentile(np.concatenate(held_rec), q)
    result: dict[str, Any] = {k: {"simulated": sim[k], "recorded": rec[k]} for k in STATISTICS}
    result["n_trials"] = len(trials)
    result["n_contained_windows"] = windows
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
    lines.append(f"trials: {result['n_trials']}, contained windows of {CONTAINED_HORIZON_S:g} s: "
                 f"{result['n_contained_windows']}; difference = simulated − recorded")
    return "\n".join(lines)
