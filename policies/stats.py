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

- **Paired designs** (two agents on the same seeds in the same order, ``is_paired``; read
  from the data, never assumed): success by McNemar's exact test on the discordant pairs
  (``mcnemar_exact``) with Newcombe's paired interval; continuous measures by the paired
  permutation (sign-flip) test of the mean difference (``sign_flip_test``). The unpaired
  figures stay beside them, and every result says its ``design``.
- **Completion time as a censored outcome**: a failure is censored at the trial length
  (``censored``); Kaplan–Meier medians with Brookmeyer–Crowley intervals (``km_median``), the
  restricted mean survival time up to the trial length (``rmst``, s) and the difference of
  two groups' RMST, tested by a z on the Greenwood variances with the log-rank test beside it
  (unpaired) or by the sign-flip test (paired) (``compare_censored``).
- **Clustered trials** (people in pairs): ``cluster_resample`` draws a bootstrap replicate by
  cluster, so a pair's trials are never split; ``compare_success_clustered`` widens the
  success intervals by the design effect of the clustering.

p-values are per comparison, not corrected for the number of comparisons a report makes; a
report says how many it makes (``holm`` gives the Holm-adjusted values).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from herding.errors import InputError

__all__ = [
    "PERMUTATIONS",
    "censored",
    "cliffs_delta",
    "cluster_resample",
    "common_follow_up",
    "compare_censored",
    "compare_success",
    "compare_success_by_design",
    "compare_success_clustered",
    "compare_success_paired",
    "compare_values",
    "compare_values_paired",
    "design_effect",
    "fisher_exact",
    "format_p",
    "holm",
    "intracluster_correlation",
    "is_paired",
    "kaplan_meier",
    "km_median",
    "logrank",
    "mcnemar_exact",
    "p_text",
    "paired_success_interval",
    "permutation_test",
    "rmst",
    "sign_flip_test",
    "success_difference_interval",
    "wilson",
]

PERMUTATIONS = 10_000
"""Random relabellings per permutation test."""


def wilson(successes: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default); successes and
    n may be effective (non-integer) counts (``compare_success_clustered``)."""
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
        raise InputError(f"not a 2×2 table: {k1}/{n1} against {k2}/{n2}")
    total, n = k1 + k2, n1 + n2
    ks = np.arange(max(0, total - n2), min(total, n1) + 1)
    logp = np.array([_log_choose(n1, k) + _log_choose(n2, total - k) for k in ks])
    logp -= _log_choose(n, total)
    observed = logp[ks == k1][0]
    return float(min(1.0, np.exp(logp[logp <= observed + 1e-7]).sum()))


def success_difference_interval(k1: float, n1: float, k2: float, n2: float
                                ) -> tuple[float, float]:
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


# ------------------------------------------------------------------------ paired designs
def is_paired(seeds_a: Sequence[int], seeds_b: Sequence[int]) -> bool:
    """Whether two sets of trials form a paired design: the same seeds in the same order
    (trial i of each started from the same world), at least one trial. Read from the data,
    never assumed."""
    return len(seeds_a) > 0 and [int(s) for s in seeds_a] == [int(s) for s in seeds_b]


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided p of McNemar's exact test on a paired 2×2 table's discordant pairs.

    a_only: pairs where a succeeded and b failed; b_only: the reverse. Under H₀ (equal rates)
    a_only ~ Binomial(a_only + b_only, ½), and p = min(1, 2 · P(X ≤ min(a_only, b_only)));
    p = 1 with no discordant pair. The concordant pairs carry no information on the
    difference."""
    if a_only < 0 or b_only < 0:
        raise InputError(f"discordant counts must be >= 0, got {a_only}, {b_only}")
    n, k = a_only + b_only, min(a_only, b_only)
    if n == 0:
        return 1.0
    tail = sum(math.exp(_log_choose(n, i) - n * math.log(2.0)) for i in range(k + 1))
    return float(min(1.0, 2.0 * tail))


def paired_success_interval(both: int, a_only: int, b_only: int, neither: int,
                            z: float = 1.96) -> tuple[float, float]:
    """Newcombe's 95 % interval of p_a − p_b from paired data (Newcombe 1998, Stat Med 17:2635,
    method 10: the two Wilson intervals combined with the table's φ correlation).

    With n pairs, P_a = (both + a_only)/n, P_b = (both + b_only)/n, Wilson (l_a, u_a),
    (l_b, u_b) and φ = (both·neither − a_only·b_only) / √(product of the four margins)
    (0 where a margin is 0): lower = Δ − √((P_a−l_a)² − 2φ(P_a−l_a)(u_b−P_b) + (u_b−P_b)²),
    upper = Δ + √((u_a−P_a)² − 2φ(u_a−P_a)(P_b−l_b) + (P_b−l_b)²). φ = 0 gives the unpaired
    interval (``success_difference_interval``)."""
    n = both + a_only + b_only + neither
    ka, kb = both + a_only, both + b_only
    pa, pb = ka / n, kb / n
    la, ua = wilson(ka, n, z)
    lb, ub = wilson(kb, n, z)
    margins = (both + a_only) * (b_only + neither) * (both + b_only) * (a_only + neither)
    phi = (both * neither - a_only * b_only) / math.sqrt(margins) if margins else 0.0
    d = pa - pb
    lower = (pa - la) ** 2 - 2 * phi * (pa - la) * (ub - pb) + (ub - pb) ** 2
    upper = (ua - pa) ** 2 - 2 * phi * (ua - pa) * (pb - lb) + (pb - lb) ** 2
    return (max(-1.0, d - math.sqrt(max(0.0, lower))), min(1.0, d + math.sqrt(max(0.0, upper))))


def compare_success_paired(a: Sequence[bool] | np.ndarray, b: Sequence[bool] | np.ndarray
                           ) -> dict[str, Any]:
    """Success of a against b where trial i of each is one pair (same seed): ``compare_success``
    (kept for its keys) plus the paired table {both, a_only, b_only, neither}, McNemar's exact
    p on the discordant pairs and Newcombe's paired 95 % interval."""
    x, y = np.asarray(a, bool), np.asarray(b, bool)
    if x.shape != y.shape:
        raise InputError(f"paired trials need as many of each, got {x.size} and {y.size}")
    table = {"both": int(np.sum(x & y)), "a_only": int(np.sum(x & ~y)),
             "b_only": int(np.sum(~x & y)), "neither": int(np.sum(~x & ~y))}
    lo, hi = paired_success_interval(table["both"], table["a_only"], table["b_only"],
                                     table["neither"])
    return {**compare_success(x, y), "design": "paired", "table": table,
            "p_mcnemar": mcnemar_exact(table["a_only"], table["b_only"]),
            "ci95_paired": [lo, hi]}


def compare_success_by_design(a: Sequence[bool] | np.ndarray, b: Sequence[bool] | np.ndarray,
                              paired: bool) -> dict[str, Any]:
    """``compare_success_paired`` where ``paired``, else ``compare_success``; either says its
    "design"."""
    if paired:
        return compare_success_paired(a, b)
    return {**compare_success(a, b), "design": "unpaired"}


def sign_flip_test(differences: np.ndarray, seed: int = 0,
                   permutations: int = PERMUTATIONS) -> float:
    """Two-sided p of the paired permutation (sign-flip) test that the mean paired difference
    is 0: under H₀ each difference is as likely negated, so p is the share of sign patterns
    whose |mean| is at least the observed one. Exact (all 2ⁿ patterns) where 2ⁿ ≤
    ``permutations``, else ``permutations`` random patterns, p = (hits + 1)/(permutations + 1).
    NaN with no difference."""
    d = np.asarray(differences, float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return math.nan
    observed = abs(d.mean()) - 1e-12
    if 2 ** d.size <= permutations:
        signs = 1 - 2 * ((np.arange(2 ** d.size)[:, None] >> np.arange(d.size)) & 1)
        return float(np.mean(np.abs((signs * d).mean(1)) >= observed))
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(permutations, d.size))
    return float((np.sum(np.abs((signs * d).mean(1)) >= observed) + 1) / (permutations + 1))


def compare_values_paired(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray,
                          seed: int = 0) -> dict[str, Any]:
    """``compare_values`` (unpaired, kept for its keys) plus, over the pairs where both values
    are finite, the mean and median of a − b and the sign-flip p (``sign_flip_test``)."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if x.shape != y.shape:
        raise InputError(f"paired trials need as many of each, got {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    d = x[keep] - y[keep]
    return {**compare_values(x, y, seed), "design": "paired", "n_pairs": int(d.size),
            "paired_mean_difference": float(d.mean()) if d.size else None,
            "paired_median_difference": float(np.median(d)) if d.size else None,
            "p_sign_flip": sign_flip_test(d, seed) if d.size else None}


# ------------------------------------------------------------------------ censored times
def censored(completion_s: Sequence[float] | np.ndarray, limit_s: float | np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """(times, events) of completion times with failures (NaN) censored at ``limit_s`` (s, the
    trial length, one value or one per trial): a success is an event at its time, a failure a
    censoring at the limit."""
    t = np.asarray(completion_s, float)
    events = np.isfinite(t)
    return np.where(events, t, np.broadcast_to(np.asarray(limit_s, float), t.shape)), events


def kaplan_meier(times: np.ndarray, events: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The Kaplan–Meier estimate of P(T > t): at each distinct event time t_j (s, ascending)
    with n_j trials at risk (time ≥ t_j; a censoring at t_j is still at risk) and d_j events,
    S(t_j) = Π_{i≤j} (1 − d_i/n_i). Returns (t_j, S(t_j), n_j, d_j, Greenwood's
    Σ_{i≤j} d_i / (n_i (n_i − d_i)), the variance of log S; inf once S reaches 0)."""
    t, e = np.asarray(times, float), np.asarray(events, bool)
    at = np.unique(t[e])
    n = np.array([np.sum(t >= u) for u in at], float)
    d = np.array([np.sum((t == u) & e) for u in at], float)
    s = np.cumprod(1.0 - d / n) if at.size else np.zeros(0)
    with np.errstate(divide="ignore"):
        g = np.cumsum(np.where(n > d, d / (n * np.maximum(n - d, 1.0)), np.inf))
    return at, s, n, d, g


def km_median(times: np.ndarray, events: np.ndarray, z: float = 1.96) -> dict[str, Any]:
    """The Kaplan–Meier median (s): the first event time with S ≤ ½ (None if S never falls to
    ½), and its 95 % interval as Brookmeyer & Crowley (1982) construct it: the times over which
    the pointwise interval of S contains ½, here S·exp(±z·√Greenwood) (the log scale, as R's
    survfit): from the first time its lower limit is ≤ ½ to the first time its upper limit is
    ≤ ½ (None where that never happens: the interval is open above). Where S has fallen to 0
    (every trial done) both limits are 0: the median is at most that time."""
    at, s, _, _, g = kaplan_meier(times, events)

    def first(where: np.ndarray) -> float | None:
        return float(at[np.argmax(where)]) if where.any() else None

    with np.errstate(invalid="ignore", over="ignore"):
        spread = np.exp(z * np.sqrt(g))
        lower = s / spread
        upper = np.where(s == 0, 0.0, np.where(np.isfinite(spread), s * spread, 1.0))
    return {"median": first(s <= 0.5), "ci95": [first(lower <= 0.5), first(upper <= 0.5)]}


def rmst(times: np.ndarray, events: np.ndarray, tau: float) -> tuple[float, float]:
    """The restricted mean survival time up to ``tau`` (s) and its variance (s²).

    RMST = ∫₀^τ S(t) dt, the area under the Kaplan–Meier curve: the mean of min(T, τ), here
    the mean completion time with each failure counted as the trial length τ (with no
    censoring before τ it is exactly that mean). Variance (Klein & Moeschberger 2003, 4.5):
    Σ_{t_j ≤ τ} A_j² d_j / (n_j (n_j − d_j)), A_j = ∫_{t_j}^τ S(t) dt."""
    at, s, n, d, _ = kaplan_meier(times, events)
    keep = at <= tau
    at, s, n, d = at[keep], s[keep], n[keep], d[keep]
    edges = np.r_[0.0, at, tau]
    heights = np.r_[1.0, s]
    pieces = np.diff(edges) * heights
    area = float(pieces.sum())
    after = np.cumsum(pieces[::-1])[::-1][1:]  # A_j: the area from t_j to τ
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(after > 0, after ** 2 * d / (n * (n - d)), 0.0)
    return area, float(terms.sum())


def _normal_p(z: float) -> float:
    """Two-sided p of a standard normal statistic."""
    return float(math.erfc(abs(z) / math.sqrt(2.0)))


def logrank(times_a: np.ndarray, events_a: np.ndarray, times_b: np.ndarray,
            events_b: np.ndarray) -> tuple[float, float]:
    """The log-rank test of two independent groups' survival curves: (χ² with 1 df, p).

    At each distinct event time, with n at risk and d events in all, n_a and d_a in group a:
    O − E = Σ (d_a − d·n_a/n), V = Σ d (n_a/n)(1 − n_a/n)(n − d)/(n − 1); χ² = (O − E)²/V."""
    ta, tb = np.asarray(times_a, float), np.asarray(times_b, float)
    ea, eb = np.asarray(events_a, bool), np.asarray(events_b, bool)
    o_e = v = 0.0
    for u in np.unique(np.r_[ta[ea], tb[eb]]):
        na, nb = float(np.sum(ta >= u)), float(np.sum(tb >= u))
        da = float(np.sum((ta == u) & ea))
        dt = da + float(np.sum((tb == u) & eb))
        n = na + nb
        o_e += da - dt * na / n
        if n > 1:
            v += dt * (na / n) * (1 - na / n) * (n - dt) / (n - 1)
    if v <= 0:
        return (0.0, 1.0)
    chi2 = o_e * o_e / v
    return (chi2, _normal_p(math.sqrt(chi2)))


def _censored_group(times: np.ndarray, events: np.ndarray, tau: float) -> dict[str, Any]:
    value, var = rmst(times, events, tau)
    half = 1.96 * math.sqrt(var)
    return {"n": int(times.size), "events": int(events.sum()),
            "km_median_s": km_median(times, events), "rmst_s": value,
            "rmst_ci95": [value - half, value + half], "rmst_variance": var}


def compare_censored(times_a: np.ndarray, events_a: np.ndarray, times_b: np.ndarray,
                     events_b: np.ndarray, tau: float, paired: bool = False,
                     seed: int = 0) -> dict[str, Any]:
    """Completion time as a censored outcome, a against b: each group's Kaplan–Meier median
    with its interval and RMST up to ``tau`` (s) with a normal 95 % interval, and the RMST
    difference a − b with its interval and p.

    Unpaired: the difference's variance is the sum of the two (Greenwood) variances, the p
    that of z = Δ/√V, and the log-rank p beside it. Paired (trial i of each from the same
    seed, censoring only at τ): Δ is the mean of the paired differences of min(T, τ), its
    interval normal from their sd, its p the sign-flip test (``sign_flip_test``); no
    log-rank (it assumes independent groups)."""
    a = _censored_group(np.asarray(times_a, float), np.asarray(events_a, bool), tau)
    b = _censored_group(np.asarray(times_b, float), np.asarray(events_b, bool), tau)
    diff = a["rmst_s"] - b["rmst_s"]
    out: dict[str, Any] = {"design": "paired" if paired else "unpaired", "tau_s": tau,
                           "a": a, "b": b, "rmst_difference_s": diff}
    if paired:
        ra = np.minimum(np.asarray(times_a, float), tau)
        rb = np.minimum(np.asarray(times_b, float), tau)
        if ra.shape != rb.shape:
            raise InputError(f"paired trials need as many of each, got {ra.size} and {rb.size}")
        d = ra - rb
        half = 1.96 * float(d.std(ddof=1)) / math.sqrt(d.size) if d.size > 1 else math.nan
        out.update({"rmst_difference_ci95": [diff - half, diff + half],
                    "p_rmst": sign_flip_test(d, seed), "test": "sign-flip on min(T, τ)",
                    "p_logrank": None})
    else:
        se = math.sqrt(a["rmst_variance"] + b["rmst_variance"])
        out.update({"rmst_difference_ci95": [diff - 1.96 * se, diff + 1.96 * se],
                    "p_rmst": _normal_p(diff / se) if se > 0 else (1.0 if diff == 0 else 0.0),
                    "test": "z on the RMST difference (Greenwood variances); log-rank",
                    "p_logrank": logrank(times_a, events_a, times_b, events_b)[1]})
    return out


# ------------------------------------------------------------------------ clustered trials
def cluster_resample(clusters: Sequence[Any], rng: np.random.Generator) -> np.ndarray:
    """One bootstrap draw by cluster: as many clusters as there are, drawn with replacement,
    each bringing all of its trials; returns the trials' indices (a cluster drawn twice
    appears twice). A pair of people is never split: its trials go in or out together."""
    labels = list(dict.fromkeys(clusters))
    members: dict[Any, list[int]] = {c: [] for c in labels}
    for i, c in enumerate(clusters):
        members[c].append(i)
    drawn = rng.integers(0, len(labels), len(labels)) if labels else np.zeros(0, int)
    return np.array([i for k in drawn for i in members[labels[k]]], dtype=np.int64)


def intracluster_correlation(values: Sequence[float] | np.ndarray, clusters: Sequence[Any]
                             ) -> float:
    """The one-way ANOVA estimate of the intra-cluster correlation ρ of per-trial values (for
    success: 0 or 1), clipped to [0, 1]: with k clusters of sizes mᵢ, N trials, MSB =
    Σ mᵢ(x̄ᵢ − x̄)²/(k − 1), MSW = Σᵢ Σⱼ (xᵢⱼ − x̄ᵢ)²/(N − k), m₀ = (N − Σ mᵢ²/N)/(k − 1),
    ρ = (MSB − MSW)/(MSB + (m₀ − 1)·MSW). 0 where it is undefined (every value equal, fewer
    than 2 clusters, or one trial per cluster)."""
    x = np.asarray(values, float)
    labels = list(dict.fromkeys(clusters))
    k, n = len(labels), x.size
    if k < 2 or n <= k:
        return 0.0
    groups = [x[[i for i, c in enumerate(clusters) if c == label]] for label in labels]
    sizes = np.array([g.size for g in groups], float)
    means = np.array([g.mean() for g in groups])
    msb = float(np.sum(sizes * (means - x.mean()) ** 2) / (k - 1))
    msw = float(sum(np.sum((g - g.mean()) ** 2) for g in groups) / (n - k))
    m0 = (n - np.sum(sizes ** 2) / n) / (k - 1)
    denominator = msb + (m0 - 1) * msw
    return float(np.clip((msb - msw) / denominator, 0.0, 1.0)) if denominator > 0 else 0.0


def design_effect(values: Sequence[float] | np.ndarray, clusters: Sequence[Any]) -> float:
    """How many times the variance of a mean of clustered trials exceeds that of as many
    independent trials: 1 + (m̄ − 1)ρ, m̄ = N/k the mean cluster size and ρ
    ``intracluster_correlation``; N (one unit in all) for a single cluster of N trials."""
    k = len(set(clusters))
    if k == 1:
        return float(len(clusters))
    return 1.0 + (len(clusters) / max(k, 1) - 1.0) * intracluster_correlation(values, clusters)


def compare_success_clustered(a: Sequence[bool] | np.ndarray, clusters_a: Sequence[Any],
                              b: Sequence[bool] | np.ndarray, clusters_b: Sequence[Any]
                              ) -> dict[str, Any]:
    """Success of a against b where trials come in clusters (pairs of people): the rates, their
    difference and Newcombe's 95 % interval on each group's effective size n / deff
    (``design_effect``; Donner & Klar 2000's adjustment of the Wilson intervals). Unlike a
    percentile bootstrap it stays honest at 0 % and 100 %, where resampling shows no
    variation."""
    x, y = np.asarray(a, bool), np.asarray(b, bool)
    deff = [design_effect(x.astype(float), clusters_a), design_effect(y.astype(float), clusters_b)]
    n_eff = [x.size / deff[0], y.size / deff[1]]
    pa, pb = float(x.mean()), float(y.mean())
    lo, hi = success_difference_interval(pa * n_eff[0], n_eff[0], pb * n_eff[1], n_eff[1])
    return {"a": pa, "b": pb, "difference": pa - pb, "ci95": [lo, hi],
            "pairs": [len(set(clusters_a)), len(set(clusters_b))], "design_effect": deff,
            "n_effective": n_eff, "n": [int(x.size), int(y.size)]}


def common_follow_up(times_a: np.ndarray, events_a: np.ndarray, times_b: np.ndarray,
                     events_b: np.ndarray) -> float:
    """The latest time (s) up to which both groups' Kaplan–Meier curves are estimated, the τ
    of an RMST comparison: a group's largest observed time, unless its curve has fallen to 0
    (then it is known beyond); the larger of the two largest times if both have."""
    def until(t: np.ndarray, e: np.ndarray) -> float:
        _, s, *_ = kaplan_meier(t, e)
        return math.inf if s.size and s[-1] == 0 else float(np.max(t))

    tau = min(until(times_a, events_a), until(times_b, events_b))
    return tau if math.isfinite(tau) else float(max(np.max(times_a), np.max(times_b)))
