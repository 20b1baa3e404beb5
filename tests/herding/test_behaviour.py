"""Behaviour measures and the W1 distance on hand-made trajectories with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from herding.config import preset
from herding.measures import (
    MEASURES,
    angular_sweep,
    behind_distance,
    bootstrap_distances,
    herder_separation,
    herder_speed,
    label_agreement,
    pursued_targets,
    switch_rate,
    trial_measures,
    wasserstein,
)

CFG = preset("lab-2020")  # region of radius 0.096 m at the origin; reach 0.12 m; dt 0.02 s
DT = CFG.dt


def circling(theta_deg: np.ndarray, radius: float = 0.2) -> np.ndarray:
    """(F, 2, 2): herder 0 at angle theta (deg, own frame: 0 = straight below the centre),
    herder 1 mirrored on the top side, both ``radius`` from the centre."""
    th = np.radians(theta_deg)
    h0 = np.stack([radius * np.sin(th), -radius * np.cos(th)], -1)
    return np.stack([h0, -h0], 1)


def contained(n_frames: int) -> np.ndarray:
    """(F, 4, 2): four targets resting at the centre."""
    return np.zeros((n_frames, 4, 2)) + np.array([[0.0, 0.0], [0.02, 0], [0, 0.02], [-0.02, 0]])


def test_herder_speed_uses_the_recorded_times():
    t = np.array([0.0, 0.02, 0.05, 0.06])
    herders = np.zeros((4, 2, 2))
    herders[:, 0] = t[:, None] * np.array([0.3, 0.4])  # 0.5 m/s
    herders[:, 1, 0] = [0.0, 0.0, 0.03, 0.03]  # still, 1 m/s over the uneven step, still
    speed = herder_speed(herders, t)
    np.testing.assert_allclose(speed[:, 0], 0.5)
    np.testing.assert_allclose(speed[:, 1], [0.0, 1.0, 0.0])


def test_pursued_target_is_the_nearest_outside_one_within_reach():
    herders = np.array([[[0.30, 0.0], [0.0, 0.45]], [[0.15, 0.0], [0.0, 0.45]]])
    targets = np.array([
        [[0.25, 0.0], [0.36, 0.0], [0.0, 0.0], [-0.5, 0.0]],  # 5 cm and 6 cm away: the first
        [[0.08, 0.0], [0.25, 0.0], [0.0, 0.0], [-0.5, 0.0]],  # 7 cm but inside; 10 cm: this
    ])
    got = pursued_targets(herders, targets, CFG)
    assert got.tolist() == [[0, -1], [1, -1]]  # herder 1 has nothing within 0.12 m
    assert pursued_targets(herders, targets, CFG, reach=0.08).tolist() == [[0, -1], [-1, -1]]


def test_distance_behind_the_target_is_along_the_line_from_the_centre():
    targets = np.array([[[0.3, 0.0], [0.0, -0.3]]] * 3)
    herders = np.array([[[0.35, 0.0], [0.0, -0.25]],  # 5 cm behind; 5 cm in front
                        [[0.30, 0.05], [0.0, -0.4]],  # beside it; 10 cm behind
                        [[0.0, 0.0], [0.0, 0.0]]])
    pursued = np.array([[0, 1], [0, 1], [-1, 1]])
    got = behind_distance(herders, targets, pursued, CFG)
    np.testing.assert_allclose(got[:2], [[0.05, -0.05], [0.0, 0.1]], atol=1e-12)
    assert math.isnan(got[2, 0]) and got[2, 1] == pytest.approx(-0.3)


def test_switch_rate_counts_changes_between_named_targets():
    pursued = np.array([[0, 2], [0, 2], [-1, 2], [0, 2], [1, -1], [1, -1], [-1, 3], [2, 3]])
    t = np.arange(8) * DT
    rate = switch_rate(pursued, np.ones(8, bool), t)
    # Herder 0: 0 0 · 0 1 1 · 2 → 2 switches; herder 1: 2 2 2 2 · · 3 3 → 1; over 7 × 0.02 s.
    np.testing.assert_allclose(rate, [2 / 0.14, 1 / 0.14])
    gathering = np.array([True] * 4 + [False] * 4)  # only 3 gathering steps count as time
    np.testing.assert_allclose(switch_rate(pursued, gathering, t), [2 / 0.06, 1 / 0.06])
    assert np.isnan(switch_rate(pursued, np.zeros(8, bool), t)).all()


def test_angular_sweep_of_a_sinusoid_and_of_a_full_circle():
    n = 500
    t = np.arange(n) * DT
    sweep = angular_sweep(circling(60.0 * np.sin(2 * np.pi * t)), contained(n), CFG)
    assert sweep.shape == (n, 2)
    # ±60° at 1 Hz sampled at 50 Hz: the frames nearest the peaks are 0.01 s off them.
    np.testing.assert_allclose(sweep, 120.0 * math.sin(math.radians(86.4)))  # t = 0.24 s
    # Going round at 90°/s across θ = ±180°: unwrapped, a 4 s window of 200 frames spans 199
    # steps of 1.8°.
    spin = angular_sweep(circling(90.0 * t + 100.0), contained(n), CFG, hop=5)
    assert spin.shape == (n // 5, 2)
    np.testing.assert_allclose(spin, 199 * 1.8)
    # No contained frame, or a trial shorter than the window: no samples.
    outside = contained(n) + 0.3
    assert angular_sweep(circling(0 * t), outside, CFG).shape == (0, 2)
    assert angular_sweep(circling(t[:100]), contained(100), CFG).shape == (0, 2)


def test_herder_separation():
    herders = np.array([[[0.3, 0.0], [-0.3, 0.0]], [[0.3, 0.0], [0.0, 0.3]],
                        [[-0.3, 0.05], [-0.3, -0.05]]])
    got = herder_separation(herders, CFG)
    np.testing.assert_allclose(got, [180.0, 90.0, 2 * math.degrees(math.atan2(0.05, 0.3))])
    apart = np.array([[[0.6, 0.0], [0.0, 0.0]]])
    assert herder_separation(apart, CFG)[0] == 0.0
    assert herder_separation(apart, CFG.replace(region_x=0.3))[0] == 180.0  # about the region


def test_label_agreement():
    rule = np.array([[0, -1], [1, 2], [3, 3]])
    labels = np.array([[0, 1], [2, 2], [-1, 3]])
    assert label_agreement(rule, labels) == (3, 4)


def test_trial_measures_collects_every_measure():
    n = 401  # 8 s at 50 Hz
    t = np.arange(n) * DT
    herders = circling(60.0 * np.sin(2 * np.pi * t))
    targets = contained(n)
    targets[:100, 0] = [0.0, -0.25]  # one target outside for 2 s, below herder 0's path
    m = trial_measures(herders, targets, t, CFG, completion_time_s=7.5)
    assert list(m) == [x.name for x in MEASURES]
    assert m["completion_time"].tolist() == [7.5]
    assert m["osc"][0] == pytest.approx(1.0)  # a 1 Hz oscillation throughout the containment
    assert m["speed"].size == 2 * 80  # frames 5, 10, .., 400
    assert m["separation"].size == 81 and np.allclose(m["separation"], 180.0)
    assert m["sweep"].size == 2 * len(range(100, n, 5))
    assert m["switch_rate"].tolist() == [0.0, 0.0]  # herder 0 only ever pursues target 0
    # Herder 0 passes 5 cm in front of it (nearer the centre) and pursues it within 0.12 m.
    assert m["behind"].size > 0 and np.all(m["behind"] >= -0.12)
    assert m["behind"].min() == pytest.approx(-0.05)
    failed = trial_measures(herders, targets, t, CFG, completion_time_s=None)
    assert failed["completion_time"].size == 0


def test_wasserstein_known_values():
    rng = np.random.default_rng(0)
    a = rng.normal(size=200)
    assert wasserstein(a, a + 0.7) == pytest.approx(0.7)
    assert wasserstein(a, a) == 0.0
    assert wasserstein([0.0, 1.0], [0.5]) == pytest.approx(0.5)
    assert wasserstein([0.0, 0.0, 1.0], [1.0]) == pytest.approx(2 / 3)
    assert wasserstein([3.0], [1.0]) == wasserstein([1.0], [3.0]) == pytest.approx(2.0)
    assert math.isnan(wasserstein([], [1.0]))


def test_bootstrap_resamples_whole_trials_reproducibly():
    ref = [np.array([0.0, 0.1]), np.array([0.2])]
    far = [np.array([5.0]), np.array([5.1, 5.2])]
    empty: list[np.ndarray] = [np.zeros(0)]
    a = bootstrap_distances(ref, [ref, far, empty, []], 50, np.random.default_rng(3))
    b = bootstrap_distances(ref, [ref, far, empty, []], 50, np.random.default_rng(3))
    assert a.shape == (50, 4) and np.array_equal(a, b, equal_nan=True)
    assert np.all((a[:, 1] > 4.7) & (a[:, 1] < 5.3))
    assert np.all(a[:, 0] <= 0.2) and np.isnan(a[:, 2:]).all()
    with pytest.raises(ValueError, match="no trials"):
        bootstrap_distances([], [ref], 5, np.random.default_rng(0))
