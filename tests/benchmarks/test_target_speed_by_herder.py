"""Target speed by the nearest herder's distance (benchmarks/target_speed_by_herder.py), on a
hand-made trial with known speeds and distances."""

from __future__ import annotations

import numpy as np

from herding.config import preset
from tests.helpers import load_benchmark

CFG = preset("lab-2020")


def _scene(frames: int, herder_y: float, targets: int) -> tuple[np.ndarray, ...]:
    """Frame times (s), herder 0 still at (0, herder_y) and herder 1 far off in a corner,
    and a (frames, targets, 2) array of target positions at the centre to fill in, m."""
    herders = np.zeros((frames, 2, 2))
    herders[:, 0] = [0.0, herder_y]
    herders[:, 1] = [0.8, 0.4]
    return np.arange(frames) * 0.02, herders, np.zeros((frames, targets, 2))


def test_a_hand_made_trial_lands_in_its_bins_at_its_speeds():
    tsh = load_benchmark("target_speed_by_herder")
    f, cfg = 11, CFG
    time_s, herders, targets = _scene(f, -0.10, 2)  # herder 0 10 cm below the centre
    targets[:, 0, 0] = 0.001 * np.arange(f)  # 0.05 m/s along x, about 10 cm from herder 0
    targets[:, 1] = [-0.5, 0.3]  # still, outside the region, 0.3-2 m from both herders
    rows = tsh.pooled([tsh.speeds_by_distance(herders, targets, time_s, cfg)])
    by_bin = {(r["from_m"], r["to_m"]): r for r in rows}
    moving = by_bin[(0.09, 0.12)]
    assert moving["n"] == f - 1 and abs(moving["median_m_s"] - 0.05) < 1e-12
    assert moving["contained_n"] == 0  # the other target is out: no frame has every one inside
    still = by_bin[(0.30, 2.0)]
    assert still["n"] == f - 1 and still["median_m_s"] == 0.0
    assert sum(r["n"] for r in rows) == 2 * (f - 1)
    assert by_bin[(0.0, 0.03)]["median_m_s"] is None
    # alone, the moving target is inside the region in every frame: all its frames count
    alone = tsh.pooled([tsh.speeds_by_distance(herders, targets[:, :1], time_s, cfg)])
    held = {(r["from_m"], r["to_m"]): r for r in alone}[(0.09, 0.12)]
    assert held["contained_n"] == f - 1 and abs(held["contained_median_m_s"] - 0.05) < 1e-12


def test_contained_targets_are_split_by_their_nearest_neighbour():
    tsh = load_benchmark("target_speed_by_herder")
    f, cfg = 6, CFG
    time_s, herders, targets = _scene(f, -0.12, 3)  # 10-12 cm away: inside HELD_AWAY_M
    targets[:, 0, 0] = -0.0125 + 0.0005 * np.arange(f)  # 0.025 m/s, touching target 1
    targets[:, 1, 0] = 0.0125
    targets[:, 2] = [0.05, -0.03]  # 4.8 cm and more from both: alone
    rows = tsh.pooled_by_neighbour([tsh.speeds_by_neighbour(herders, targets, time_s, cfg)])
    touching, between, alone = rows
    assert touching["n"] == 2 * (f - 1) and abs(touching["median_m_s"] - 0.0125) < 1e-12
    assert between["n"] == 0 and between["median_m_s"] is None
    assert alone["n"] == f - 1 and alone["median_m_s"] == 0.0
