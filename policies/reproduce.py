"""The paper's protocol (§4.2): train several agents per method, keep the best, compare.

For each method (ts, ad): train ``seeds`` agents (run seeds 0 … K−1, in parallel processes, or
as Ray tasks on a cluster: ``policies.sweep``), keep the ``keep`` with the shortest mean episode
length over the last 2.5 % of training, and run ``trials`` trials of each on fresh seeds; the
DPMP pair gets keep × trials trials on the same seeds. Output: the success table with 95 %
intervals (printed and ``table.json``), and Fig. 3's two boxplots, completion time and %OSC
(``fig3_completion_time.png``, ``fig3_osc.png``).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import TaskConfig, preset
from herding.errors import InputError
from herding.files import atomic_write, atomic_write_json
from policies.evaluate import PAPER_SUCCESS, PairResult, evaluate_pair
from policies.stats import wilson
from policies.sweep import as_finished, connect

__all__ = ["REPRODUCE_SEEDS_START", "format_reproduce", "reproduce"]

REPRODUCE_SEEDS_START = 2000
"""The comparison trials use seeds from here on (never used in training or its evaluations)."""
FINAL_CHECK_SEED = 1000
"""Each run's own card gets a one-trial check only: the comparison is the evaluation."""


def _train_one(job: tuple[str, int, int, str | None, dict[str, Any], TaskConfig]
               ) -> dict[str, Any]:
    """Train one run of the protocol, job = (method, seed, steps, folder, hyperparameter
    changes, task of the evaluations), into the run's folder. With no folder (a Ray task, maybe
    on another machine) it trains into a temporary one, and the result's "files" bring back
    everything written there ({path relative to the run's folder: bytes})."""
    from policies.train import default_hyperparameters, override, train

    method, seed, steps, out, changes, config = job
    if out is None:
        with tempfile.TemporaryDirectory() as tmp:
            result = _train_one((method, seed, steps, tmp, changes, config))
            result["files"] = {p.relative_to(tmp).as_posix(): p.read_bytes()
                               for p in sorted(Path(tmp).rglob("*")) if p.is_file()}
        return result
    hp = override(default_hyperparameters(method), **{"torch_threads": 1, **changes})
    card = train(method, steps, seed, Path(out), hp, progress_bar=False,
                 log=lambda msg: print(f"[{method} seed {seed}] {msg}", flush=True),
                 eval_config=config, final_eval_seeds=[FINAL_CHECK_SEED])
    return {"method": method, "seed": seed,
            "mean_episode_length": card["mean_episode_length_last_2.5pct"]}


def reproduce(out: Path, seeds: int = 3, steps: int = 2_000_000, keep: int = 3,
              trials: int = 20, workers: int | None = None,
              hp_overrides: dict[str, Any] | None = None,
              config: TaskConfig | None = None, ray_address: str | None = None,
              progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run the protocol; returns the table as a dict (also written to ``out/table.json``).

    hp_overrides: hyperparameter changes for every run. config: the task of the comparison
    (default the paper's; training follows the curricula). workers: training processes on
    this machine (default one per core). ray_address: train as Ray tasks on that cluster
    instead (``policies.sweep.connect``); each run's folder comes back into ``out`` as the run
    finishes, and the table is the one a local run gives. progress(done, total): after each
    training run (runs)."""
    if seeds < 1 or keep < 1 or trials < 1 or steps < 1:
        raise InputError("seeds, keep, trials and steps must all be >= 1")
    from policies.train import default_hyperparameters, override

    for method in ("ts", "ad"):  # a bad --hp is an error now, not in every worker later
        override(default_hyperparameters(method), **(hp_overrides or {}))
    if ray_address is not None:
        connect(ray_address)  # an unreachable cluster is an error before anything is written
    keep = min(keep, seeds)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config or preset("paper")
    runs = [(m, s) for m in ("ts", "ad") for s in range(seeds)]
    jobs = [(m, s, steps, None if ray_address is not None else str(out / f"{m}_seed{s}"),
             dict(hp_overrides or {}), cfg) for m, s in runs]
    trained: list[dict[str, Any]] = [{} for _ in runs]
    for done, (i, result) in enumerate(as_finished(_train_one, jobs, ray_address, workers), 1):
        method, seed = runs[i]
        for name, data in result.pop("files", {}).items():
            atomic_write(out / f"{method}_seed{seed}" / name, data)
        trained[i] = {"method": method, "seed": seed,
                      "path": str(out / f"{method}_seed{seed}" / f"{method}.zip"),
                      "mean_episode_length": result["mean_episode_length"]}
        if progress:
            progress(done, len(jobs))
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
    lo, hi = wilson(int(ok.sum()), ok.size)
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
        atomic_write(out / name, partial(fig.savefig, dpi=120))
        plt.close(fig)
