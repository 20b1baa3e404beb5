"""Tests of the differences the reports show, with effect sizes (numpy only).

- **Success** (k₁ of n₁ against k₂ of n₂): Fisher's exact test, two-sided (the sum of the
  hypergeometric probabilities of the tables no more likely than the one observed), and the
  difference of the rates with Newcombe's hybrid score 95 % interval (from the two Wilson
  intervals; Newcombe 1998, method 10).
- **Continuous measures** (completion times, %OSC, behaviour measures, one value per trial):
  a two-sided permutation test of the difference of medians (``PERMUTATIONS`` random relabellings
  from a seeded generator; p = (hits + 1) / (permutations + 1)), with the difference of medians
  and Cliff's delta (P(a > b) − P(a < b), in [−1, 1]; |δ| < 0.147 negligible, < 0.33 small,
  < 0.474 medium, else large, after Romano et al. 2006) as effect sizes.

p-values are per comparison, not corrected for the number of comparisons a report makes; a
report says how many it makes (``holm`` gives the Holm-adjusted values).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "PERMUTATIONS",
    "cliffs_delta",
    "compare_success",
    "compare_values",
    "fisher_exact",
    "format_p",
    "holm",
    "p_text",
    "permutation_test",
    "success_difference_interval",
    "wilson",
]

PERMUTATIONS = 10_000
"""Random relabellings per permutation test."""


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _log_choose(n: int, k: int | np.integer[Any]) -> float:
    return math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)


def fisher_exact(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p of Fisher's exact test that two binomial rates are equal."""
    if not (0 <= k1 <= n1 and 0 <= k2 <= n2) or n1 + n2 == 0:
        raise ValueError(f"not a 2×2 table: {k1}/{n1} against {k2}/{n2}")
    total, n = k1 + k2, n1 + n2
    ks = np.arange(max(0, total - n2), min(total, n1) + 1)
    logp = np.array([_log_choose(n1, k) + _log_choose(n2, total - k) for k in ks])
    logp -= _log_choose(n, total)
    observed = logp[ks == k1][0]
    return float(min(1.0, np.exp(logp[logp <= observed + 1e-7]).sum()))


def success_difference_interval(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """Newcombe's 95 % interval of p₁ − p₂ (method 10: from the Wilson intervals)."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson(k1, n1)
    l2, u2 = wilson(k2, n2)
    d = p1 - p2
    return (d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2),
            d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2))


def cliffs_delta(a: np.ndarray, b: np.ndarray) -> float:
    """P(a > b) − P(a < b) over all pairs of one value of each (NaN if either is empty)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size == 0 or b.size == 0:
        return math.nan
    return float(np.sign(a[:, None] - b[None, :]).mean())


def permutation_test(a: np.ndarray, b: np.ndarray, seed: int = 0,
                     permutations: int = PERMUTATIONS) -> float:
    """Two-sided p that median(a) − median(b) is as far from 0 under random relabelling."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size == 0 or b.size == 0:
        return math.nan
    both = np.concatenate([a, b])
    observed = abs(np.median(a) - np.median(b))
    rng = np.random.default_rng(seed)
    shuffled = rng.permuted(np.tile(both, (permutations, 1)), axis=1)
    diffs = np.abs(np.median(shuffled[:, :a.size], 1) - np.median(shuffled[:, a.size:], 1))
    return float((np.sum(diffs >= observed - 1e-12) + 1) / (permutations + 1))


def _magnitude(delta: float) -> str | None:
    if not math.isfinite(delta):
        return None
    d = abs(delta)
    return ("negligible" if d < 0.147 else "small" if d < 0.33 else "medium" if d < 0.474
            else "large")


def compare_success(a: Sequence[bool] | np.ndarray, b: Sequence[bool] | np.ndarray
                    ) -> dict[str, Any]:
    """Success of a against b: the rates, their difference with its 95 % interval, Fisher's
    p."""
    k1, n1, k2, n2 = int(np.sum(a)), len(a), int(np.sum(b)), len(b)
    lo, hi = success_difference_interval(k1, n1, k2, n2)
    return {"a": k1 / n1, "b": k2 / n2, "difference": k1 / n1 - k2 / n2, "ci95": [lo, hi],
            "p_fisher": fisher_exact(k1, n1, k2, n2), "n": [n1, n2]}


def compare_values(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray,
                   seed: int = 0) -> dict[str, Any]:
    """One measure of a against b (NaNs dropped): medians, their difference, Cliff's delta
    with its magnitude, the permutation p."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return {"median_a": None, "median_b": None, "difference_of_medians": None,
                "cliffs_delta": None, "magnitude": None, "p_permutation": None,
                "n": [int(a.size), int(b.size)]}
    delta = cliffs_delta(a, b)
    return {"median_a": float(np.median(a)), "median_b": float(np.median(b)),
            "difference_of_medians": float(np.median(a) - np.median(b)),
            "cliffs_delta": delta, "magnitude": _magnitude(delta),
            "p_permutation": permutation_test(a, b, seed), "n": [int(a.size), int(b.size)]}


def holm(pvalues: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjustment of a family of p-values (None stays None)."""
    given = sorted((float(p), i) for i, p in enumerate(pvalues)
                   if p is not None and math.isfinite(p))
    out: list[float | None] = [None] * len(pvalues)
    running = 0.0
    for rank, (p, i) in enumerate(given):
        running = max(running, min(1.0, (len(given) - rank) * p))
        out[i] = running
    return out


def format_p(p: float | None) -> str:
    """A p-value for a table: '<0.001' below 0.001, else 3 decimals; '—' if none."""
    if p is None or not math.isfinite(p):
        return "—"
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def p_text(p: float | None) -> str:
    """'p=0.012', 'p<0.001' or 'p=—'."""
    text = format_p(p)
    return f"p{text}" if text.startswith("<") else f"p={text}"
