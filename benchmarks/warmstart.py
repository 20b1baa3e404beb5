"""Warm start against from scratch, over seeds (issue 13, item 2): a resumable sweep.

For TS and AD, ``--seeds`` runs each of the warm start (PPO from a network that first imitated
the DPMP pair, ``policies.pretrain``) and of from scratch (``--hp clone_worlds=0``, as the
paper), up to the paper's budgets (10 M steps TS, 25 M AD). The runs go one after another, each
a ``herding train`` process at the lowest priority with one torch thread; a run that was
stopped goes on from its newest checkpoint (``--resume``), one that is done is skipped, and one
that another sweep is training (it holds the run folder's ``.lock``) is left to it, so two
sweeps started side by side train two runs at a time.

    python benchmarks/warmstart.py --out runs/warmstart                # run or go on, then report
    python benchmarks/warmstart.py --out runs/warmstart --report-only  # report what is logged

The report is written from whatever the runs have logged (each run's newest card: its held-out
evaluations, every ``--hp eval_every`` of the run): per run, the steps reached and the steps and
wall time at which 95 % held-out success was first reached (or "not reached"); per method and
start, mean ± sd over the runs that reached it; and one figure of all learning curves (with the
end-to-end run's, ``--e2e``). Written to ``RESULTS/warmstart.{json,txt,png}``, labelled partial
while any run is short of its budget.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BUDGETS = {"ts": 10_000_000, "ad": 25_000_000}
"""The paper's training budgets, steps (MODEL.md §4)."""
STARTS = {"warm": [], "scratch": ["--hp", "clone_worlds=0"]}
"""The two starts: the project's warm start (the default) and the paper's from scratch."""
HP = ["--hp", "torch_threads=1", "--hp", "eval_every=0.02", "--hp", "checkpoint_every=0.02"]
"""Every run: one torch thread; a held-out evaluation (20 trials) and a checkpoint every 2 %."""


def run_names(seeds: int) -> list[tuple[str, str, int]]:
    """(method, start, seed) in the order they run: TS first (the smaller budget), seed by
    seed, so that a partial sweep has both starts of the first seeds."""
    return [(m, start, s) for m in ("ts", "ad") for s in range(seeds) for start in STARTS]


def newest_card(folder: Path, method: str) -> dict[str, Any] | None:
    """The run's newest record: its final card, else its latest checkpoint's card."""
    final = folder / f"{method}.card.json"
    if final.exists():
        return json.loads(final.read_text())
    from policies.train import newest_checkpoint_card

    return newest_checkpoint_card(folder / "checkpoints", method)


def train_run(out: Path, method: str, start: str, seed: int, budget: int,
              hp: list[str]) -> int:
    """Train (or go on with) one run of ``budget`` steps, with the extra ``--hp`` arguments
    ``hp``; returns the process's exit status (0 if already done)."""
    folder = out / f"{method}-{start}-s{seed}"
    card = newest_card(folder, method)
    if card is not None and not card.get("checkpoint") and card["steps"] >= budget:
        return 0
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as lock:
        try:  # another sweep is training this run: leave it to that one
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"{folder.name}: another sweep is training it; skipped", file=sys.stderr)
            return 0
        resume = ["--resume"] if list(folder.glob(f"checkpoints/{method}_*_steps.zip")) else []
        cmd = ["nice", "-n", "19", sys.executable, "-m", "server.cli", "train", method,
               "--steps", str(budget), "--seed", str(seed), "--out", str(folder),
               *HP, *hp, *STARTS[start], *resume]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
        with open(folder / "log.txt", "a") as log:
            print(f"{' '.join(cmd)}", file=log, flush=True)
            return subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)


def _mean_sd(values: list[float]) -> str:
    if not values:
        return "—"
    sd = float(np.std(values, ddof=1)) if len(values) > 1 else math.nan
    return f"{np.mean(values):,.0f} ± {sd:,.0f}" if math.isfinite(sd) else f"{values[0]:,.0f}"


def report(out: Path, seeds: int, e2e: Path | None, scale: float = 1.0) -> dict[str, Any]:
    """The table (per run and per method × start) from what the runs have logged; ``scale``:
    the budgets' fraction that the runs were given."""
    runs = []
    for method, start, seed in run_names(seeds):
        budget = round(BUDGETS[method] * scale)
        card = newest_card(out / f"{method}-{start}-s{seed}", method)
        evals = card["evaluations"] if card else []
        first = next((h for h in evals if h["success_rate"] >= 0.95), None)
        runs.append({
            "method": method, "start": start, "seed": seed, "budget": budget,
            "steps_reached": card["steps"] if card else 0,
            "complete": bool(card) and not card.get("checkpoint") and card["steps"] >= budget,
            "steps_to_95": first["steps"] if first else None,
            "wall_s_to_95": first["wall_s"] if first else None,
            "cpu_s_to_95": first.get("cpu_s") if first else None,
            "best_success": max((h["success_rate"] for h in evals), default=None),
            "eval_trials": card["hyperparameters"]["eval_trials"] if card else None,
            "curve": [[h["steps"], h["success_rate"]] for h in evals],
        })
    groups = []
    for method in ("ts", "ad"):
        for start in STARTS:
            rs = [r for r in runs if r["method"] == method and r["start"] == start]
            hit = [r for r in rs if r["steps_to_95"] is not None]
            groups.append({
                "method": method, "start": start, "runs": len(rs),
                "runs_started": sum(r["steps_reached"] > 0 for r in rs),
                "reached_95": len(hit),
                "steps_to_95": _mean_sd([r["steps_to_95"] for r in hit]),
                "wall_s_to_95": _mean_sd([r["wall_s_to_95"] for r in hit]),
                "cpu_s_to_95": _mean_sd([r["cpu_s_to_95"] for r in hit
                                         if r["cpu_s_to_95"] is not None]),
            })
    e2e_card = newest_card(e2e, "e2e") if e2e is not None else None
    data = {"partial": not all(r["complete"] for r in runs), "scale": scale, "runs": runs,
            "groups": groups,
            "e2e": None if e2e_card is None else {
                "steps_reached": e2e_card["steps"],
                "curve": [[h["steps"], h["success_rate"]] for h in e2e_card["evaluations"]]}}
    return data


def format_report(data: dict[str, Any]) -> str:
    """The two tables as text."""
    trials = sorted({r["eval_trials"] for r in data["runs"] if r["eval_trials"]})
    lines = ["Warm start against from scratch: steps, wall time and CPU time to 95 % held-out "
             f"success ({'/'.join(map(str, trials)) or '—'} trials per evaluation; the CPU time"
             " is the training process's own, which a pause or other work does not inflate; —"
             " where a run predates its recording)"
             + (" — PARTIAL: runs short of their budgets" if data["partial"] else "")]
    lines.append(f"{'method':<6} {'start':<8} {'runs':>4} {'started':>7} {'reached':>7} "
                 f"{'steps to 95 %: mean ± sd':>26} {'wall s to 95 %':>18} "
                 f"{'CPU s to 95 %':>16}")
    for g in data["groups"]:
        lines.append(f"{g['method']:<6} {g['start']:<8} {g['runs']:>4} {g['runs_started']:>7} "
                     f"{g['reached_95']:>7} {g['steps_to_95']:>26} {g['wall_s_to_95']:>18} "
                     f"{g['cpu_s_to_95']:>16}")
    lines.append("")
    lines.append(f"{'run':<18} {'steps reached / budget':>26} {'steps to 95 %':>14} "
                 f"{'wall s to 95 %':>15} {'CPU s to 95 %':>14} {'best success':>12}")
    for r in data["runs"]:
        name = f"{r['method']}-{r['start']}-s{r['seed']}"
        to95 = f"{r['steps_to_95']:,}" if r["steps_to_95"] is not None else "not reached"
        wall = f"{r['wall_s_to_95']:,.0f}" if r["wall_s_to_95"] is not None else "—"
        cpu = f"{r['cpu_s_to_95']:,.0f}" if r["cpu_s_to_95"] is not None else "—"
        best = f"{100 * r['best_success']:.0f}%" if r["best_success"] is not None else "—"
        lines.append(f"{name:<18} {r['steps_reached']:>13,} / {r['budget']:>10,} {to95:>14} "
                     f"{wall:>15} {cpu:>14} {best:>12}")
    if data["e2e"] is not None:
        best = max((s for _, s in data["e2e"]["curve"]), default=0.0)
        lines.append(f"{'e2e-scratch-s0':<18} {data['e2e']['steps_reached']:>13,} / "
                     f"{20_000_000:>10,} {'':>14} {'':>15} {'':>14} {100 * best:>11.0f}%")
    return "\n".join(lines)


def plot(data: dict[str, Any], path: Path) -> None:
    """All learning curves: held-out success against training steps, one panel per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    colors = {"warm": "tab:blue", "scratch": "tab:red"}
    for ax, method in zip(axes, ("ts", "ad"), strict=True):
        for r in data["runs"]:
            if r["method"] == method and r["curve"]:
                x, y = np.array(r["curve"], dtype=float).T
                ax.plot(x / 1e6, 100 * y, color=colors[r["start"]], alpha=0.8,
                        label=f"{r['start']} s{r['seed']}")
        if data["e2e"] is not None and data["e2e"]["curve"]:
            x, y = np.array(data["e2e"]["curve"], dtype=float).T
            ax.plot(x / 1e6, 100 * y, color="tab:gray", ls="--", label="e2e (scratch) s0")
        ax.axhline(95, color="k", lw=0.5)
        budget = BUDGETS[method] * data["scale"]
        ax.set_xlim(0, budget / 1e6)
        ax.set_title(f"{method.upper()} (budget {budget / 1e6:g} M steps)")
        ax.set_xlabel("training steps (M)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    axes[0].set_ylabel("held-out success (%)")
    fig.suptitle("Warm start against from scratch" + (" (partial)" if data["partial"] else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    """Run the sweep (unless --report-only), then write the report."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "warmstart",
                    help="folder of the runs (default runs/warmstart)")
    ap.add_argument("--seeds", type=int, default=3, help="runs per method and start (default 3)")
    ap.add_argument("--e2e", type=Path, help="the end-to-end run's folder, for the figure")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results",
                    help="where the report goes (default benchmarks/results)")
    ap.add_argument("--scale", type=float, default=1.0,
                    help="fraction of the paper's budgets to train for (default 1; tests: tiny)")
    ap.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE",
                    help="an extra hyperparameter for every run (repeatable)")
    ap.add_argument("--runs", help="comma-separated runs to train, e.g. ts-scratch-s0 (default "
                    "all, in order)")
    ap.add_argument("--report-only", action="store_true", help="only write the report")
    args = ap.parse_args()
    if not 0 < args.scale <= 1:
        ap.error(f"--scale={args.scale}: must be in (0, 1]")
    hp = [a for v in args.hp for a in ("--hp", v)]
    chosen = run_names(args.seeds)
    if args.runs:
        wanted = {r.strip() for r in args.runs.split(",") if r.strip()}
        known = {f"{m}-{st}-s{sd}" for m, st, sd in chosen}
        if not wanted <= known:
            ap.error(f"--runs: unknown {', '.join(sorted(wanted - known))}")
        chosen = [r for r in chosen if f"{r[0]}-{r[1]}-s{r[2]}" in wanted]
    if not args.report_only:
        for method, start, seed in chosen:
            budget = round(BUDGETS[method] * args.scale)
            status = train_run(args.out, method, start, seed, budget, hp)
            if status != 0:
                print(f"{method}-{start}-s{seed} exited with {status}", file=sys.stderr)
                return status
    data = report(args.out, args.seeds, args.e2e, args.scale)
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "warmstart.json").write_text(json.dumps(data, indent=1))
    text = format_report(data)
    (args.results / "warmstart.txt").write_text(text + "\n")
    plot(data, args.results / "warmstart.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
