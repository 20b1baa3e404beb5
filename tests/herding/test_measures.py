"""Measures on hand-made trajectories: containment, %OSC, reward."""

from __future__ import annotations

import numpy as np
import pytest

from herding.config import preset
from herding.measures import (
    containment_fraction,
    frame_reward,
    herder_angles,
    inside,
    inside_xy,
    osc_fraction,
    oscillating,
    trial_return,
)


def test_inside_rules():
    touching = preset("paper")
    centre = preset("paper", inside_rule="centre")
    pts = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.108], [0.0, 0.109]])
    assert inside(pts, touching).tolist() == [True, True, True, False]
    assert inside(pts, centre).tolist() == [True, False, False, False]


def test_reward_per_frame():
    cfg = preset("paper")
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, -0.3], [0.01, 0.01]])
    assert frame_reward(pts, cfg) == pytest.approx(0.01 - 0.005 - 0.003 + 0.01)


def test_oscillation_threshold_on_sinusoids():
    dt = 0.02
    t = np.arange(1000) * dt
    series = np.stack([np.sin(2 * np.pi * f * t) for f in (0.25, 0.4, 0.6, 0.9, 2.0)], 1)
    series[:, 1] += 0.3 * t  # a drift is detrended away
    osc = oscillating(series, dt, window_s=4.0)
    assert osc.shape == series.shape
    assert not osc[:, 0].any()
    assert not osc[:, 1].any()
    assert osc[:, 2:].all()
    # A longer window resolves closer to the threshold.
    close = np.stack([np.sin(2 * np.pi * f * t) for f in (0.45, 0.55)], 1)
    osc = oscillating(close, dt, window_s=8.0)
    assert not osc[:, 0].any() and osc[:, 1].all()


def test_short_series_never_oscillates_and_window_validated():
    assert not oscillating(np.sin(np.arange(50)), 0.02, window_s=4.0).any()
    with pytest.raises(ValueError, match="window_s"):
        oscillating(np.zeros((100, 1)), 0.02, window_s=0.05)


def _trajectory(freq_hz: float, frames: int = 800):
    """Herders sweeping their own side at freq_hz; targets contained for the second half."""
    cfg = preset("paper")
    t = np.arange(frames) * cfg.dt
    th = 1.2 * np.sin(2 * np.pi * freq_hz * t)
    r = 0.15
    h0 = np.stack([r * np.sin(th), -r * np.cos(th)], -1)
    herders = np.stack([h0, -h0], 1)[:, None]  # (F, 1, 2, 2)
    targets = np.full((frames, 1, 4, 2), 0.3)
    targets[frames // 2 :] = 0.0
    return cfg, herders, targets, np.array([frames - 1])


def test_osc_fraction_on_hand_made_trials():
    cfg, h, tp, length = _trajectory(1.0)
    assert osc_fraction(h, tp, length, cfg)[0] == pytest.approx(1.0)
    cfg, h, tp, length = _trajectory(0.2)
    assert osc_fraction(h, tp, length, cfg)[0] == pytest.approx(0.0)
    # Never contained → undefined.
    assert np.isnan(osc_fraction(h, np.full_like(tp, 0.3), length, cfg)[0])
    assert containment_fraction(tp, length, cfg)[0] == pytest.approx(400 / 799)


def test_a_trial_return_sums_the_reward_of_its_own_frames():
    cfg = preset("paper")
    tp = np.zeros((4, 2, 1, 2))  # 3 frames after the start, 2 worlds, one target
    tp[0] = 5.0  # the start earns nothing
    tp[1:, 0, 0] = [[0.5, 0.0], [0.0, 0.0], [0.0, 0.3]]  # world 0: out 0.5, in, out 0.3
    tp[1:, 1, 0] = [[0.0, 0.0], [0.4, 0.0], [0.4, 0.0]]  # world 1 ran 1 frame: its rows repeat
    got = trial_return(tp, np.array([3, 1]), cfg)
    assert got == pytest.approx([-0.005 + 0.01 - 0.003, 0.01])


def test_herder_angles_in_own_frames():
    cfg = preset("paper")
    pos = np.array([[[0.0, -0.2], [0.0, 0.2]], [[0.2, 0.0], [-0.2, 0.0]]])
    th = herder_angles(pos, cfg)
    assert th[0] == pytest.approx([0.0, 0.0])
    assert th[1] == pytest.approx([np.pi / 2, np.pi / 2])


def test_inside_xy_gives_insides_answer_on_python_floats_at_the_boundary_too():
    config = preset("paper")
    rng = np.random.default_rng(5)
    r = config.inside_radius
    angles = rng.uniform(0, 2 * np.pi, 400)
    radii = np.concatenate([rng.uniform(0, 2 * r, 200),  # around the edge, and on it to the bit
                            r * np.array([1.0 - 1e-16, 1.0, 1.0 + 1e-16] * 66 + [1.0, 1.0])])
    pts = np.stack([config.region_x + radii * np.cos(angles),
                    config.region_y + radii * np.sin(angles)], -1)
    expected = inside(pts, config).tolist()
    assert inside_xy(pts.tolist(), config) == expected
    assert 0 < sum(expected) < len(expected)
