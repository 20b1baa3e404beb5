"""The paper's protocol (§4.2): train several agents per method, keep the best, compare.

For each method (ts, ad): train ``seeds`` agents (run seeds 0 … K−1, in parallel processes),
keep the ``keep`` with the shortest mean episode length over the last 2.5 % of training, and run
``trials`` trials of each on fresh seeds; the DPMP pair gets keep × trials trials on the same
seeds. Output: the success table with 95 % intervals (printed and ``table.json``), and Fig. 3's
two boxplots, completion time and %OSC (``fig3_completion_time.png``, ``fig3_osc.png``).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import TaskConfig, preset
from herding.files import atomic_write, atomic_write_json
from policies.evaluate import PAPER_SUCCESS, PairResult, evaluate_pair, wilson_interval

__all__ = ["REPRODUCE_SEEDS_START", "format_reproduce", "reproduce"]

REPRODUCE_SEEDS_START = 2000
"""The comparison trials use seeds from here on (never used in training or its evaluations)."""
FINAL_CHECK_SEED = 1000
"""Each run's own card gets a one-trial check only: the comparison is the evaluation."""


def _train_one(job: tuple[str, int, int, str, dict[str, Any], TaskConfig]) -> dict[str, Any]:
    from policies.train import default_hyperparameters, override, train

    method, seed, steps, out, changes, config = job
    hp = override(default_hyperparameters(method), **{"torch_threads": 1, **changes})
    card = train(method, steps, seed, Path(out), hp, progress_bar=False,
                 log=lambda msg: print(f"[{method} seed {seed}] {msg}", flush=True),
                 eval_config=config, final_eval_seeds=[FINAL_CHECK_SEED])
    return {"method": method, "seed": seed, "path": str(Path(out) / f"{method}.zip"),
            "mean_episode_length": card["mean_episode_length_last_2.5pct"]}


def reproduce(out: Path, seeds: int = 3, steps: int = 2_000_000, keep: int = 3,
              trials: int = 20, workers: int | None = None,
              hp_overrides: dict[str, Any] | None = None,
              config: TaskConfig | None = None) -> dict[str, Any]:
    """Run the protocol; returns the table as a dict (also written to ``out/table.json``).

    hp_overrides: hyperparameter changes for every run. config: the task of the comparison
    (default the paper's; training follows the curricula)."""
    if seeds < 1 or keep < 1 or trials < 1 or steps < 1:
        raise ValueError("seeds, keep, trials and steps must all be >= 1")
    from policies.train import default_hyperparameters, override

    for method in ("ts", "ad"):  # a bad --hp is an error now, not in every worker later
        override(default_hyperparameters(method), **(hp_overrides or {}))
    keep = min(keep, seeds)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config or preset("paper")
    jobs = [(m, s, steps, str(out / f"{m}_seed{s}"), dict(hp_overrides or {}), cfg)
            for m in ("ts", "ad") for s in range(seeds)]
    workers = workers or max(1, min(len(jobs), os.cpu_count() or 1))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        trained = list(pool.map(_train_one, jobs))
    eval_seeds = list(range(REPRODUCE_SEEDS_START, REPRODUCE_SEEDS_START + trials))
    rows: list[dict[str, Any]] = []
    results: dict[str, list[PairResult]] = {}
    for method in ("ts", "ad"):
        ranked = sorted((t for t in trained if t["method"] == method),
                        key=lambda t: math.inf if t["mean_episode_length"] is None
                        else t["mean_episode_length"])
        chosen = ranked[:keep]
        results[method] = [evaluate_pair((t["path"], t["path"]), cfg, eval_seeds)
                           for t in chosen]
        rows.append(_row(method, results[method], [t["seed"] for t in chosen]))
    dpmp_seeds = list(range(REPRODUCE_SEEDS_START, REPRODUCE_SEEDS_START + keep * trials))
    results["dpmp"] = [evaluate_pair(("dpmp", "dpmp"), cfg, dpmp_seeds)]
    rows.insert(0, _row("dpmp", results["dpmp"], []))
    table = {"rows": rows, "trained": trained, "steps": steps, "seeds_per_method": seeds,
             "kept": keep, "trials_per_agent": trials}
    atomic_write_json(out / "table.json", table)
    _figures(results, out)
    return table


def _row(method: str, results: list[PairResult], seeds: list[int]) -> dict[str, Any]:
    ok = np.concatenate([r.success for r in results])
    times = np.concatenate([r.times for r in results])
    osc = np.concatenate([r.osc_fraction for r in results])
    lo, hi = wilson_interval(int(ok.sum()), ok.size)
    return {
        "method": method, "agents": seeds, "trials": int(ok.size),
        "success_rate": float(ok.mean()), "ci95": [lo, hi],
        "paper_success_rate": PAPER_SUCCESS.get((method, method)),
        "median_time_s": float(np.median(times)) if times.size else None,
        "osc_fraction": float(np.nanmean(osc)) if np.isfinite(osc).any() else None,
        "completion_times_s": [float(t) for t in times],
        "osc_per_trial": [float(v) for v in osc[np.isfinite(osc)]],
    }


def format_reproduce(table: dict[str, Any]) -> str:
    """The paper's table: success per method with 95 % intervals, times and %OSC."""
    head = f"{'method':<8} {'trials':>6} {'success':>8} {'95% CI':>15} {'paper':>8} " \
           f"{'median s':>9} {'%OSC':>6}"
    lines = [head, "-" * len(head)]
    for r in table["rows"]:
        lo, hi = r["ci95"]
        paper = "—" if r["paper_success_rate"] is None else f"{100 * r['paper_success_rate']:.2f}%"
        median = "—" if r["median_time_s"] is None else f"{r['median_time_s']:.1f}"
        osc = "—" if r["osc_fraction"] is None else f"{100 * r['osc_fraction']:.1f}"
        ci = f"[{100 * lo:.1f}, {100 * hi:.1f}]"
        lines.append(f"{r['method']:<8} {r['trials']:>6} {100 * r['success_rate']:>7.2f}% "
                     f"{ci:>15} {paper:>8} {median:>9} {osc:>6}")
    return "\n".join(lines)


def _figures(results: dict[str, list[PairResult]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(results)
    for key, ylabel, name in (("times", "completion time (s)", "fig3_completion_time.png"),
                              ("osc", "%OSC", "fig3_osc.png")):
        data = []
        for m in labels:
            if key == "times":
                data.append(np.concatenate([r.times for r in results[m]]))
            else:
                v = np.concatenate([r.osc_fraction for r in results[m]]) * 100
                data.append(v[np.isfinite(v)])
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.boxplot([d if d.size else [np.nan] for d in data], tick_labels=labels)
        ax.set_ylabel(ylabel)
        ax.set_title(f"Fig. 3: {ylabel} by method")
        fig.tight_layout()
        atomic_write(out / name, lambda tmp, fig=fig: fig.savefig(tmp, dpi=120))
        plt.close(fig)
