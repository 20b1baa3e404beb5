"""Cross-play: every agent (herder 0) with every partner (herder 1) on the same seeds.

Each cell is one ``policies.evaluate.evaluate_pair`` batch, so a cell's figures are what
``herding eval --pair AGENT PARTNER`` gives on the same seeds. ``crossplay`` runs the grid,
``cells`` turns it into the report's rows, ``cell_tests`` tests, with each partner, every agent
against a reference agent named before the trials (by default the first agent; never the best
one picked from the same trials, which would bias every test towards a difference), and
``heatmap`` draws the success grid. Every cell plays the same seeds, so the tests are paired.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.files import atomic_write
from policies.evaluate import OSC_WINDOWS_S, PairResult, evaluate_pair, format_censored, pair_tests
from policies.sweep import map_jobs

__all__ = ["cell_tests", "cells", "crossplay", "format_cells", "heatmap"]


def crossplay(
    agents: Sequence[str], partners: Sequence[str], config: TaskConfig, seeds: Sequence[int],
    progress: Callable[[str], Callable[[int, int], None] | None] | None = None,
    ray_address: str | None = None,
) -> list[PairResult]:
    """One batch of trials per (agent, partner), agent as herder 0, all on ``seeds``; the
    results in the order agents × partners. progress(label): a frames callback per cell.

    ray_address: run each cell as a Ray task on that cluster (``policies.sweep``), the same
    results; progress is then asked once, for label "cells", for a callback of the cells done.
    The agents must load on every machine: registered names, or model paths that every machine
    has."""
    pairs = [(agent, partner) for agent in agents for partner in partners]
    if ray_address is not None:
        return map_jobs(_cell, [(pair, config, list(seeds)) for pair in pairs], ray_address,
                        progress=progress("cells") if progress else None)
    return [evaluate_pair(pair, config, seeds,
                          progress=progress(" + ".join(pair)) if progress else None)
            for pair in pairs]


def _cell(job: tuple[tuple[str, str], TaskConfig, list[int]]) -> PairResult:
    """One cell, job = ((agent, partner), task, seeds): a Ray task of ``crossplay``."""
    pair, config, seeds = job
    return evaluate_pair(pair, config, seeds)


def _median(values: np.ndarray) -> float | None:
    return float(np.median(values)) if values.size else None


def cells(results: Sequence[PairResult]) -> list[dict[str, Any]]:
    """The report's rows: per cell the agent, partner, trials, success rate with its 95 %
    Wilson interval, completion time median and quartiles (s, successful trials), completion
    time with failures censored at the trial length ("completion_time_censored":
    ``PairResult.censored_summary``), containment fraction, %OSC at 2, 4 and 8 s, wall time
    (s), and each herder's driver."""
    rows = []
    for r in results:
        q = [float(v) for v in np.percentile(r.times, [25, 75])] if r.times.size else None
        rows.append({
            "agent": r.pair[0], "partner": r.pair[1], "n_trials": len(r.success),
            "success_rate": r.success_rate, "ci95": list(r.success_interval),
            "completion_time_median": _median(r.times), "completion_time_quartiles": q,
            "completion_time_censored": r.censored_summary(),
            "containment_fraction": float(r.containment_fraction.mean()),
            "osc_fraction_by_window": {
                f"{w:g}": (v if math.isfinite(v := r.mean_osc_at(w)) else None)
                for w in OSC_WINDOWS_S},
            "wall_s": r.wall_s, "drivers": r.drivers,
        })
    return rows


def cell_tests(results: Sequence[PairResult], seed: int = 0,
               reference: str | None = None) -> list[dict[str, Any]]:
    """With each partner: every other agent against the reference agent with it,
    ``pair_tests`` (a = the other agent, b = the reference; paired where the cells share
    their seeds, as ``crossplay`` runs them).

    reference: an agent of the grid named before the trials; default the first agent (the
    first of ``--agents``). Each test also says which agent did best with that partner
    ("best": highest success, then shortest median time) as a description only: testing
    against an agent chosen from the same trials would favour a difference. Raises ValueError
    for a reference that is not an agent of the grid."""
    agents = list(dict.fromkeys(r.pair[0] for r in results))
    chosen = agents[0] if reference is None and agents else reference
    if chosen not in agents:
        raise InputError(f"the reference agent {reference!r} is not one of the agents "
                         f"({', '.join(agents)})")
    rule = "named" if reference is not None else "the first agent"
    tests = []
    for partner in dict.fromkeys(r.pair[1] for r in results):
        column = [r for r in results if r.pair[1] == partner]
        best = max(column, key=lambda r: (r.success_rate, -(_median(r.times) or math.inf)))
        ref = next(r for r in column if r.pair[0] == chosen)
        for r in column:
            if r is not ref:
                tests.append({"partner": partner, "reference": chosen, "reference_rule": rule,
                              "best": best.pair[0], **pair_tests(r, ref, seed)})
    return tests


def format_cells(rows: Sequence[dict[str, Any]]) -> str:
    """The grid as a table, one line per cell."""
    head = (f"{'agent':<14} {'partner':<14} {'n':>4} {'success':>8} {'95% CI':>15} "
            f"{'median s':>9} {'censored: KM median [95%] RMST':>31} {'contained':>9} "
            f"{'%OSC 2/4/8 s':>16}")
    lines = [head, "-" * len(head)]
    for c in rows:
        lo, hi = c["ci95"]
        med = c["completion_time_median"]
        osc = "/".join("—" if v is None else f"{100 * v:.1f}"
                       for v in c["osc_fraction_by_window"].values())
        lines.append(f"{c['agent']:<14} {c['partner']:<14} {c['n_trials']:>4} "
                     f"{100 * c['success_rate']:>7.1f}% {f'[{100 * lo:.1f}, {100 * hi:.1f}]':>15} "
                     f"{'—' if med is None else f'{med:.1f}':>9} "
                     f"{format_censored(c['completion_time_censored']):>31} "
                     f"{100 * c['containment_fraction']:>8.1f}% {osc:>16}")
    return "\n".join(lines)


def heatmap(rows: Sequence[dict[str, Any]], path: str, title: str = "") -> None:
    """Success (%) of each agent (rows) with each partner (columns), each cell annotated with
    its success and median completion time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agents = list(dict.fromkeys(c["agent"] for c in rows))
    partners = list(dict.fromkeys(c["partner"] for c in rows))
    grid = np.full((len(agents), len(partners)), np.nan)
    fig, ax = plt.subplots(figsize=(1.9 + 1.7 * len(partners), 1.3 + 0.8 * len(agents)))
    for c in rows:
        i, j = agents.index(c["agent"]), partners.index(c["partner"])
        grid[i, j] = 100 * c["success_rate"]
        med = c["completion_time_median"]
        ax.text(j, i, f"{grid[i, j]:.0f}%\n{'—' if med is None else f'{med:.1f} s'}",
                ha="center", va="center", fontsize=9,
                color="white" if grid[i, j] < 50 else "black")
    image = ax.imshow(grid, vmin=0, vmax=100, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(partners)), partners)
    ax.set_yticks(range(len(agents)), agents)
    ax.set_xlabel("partner (herder 1)")
    ax.set_ylabel("agent (herder 0)")
    fig.colorbar(image, ax=ax, label="success (%)")
    ax.set_title(title or "Cross-play: success and median completion time", fontsize=10)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120))
    plt.close(fig)
