"""The contained-target calibration's statistics (benchmarks/contained_calibration.py), on
hand-made samples with known differences."""

from __future__ import annotations

import numpy as np
import pytest

from herding.calibration import ContainedSamples
from tests.helpers import load_benchmark


def test_a_known_offset_reads_exactly_with_a_degenerate_interval():
    cc = load_benchmark("contained_calibration")
    rng = np.random.default_rng(3)
    samples = []
    for _ in range(6):
        rec = rng.uniform(0.0, 0.08, 200)
        samples.append(ContainedSamples(rec + 0.01, rec, 3))
    out = cc.differences(samples, [1, 1, 2, 2, 3, 3], np.random.default_rng(0), resamples=200)
    assert out["groups"] == 3 and out["windows"] == 18
    for q in ("p50", "p95"):
        assert out[f"difference_{q}"] == pytest.approx(0.01, abs=1e-12)
        lo, hi = out[f"difference_{q}_ci95"]
        assert lo == pytest.approx(0.01, abs=1e-12) and hi == pytest.approx(0.01, abs=1e-12)


def test_the_interval_resamples_groups_not_samples():
    """One group far off and one on target: resampling the two groups spans both; resampling
    their 2,000 samples one by one would give a narrow interval around the pooled value."""
    cc = load_benchmark("contained_calibration")
    base = np.linspace(0.0, 0.08, 1000)
    samples = [ContainedSamples(base + 0.02, base, 1), ContainedSamples(base, base, 1)]
    out = cc.differences(samples, ["a", "b"], np.random.default_rng(0), resamples=400)
    lo, hi = out["difference_p50_ci95"]
    assert lo == pytest.approx(0.0, abs=1e-9) and hi == pytest.approx(0.02, abs=1e-9)
    assert 0.0 < out["difference_p50"] < 0.02


def test_every_trial_of_a_drawn_group_is_pooled():
    """Group a holds two trials (offsets 0 and 0.02, equal sizes) and group b one (0.02): a
    resample of only a's reads a's pooled difference, which only pooling both its trials
    gives (its first trial alone would read 0)."""
    cc = load_benchmark("contained_calibration")
    base = np.linspace(0.0, 0.08, 1001)
    samples = [ContainedSamples(base, base, 1), ContainedSamples(base + 0.02, base, 1),
               ContainedSamples(base + 0.02, base, 1)]
    out = cc.differences(samples, ["a", "a", "b"], np.random.default_rng(0), resamples=400)
    pooled_a = np.percentile(np.concatenate([base, base + 0.02]), 50) - np.percentile(
        np.concatenate([base, base]), 50)
    lo, hi = out["difference_p50_ci95"]
    assert lo == pytest.approx(pooled_a, abs=1e-9) and hi == pytest.approx(0.02, abs=1e-9)
