"""Containment, %OSC and the per-frame reward (MODEL.md §4–5).

Containment: a target is inside by ``config.inside_rule``. Success: all targets inside
continuously for ``config.success_hold_s``; the completion time is when that hold is reached.
%OSC: the fraction of the all-contained time in which a herder oscillates, i.e. the dominant
frequency of its angular position about the centre, over a sliding window (linearly detrended,
Hann-tapered, zero-padded), is above a threshold (0.5 Hz); averaged over both herders.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import cast

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from herding.config import TaskConfig
from herding.errors import InputError
from herding.frames import SIGN, to_polar

__all__ = [
    "OSC_THRESHOLD_HZ",
    "OSC_WINDOW_S",
    "containment_fraction",
    "frame_reward",
    "herder_angles",
    "inside",
    "inside_xy",
    "osc_fraction",
    "oscillating",
    "trial_return",
]

OSC_WINDOW_S = 4.0
"""Default %OSC window, s. [inferred] PNAS does not publish its window length."""
OSC_THRESHOLD_HZ = 0.5
"""A herder oscillates when its dominant frequency is above this, Hz (PNAS)."""


def inside(target_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
    """(..., T) True where a target at ``target_pos`` (..., T, 2), m, counts as inside."""
    dx = target_pos[..., 0] - config.region_x
    dy = target_pos[..., 1] - config.region_y
    return cast(np.ndarray, dx * dx + dy * dy <= config.inside_radius**2)


def inside_xy(target_xy: Iterable[Sequence[float]], config: TaskConfig) -> list[bool]:
    """``inside`` for one world's targets given as Python floats ([[x, y], ...], m): the same
    operations in the same order on the same doubles, so the same answer, without numpy's
    cost per call, which on a few targets is ten times the work (a live frame's colours)."""
    cx, cy, r2 = config.region_x, config.region_y, config.inside_radius**2
    return [(x - cx) * (x - cx) + (y - cy) * (y - cy) <= r2 for x, y in target_xy]


def frame_reward(target_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
    """The paper's reward for one frame, per herder: (...) from target_pos (..., T, 2).

    Each target outside the region adds −0.01 × its distance from the centre (m); each inside
    adds +0.01.
    """
    dx = target_pos[..., 0] - config.region_x
    dy = target_pos[..., 1] - config.region_y
    dist = np.sqrt(dx * dx + dy * dy)
    ins = dist * dist <= config.inside_radius**2
    return cast(np.ndarray, np.sum(np.where(ins, 0.01, -0.01 * dist), -1))


def trial_return(target_pos: np.ndarray, length: np.ndarray, config: TaskConfig) -> np.ndarray:
    """(B,) each trial's return per herder: ``frame_reward`` summed over its frames 1..length
    (the reward a learner earns for the frames a trial ran), undiscounted.

    target_pos: (F, B, T, 2) frames of a rollout (frame 0 the start); length: (B,) frames run.
    """
    valid = _valid(length, target_pos.shape[0])
    return cast(np.ndarray, np.sum(np.where(valid, frame_reward(target_pos, config), 0.0), 0))


def _valid(length: np.ndarray, n_frames: int) -> np.ndarray:
    """(F, B) True for frames 1..length of each trial (frame 0 is the start)."""
    k = np.arange(n_frames)[:, None]
    return (k >= 1) & (k <= length[None, :])


def containment_fraction(
    target_pos: np.ndarray, length: np.ndarray, config: TaskConfig
) -> np.ndarray:
    """(B,) fraction of each trial's frames with all targets inside.

    target_pos: (F, B, T, 2) frames of a rollout (frame 0 the start); length: (B,) frames run.
    """
    allin = np.all(inside(target_pos, config), -1)
    valid = _valid(length, target_pos.shape[0])
    return cast(np.ndarray, np.sum(allin & valid, 0) / np.maximum(length, 1))


def herder_angles(herder_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
    """(..., 2) each herder's angle about the centre in its own frame, rad (θ = 0: own side)."""
    centre = np.array([config.region_x, config.region_y])
    out = []
    for h in (0, 1):
        _, th = to_polar(herder_pos[..., h, :] * SIGN[h], centre * SIGN[h])
        out.append(th)
    return np.stack(out, -1)


def oscillating(
    theta: np.ndarray,
    dt: float,
    window_s: float = OSC_WINDOW_S,
    threshold_hz: float = OSC_THRESHOLD_HZ,
    hop: int = 5,
) -> np.ndarray:
    """(F, N) True where the series ``theta`` (F, N) oscillates around that frame.

    The spectrum is taken over a window of ``window_s`` centred on the frame (shifted inwards
    at the ends), every ``hop`` frames; a frame in between takes the nearest evaluated window.
    A series shorter than the window never counts as oscillating. theta in rad, dt in s.
    """
    theta = np.asarray(theta, dtype=np.float64)
    n_frames = theta.shape[0]
    w = round(window_s / dt)
    if w < 4:
        raise InputError(f"window_s={window_s!r} is shorter than 4 frames of dt={dt!r}")
    out = np.zeros(theta.shape, dtype=bool)
    if n_frames < w:
        return out
    starts = np.arange(0, n_frames - w + 1, hop)
    wins = sliding_window_view(theta, w, axis=0)[starts]  # (S, N, w)
    t = np.arange(w) - (w - 1) / 2.0
    detr = wins - wins.mean(-1, keepdims=True)
    detr = detr - (detr @ t / (t @ t))[..., None] * t
    nfft = max(1024, 1 << int(np.ceil(np.log2(4 * w))))
    power = np.abs(np.fft.rfft(detr * np.hanning(w), n=nfft)) ** 2
    freqs = np.fft.rfftfreq(nfft, dt)
    peak = freqs[1 + np.argmax(power[..., 1:], -1)]  # (S, N), DC excluded
    osc = (peak > threshold_hz) & (power[..., 1:].max(-1) > 0)
    # Frame k uses the window starting nearest to k − w/2.
    nearest = np.clip(np.rint((np.arange(n_frames) - w / 2) / hop), 0, len(starts) - 1)
    return cast(np.ndarray, osc[nearest.astype(int)])


def osc_fraction(
    herder_pos: np.ndarray,
    target_pos: np.ndarray,
    length: np.ndarray,
    config: TaskConfig,
    window_s: float = OSC_WINDOW_S,
    threshold_hz: float = OSC_THRESHOLD_HZ,
) -> np.ndarray:
    """(B,) %OSC as a fraction: contained frames in which a herder oscillates, mean of both.

    herder_pos: (F, B, 2, 2), target_pos: (F, B, T, 2), length: (B,). NaN for a trial with no
    all-contained frame. Each trial's spectrum uses only its own frames 0..length.
    """
    theta = herder_angles(herder_pos, config)  # (F, B, 2)
    allin = np.all(inside(target_pos, config), -1) & _valid(length, target_pos.shape[0])
    out = np.full(theta.shape[1], np.nan)
    for b in range(theta.shape[1]):
        n = int(length[b]) + 1
        contained = allin[:n, b]
        if not contained.any():
            continue
        osc = oscillating(theta[:n, b], config.dt, window_s, threshold_hz)  # (n, 2)
        out[b] = osc[contained].mean()
    return out
