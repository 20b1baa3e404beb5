"""The hold measures (benchmarks/hold_probe.py) on hand-made trials with known values."""

from __future__ import annotations

import numpy as np
import pytest

from herding.config import preset
from tests.helpers import load_benchmark


def test_a_hand_made_hold_reads_its_distances_speeds_and_share():
    hp = load_benchmark("hold_probe")
    cfg = preset("lab-2020")
    f = 4
    targets = np.zeros((f, 2, 2))
    targets[:, 0, 0] = 0.03 + 0.0002 * np.arange(f)  # 3.0-3.6 cm out, 0.01 m/s
    targets[:, 1] = [0.0, -0.05]  # still, 5 cm out ...
    targets[2:, 1] = [0.0, -0.5]  # ... until it leaves the region at frame 2
    herders = np.zeros((f, 2, 2))
    herders[:, 0] = [0.13, 0.0]
    herders[:, 1] = [-0.12, 0.0]
    out = hp.hold([(targets, herders)], cfg.dt, cfg)
    assert out["contained"] == pytest.approx(2 / 4)
    assert out["herder_radius_cm"] == pytest.approx(12.5)
    assert out["hold_cm"] == pytest.approx((3.01 + 5.0) / 2)
    # only the step 0 -> 1 joins two contained frames (the step out, 1 -> 2, does not count)
    assert out["target_speed_m_s"] == pytest.approx(0.005)
    # a second trial pools its frames with the first's
    two = hp.hold([(targets, herders), (targets[:2], herders[:2])], cfg.dt, cfg)
    assert two["contained"] == pytest.approx(4 / 6)
    assert two["target_speed_m_s"] == pytest.approx(0.005)
    none = hp.hold([(targets[2:], herders[2:])], cfg.dt, cfg)
    assert none["contained"] == 0.0 and np.isnan(none["hold_cm"])
