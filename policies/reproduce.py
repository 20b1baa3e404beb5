"""Training protocols (§4.2): train several agents per method, keep the best, compare.

A protocol (``PROTOCOLS``) names the recipe, the methods with their number of runs and steps
each, how many runs are kept and how many trials each plays:

- 'paper', the paper's: from scratch (the 'paper' recipe), TS 20 runs of 10 M steps, AD 20 of
  25 M, and e2e (a single network, the paper's negative control) 3 of 25 M; the 3 of each
  method with the shortest mean episode length over their last 0.25 M steps
  (``policies.train.SELECTION_WINDOW_STEPS``) play 20 trials each on fresh seeds, and the DPMP
  pair 60 trials on the same seeds.
- 'quick', the project's own check, not the paper's: TS and AD, 3 runs of 2 M steps each with
  the default recipe (the cloning warm start), the same selection and comparison.

Every option may be changed (``reproduce``'s arguments, the command line's flags); the result
lists each change from the protocol under "deviations". Each run trains into
``out/METHOD_seedK`` in a process of its own (or as a Ray task, ``policies.sweep``), with its
checkpoints, so a stopped protocol resumes where it stopped: a run whose final card is there
is not trained again, a run with checkpoints resumes from its newest one. ``out/plan.json``
holds what the runs were started with; a later call with other training settings is refused
rather than mixing two protocols in one folder.

Outputs in ``out``: ``table.json`` (the table, every run's learning curve, CPU seconds and
selection figure, and the tests against the DPMP), ``table.txt`` (``format_reproduce``) and
``figure.png`` (the learning curves, and Fig. 3: completion time and %OSC by method).
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from herding.config import TaskConfig, preset
from herding.errors import InputError
from herding.files import atomic_write, atomic_write_json, held_alone

if TYPE_CHECKING:  # the command line reads PROTOCOLS without loading the evaluation
    from policies.evaluate import PairResult
    from policies.train import Hyperparameters

__all__ = ["PROTOCOLS", "REPRODUCE_SEEDS_START", "Protocol", "format_progress",
           "format_reproduce", "progress", "reproduce"]

REPRODUCE_SEEDS_START = 2000
"""The comparison trials use seeds from here on (never used in training or its evaluations)."""
FINAL_CHECK_SEED = 1000
"""Each run's own card gets a one-trial check only: the comparison is the evaluation."""


@dataclass(frozen=True)
class Protocol:
    """A training-and-comparison protocol: the recipe (``policies.train.RECIPES``), per method
    the number of runs and their steps (decisions summed over rows), how many runs of each are
    kept (the shortest mean episode length over their last 0.25 M steps), the trials each
    kept run plays, and the DPMP pair's trials (on the same seeds as the kept runs')."""

    name: str
    recipe: str
    runs: dict[str, int]
    steps: dict[str, int]
    keep: int = 3
    trials: int = 20
    dpmp_trials: int = 60
    description: str = ""


PROTOCOLS: dict[str, Protocol] = {
    "paper": Protocol(
        "paper", "paper", runs={"ts": 20, "ad": 20, "e2e": 3},
        steps={"ts": 10_000_000, "ad": 25_000_000, "e2e": 25_000_000},
        description="the paper's (§4.2): from scratch, TS 20 × 10 M, AD 20 × 25 M, e2e "
                    "3 × 25 M; the top 3 by mean episode length over the last 0.25 M steps, "
                    "20 trials each, 60 DPMP trials"),
    "quick": Protocol(
        "quick", "default", runs={"ts": 3, "ad": 3}, steps={"ts": 2_000_000, "ad": 2_000_000},
        description="the project's quick check, not the paper's: the default recipe (cloning "
                    "warm start), TS and AD 3 × 2 M, the same selection and comparison"),
}
"""The protocols by name (``herding reproduce --protocol NAME``)."""


@dataclass(frozen=True)
class _Job:
    """One training run of a protocol: ``folder`` None trains in a temporary folder (a Ray
    task, maybe on another machine) and brings its files back in the result."""

    method: str
    seed: int
    steps: int
    folder: str | None
    recipe: str
    changes: dict[str, Any]
    config: TaskConfig


def _record(job: _Job, card: dict[str, Any], path: Path) -> dict[str, Any]:
    """What the protocol keeps of a finished run: its selection figure, cost and curve."""
    window = card.get("episode_window") or {}
    final = card.get("final_evaluation") or {}
    return {"method": job.method, "seed": job.seed, "path": str(path), "steps": card["steps"],
            "from_scratch": card["hyperparameters"].get("clone_worlds", 0) == 0,
            "mean_episode_length": window.get("mean_length"),
            "cpu_s": card.get("cpu_time_s"), "wall_s": card.get("wall_time_s"),
            "curve": [[h["steps"], h["success_rate"]] for h in card.get("evaluations", [])],
            "final_check_success": final.get("success_rate")}


def _finished(folder: Path, method: str, steps: int) -> dict[str, Any] | None:
    """The final card of the run in ``folder`` if it has trained ``steps`` steps, else None."""
    from policies.hybrid import card_path

    final = card_path(folder / f"{method}.zip")
    if not final.exists():
        return None
    card: dict[str, Any] = json.loads(final.read_text())
    return card if card.get("steps", 0) >= steps and "final_evaluation" in card else None


def _run_hyperparameters(recipe: str, method: str, changes: dict[str, Any]) -> Hyperparameters:
    """A protocol run's hyperparameters: the recipe's for the method, one torch thread (each
    run has a core), then the --hp changes."""
    from policies.train import override, recipe_hyperparameters

    return override(recipe_hyperparameters(recipe, method), **{"torch_threads": 1, **changes})


def _train_one(job: _Job) -> dict[str, Any]:
    """Train one run of the protocol into its folder, resuming from its newest checkpoint if it
    has one, or take the run as it is if its final model has the steps; returns ``_record``
    (with "files": {path relative to the folder: bytes} when trained in a temporary folder)."""
    from policies.train import train

    if job.folder is None:
        with tempfile.TemporaryDirectory() as tmp:
            result = _train_one(replace(job, folder=tmp))
            result["files"] = {p.relative_to(tmp).as_posix(): p.read_bytes()
                               for p in sorted(Path(tmp).rglob("*")) if p.is_file()}
        return result
    folder = Path(job.folder)
    final = folder / f"{job.method}.zip"
    done = _finished(folder, job.method, job.steps)
    if done is not None:
        print(f"[{job.method} seed {job.seed}] trained before: {done['steps']:,} steps",
              flush=True)
        return _record(job, done, final)
    hp = _run_hyperparameters(job.recipe, job.method, job.changes)
    resume = any((folder / "checkpoints").glob(f"{job.method}_*_steps.zip"))
    card = train(job.method, job.steps, job.seed, folder, hp, resume=resume, progress_bar=False,
                 log=lambda msg: print(f"[{job.method} seed {job.seed}] {msg}", flush=True),
                 eval_config=job.config, final_eval_seeds=[FINAL_CHECK_SEED],
                 recipe=job.recipe)
    return _record(job, card, final)


def _plan(protocol: Protocol, seeds: int | dict[str, int] | None,
          steps: int | dict[str, int] | None, keep: int | None, trials: int | None,
          dpmp_trials: int | None, recipe: str | None) -> tuple[Protocol, list[str]]:
    """The protocol with the given changes applied (an int for every method, a dict per
    method), and the list of changes in words."""
    def per_method(given: int | dict[str, int] | None, base: dict[str, int],
                   what: str) -> dict[str, int]:
        if given is None:
            return dict(base)
        if isinstance(given, int):
            return {m: given for m in base}
        unknown = sorted(set(given) - set(base))
        if unknown:
            raise InputError(f"{what}: protocol {protocol.name!r} trains "
                             f"{', '.join(base)}, not {', '.join(unknown)}")
        return {**base, **given}

    plan = replace(protocol, runs=per_method(seeds, protocol.runs, "--seeds"),
                   steps=per_method(steps, protocol.steps, "--steps"),
                   keep=protocol.keep if keep is None else keep,
                   trials=protocol.trials if trials is None else trials,
                   dpmp_trials=protocol.dpmp_trials if dpmp_trials is None else dpmp_trials,
                   recipe=protocol.recipe if recipe is None else recipe)
    counts = [*plan.runs.values(), *plan.steps.values(), plan.keep, plan.trials,
              plan.dpmp_trials]
    if min(counts) < 1:
        raise InputError("seeds, steps, keep, trials and DPMP trials must all be >= 1")
    deviations = [f"{name}: {getattr(plan, name)} (the protocol: {getattr(protocol, name)})"
                  for name in ("recipe", "runs", "steps", "keep", "trials", "dpmp_trials")
                  if getattr(plan, name) != getattr(protocol, name)]
    return plan, deviations


def _check_plan(out: Path, started: dict[str, Any]) -> None:
    """Refuse to go on in ``out`` with other training settings than its runs started with
    (the number of runs may change: more are added, fewer leave the rest unused). The
    settings include each method's hyperparameters as its recipe gives them now, so a recipe
    whose definition changed between two calls is refused too, for a method with a run
    started in ``out`` (a method none of whose runs has begun takes its recipe as it is now);
    a plan written before they were recorded is checked on the rest, and records them from
    now on. The task is compared as a TaskConfig, so a field added to it since the plan was
    written counts with its default (the value the plan's runs had), and so does a
    hyperparameter added since."""
    path = out / "plan.json"
    started = json.loads(json.dumps(started))  # as it reads back: lists, not tuples
    if path.exists():
        before = json.loads(path.read_text())
        if isinstance(before.get("config"), dict):  # a field added since: its default holds
            before["config"] = TaskConfig.from_dict(before["config"]).to_dict()
        differ = sorted(k for k in started
                        if k not in ("runs", "hyperparameters") and before.get(k) != started[k])
        old, new = before.get("hyperparameters"), started["hyperparameters"]
        if old is not None:
            begun = [m for m in sorted(new) if any(out.glob(f"{m}_seed*"))]
            from policies.train import Hyperparameters

            # a hyperparameter added since the plan was written: its default is what ran
            then = {m: {**asdict(Hyperparameters()), **old[m]} for m in old}
            differ += [f"{m} {f}: {then.get(m, {}).get(f)!r} then, {new[m].get(f)!r} now"
                       for m in begun for f in sorted(new[m])
                       if then.get(m, {}).get(f) != new[m][f]]
        if differ:
            raise InputError(f"{out} holds runs started with other settings (these differ: "
                             f"{'; '.join(differ)}; see {path}): use a new --out, or the same "
                             "settings")
        started["runs"] = {m: max(n, before["runs"].get(m, 0))
                           for m, n in started["runs"].items()}
    atomic_write_json(path, started)


def reproduce(out: Path, protocol: str = "quick", seeds: int | dict[str, int] | None = None,
              steps: int | dict[str, int] | None = None, keep: int | None = None,
              trials: int | None = None, dpmp_trials: int | None = None,
              recipe: str | None = None, workers: int | None = None,
              hp_overrides: dict[str, Any] | None = None,
              config: TaskConfig | None = None, ray_address: str | None = None,
              beside: Sequence[str] = (),
              progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run ``protocol`` (``PROTOCOLS``) into ``out``, resuming what an earlier call there left;
    returns the table as a dict (also ``out/table.json``, ``table.txt``, ``figure.png``).

    seeds, steps (an int: every method; a dict: per method), keep, trials, dpmp_trials and
    recipe change the protocol's (recorded as deviations). hp_overrides: hyperparameter
    changes for every run. config: the task of the comparison and of the runs' evaluations
    (default the paper's; training follows the curricula). workers: training processes on
    this machine (default one per core). ray_address: train as Ray tasks on that cluster
    (``policies.sweep.connect``; a run stopped midway there restarts from its start); each
    run's folder comes back into ``out`` as the run finishes. beside: agents (registered
    names or model zips) shown beside the protocol's, each playing the DPMP's seeds, labelled
    with how they were trained. progress(done, total): after each training run (runs)."""
    from policies.registry import make
    from policies.sweep import connect

    if protocol not in PROTOCOLS:
        raise InputError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    plan, deviations = _plan(PROTOCOLS[protocol], seeds, steps, keep, trials, dpmp_trials,
                             recipe)
    hp_overrides = dict(hp_overrides or {})
    for method in plan.runs:  # a bad --hp or recipe is an error now, not in every worker later
        _run_hyperparameters(plan.recipe, method, hp_overrides)
    for name in beside:
        make(name)  # a missing or broken agent is an error before hours of training
    if ray_address is not None:
        connect(ray_address)  # an unreachable cluster is an error before anything is written
    cfg = config or preset("paper")
    with held_alone(out, "a protocol"):  # one process at a time in out
        return _run_protocol(out, plan, deviations, hp_overrides, cfg, ray_address, workers,
                             beside, progress)


def _run_protocol(out: Path, plan: Protocol, deviations: list[str], hp_overrides: dict[str, Any],
                  cfg: TaskConfig, ray_address: str | None, workers: int | None,
                  beside: Sequence[str],
                  progress: Callable[[int, int], None] | None) -> dict[str, Any]:
    """``reproduce``'s runs and comparison, once it holds ``out``."""
    from policies.sweep import as_finished

    _check_plan(out, {"protocol": plan.name, "recipe": plan.recipe, "steps": plan.steps,
                      "runs": plan.runs, "hp_overrides": hp_overrides,
                      "config": cfg.to_dict(),
                      "hyperparameters": {
                          m: asdict(_run_hyperparameters(plan.recipe, m, hp_overrides))
                          for m in plan.runs}})
    jobs = [_Job(m, s, plan.steps[m], str(out / f"{m}_seed{s}"), plan.recipe, hp_overrides,
                 cfg) for m, n in plan.runs.items() for s in range(n)]
    trained: list[dict[str, Any]] = []
    todo: list[_Job] = []
    for job in jobs:  # a finished run is taken as it is, here or on a cluster
        card = _finished(Path(str(job.folder)), job.method, job.steps)
        if card is None:
            todo.append(job if ray_address is None else replace(job, folder=None))
        else:
            trained.append(_record(job, card, Path(str(job.folder)) / f"{job.method}.zip"))
    if progress and trained:
        progress(len(trained), len(jobs))
    for i, result in as_finished(_train_one, todo, ray_address, workers):
        folder = out / f"{todo[i].method}_seed{todo[i].seed}"
        for name, data in result.pop("files", {}).items():
            atomic_write(folder / name, data)
        result["path"] = str(folder / f"{todo[i].method}.zip")
        trained.append(result)
        if progress:
            progress(len(trained), len(jobs))
    return _compare(out, plan, deviations, trained, cfg, beside)


def _compare(out: Path, plan: Protocol, deviations: list[str], trained: list[dict[str, Any]],
             cfg: TaskConfig, beside: Sequence[str]) -> dict[str, Any]:
    """Select, play the comparison trials, and write the table and the figure."""
    from policies.evaluate import evaluate_pair, pair_tests
    from policies.registry import make

    start = REPRODUCE_SEEDS_START
    dpmp = evaluate_pair(("dpmp", "dpmp"), cfg, list(range(start, start + plan.dpmp_trials)))
    methods: dict[str, Any] = {}
    pooled: dict[str, PairResult] = {"dpmp": dpmp}
    for method in plan.runs:
        ranked = sorted((t for t in trained if t["method"] == method),
                        key=lambda t: (math.inf if t["mean_episode_length"] is None
                                       else t["mean_episode_length"], t["seed"]))
        chosen = ranked[:min(plan.keep, len(ranked))]
        results = [evaluate_pair((t["path"], t["path"]), cfg,
                                 list(range(start + k * plan.trials,
                                            start + (k + 1) * plan.trials)))
                   for k, t in enumerate(chosen)]
        pooled[method] = _pooled(method, results)
        cpu = [t["cpu_s"] for t in ranked]
        methods[method] = {
            **_row(pooled[method]), "runs": len(ranked), "steps": plan.steps[method],
            "from_scratch": all(t["from_scratch"] for t in ranked),
            "selected": [t["seed"] for t in chosen],
            "selected_success": [r.success_rate for r in results],
            "cpu_s": None if None in cpu else round(float(sum(cpu)), 1),
            "vs_dpmp": pair_tests(pooled[method], dpmp)}
    shown = {}
    for name in beside:
        card = getattr(make(name), "card", None) or {}
        result = evaluate_pair((name, name), cfg, dpmp.seeds)
        pooled[f"beside: {name}"] = result
        shown[name] = {**_row(result), "trained": _how_trained(card),
                       "steps": card.get("steps"), "vs_dpmp": pair_tests(result, dpmp)}
    table = {"protocol": plan.name, "description": PROTOCOLS[plan.name].description,
             "deviations": deviations, "recipe": plan.recipe, "kept": plan.keep,
             "trials_per_agent": plan.trials, "comparison_seeds_start": start,
             "task": cfg.to_dict(), "dpmp": _row(dpmp), "methods": methods, "beside": shown,
             "runs": sorted(trained, key=lambda t: (t["method"], t["seed"]))}
    atomic_write_json(out / "table.json", table)
    atomic_write(out / "table.txt", (format_reproduce(table) + "\n").encode())
    _figure(table, pooled, out / "figure.png")
    return table


def _how_trained(card: dict[str, Any]) -> str:
    """'warm start (recipe R)' or 'from scratch (recipe R)' from a model's card."""
    if not card:
        return "not trained (a controller)"
    hp = card.get("hyperparameters", {})
    start = "from scratch" if hp.get("clone_worlds", 0) == 0 else "cloning warm start"
    return f"{start}, recipe {card.get('recipe', 'default')}"


def _pooled(method: str, results: list[PairResult]) -> PairResult:
    """The kept runs' trials as one pair's (their seeds follow on from each other)."""
    def cat(get: Callable[[PairResult], np.ndarray]) -> np.ndarray:
        return np.concatenate([get(r) for r in results])

    first = results[0]
    return replace(first, pair=(method, method), seeds=[s for r in results for s in r.seeds],
                   success=cat(lambda r: r.success),
                   completion_time_s=cat(lambda r: r.completion_time_s),
                   containment_fraction=cat(lambda r: r.containment_fraction),
                   osc_fraction=cat(lambda r: r.osc_fraction),
                   wall_s=float(sum(r.wall_s for r in results)),
                   osc_by_window={w: np.concatenate([r.osc_by_window[w] for r in results])
                                  for w in first.osc_by_window},
                   drivers=[d for r in results for d in r.drivers], rollout=None)


def _row(result: PairResult) -> dict[str, Any]:
    """A row of the table: success with its Wilson interval, completion time (failures
    censored at the trial length: Kaplan–Meier median and restricted mean, with intervals;
    and the successful trials' median) and %OSC, with the per-trial values."""
    from policies.evaluate import PAPER_SUCCESS
    from policies.stats import wilson

    ok = result.success
    lo, hi = wilson(int(ok.sum()), ok.size)
    osc = result.osc_fraction
    return {"trials": int(ok.size), "success_rate": float(ok.mean()), "ci95": [lo, hi],
            "paper_success_rate": PAPER_SUCCESS.get(result.pair),
            "completion_time": result.censored_summary(),
            "median_time_successes_s": float(np.median(result.times)) if result.times.size
            else None,
            "osc_fraction": float(np.nanmean(osc)) if np.isfinite(osc).any() else None,
            "success_per_trial": [bool(v) for v in ok],
            "completion_times_s": [None if math.isnan(t) else float(t)
                                   for t in result.completion_time_s],
            "osc_per_trial": [None if math.isnan(v) else float(v) for v in osc]}


def progress(out: Path) -> dict[str, Any]:
    """Where the protocol in ``out`` stands, read from its plan and its runs' cards without
    training or taking the folder (a running protocol may hold it): per method, each run's
    state ("done": its final card; "partial": its newest checkpoint; "not started"), steps,
    CPU seconds and latest held-out success, and the CPU seconds still to spend, estimated
    from the CPU per step of the method's runs so far (None before any)."""
    from policies.train import newest_checkpoint_card

    plan_path = out / "plan.json"
    if not plan_path.exists():
        raise InputError(f"{out}: no protocol has started there (no plan.json)")
    plan = json.loads(plan_path.read_text())
    methods: dict[str, Any] = {}
    for method, n in plan["runs"].items():
        steps = int(plan["steps"][method])
        runs = []
        for seed in range(n):
            folder = out / f"{method}_seed{seed}"
            card = _finished(folder, method, steps)
            state = "done"
            if card is None:
                card = newest_checkpoint_card(folder / "checkpoints", method)
                state = "partial" if card is not None else "not started"
            evaluations = (card or {}).get("evaluations") or [{}]
            runs.append({"seed": seed, "state": state,
                         "steps": (card or {}).get("steps", 0),
                         "cpu_s": (card or {}).get("cpu_time_s"),
                         "success_rate": evaluations[-1].get("success_rate")})
        known = [r for r in runs if r["cpu_s"] is not None and r["steps"]]
        per_step = (sum(r["cpu_s"] for r in known) / sum(r["steps"] for r in known)
                    if known else None)
        left = sum(max(steps - r["steps"], 0) for r in runs)
        methods[method] = {
            "steps": steps, "runs": runs,
            "done": sum(r["state"] == "done" for r in runs),
            "cpu_s": round(sum(r["cpu_s"] or 0.0 for r in runs), 1),
            "cpu_s_left": None if per_step is None else round(per_step * left, 1)}
    table = out / "table.json"
    return {"out": str(out), "protocol": plan["protocol"], "recipe": plan["recipe"],
            "methods": methods, "table": str(table) if table.exists() else None}


def format_progress(report: dict[str, Any]) -> str:
    """``progress`` as text: a line per method and one per run begun."""
    lines = [f"protocol {report['protocol']} (recipe {report['recipe']}) in {report['out']}"]
    total, left, unknown = 0.0, 0.0, False
    for method, m in report["methods"].items():
        est = m["cpu_s_left"]
        total += m["cpu_s"]
        left += est or 0.0
        unknown = unknown or est is None
        lines.append(f"{method}: {m['done']} of {len(m['runs'])} runs done ({m['steps']:,} "
                     f"steps each), {m['cpu_s'] / 3600:.2f} CPU-h so far, "
                     + ("left: unknown (no run begun)" if est is None
                        else f"about {est / 3600:.1f} CPU-h left"))
        for r in m["runs"]:
            if r["state"] == "not started":
                continue
            rate = r["success_rate"]
            lines.append(f"  seed {r['seed']:>2}: {r['state']:<7} {r['steps']:>11,} steps  "
                         + ("" if r["cpu_s"] is None else f"{r['cpu_s']:>8,.0f} CPU s  ")
                         + ("" if rate is None else f"held-out success {100 * rate:.0f} %"))
    lines.append(f"in all: {total / 3600:.2f} CPU-h so far, "
                 + ("at least " if unknown else "about ") + f"{left / 3600:.1f} CPU-h left"
                 + (f"; the table: {report['table']}" if report["table"] else
                    "; no table yet (it is written once every run is done)"))
    return "\n".join(lines)


def format_reproduce(table: dict[str, Any]) -> str:
    """The paper's table: per method the runs, their CPU time, the kept seeds, success with
    its 95 % interval, completion time (Kaplan–Meier median [95 %] and restricted mean, failures
    censored at the trial length) and %OSC; then each method against the DPMP (paired where
    they played the same seeds) and every run's selection figure and cost."""
    from policies.evaluate import format_censored, format_tests

    head = (f"{'row':<22} {'runs':>4} {'steps':>11} {'CPU h':>6} {'kept':<10} {'trials':>6} "
            f"{'success':>8} {'95% CI':>14} {'paper':>7}  {'KM median [95%] RMST s':<24} "
            f"{'%OSC':>5}")
    lines = [f"protocol {table['protocol']}: {table['description']}",
             "deviations: " + ("; ".join(table["deviations"]) or "none"),
             f"comparison trials on seeds from {table['comparison_seeds_start']}", "",
             head, "-" * len(head)]

    def line(label: str, r: dict[str, Any], runs: str = "", steps: str = "", cpu: str = "",
             kept: str = "") -> str:
        lo, hi = r["ci95"]
        paper = ("—" if r.get("paper_success_rate") is None
                 else f"{100 * r['paper_success_rate']:.2f}%")
        osc = "—" if r["osc_fraction"] is None else f"{100 * r['osc_fraction']:.1f}"
        return (f"{label:<22} {runs:>4} {steps:>11} {cpu:>6} {kept:<10} {r['trials']:>6} "
                f"{100 * r['success_rate']:>7.2f}% {f'[{100 * lo:.1f}, {100 * hi:.1f}]':>14} "
                f"{paper:>7}  {format_censored(r['completion_time']):<24} {osc:>5}")

    lines.append(line("dpmp", table["dpmp"]))
    for method, r in table["methods"].items():
        start = "scratch" if r["from_scratch"] else "warm"
        cpu = "—" if r["cpu_s"] is None else f"{r['cpu_s'] / 3600:.1f}"
        lines.append(line(f"{method} ({start})", r, str(r["runs"]), f"{r['steps']:,}", cpu,
                          ",".join(map(str, r["selected"]))))
    for name, r in table["beside"].items():
        lines.append(line(f"beside: {name}", r, kept=r["trained"].split(",")[0]))
    tests = [r["vs_dpmp"] for r in [*table["methods"].values(), *table["beside"].values()]]
    lines += ["", "against the DPMP pair:", format_tests(tests), "",
              f"{'run':<14} {'steps':>11} {'mean episode length (last 0.25 M)':>34} "
              f"{'CPU s':>8} {'best held-out success':>22}"]
    for t in table["runs"]:
        length = "—" if t["mean_episode_length"] is None else f"{t['mean_episode_length']:.1f}"
        cpu = "—" if t["cpu_s"] is None else f"{t['cpu_s']:.0f}"
        best = max((s for _, s in t["curve"]), default=None)
        lines.append(f"{t['method'] + ' seed ' + str(t['seed']):<14} {t['steps']:>11,} "
                     f"{length:>34} {cpu:>8} "
                     f"{'—' if best is None else f'{100 * best:.0f}%':>22}")
    return "\n".join(lines)


def _figure(table: dict[str, Any], pooled: dict[str, PairResult], path: Path) -> None:
    """Every run's held-out success by step (the kept runs drawn thick), and Fig. 3: the
    completion times of the successful trials and %OSC by row, success over each box."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(table["methods"])
    fig, axes = plt.subplots(1, len(methods) + 2, figsize=(4 * (len(methods) + 2), 4))
    for ax, method in zip(axes, methods, strict=False):
        kept = set(table["methods"][method]["selected"])
        for t in (t for t in table["runs"] if t["method"] == method):
            if t["curve"]:
                x, y = zip(*t["curve"], strict=True)
                ax.plot(np.array(x) / 1e6, 100 * np.array(y), lw=2 if t["seed"] in kept else 0.6,
                        alpha=1 if t["seed"] in kept else 0.5)
        ax.set(title=f"{method}: held-out success by step", xlabel="steps (M)",
               ylabel="success (%)", ylim=(-3, 103))
    labels = list(pooled)
    for ax, key, ylabel in ((axes[-2], "times", "completion time, successes (s)"),
                            (axes[-1], "osc", "%OSC")):
        data = [pooled[k].times if key == "times" else
                100 * pooled[k].osc_fraction[np.isfinite(pooled[k].osc_fraction)]
                for k in labels]
        ax.boxplot([d if d.size else [np.nan] for d in data], tick_labels=labels)
        for i, k in enumerate(labels, 1):
            ax.annotate(f"{100 * pooled[k].success_rate:.0f}%", (i, 1.0),
                        xycoords=("data", "axes fraction"), ha="center", va="bottom",
                        fontsize=8)
        ax.set_ylabel(ylabel)
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    axes[-2].set_title("Fig. 3: completion time (success % above)", fontsize=9, pad=14)
    axes[-1].set_title("Fig. 3: %OSC", fontsize=9, pad=14)
    fig.tight_layout()
    atomic_write(path, partial(fig.savefig, dpi=110))
    plt.close(fig)

