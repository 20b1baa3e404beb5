"""The hold measures (benchmarks/hold_probe.py) on a hand-made trial with known values."""

from __future__ import annotations

import numpy as np
import pytest

from herding.config import preset
from tests.helpers import load_benchmark


def test_a_hand_made_hold_reads_its_distances_speeds_and_share():
    hp = load_benchmark("hold_probe")
    cfg = preset("lab-2020")
    f = 11
    targets = np.zeros((f, 1, 2, 2))
    targets[:, 0, 0, 0] = 0.03 + 0.0002 * np.arange(f)  # 3.0-3.2 cm out, 0.01 m/s
    targets[:, 0, 1] = [0.0, -0.05]  # still, 5 cm out
    targets[8:, 0, 1] = [0.0, -0.5]  # ... until it leaves the region at frame 8
    herders = np.zeros((f, 1, 2, 2))
    herders[:, 0, 0] = [0.13, 0.0]
    herders[:, 0, 1] = [-0.12, 0.0]
    out = hp.hold(targets, herders, cfg.dt, cfg)
    assert out["contained"] == pytest.approx(8 / 11)
    assert out["herder_radius_cm"] == pytest.approx(12.5)
    assert out["hold_cm"] == pytest.approx((3.0 + 0.02 * np.arange(8).mean() + 5.0) / 2)
    # frames 0-6 to their next frame: target 0 at 0.01 m/s, target 1 still: mean 0.005
    assert out["target_speed_m_s"] == pytest.approx(0.005)
    none = hp.hold(targets[8:], herders[8:], cfg.dt, cfg)
    assert none["contained"] == 0.0 and np.isnan(none["hold_cm"])
