"""Behaviour measures of one trial: what a herder does, measured alike on humans and agents.

Every measure is computed from positions only (no controller internals), so the same function
serves a lab recording of two people and a simulated trial of two agents. One trial's frames:
herder_pos (F, 2, 2) and target_pos (F, T, 2) in m, world frame; time_s (F,) in s (the lab's
clock is not exactly uniform, so durations use the recorded times). Angles are about the
containment centre.

- **completion time** (s): when the success hold was reached; none for a failed trial.
- **%OSC** (fraction): ``herding.measures.containment.osc_fraction`` of the trial.
- **herder speed** (m/s): |Δposition| / Δt of each herder, frame to frame.
- **pursued target**: in each frame, the target nearest to the herder among those outside the
  containment region and within ``reach`` of it (default: the repulsion distance, the range at
  which a herder moves a target at all); none otherwise. A position-only stand-in for the lab's
  hand-made ``TargetedTarget`` labels, which exist for human trials only.
- **distance behind the target** (m): the herder's offset from its pursued target along the
  line from the centre through the target, positive when the herder is farther out (behind
  the target, pushing it in). The DPMP aims at r_min = 0.062 m behind.
- **target switches** (1/s): how often the pursued target changes (frames with none are
  skipped, so losing and retaking the same target is no switch), per second of gathering time
  (frames with some target outside the region).
- **angular sweep** (deg): while all targets are contained, the peak-to-peak range of the
  herder's (unwrapped) angle about the centre over a window of ``window_s`` (the %OSC window)
  centred on the frame (shifted inwards at the ends). Coupled oscillatory containment sweeps
  about ±78°, i.e. ≈ 156°.
- **herder separation** (deg): the angle at the centre between the two herders, 0–180°; 180°
  when they hold opposite sides.

``trial_measures`` collects the samples of all of them for one trial; frame-level measures
are taken every ``SAMPLE_HOP_S`` (neighbouring frames say nearly the same thing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from herding.config import TaskConfig
from herding.errors import InputError
from herding.measures.containment import OSC_WINDOW_S, herder_angles, inside, osc_fraction

__all__ = [
    "MEASURES",
    "SAMPLE_HOP_S",
    "Measure",
    "angular_sweep",
    "behind_distance",
    "herder_separation",
    "herder_speed",
    "label_agreement",
    "pursued_targets",
    "switch_rate",
    "trial_measures",
]

SAMPLE_HOP_S = 0.1
"""Frame-level measures are sampled every this many seconds (every 5th frame at 50 Hz), s."""


@dataclass(frozen=True)
class Measure:
    """One behaviour measure: its key in ``trial_measures``, how to print it, what a sample is."""

    name: str
    label: str
    unit: str
    sample: str
    """What one sample is: per trial, per herder and trial, per herder and frame, ..."""


MEASURES: tuple[Measure, ...] = (
    Measure("completion_time", "completion time", "s", "successful trial"),
    Measure("osc", "%OSC", "fraction", "trial with contained frames"),
    Measure("speed", "herder speed", "m/s", "herder-frame (every 0.1 s)"),
    Measure("behind", "distance behind pursued target", "m", "herder-frame while pursuing"),
    Measure("switch_rate", "target switches", "1/s", "herder-trial with gathering time"),
    Measure("sweep", "angular sweep", "deg", "herder-frame while contained (every 0.1 s)"),
    Measure("separation", "herder separation", "deg", "frame (every 0.1 s)"),
)
"""The measures ``trial_measures`` returns, in report order."""


def herder_speed(herder_pos: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """(F − 1, 2) speed of each herder from frame k − 1 to k, m/s."""
    step = np.linalg.norm(np.diff(np.asarray(herder_pos, dtype=np.float64), axis=0), axis=-1)
    return cast(np.ndarray, step / np.diff(np.asarray(time_s, dtype=np.float64))[:, None])


def pursued_targets(
    herder_pos: np.ndarray, target_pos: np.ndarray, config: TaskConfig,
    reach: float | None = None,
) -> np.ndarray:
    """(F, 2) index of the target each herder pursues, −1 for none.

    The nearest target outside the containment region (``config.inside_rule``) within
    ``reach`` m of the herder (default ``config.repulsion_distance``).
    """
    reach = config.repulsion_distance if reach is None else reach
    target_pos = np.asarray(target_pos, dtype=np.float64)
    gap = target_pos[:, None, :, :] - np.asarray(herder_pos, dtype=np.float64)[:, :, None, :]
    dist = np.linalg.norm(gap, axis=-1)  # (F, 2, T)
    dist = np.where(inside(target_pos, config)[:, None, :], np.inf, dist)
    nearest = np.argmin(dist, -1)
    return np.where(np.min(dist, -1) <= reach, nearest, -1)


def behind_distance(
    herder_pos: np.ndarray, target_pos: np.ndarray, pursued: np.ndarray, config: TaskConfig
) -> np.ndarray:
    """(F, 2) how far each herder is behind its pursued target, m; NaN where it pursues none.

    (herder − target) · u with u the unit vector from the region centre to the target: > 0
    when the herder is farther from the centre than the target, on its line. A pursued target
    is outside the region, so u is defined.
    """
    pursued = np.asarray(pursued)
    target_pos = np.asarray(target_pos, dtype=np.float64)
    k = np.clip(pursued, 0, None)
    tgt = np.take_along_axis(target_pos, k[..., None], axis=1)  # (F, 2, 2): per herder
    out = tgt - np.array([config.region_x, config.region_y])
    norm = np.linalg.norm(out, axis=-1)
    u = out / np.where(norm > 0, norm, 1.0)[..., None]
    behind = np.sum((np.asarray(herder_pos, dtype=np.float64) - tgt) * u, -1)
    return np.where(pursued >= 0, behind, np.nan)


def switch_rate(pursued: np.ndarray, gathering: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """(2,) target switches per second of gathering time, per herder; NaN with no such time.

    pursued: (F, 2) from ``pursued_targets``; gathering: (F,) True where some target is
    outside the region. A switch is a change between consecutive frames that name a target.
    Gathering time: the durations t_k − t_{k−1} of the frames k ≥ 1 that are gathering.
    """
    pursued = np.asarray(pursued)
    duration = float(np.sum(np.diff(np.asarray(time_s, dtype=np.float64))[gathering[1:]]))
    out = np.full(2, np.nan)
    if duration > 0:
        for h in (0, 1):
            named = pursued[pursued[:, h] >= 0, h]
            out[h] = np.count_nonzero(np.diff(named)) / duration
    return out


def angular_sweep(
    herder_pos: np.ndarray, target_pos: np.ndarray, config: TaskConfig,
    window_s: float = OSC_WINDOW_S, hop: int = 1,
) -> np.ndarray:
    """(S, 2) peak-to-peak angle of each herder about the centre around contained frames, deg.

    One row per frame k with all targets inside and k divisible by ``hop``: the range of the
    herder's unwrapped angle over the ``window_s`` window centred on k (shifted inwards at the
    ends of the trial). A trial shorter than the window gives no rows.
    """
    theta = np.unwrap(herder_angles(np.asarray(herder_pos, dtype=np.float64), config), axis=0)
    n = theta.shape[0]
    w = round(window_s / config.dt)
    if w < 2:
        raise InputError(f"window_s={window_s!r} is shorter than 2 frames of dt={config.dt!r}")
    if n < w:
        return np.zeros((0, 2))
    frames = np.flatnonzero(np.all(inside(target_pos, config), -1))
    frames = frames[frames % hop == 0]
    starts = np.clip(frames - w // 2, 0, n - w)
    windows = sliding_window_view(theta, w, axis=0)[starts]  # (S, 2, w)
    return cast(np.ndarray, np.degrees(windows.max(-1) - windows.min(-1)))


def herder_separation(herder_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
    """(F,) angle at the region centre between the two herders, deg in [0, 180]."""
    rel = np.asarray(herder_pos, dtype=np.float64) - np.array([config.region_x, config.region_y])
    angle = np.arctan2(rel[..., 1], rel[..., 0])  # (F, 2)
    diff = np.abs(angle[:, 0] - angle[:, 1])
    return cast(np.ndarray, np.degrees(np.minimum(diff, 2.0 * np.pi - diff)))


def label_agreement(pursued: np.ndarray, labels: np.ndarray) -> tuple[int, int]:
    """(agreeing, compared) frame-herder cells where both ``pursued`` and ``labels`` (same
    shape, −1 = none) name a target, and how many of them name the same one."""
    both = (np.asarray(pursued) >= 0) & (np.asarray(labels) >= 0)
    return int(np.count_nonzero(both & (pursued == labels))), int(np.count_nonzero(both))


def trial_measures(
    herder_pos: np.ndarray,
    target_pos: np.ndarray,
    time_s: np.ndarray,
    config: TaskConfig,
    completion_time_s: float | None,
    osc_window_s: float = OSC_WINDOW_S,
) -> dict[str, np.ndarray]:
    """The samples of every measure in ``MEASURES`` for one trial: name → 1-D float array.

    completion_time_s: when the success hold was reached, s, or None for a failed trial.
    Frame-level measures keep the frames k divisible by round(SAMPLE_HOP_S / dt); undefined
    values (a failed trial's time, %OSC with no contained frame, ...) give no sample.
    """
    herder_pos = np.asarray(herder_pos, dtype=np.float64)
    target_pos = np.asarray(target_pos, dtype=np.float64)
    n = herder_pos.shape[0]
    hop = max(1, round(SAMPLE_HOP_S / config.dt))
    keep = np.arange(0, n, hop)
    osc = osc_fraction(herder_pos[:, None], target_pos[:, None], np.array([n - 1]), config,
                       osc_window_s)[0]
    pursued = pursued_targets(herder_pos, target_pos, config)
    gathering = ~np.all(inside(target_pos, config), -1)
    behind = behind_distance(herder_pos, target_pos, pursued, config)[keep]
    samples = {
        "completion_time": [] if completion_time_s is None else [completion_time_s],
        "osc": [osc],
        "speed": herder_speed(herder_pos, time_s)[keep[1:] - 1],
        "behind": behind,
        "switch_rate": switch_rate(pursued, gathering, time_s),
        "sweep": angular_sweep(herder_pos, target_pos, config, osc_window_s, hop),
        "separation": herder_separation(herder_pos, config)[keep],
    }
    out = {}
    for name, values in samples.items():
        flat = np.asarray(values, dtype=np.float64).ravel()
        out[name] = flat[np.isfinite(flat)]
    return out
