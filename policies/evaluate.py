"""Bot-vs-bot evaluation: batched trials of a pair of herder models → the paper's measures.

``evaluate_pair`` runs every trial of a pair in one batch and measures success (with a 95 %
Wilson interval), completion times, containment fraction and %OSC (at the chosen window and at
2, 4 and 8 s, ``OSC_WINDOWS_S``, since %OSC depends strongly on its window), and completion
time as a censored outcome (failures censored at the trial length: Kaplan–Meier median and
restricted mean, ``PairResult.censored_summary``). ``pair_tests`` tests the differences between
two pairs (``policies.stats``; paired tests where both played the same seeds in the same
order), ``format_tests`` prints them against a reference pair. ``sweep`` varies one factor at
a time around the chosen values (the sensitivity study), and ``boxplot`` / ``sweep_plot``
draw the figures.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from herding.config import PRESETS, TaskConfig
from herding.errors import InputError
from herding.files import atomic_write
from herding.measures import OSC_WINDOW_S, containment_fraction, osc_fraction
from herding.rollout import Rollout, run
from policies.registry import make
from policies.stats import censored, km_median, rmst, wilson

__all__ = [
    "OSC_WINDOWS_S",
    "PAPER_SUCCESS",
    "SWEEP_FACTORS",
    "PairResult",
    "boxplot",
    "evaluate_pair",
    "format_censored",
    "format_sweep",
    "format_table",
    "format_tests",
    "pair_tests",
    "summary",
    "sweep",
    "sweep_plot",
]

OSC_WINDOWS_S = (2.0, 4.0, 8.0)
"""%OSC spectral windows reported side by side, s (MODEL.md §5: the window is not published)."""

#: The paper's success rates (2 herders, 4 targets, 60 trials; Patil et al. 2021 §5).
PAPER_SUCCESS: dict[tuple[str, str], float] = {
    ("dpmp", "dpmp"): 0.2667,
    ("ad", "ad"): 0.9833,
    ("ts", "ts"): 1.0,
}


@dataclass
class PairResult:
    """One pair's trials: per-trial measures (arrays of length n) and what produced them."""

    pair: tuple[str, str]
    config: TaskConfig
    seeds: list[int]
    params: tuple[dict[str, Any], dict[str, Any]]
    success: np.ndarray
    completion_time_s: np.ndarray
    """Per trial, s; NaN where the trial failed."""
    containment_fraction: np.ndarray
    osc_fraction: np.ndarray
    """Per trial; NaN where no frame had all targets contained."""
    wall_s: float
    osc_by_window: dict[float, np.ndarray] = field(default_factory=dict)
    """Per window of ``OSC_WINDOWS_S`` (s): %OSC per trial, as ``osc_fraction``."""
    drivers: list[dict[str, Any]] = field(default_factory=list)
    """Each herder's controller: name and parameters (a hybrid's file and SHA-256)."""
    rollout: Rollout | None = field(default=None, repr=False)

    @property
    def label(self) -> str:
        """'a + b' for tables and plots."""
        return " + ".join(self.pair)

    @property
    def success_rate(self) -> float:
        """Fraction of trials that succeeded."""
        return float(self.success.mean())

    @property
    def success_interval(self) -> tuple[float, float]:
        """95 % Wilson interval of the success rate."""
        return wilson(int(self.success.sum()), len(self.success))

    @property
    def times(self) -> np.ndarray:
        """Completion times of the successful trials, s."""
        return cast(np.ndarray, self.completion_time_s[self.success])

    @property
    def mean_osc(self) -> float:
        """%OSC as a fraction, mean over the trials that had contained frames (NaN if none)."""
        return _nanmean(self.osc_fraction)

    def censored_times(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, events): each trial's completion time (s), a failure censored at the trial
        length (``policies.stats.censored``)."""
        return censored(self.completion_time_s, self.config.trial_length_s)

    def censored_summary(self) -> dict[str, Any]:
        """Completion time over all trials, failures censored at the trial length τ (s): the
        Kaplan–Meier median with its Brookmeyer–Crowley 95 % interval (None: not reached) and
        the restricted mean up to τ (the mean time with a failure counted as τ) with a normal
        95 % interval."""
        times, events = self.censored_times()
        tau = self.config.trial_length_s
        value, var = rmst(times, events, tau)
        median = km_median(times, events)
        half = 1.96 * math.sqrt(var)
        return {"tau_s": tau, "events": int(events.sum()), "km_median_s": median["median"],
                "km_median_ci95": median["ci95"], "rmst_s": value,
                "rmst_ci95": [value - half, value + half]}

    def mean_osc_at(self, window_s: float) -> float:
        """%OSC as a fraction at spectral window ``window_s`` (s), mean as ``mean_osc``."""
        return _nanmean(self.osc_by_window[window_s])


def _nanmean(values: np.ndarray) -> float:
    v = values[np.isfinite(values)]
    return float(v.mean()) if v.size else math.nan


def evaluate_pair(
    pair: Sequence[str],
    config: TaskConfig,
    seeds: Sequence[int],
    params: Sequence[dict[str, Any]] = ({}, {}),
    osc_window_s: float = OSC_WINDOW_S,
    progress: Callable[[int, int], None] | None = None,
    keep_rollout: bool = False,
) -> PairResult:
    """Run one trial per seed with ``pair[h]`` (a registry name) driving herder h.

    params: per-herder keyword arguments for the controllers (e.g. {"omega_sr": 5.652}).
    """
    if len(pair) != 2:
        raise InputError(f"a pair names two controllers, got {list(pair)}")
    controllers = [make(name, **p) for name, p in zip(pair, params, strict=True)]
    t0 = time.perf_counter()
    ro = run(config, np.asarray(seeds), controllers, progress=progress)
    wall = time.perf_counter() - t0
    ok = ro.success
    length = ro.length
    assert ro.herder_pos is not None and ro.target_pos is not None
    by_window = {w: osc_fraction(ro.herder_pos, ro.target_pos, length, config, w)
                 for w in OSC_WINDOWS_S}
    return PairResult(
        pair=(pair[0], pair[1]),
        config=config,
        seeds=[int(s) for s in seeds],
        params=(dict(params[0]), dict(params[1])),
        success=ok,
        completion_time_s=np.where(ok, ro.final.success_frame * config.dt, np.nan),
        containment_fraction=containment_fraction(ro.target_pos, length, config),
        osc_fraction=(by_window[osc_window_s] if osc_window_s in by_window else
                      osc_fraction(ro.herder_pos, ro.target_pos, length, config, osc_window_s)),
        wall_s=wall,
        osc_by_window=by_window,
        drivers=[_describe(c) for c in controllers],
        rollout=ro if keep_rollout else None,
    )


def _describe(controller: Any) -> dict[str, Any]:
    describe = getattr(controller, "describe", None)
    return describe() if describe is not None else {"name": controller.name}


def _paper(result: PairResult) -> float | None:
    """The paper's success rate for this pair, only where the task is the paper's."""
    return PAPER_SUCCESS.get(result.pair) if result.config == PRESETS["paper"] else None


def _fmt_times(t: np.ndarray) -> str:
    if t.size == 0:
        return "—"
    q1, med, q3 = np.percentile(t, [25, 50, 75])
    return f"{med:5.1f} [{q1:4.1f}, {q3:4.1f}]"


def format_censored(c: dict[str, Any]) -> str:
    """'KM median [lo, hi] RMST' of ``PairResult.censored_summary``, s ('—': not reached)."""
    def num(v: float | None) -> str:
        return "—" if v is None else f"{v:.1f}"

    lo, hi = c["km_median_ci95"]
    return f"{num(c['km_median_s'])} [{num(lo)}, {num(hi)}] {c['rmst_s']:5.1f}"


def format_table(results: Sequence[PairResult]) -> str:
    """The evaluation table: success with its 95 % interval beside the paper's, times of the
    successful trials, times with failures censored at the trial length (Kaplan–Meier median
    [95 %] and restricted mean), %OSC."""
    head = (
        f"{'pair':<22} {'n':>4} {'success':>8} {'95% CI':>15} {'paper':>7} "
        f"{'time s: median [q1, q3]':>24} {'censored: KM median [95%] RMST':>31} "
        f"{'contained':>9} {'%OSC':>6} {'%OSC 2/4/8 s':>16} {'wall s':>7}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        lo, hi = r.success_interval
        paper = _paper(r)
        lines.append(
            f"{r.label:<22} {len(r.success):>4} {100 * r.success_rate:>7.2f}% "
            f"{f'[{100 * lo:.1f}, {100 * hi:.1f}]':>15} "
            f"{(f'{100 * paper:.2f}%' if paper is not None else '—'):>7} "
            f"{_fmt_times(r.times):>24} {format_censored(r.censored_summary()):>31} "
            f"{100 * float(r.containment_fraction.mean()):>8.1f}% "
            f"{_pct(r.mean_osc):>6} "
            f"{'/'.join(_pct(r.mean_osc_at(w)) for w in OSC_WINDOWS_S):>16} {r.wall_s:>7.2f}"
        )
    return "\n".join(lines)


def _pct(fraction: float) -> str:
    return f"{100 * fraction:.1f}" if math.isfinite(fraction) else "—"


def pair_tests(a: PairResult, b: PairResult, seed: int = 0) -> dict[str, Any]:
    """The differences between two pairs' trials, tested (``policies.stats``).

    The design is read from the seeds: "paired" where both pairs played the same seeds in the
    same order (``is_paired``), else "unpaired". Always: success (Fisher's exact, the
    difference with Newcombe's 95 % interval), completion time (successful trials),
    containment fraction and %OSC at each window of ``OSC_WINDOWS_S`` (permutation test of
    the medians, Cliff's delta), and completion time with failures censored at the trial
    length ("completion_time_censored", ``compare_censored``: Kaplan–Meier medians, RMST and
    its difference). Paired, besides: McNemar's exact p ("p_mcnemar") with the paired table
    and interval, and per measure the sign-flip p of the mean paired difference
    ("p_sign_flip", over the trials where both have a value)."""
    from policies.stats import (
        compare_censored,
        compare_success_by_design,
        compare_values,
        compare_values_paired,
        is_paired,
    )

    paired = is_paired(a.seeds, b.seeds)
    values = compare_values_paired if paired else compare_values
    tau = min(a.config.trial_length_s, b.config.trial_length_s)
    return {
        "a": a.label, "b": b.label, "design": "paired" if paired else "unpaired",
        "success": compare_success_by_design(a.success, b.success, paired),
        "completion_time_s": values(a.completion_time_s, b.completion_time_s, seed),
        "completion_time_censored": compare_censored(*a.censored_times(), *b.censored_times(),
                                                     tau, paired, seed),
        "containment_fraction": values(a.containment_fraction, b.containment_fraction, seed),
        **{f"osc_fraction_{w:g}s": values(a.osc_by_window[w], b.osc_by_window[w], seed)
           for w in OSC_WINDOWS_S},
    }


def _effect(d: dict[str, Any], scale: float = 1.0, unit: str = "") -> str:
    from policies.stats import p_text

    if d["difference_of_medians"] is None:
        return "—"
    return (f"{scale * d['difference_of_medians']:+.1f}{unit} δ={d['cliffs_delta']:+.2f} "
            f"{p_text(d['p_permutation'])}")


def _censored_effect(c: dict[str, Any]) -> str:
    from policies.stats import p_text

    lo, hi = c["rmst_difference_ci95"]
    return f"{c['rmst_difference_s']:+.1f} [{lo:+.1f}, {hi:+.1f}] {p_text(c['p_rmst'])}"


def format_tests(tests: Sequence[dict[str, Any]]) -> str:
    """The tested differences, one line per comparison (a − b), with its design (paired: the
    same seeds in the same order): success difference [95 % interval] with Fisher's p and,
    paired, McNemar's exact p; completion time of the successful trials and %OSC (4 s) as the
    difference of medians, Cliff's delta and the permutation p (paired: the sign-flip p of
    the mean difference after it); the difference of restricted mean times, failures
    censored at the trial length, [95 %] and its p (sign-flip paired, z unpaired)."""
    from policies.stats import format_p, p_text

    def paired(d: dict[str, Any]) -> str:
        return "" if d.get("p_sign_flip") is None else f" pair {p_text(d['p_sign_flip'])}"

    head = (f"{'a − b':<44} {'design':<8} {'success diff [95% CI]':>23} {'p (Fisher)':>10} "
            f"{'p (McNemar)':>11}  {'time (successes): Δmedian s, δ, p':<44} "
            f"{'RMST Δ s [95%] p':<28} {'%OSC 4 s: Δmedian, δ, p':<30}")
    lines = [head, "-" * len(head)]
    for t in tests:
        s = t["success"]
        lo, hi = s["ci95_paired"] if "ci95_paired" in s else s["ci95"]
        diff = f"{100 * s['difference']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"
        time = _effect(t["completion_time_s"]) + paired(t["completion_time_s"])
        lines.append(
            f"{t['a'] + ' − ' + t['b']:<44} {t['design']:<8} {diff:>23} "
            f"{format_p(s['p_fisher']):>10} {format_p(s.get('p_mcnemar')):>11}  {time:<44} "
            f"{_censored_effect(t['completion_time_censored']):<28} "
            f"{_effect(t['osc_fraction_4s'], 100)}{paired(t['osc_fraction_4s'])}")
    return "\n".join(lines)


def _finite_or_none(values: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


def summary(results: Sequence[PairResult]) -> dict[str, Any]:
    """A JSON-ready summary: per pair the rates, per-trial measures, config, seeds, params."""
    pairs = []
    for r in results:
        lo, hi = r.success_interval
        pairs.append({
            "pair": list(r.pair),
            "params": list(r.params),
            "drivers": r.drivers,
            "n_trials": len(r.success),
            "success_rate": r.success_rate,
            "success_ci95": [lo, hi],
            "paper_success_rate": _paper(r),
            "completion_times_s": [float(t) for t in r.times],
            "completion_time_quartiles_s": (
                [float(v) for v in np.percentile(r.times, [25, 50, 75])] if r.times.size else None
            ),
            "completion_time_censored": r.censored_summary(),
            "osc_fraction": r.mean_osc if math.isfinite(r.mean_osc) else None,
            "osc_fraction_per_trial": _finite_or_none(r.osc_fraction),
            "osc_fraction_by_window": {f"{w:g}": _finite_or_none(np.array([r.mean_osc_at(w)]))[0]
                                       for w in OSC_WINDOWS_S},
            "containment_fraction": float(r.containment_fraction.mean()),
            "containment_fraction_per_trial": [float(v) for v in r.containment_fraction],
            "success_per_trial": [bool(v) for v in r.success],
            "seeds": r.seeds,
            "config": r.config.to_dict(),
            "wall_s": r.wall_s,
        })
    return {"pairs": pairs}


def boxplot(results: Sequence[PairResult], path: str, title: str = "") -> None:
    """A Fig. 3-style figure: completion times per pair (box) with the success rate above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(results), 4.2))
    data = [r.times for r in results]
    pos = np.arange(1, len(results) + 1)
    ax.boxplot([d if d.size else [np.nan] for d in data], positions=pos, widths=0.5)
    for p, d in zip(pos, data, strict=True):
        if d.size:
            jitter = np.random.default_rng(0).uniform(-0.12, 0.12, d.size)
            ax.plot(p + jitter, d, "o", ms=3, alpha=0.5, color="tab:blue")
    ax.set_xticks(pos, [r.label for r in results])
    top = max([r.config.trial_length_s for r in results])
    ax.set_ylim(0, top * 1.12)
    for p, r in zip(pos, results, strict=True):
        ax.text(float(p), top * 1.04, f"{100 * r.success_rate:.1f}% success", ha="center",
                fontsize=9)
    ax.set_ylabel("completion time of successful trials (s)")
    ax.set_title(title or "Completion time by pair")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120))
    plt.close(fig)


#: The sensitivity study: (factor, where it lives, values). Task factors change the TaskConfig,
#: model factors the controllers' parameters; every other value stays as chosen.
SWEEP_FACTORS: list[tuple[str, str, list[Any]]] = [
    ("target_max_speed", "task", [0.075, 0.0875, 0.1]),
    ("omega_sr", "model", [5.652, 8.0, 11.304, 14.0]),
    ("b_theta", "model", [6.0, 10.9987, 16.0]),
    ("inside_rule", "task", ["touching", "centre"]),
    ("contact_model", "task", ["inelastic", "none"]),
]


def sweep(
    pair: Sequence[str],
    config: TaskConfig,
    seeds: Sequence[int],
    factors: Sequence[tuple[str, str, list[Any]]] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Success of ``pair`` as each factor takes each of its values, the rest as chosen.

    factors: (name, "task" or "model", values) triples; default ``SWEEP_FACTORS``.
    Returns rows {factor, value, chosen, success_rate, ci95, median_time_s, n}.
    """
    rows = []
    for name, where, values in SWEEP_FACTORS if factors is None else factors:
        chosen = getattr(config, name) if where == "task" else _model_default(pair, name)
        for value in values:
            if progress is not None:
                progress(f"{name} = {value}")
            cfg = config.replace(**{name: value}) if where == "task" else config
            params = ({name: value}, {name: value}) if where == "model" else ({}, {})
            r = evaluate_pair(pair, cfg, seeds, params)
            rows.append({
                "factor": name,
                "value": value,
                "chosen": value == chosen,
                "success_rate": r.success_rate,
                "ci95": list(r.success_interval),
                "median_time_s": float(np.median(r.times)) if r.times.size else None,
                "containment_fraction": float(r.containment_fraction.mean()),
                "n": len(r.success),
            })
    return rows


def _model_default(pair: Sequence[str], name: str) -> Any:
    params = getattr(make(pair[0]), "params", None)
    if params is None or not hasattr(params, name):
        raise InputError(f"controller {pair[0]!r} has no parameter {name!r} to sweep")
    return getattr(params, name)


def format_sweep(rows: Sequence[dict[str, Any]]) -> str:
    """The sensitivity table, one line per (factor, value); * marks the chosen value."""
    head = f"{'factor':<18} {'value':>10} {'success':>8} {'95% CI':>15} {'median s':>9}"
    lines = [head, "-" * len(head)]
    for row in rows:
        lo, hi = row["ci95"]
        mark = "*" if row["chosen"] else " "
        med = row["median_time_s"]
        lines.append(
            f"{row['factor']:<18} {str(row['value']) + mark:>10} "
            f"{100 * row['success_rate']:>7.1f}% {f'[{100 * lo:.1f}, {100 * hi:.1f}]':>15} "
            f"{(f'{med:.1f}' if med is not None else '—'):>9}"
        )
    return "\n".join(lines)


def sweep_plot(rows: Sequence[dict[str, Any]], path: str, title: str = "") -> None:
    """One panel per factor: success rate (95 % interval) against its values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    factors = list(dict.fromkeys(r["factor"] for r in rows))
    fig, axes = plt.subplots(1, len(factors), figsize=(3.0 * len(factors), 3.2), sharey=True)
    for ax, name in zip(np.atleast_1d(axes), factors, strict=True):
        sub = [r for r in rows if r["factor"] == name]
        x = np.arange(len(sub))
        y = np.array([100 * r["success_rate"] for r in sub])
        err = np.array([[y[i] - 100 * r["ci95"][0], 100 * r["ci95"][1] - y[i]]
                        for i, r in enumerate(sub)]).T.clip(0.0)  # rounding at 0 % or 100 %
        colors = ["tab:red" if r["chosen"] else "tab:blue" for r in sub]
        ax.errorbar(x, y, yerr=err, fmt="none", ecolor="gray", capsize=3)
        ax.scatter(x, y, c=colors, zorder=3)
        ax.set_xticks(x, [str(r["value"]) for r in sub], rotation=30)
        ax.set_title(name, fontsize=10)
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("success (%)")
    fig.suptitle(title or "Sensitivity of success (red: chosen value)", fontsize=11)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120))
    plt.close(fig)
