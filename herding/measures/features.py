"""Trial-level features for telling two groups of trials apart (``herding.measures.twosample``).

One feature vector per trial, computed from positions only, so a lab recording of two people
and a simulated trial of two agents are described alike. Kinematic features come from the
positions resampled by linear interpolation onto a uniform grid of ``STEP_S`` (0.2 s) from the
first recorded time: the lab's frames are not evenly spaced in time (the pen's sampling jitter),
and differences of positions over unevenly spaced, noisy frames mostly measure that jitter. A
velocity is the displacement over one grid step divided by ``STEP_S``.

Both herders are pooled in every feature. Angles are about the containment centre. A trial
is *contained* at a grid point when all targets are inside (``config.inside_rule``), *gathering*
otherwise. Undefined values (no contained time, no pursued target, no step fast enough to have
a heading) are NaN; the classifier fills them from its training data.

``FEATURES`` lists them (name, label, unit); ``trial_features`` computes them for one trial.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.measures.behaviour import (
    angular_sweep,
    behind_distance,
    herder_separation,
    pursued_targets,
    switch_rate,
)
from herding.measures.containment import OSC_WINDOW_S, herder_angles, inside, osc_fraction

__all__ = [
    "FEATURES",
    "HEADING_MIN_SPEED",
    "STEP_S",
    "Feature",
    "feature_names",
    "resample",
    "trial_features",
]

STEP_S = 0.2
"""Grid step of the resampled positions, s."""
HEADING_MIN_SPEED = 0.05
"""A step has a heading only when the herder moves at least this fast over it, m/s (below it
the direction of a near-still herder is noise)."""
HEADING_PER_S = 0.1
"""Heading change is reported per this many seconds (rad per 0.1 s)."""


@dataclass(frozen=True)
class Feature:
    """One trial-level feature: its key, how to print it, its unit."""

    name: str
    label: str
    unit: str


FEATURES: tuple[Feature, ...] = (
    Feature("speed_q10", "herder speed, 10th percentile", "m/s"),
    Feature("speed_q50", "herder speed, median", "m/s"),
    Feature("speed_q90", "herder speed, 90th percentile", "m/s"),
    Feature("speed_q50_gathering", "herder speed while gathering, median", "m/s"),
    Feature("speed_q50_contained", "herder speed while contained, median", "m/s"),
    Feature("accel_q50", "acceleration |Δv|/Δt, median", "m/s²"),
    Feature("accel_q90", "acceleration |Δv|/Δt, 90th percentile", "m/s²"),
    Feature("speed_change_q50", "change of speed |Δ|v||/Δt, median", "m/s²"),
    Feature("speed_change_q90", "change of speed |Δ|v||/Δt, 90th percentile", "m/s²"),
    Feature("angular_speed_rms", "angular speed about the centre, RMS", "rad/s"),
    Feature("angular_speed_rms_contained", "angular speed about the centre while contained, "
            "RMS", "rad/s"),
    Feature("heading_change_q50", "heading change per 0.1 s, median", "rad"),
    Feature("heading_change_q90", "heading change per 0.1 s, 90th percentile", "rad"),
    Feature("osc", "%OSC", "fraction"),
    Feature("sweep_q50", "angular sweep while contained, median", "deg"),
    Feature("separation_q10", "herder separation, 10th percentile", "deg"),
    Feature("separation_q50", "herder separation, median", "deg"),
    Feature("radius_q10", "herder distance from the centre, 10th percentile", "m"),
    Feature("radius_q50", "herder distance from the centre, median", "m"),
    Feature("radius_q90", "herder distance from the centre, 90th percentile", "m"),
    Feature("radius_gap_q50", "|difference of the two herders' distances from the centre|, "
            "median", "m"),
    Feature("target_distance", "target distance from the centre, mean", "m"),
    Feature("target_distance_contained", "target distance from the centre while contained, "
            "mean", "m"),
    Feature("behind_q50", "distance behind pursued target, median", "m"),
    Feature("switch_rate", "target switches, mean of both herders", "1/s"),
    Feature("gather_time", "time to gather (all targets first inside)", "s"),
    Feature("completion_time", "completion time (a failed trial: its duration)", "s"),
)
"""The features ``trial_features`` returns, in this order."""


def feature_names() -> list[str]:
    """The keys of ``FEATURES``, in order."""
    return [f.name for f in FEATURES]


def resample(time_s: np.ndarray, values: np.ndarray, step_s: float = STEP_S
             ) -> tuple[np.ndarray, np.ndarray]:
    """``values`` (F, ...) recorded at ``time_s`` (F,), s, linearly interpolated onto the grid
    t_0, t_0 + step_s, ... ≤ t_{F−1}: (grid (G,), values (G, ...)). G ≥ 1."""
    time_s = np.asarray(time_s, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if step_s <= 0:
        raise InputError(f"step_s must be > 0, got {step_s!r}")
    n = int(np.floor((time_s[-1] - time_s[0]) / step_s + 1e-9)) + 1
    grid = time_s[0] + step_s * np.arange(n)
    flat = values.reshape(values.shape[0], -1)
    out = np.stack([np.interp(grid, time_s, flat[:, c]) for c in range(flat.shape[1])], -1)
    return grid, out.reshape((n, *values.shape[1:]))


def _quantile(values: np.ndarray, q: float) -> float:
    """The q-quantile (0–1) of the finite values, NaN if there are none."""
    finite = values[np.isfinite(values)]
    return float(np.quantile(finite, q)) if finite.size else float("nan")


def _rms(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite**2))) if finite.size else float("nan")


def _mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.mean(finite)) if finite.size else float("nan")


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped into [−π, π)."""
    return cast(np.ndarray, (angle + np.pi) % (2.0 * np.pi) - np.pi)


def trial_features(
    herder_pos: np.ndarray,
    target_pos: np.ndarray,
    time_s: np.ndarray,
    config: TaskConfig,
    completion_time_s: float | None,
    osc_window_s: float = OSC_WINDOW_S,
) -> np.ndarray:
    """(len(FEATURES),) the features of one trial, in the order of ``FEATURES`` (NaN: undefined).

    herder_pos (F, 2, 2) and target_pos (F, T, 2), m; time_s (F,), s; completion_time_s: when
    the success hold was reached, s, None for a failed trial. %OSC, angular sweep, distance
    behind the pursued target and target switches are the behaviour measures of
    ``herding.measures.behaviour`` on the recorded frames (their own definitions); everything
    else is taken from the positions resampled every ``STEP_S``.
    """
    herder_pos = np.asarray(herder_pos, dtype=np.float64)
    target_pos = np.asarray(target_pos, dtype=np.float64)
    time_s = np.asarray(time_s, dtype=np.float64)
    duration = float(time_s[-1] - time_s[0])
    centre = np.array([config.region_x, config.region_y])

    _, h = resample(time_s, herder_pos)  # (G, 2, 2)
    _, tg = resample(time_s, target_pos)  # (G, T, 2)
    contained = np.all(inside(tg, config), -1)  # (G,)
    vel = np.diff(h, axis=0) / STEP_S  # (G − 1, 2, 2): step k → k + 1
    speed = np.linalg.norm(vel, axis=-1)  # (G − 1, 2)
    step_contained = contained[:-1]  # a step's phase is that of its start
    accel = np.linalg.norm(np.diff(vel, axis=0), axis=-1) / STEP_S  # (G − 2, 2)
    speed_change = np.abs(np.diff(speed, axis=0)) / STEP_S
    theta = herder_angles(h, config)  # (G, 2)
    omega = _wrap(np.diff(theta, axis=0)) / STEP_S  # (G − 1, 2)
    heading = np.arctan2(vel[..., 1], vel[..., 0])
    moving = speed >= HEADING_MIN_SPEED
    turn = np.abs(_wrap(np.diff(heading, axis=0))) * (HEADING_PER_S / STEP_S)
    turn = np.where(moving[1:] & moving[:-1], turn, np.nan)
    radius = np.linalg.norm(h - centre, axis=-1)  # (G, 2)
    target_r = np.linalg.norm(tg - centre, axis=-1)  # (G, T)
    separation = herder_separation(h, config)

    n = herder_pos.shape[0]
    osc = osc_fraction(herder_pos[:, None], target_pos[:, None], np.array([n - 1]), config,
                       osc_window_s)[0]
    sweep = angular_sweep(herder_pos, target_pos, config, osc_window_s)
    pursued = pursued_targets(herder_pos, target_pos, config)
    behind = behind_distance(herder_pos, target_pos, pursued, config)
    gathering_frames = ~np.all(inside(target_pos, config), -1)
    all_in = np.flatnonzero(~gathering_frames)
    gather_time = float(time_s[all_in[0]] - time_s[0]) if all_in.size else duration

    values = {
        "speed_q10": _quantile(speed, 0.1),
        "speed_q50": _quantile(speed, 0.5),
        "speed_q90": _quantile(speed, 0.9),
        "speed_q50_gathering": _quantile(speed[~step_contained], 0.5),
        "speed_q50_contained": _quantile(speed[step_contained], 0.5),
        "accel_q50": _quantile(accel, 0.5),
        "accel_q90": _quantile(accel, 0.9),
        "speed_change_q50": _quantile(speed_change, 0.5),
        "speed_change_q90": _quantile(speed_change, 0.9),
        "angular_speed_rms": _rms(omega),
        "angular_speed_rms_contained": _rms(omega[step_contained]),
        "heading_change_q50": _quantile(turn, 0.5),
        "heading_change_q90": _quantile(turn, 0.9),
        "osc": float(osc),
        "sweep_q50": _quantile(sweep, 0.5),
        "separation_q10": _quantile(separation, 0.1),
        "separation_q50": _quantile(separation, 0.5),
        "radius_q10": _quantile(radius, 0.1),
        "radius_q50": _quantile(radius, 0.5),
        "radius_q90": _quantile(radius, 0.9),
        "radius_gap_q50": _quantile(np.abs(radius[:, 0] - radius[:, 1]), 0.5),
        "target_distance": _mean(target_r),
        "target_distance_contained": _mean(target_r[contained]),
        "behind_q50": _quantile(behind, 0.5),
        "switch_rate": _mean(switch_rate(pursued, gathering_frames, time_s)),
        "gather_time": gather_time,
        "completion_time": duration if completion_time_s is None else float(completion_time_s),
    }
    return np.array([values[f.name] for f in FEATURES], dtype=np.float64)
