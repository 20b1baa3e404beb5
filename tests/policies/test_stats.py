"""The statistics behind the reports' comparisons, against values worked out by hand or
published."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.stats import (
    cliffs_delta,
    compare_success,
    compare_values,
    fisher_exact,
    holm,
    permutation_test,
    success_difference_interval,
)


def test_fisher_exact_matches_the_textbook_tables():
    assert fisher_exact(3, 4, 1, 4) == pytest.approx(0.4857, abs=1e-4)  # the lady tasting tea
    assert fisher_exact(10, 10, 0, 10) == pytest.approx(2 / math.comb(20, 10), rel=1e-9)
    assert fisher_exact(5, 10, 5, 10) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        fisher_exact(5, 4, 1, 4)


def test_newcombes_interval_of_a_difference_of_rates():
    lo, hi = success_difference_interval(56, 70, 48, 80)  # Newcombe 1998, example (a)
    assert lo == pytest.approx(0.0524, abs=1e-3) and hi == pytest.approx(0.3339, abs=1e-3)
    r = compare_success([True] * 60, [True] * 38 + [False] * 22)
    assert r["difference"] == pytest.approx(22 / 60) and r["p_fisher"] < 1e-6
    assert r["ci95"][0] > 0


def test_cliffs_delta_and_the_permutation_test():
    assert cliffs_delta(np.array([4.0, 5.0]), np.array([1.0, 2.0])) == 1.0
    assert cliffs_delta(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0])) == 0.0
    rng = np.random.default_rng(1)
    a, b = rng.normal(0, 1, 40), rng.normal(0, 1, 40)
    assert permutation_test(a, b + 2.0) < 0.001
    assert permutation_test(a, b) > 0.05
    r = compare_values(a + 2.0, [*b, np.nan])
    assert r["magnitude"] == "large" and r["n"] == [40, 40] and r["cliffs_delta"] > 0.8
    assert compare_values([], b)["p_permutation"] is None


def test_holm_adjusts_step_down_and_keeps_missing_values():
    assert holm([0.01, 0.04, 0.03, None]) == pytest.approx([0.03, 0.06, 0.06, None])
