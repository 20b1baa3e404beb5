"""A hyperparameter search of a training recipe (``herding tune``): Optuna's TPE sampler over
what the paper leaves open (``SPACES``), each candidate trained from several seeds at a
reduced budget, pruned by the median rule.

A candidate (an Optuna trial) trains ``seeds`` runs one after another (training seeds from
``TUNE_SEED_START``, so the seeds a recipe is later checked on are fresh), each for ``steps``
steps with the curricula as fractions of the run, and scores each run by the held-out success
of its final model on ``TUNE_EVAL_SEEDS`` (40 trials no training, periodic evaluation, ship
validation or final test uses), on the paper's task, or with ``curriculum=first`` fixed on the
first curriculum stage, which then trains throughout (a reduced budget for a method that
learns nothing of the full task in it: AD from scratch). Its value is the mean over its runs.
After each run the mean so far is reported, and a candidate whose mean is below the median of
the earlier candidates' at the same run is stopped there (``optuna.pruners.MedianPruner``,
after 4 candidates).

Everything is on disk in ``out``: the study (``study.journal``, Optuna's journal file), each
run's folder (``CANDIDATE/seedK``, named by the candidate's parameters, with checkpoints). A
stopped search resumes where it stopped: a candidate that was running is tried again with
the same parameters, its finished runs kept and its stopped run resumed from its checkpoint.
An uninterrupted search with the same seed, space and budget gives the same candidates in the
same order; a resumed one seeds its sampler past the candidates the study holds (the seed
plus their number), since a sampler seeded afresh would draw the first candidates again, so
it goes on with other candidates than an uninterrupted search would.

Outputs: ``tune.json`` (every candidate: its parameters, state, each run's success, curve and
CPU seconds), ``tune.txt`` (``format_tune``: best first, with the ``--hp`` flags of the best)
and ``curves.png`` (each candidate's mean held-out success by step).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from herding.errors import InputError
from herding.files import atomic_write, atomic_write_json, held_alone

__all__ = ["SCORES", "SPACES", "TUNE_EVAL_SEEDS", "TUNE_SEED_START", "Dimension", "format_tune",
           "tune"]

TUNE_SEED_START = 100
"""The candidates' training seeds are 100, 101, ... (the protocols train seeds 0, 1, ...)."""
TUNE_EVAL_SEEDS = list(range(700_000, 700_040))
"""The held-out trials that score a run (40; no other evaluation uses these seeds)."""
PRUNE_AFTER = 4
"""Candidates that run in full before the median rule prunes any."""
SCORES = {"success": "success_rate", "return": "mean_return"}
"""What scores a run (``--score``): the final evaluation's held-out success (0–1), or its mean
return per herder (the paper's reward summed over each trial: graded where none succeeds; but
a success ends the trial and its reward, so among policies that succeed the return can rank a
slower one, or one that contains without finishing, higher: the demonstrator with noise scores
more than without, benchmarks/results/ad_first_stage_landscape.txt)."""


@dataclass(frozen=True)
class Dimension:
    """One searched hyperparameter (``policies.train.Hyperparameters``): a range (``low`` to
    ``high``, on a log scale if ``log``, whole numbers if ``integer``) or ``choices``, and why
    it is searched."""

    name: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    integer: bool = False
    choices: tuple[Any, ...] = ()
    reason: str = ""

    def suggest(self, trial: Any) -> Any:
        """The candidate's value, drawn by the Optuna ``trial``."""
        if self.choices:
            return trial.suggest_categorical(self.name, list(self.choices))
        if self.integer:
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.name, self.low, self.high, log=self.log)


_OPTIMISER = (
    Dimension("learning_rate", 1e-4, 3e-3, log=True,
              reason="the paper gives none; ML-Agents' default 3e-4"),
    Dimension("gamma", 0.9, 0.995,
              reason="the paper gives none; γ sets how far ahead a decision looks"),
    Dimension("ent_coef", 1e-4, 5e-2, log=True, reason="exploration; ML-Agents' β 5e-3"),
    Dimension("n_epochs", 3, 10, integer=True, reason="ML-Agents' default 3"),
    Dimension("gae_lambda", 0.8, 0.99, reason="ML-Agents' default 0.95"),
    Dimension("normalize_reward", choices=(0, 1),
              reason="the paper's raw rewards, or scaled by the return's spread"),
    Dimension("train_trial_s", choices=(0.0, 20.0, 45.0),
              reason="training trials cut short (benchmarks/results/scratch_audit.md)"),
)
SPACES: dict[str, tuple[Dimension, ...]] = {
    "ts": (*_OPTIMISER,
           Dimension("train_period", choices=(15, 30, 45, 75),
                     reason="frames between two choices in training "
                            "(benchmarks/results/scratch_audit.md)")),
    "ad": (*_OPTIMISER,
           Dimension("log_std_init", -3.0, 0.0,
                     reason="the initial action noise; ML-Agents starts at a std of 1/3"),
           Dimension("train_hold", choices=(0, 3, 5),
                     reason="each action held for periods in training (docs/claims.md)"),
           Dimension("radial_std_scale", 0.05, 1.0, log=True,
                     reason="radial noise random-walks the herders through the targets "
                            "(benchmarks/results/ad_first_stage_landscape.txt)")),
    "e2e": (*_OPTIMISER,
            Dimension("log_std_init", -2.5, 0.0,
                      reason="the initial action noise; ML-Agents starts at a std of 1/3")),
}
"""What the search may change per method, on top of the recipe."""


def _folder_name(params: dict[str, Any]) -> str:
    """A candidate's folder, named by its parameters (so a retried candidate finds its runs)."""
    text = json.dumps(params, sort_keys=True)
    return "c-" + hashlib.sha256(text.encode()).hexdigest()[:12]


def _run(method: str, steps: int, seed: int, folder: Path, recipe: str,
         changes: dict[str, Any], log: Callable[[str], None]) -> dict[str, Any]:
    """Train (or resume, or take as it is) one run of a candidate; returns its card."""
    from policies.hybrid import card_path
    from policies.train import override, recipe_hyperparameters, train

    final = card_path(folder / f"{method}.zip")
    if final.exists():
        card: dict[str, Any] = json.loads(final.read_text())
        if card.get("steps", 0) >= steps and "final_evaluation" in card:
            return card
    hp = override(recipe_hyperparameters(recipe, method), **{"torch_threads": 1, **changes})
    resume = any((folder / "checkpoints").glob(f"{method}_*_steps.zip"))
    return train(method, steps, seed, folder, hp, resume=resume, progress_bar=False,
                 final_eval_seeds=TUNE_EVAL_SEEDS, log=log, recipe=recipe)


def tune(method: str, out: Path, candidates: int = 20, seeds: int = 3,
         steps: int = 1_000_000, recipe: str = "paper", fixed: dict[str, Any] | None = None,
         seed: int = 0, log: Callable[[str], None] | None = None,
         score: str = "success") -> dict[str, Any]:
    """Search ``SPACES[method]`` on top of ``recipe`` (with ``fixed`` changes, taken out of
    the space) until the study in ``out`` holds ``candidates`` finished or pruned candidates;
    returns the summary (also ``out/tune.json``, ``tune.txt``, ``curves.png``).

    seeds: runs per candidate; steps: each run's steps (decisions summed over rows); seed: the
    sampler's. log: one line per event (default: stderr). score: what a run's value is
    (``SCORES``)."""
    from policies.train import override, recipe_hyperparameters

    if method not in SPACES:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(SPACES)}")
    if score not in SCORES:
        raise InputError(f"unknown score {score!r}; choose one of {', '.join(SCORES)}")
    if min(candidates, seeds, steps) < 1:
        raise InputError("candidates, seeds and steps must all be >= 1")
    fixed = dict(fixed or {})
    override(recipe_hyperparameters(recipe, method), **fixed)  # bad --hp: an error now
    space = [d for d in SPACES[method] if d.name not in fixed]
    say: Callable[[str], None] = log or (lambda msg: print(msg, flush=True))
    with held_alone(out, "a search"):  # one process at a time in out
        return _search(method, out, candidates, seeds, steps, recipe, fixed, seed, space, say,
                       score)


def _search(method: str, out: Path, candidates: int, seeds: int, steps: int, recipe: str,
            fixed: dict[str, Any], seed: int, space: list[Dimension],
            say: Callable[[str], None], score: str) -> dict[str, Any]:
    """``tune``'s search, once it holds ``out``."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from optuna.trial import TrialState

    setup = {"method": method, "recipe": recipe, "fixed": fixed, "seeds": seeds,
             "steps": steps, "seed": seed, "space": [d.name for d in space], "score": score}
    setup = json.loads(json.dumps(setup))
    setup_path = out / "setup.json"
    # a search begun before scores could be chosen was scored by success
    before = {"score": "success", **json.loads(setup_path.read_text())
              } if setup_path.exists() else setup
    if before != setup:
        differ = sorted(k for k in {*before, *setup} if before.get(k) != setup.get(k))
        raise InputError(f"{out} holds a search with other settings ({', '.join(differ)} "
                         f"differ; see {setup_path}): use a new --out, or the same settings")
    atomic_write_json(setup_path, setup)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    study = optuna.create_study(
        study_name="tune", direction="maximize", load_if_exists=True, storage=storage,
        pruner=optuna.pruners.MedianPruner(n_startup_trials=PRUNE_AFTER, n_warmup_steps=0))
    # A sampler seeded afresh draws what it drew before: a resumed search's sampler is seeded
    # past the candidates the study holds, so that it never repeats the first ones.
    study.sampler = optuna.samplers.TPESampler(seed=seed + len(study.get_trials(deepcopy=False)))
    for stale in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        # stopped while it ran: fail it, and try the same parameters again (its runs resume)
        storage.set_trial_state_values(storage.get_trial_id_from_study_id_trial_number(
            storage.get_study_id_from_name("tune"), stale.number), TrialState.FAIL)
        study.enqueue_trial(stale.params)
        say(f"candidate {stale.number} was stopped while it ran: tried again")

    def objective(trial: Any) -> float:
        params = {d.name: d.suggest(trial) for d in space}
        folder = out / _folder_name(params)
        trial.set_user_attr("folder", folder.name)
        scores: list[float] = []
        for k in range(seeds):
            run_seed = TUNE_SEED_START + k

            def run_log(msg: str, prefix: str = f"[candidate {trial.number} run {k}] ") -> None:
                say(prefix + msg)

            card = _run(method, steps, run_seed, folder / f"seed{run_seed}", recipe,
                        {**fixed, **params}, run_log)
            scores.append(float(card["final_evaluation"][SCORES[score]]))
            trial.report(float(np.mean(scores)), k)
            say(f"candidate {trial.number}: run {k} success "
                f"{100 * card['final_evaluation']['success_rate']:.0f}%, return "
                f"{card['final_evaluation'].get('mean_return', float('nan')):.1f} ({params})")
            if k + 1 < seeds and trial.should_prune():
                raise optuna.TrialPruned()
        return float(np.mean(scores))

    def done() -> int:
        return len(study.get_trials(deepcopy=False,
                                    states=(TrialState.COMPLETE, TrialState.PRUNED)))

    while done() < candidates:
        study.optimize(objective, n_trials=1)
    summary = _summary(study, out, method, setup, space)
    atomic_write_json(out / "tune.json", summary)
    atomic_write(out / "tune.txt", (format_tune(summary) + "\n").encode())
    _curves(summary, out / "curves.png")
    return summary


def _summary(study: Any, out: Path, method: str, setup: dict[str, Any],
             space: Sequence[Dimension]) -> dict[str, Any]:
    """Every finished or pruned candidate with its runs' success, curve and CPU seconds."""
    from optuna.trial import TrialState

    from policies.hybrid import card_path

    rows = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)):
        runs = []
        for card_file in sorted((out / t.user_attrs["folder"]).glob(f"seed*/{method}.zip")):
            card = json.loads(card_path(card_file).read_text())
            runs.append({"seed": card["seed"], "success": card["final_evaluation"]["success_rate"],
                         "return": card["final_evaluation"].get("mean_return"),
                         "cpu_s": card.get("cpu_time_s"),
                         "curve": [[h["steps"], h["success_rate"]] for h in card["evaluations"]]})
        rows.append({"number": t.number, "state": t.state.name.lower(), "value":
                     t.value if t.state == TrialState.COMPLETE else None,
                     "mean_so_far": max(t.intermediate_values.items())[1]
                     if t.intermediate_values else None,
                     "params": t.params, "folder": t.user_attrs["folder"], "runs": runs})
    complete = [r for r in rows if r["value"] is not None]
    best = max(complete, key=lambda r: (r["value"], -r["number"])) if complete else None
    return {**setup, "space": [{"name": d.name, "low": d.low, "high": d.high, "log": d.log,
                                "integer": d.integer, "choices": list(d.choices),
                                "reason": d.reason} for d in space],
            "eval_seeds": [TUNE_EVAL_SEEDS[0], TUNE_EVAL_SEEDS[-1]],
            "cpu_s": round(sum(r["cpu_s"] or 0.0 for c in rows for r in c["runs"]), 1),
            "best": best, "candidates": rows}


def format_tune(summary: dict[str, Any]) -> str:
    """The candidates best first (finished ones, then the pruned): value (the mean score over
    the runs: held-out success, or return per herder; pruned: the mean so far), each run's
    score, CPU seconds, parameters; then the best's ``--hp`` flags."""
    score = summary.get("score", "success")
    first = " in the first stage" if summary["fixed"].get("curriculum") == "first" else ""
    lines = [f"search of {summary['method']} on recipe {summary['recipe']}: "
             f"{summary['seeds']} runs x {summary['steps']:,} steps per candidate, fixed "
             f"{summary['fixed'] or 'nothing'}; scored by held-out "
             f"{'success' if score == 'success' else 'return per herder'}{first} on seeds "
             f"{summary['eval_seeds'][0]}-{summary['eval_seeds'][1]}; "
             f"CPU {summary['cpu_s'] / 3600:.2f} h in all", ""]
    head = f"{'#':>3} {'state':<8} {'value':>6} {'runs':<18} {'CPU s':>7}  parameters"
    lines += [head, "-" * len(head)]

    def shown(v: float | None) -> str:
        if v is None:
            return "—"
        return f"{100 * v:.1f}%" if score == "success" else f"{v:+.1f}"

    def key(r: dict[str, Any]) -> tuple[int, float, int]:
        pruned = r["value"] is None
        v = r["mean_so_far"] if pruned else r["value"]
        return (int(pruned), -(v if v is not None else -np.inf), r["number"])

    for r in sorted(summary["candidates"], key=key):
        value = r["value"] if r["value"] is not None else r["mean_so_far"]
        runs = " ".join(f"{100 * x['success']:.0f}" if score == "success" else
                        ("—" if x.get("return") is None else f"{x['return']:.1f}")
                        for x in r["runs"])
        cpu = sum(x["cpu_s"] or 0.0 for x in r["runs"])
        params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                           for k, v in r["params"].items())
        lines.append(f"{r['number']:>3} {r['state']:<8} {shown(value):>6} {runs:<18} "
                     f"{cpu:>7.0f}  {params}")
    if summary["best"]:
        flags = " ".join(f"--hp {k}={v}" for k, v in {**summary["fixed"],
                                                      **summary["best"]["params"]}.items())
        lines += ["", f"best: candidate {summary['best']['number']}, "
                      f"{shown(summary['best']['value'])}: herding train "
                      f"{summary['method']} --recipe {summary['recipe']} {flags}"]
    return "\n".join(lines)


def _curves(summary: dict[str, Any], path: Path) -> None:
    """Each candidate's mean held-out success by step (the best drawn thick)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    best = (summary["best"] or {}).get("number")
    for r in summary["candidates"]:
        curves = [dict(map(tuple, x["curve"])) for x in r["runs"] if x["curve"]]
        steps = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
        if steps:
            y = [100 * np.mean([c[s] for c in curves]) for s in steps]
            ax.plot(np.array(steps) / 1e6, y, lw=2.5 if r["number"] == best else 0.8,
                    alpha=1.0 if r["number"] == best else 0.6, label=f"#{r['number']}")
    ax.set(xlabel="steps (M)", ylabel="held-out success, mean over runs (%)", ylim=(-3, 103),
           title=f"herding tune {summary['method']}: every candidate")
    if ax.lines and len(summary["candidates"]) <= 20:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    atomic_write(path, partial(fig.savefig, dpi=110))
    plt.close(fig)
