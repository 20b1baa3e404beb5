"""Headless PPO training of the hybrid agents (stable-baselines3 over the batched world).

``train(method, steps, seed, out, ...)`` builds a ``HerdingVecEnv`` (B worlds × 2 herders, one
shared network), applies the paper's curriculum as fractions of the run (``CURRICULA``, or
``PAPER_CURRICULA``), and writes to ``out``: TensorBoard logs (``tb/``), checkpoints
(``checkpoints/``, each zip with its card), the final model ``METHOD.zip`` and its card
``METHOD.card.json`` (method, steps, seed, curriculum, recipe, hyperparameters, the held-out
evaluations, wall time, package versions).
``policies.ship`` then chooses which of them to ship.

Recipes (``RECIPES``, ``herding train --recipe NAME``) are named starting points for the
hyperparameters: 'default' (the project's tuned settings, with the cloning warm start),
'paper' (``paper_hyperparameters``: from scratch, the curricula as §4.2 writes them, and PPO as
Unity ML-Agents runs it by default) and 'scratch' (``scratch_hyperparameters``: the paper's
with what the search of TS from scratch found). ``--hp`` overrides apply on top of any.

Seeds: training trials use seeds ≥ 10⁹ (``TRAINING_SEED_BASE``); the periodic evaluation uses
``EVAL_SEEDS`` (from 500 000) and the card's final evaluation seeds 1000–1059, so no evaluation
trial was seen in training.
"""

from __future__ import annotations

import json
import pickle
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, cast, get_type_hints

import gymnasium
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from herding.config import TaskConfig, preset
from herding.envs.batched import BatchedHerding, DecisionModel
from herding.errors import InputError
from herding.files import atomic_write, atomic_write_json
from herding.world import WorldState
from policies.hybrid import METHODS, HybridController, card_path, file_sha256, make_decision_model
from policies.vec import HerdingVecEnv

__all__ = [
    "CURRICULA",
    "EVAL_SEEDS_START",
    "FINAL_EVAL_SEEDS",
    "FIRST_STAGES",
    "PAPER_CURRICULA",
    "RECIPES",
    "SELECTION_WINDOW_STEPS",
    "Hyperparameters",
    "LinearDecay",
    "checkpoint_step",
    "curricula",
    "curriculum_config",
    "default_hyperparameters",
    "newest_checkpoint_card",
    "paper_hyperparameters",
    "recipe_hyperparameters",
    "scratch_hyperparameters",
    "train",
    "training_config",
]

EVAL_SEEDS_START = 500_000
"""First seed of the periodic held-out evaluation."""
FINAL_EVAL_SEEDS = list(range(1000, 1060))
"""The card's final evaluation: the paper's 60 trials, on seeds training never uses."""


@dataclass(frozen=True)
class Hyperparameters:
    """Everything that shapes a PPO run, in one place (override with --hp NAME=VALUE)."""

    worlds: int = 128
    """Parallel worlds; the VecEnv has 2 × worlds rows (both herders share the network)."""
    n_steps: int = 64
    """Decisions per row per rollout (rollout size = n_steps × 2 × worlds)."""
    batch_size: int = 4096
    """PPO minibatch size: large, so that each gradient step does real work."""
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.99
    """Discount per decision (0.3 s for TS, 0.1 s for AD)."""
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    """Clip of each gradient step's norm; 0: no clip (ML-Agents' PPO clips none)."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy of AD and E2E, in action units
    (TS's choice is Discrete: unused). SB3's 0 is a std of 1 action unit; the paper recipe's
    −ln 3 is the std ML-Agents starts from, whose σ = 1 applies before it maps its actions to
    the environment's by clamp(a, −3, 3) / 3."""
    hidden: int = 128
    """Units per hidden layer (the paper: 2 × 128)."""
    layers: int = 2
    torch_threads: int = 2
    """torch intra-op threads (this machine has 2 cores)."""
    eval_every: float = 0.1
    """Held-out evaluation every this fraction of the run."""
    eval_trials: int = 20
    checkpoint_every: float = 0.1
    """A checkpoint every this fraction of the run."""
    clone_worlds: int = 96
    """Demonstration trials cloned before PPO starts (0: train from scratch, as the paper
    does; see ``policies.pretrain``)."""
    clone_epochs: int = 20
    schedule: str = "constant"
    """'constant': learning rate, clip range and entropy coefficient stay as set. 'linear':
    each decays linearly over the run's ``steps`` to ML-Agents' floors (``ML_AGENTS_FLOORS``:
    1e-10, 0.1 and 1e-5), as ML-Agents' PPO does by default (``LinearDecay``)."""
    normalize_reward: int = 1
    """1: PPO learns from rewards divided by a running estimate of the return's spread
    (``VecNormalize``); 0: from the raw rewards, as ML-Agents does."""
    value_clip: int = 0
    """1: the value update is clipped to ± the clip range around the old values (SB3's
    ``clip_range_vf``, on the clip range's schedule), as ML-Agents' trust-region value loss
    does; 0: no value clip (SB3's default)."""
    curriculum: str = "default"
    """Which curricula: 'default' (``CURRICULA``), 'paper' (``PAPER_CURRICULA``, §4.2 as
    written) or 'first' (``FIRST_STAGES``: the paper's first stage throughout, which the run's
    evaluations then play too; for searching at a reduced budget)."""
    success_bootstrap: int = 0
    """0: a success ends the episode as a terminal state (the paper, as far as it says). 1:
    the learner bootstraps the value of the state reached at a success, as at a time-out (the
    trial still ends). A variant, not the paper's: with the paper's reward (+0.01 a frame per
    target inside) and γ = 0.99, ending at success forfeits that stream, worth more than the
    10 s hold (``benchmarks/results/scratch_audit.md``)."""
    obs_scale: str = "stage"
    """Observations are positions ÷ the field's half-size and velocities ÷ their limits.
    'stage': the field of the running curriculum stage (so in AD's curriculum the same place
    is a different input in each stage); 'task': the paper task's field in every stage, so an
    input keeps its meaning, as raw positions would ([inferred]: the paper does not say how
    its inputs were scaled). Evaluation and play scale by the task played, i.e. as 'task'."""
    train_trial_s: float = 0.0
    """Training trials time out after this many seconds (truncated, so the learner bootstraps,
    as at the task's own time-out); 0: the task's trial length (90 s). Evaluation always plays
    the task's full trial. A variant, not the paper's: from scratch, targets reach the walls
    within about 12 s, where the DPMP cannot fetch them, and the first seconds, where fetching
    pays, are a small share of a 90 s trial (``benchmarks/results/scratch_audit.md``)."""
    train_period: int = 0
    """TS only: frames between two decisions in training; 0: TS's own 15 (the paper). The
    agent is evaluated and played at 15 whatever the training period. A variant, not the
    paper's: a uniformly random choice every 15 frames scatters the targets, and a choice
    must be kept for seconds to bring one in (``benchmarks/results/scratch_audit.md``)."""
    train_hold: int = 0
    """AD and e2e only: in training each action is held for this many of the method's
    decision periods (re-applied every 5 frames, so a held displacement continues as the same
    motion), one learner step then spans them and earns their summed reward; 0 or 1: one
    period (the paper). Evaluation and play decide every period whatever the hold. A
    variant, not the paper's, AD's counterpart of ``train_period``; measured from scratch: AD
    learns some of its first stage held, none of it as it plays (docs/claims.md)."""
    radial_std_scale: float = 1.0
    """AD only: the radial action's initial std as a multiple of ``exp(log_std_init)`` (the
    angular one's); 1: the same for both (ML-Agents, the paper). Both stay learnable. A
    variant, not the paper's: from scratch, radial noise random-walks the herders through the
    targets while angular noise costs little
    (``benchmarks/results/ad_first_stage_landscape.txt``)."""
    sde_sample_freq: int = 0
    """AD and e2e only: 0: the policy explores by Gaussian noise drawn afresh at every
    decision (ML-Agents, the paper); k ≥ 1: by SB3's generalised state-dependent exploration
    (gSDE: the noise a linear function of the policy's last hidden layer, its weights drawn
    afresh every k decisions and at each rollout's start), so that exploring moves the herder
    smoothly. ``log_std_init`` is then the log std of those weights (−1.5: an action std of
    about 0.4 at the start). A resume cannot change it. A variant, not the paper's; two runs
    from scratch (one seed each, 1–2 M steps) were no better (docs/claims.md)."""

    def __post_init__(self) -> None:
        may_be_zero = {"ent_coef", "clone_worlds", "clone_epochs", "max_grad_norm",
                       "normalize_reward", "value_clip", "success_bootstrap", "train_trial_s",
                       "train_period", "train_hold", "sde_sample_freq"}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in CHOICES:
                if v not in CHOICES[f.name]:
                    raise InputError(f"hyperparameter {f.name}={v!r}: choose one of "
                                     f"{', '.join(CHOICES[f.name])}")
                continue
            if f.name == "log_std_init":  # a logarithm: any finite value
                if not np.isfinite(v):
                    raise InputError(f"hyperparameter {f.name}={v!r} must be finite")
                continue
            if not np.isfinite(v) or v < 0 or (v == 0 and f.name not in may_be_zero):
                raise InputError(f"hyperparameter {f.name}={v!r} must be positive and finite")
        for name in ("normalize_reward", "value_clip", "success_bootstrap"):
            if getattr(self, name) not in (0, 1):
                raise InputError(f"hyperparameter {name}={getattr(self, name)!r}: 0 or 1")


CHOICES: dict[str, tuple[str, ...]] = {
    "schedule": ("constant", "linear"),
    "curriculum": ("default", "paper", "first"),
    "obs_scale": ("stage", "task"),
}
"""The allowed values of the hyperparameters that are names."""

ML_AGENTS_FLOORS: dict[str, float] = {"learning_rate": 1e-10, "clip_range": 0.1,
                                      "ent_coef": 1e-5}
"""Where ML-Agents' linear schedules end at max_steps (its PPO optimiser's DecayedValue
minimums for the learning rate, epsilon and beta)."""


@dataclass(frozen=True)
class LinearDecay:
    """ML-Agents' linear schedule as an SB3 schedule: ``start`` at the run's first step,
    ``floor`` at its last, linear in between (``progress_remaining`` runs 1 → 0 over the run's
    ``steps``, across resumes)."""

    start: float
    floor: float

    def __call__(self, progress_remaining: float) -> float:
        """The value at ``progress_remaining`` (1 at the start of the run, 0 at its end)."""
        p = min(max(float(progress_remaining), 0.0), 1.0)
        return (self.start - self.floor) * p + self.floor


def default_hyperparameters(method: str) -> Hyperparameters:
    """The chosen defaults per method."""
    if method == "ad":  # a decision every 0.1 s: γ = 0.98 looks ≈ 5 s ahead
        # The learning rate and clip decay linearly (1e-3 → 0, 0.2 → 0.1): 2 of 2 fresh seeds
        # reach 95 % of the 60 test trials at 25 M (95.0, 96.7 %), the constant rate 30–45 %
        # (docs/claims.md, "A reliable default recipe").
        return Hyperparameters(gamma=0.98, learning_rate=1e-3, n_epochs=10, ent_coef=0.0,
                               schedule="linear")
    if method == "ts":  # a decision every 0.3 s: γ = 0.95 looks ≈ 6 s ahead
        return Hyperparameters(gamma=0.95, learning_rate=1e-3, n_epochs=10, ent_coef=0.01)
    if method == "e2e":  # AD's settings; no heuristic to imitate: from scratch, as the paper
        return Hyperparameters(gamma=0.98, learning_rate=1e-3, n_epochs=10, ent_coef=0.0,
                               clone_worlds=0)
    raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


def paper_hyperparameters(method: str) -> Hyperparameters:
    """The paper's training as it states it (§4.2; issue 23): from scratch, the curricula of
    §4.2 as written (``PAPER_CURRICULA``), and PPO as Unity ML-Agents runs it by default:
    2 × 128 hidden units, an initial action std of 1/3 (``log_std_init``), a buffer of 10,240
    decisions (80 worlds × 2 rows × a time horizon of 64), minibatches of 1024, 3 epochs,
    learning rate 3e-4, β = 5e-3 and ε = 0.2, each decaying linearly over the run, λ = 0.95,
    γ = 0.99, the value update clipped by ε, no gradient-norm clip, raw rewards and no
    observation normalisation. The observations keep one scale through AD's growing field
    (``obs_scale='task'``, [inferred]). Left as SB3 has them: tanh hidden units (ML-Agents:
    Swish), orthogonal initialisation, advantages normalised per minibatch, and SB3's form of
    the value clip (``benchmarks/results/scratch_audit.md`` lists every difference)."""
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    return Hyperparameters(
        worlds=80, n_steps=64, batch_size=1024, n_epochs=3, learning_rate=3e-4, gamma=0.99,
        gae_lambda=0.95, clip_range=0.2, ent_coef=5e-3, vf_coef=0.5, max_grad_norm=0.0,
        log_std_init=-float(np.log(3.0)), hidden=128, layers=2, clone_worlds=0,
        schedule="linear", normalize_reward=0,
        value_clip=1, curriculum="paper", obs_scale="task")


SEARCHED_TS: dict[str, Any] = {
    "learning_rate": 0.0006466422717414558, "gamma": 0.9679429898053798,
    "ent_coef": 0.004234871839273794, "n_epochs": 7, "gae_lambda": 0.8804944118743919,
    "normalize_reward": 0, "train_trial_s": 20.0, "train_period": 75}
"""What the search of TS from scratch found (``herding tune ts``, candidate 0 of
``benchmarks/results/tune_ts.txt``: 3 runs × 1 M steps, mean held-out success 35.8 %), the
values as drawn."""


def scratch_hyperparameters(method: str) -> Hyperparameters:
    """From scratch as the project trains it where the paper's recipe does not learn: the
    paper recipe (``paper_hyperparameters``) with, for TS, what the search found
    (``SEARCHED_TS``: among them a choice every 75 frames in training and training trials cut
    at 20 s, both training-only variants the paper does not describe; play stays at 15 frames
    and the task's 90 s). AD and e2e have not been searched: theirs is the paper recipe."""
    hp = paper_hyperparameters(method)
    return replace(hp, **SEARCHED_TS) if method == "ts" else hp


RECIPES: dict[str, Callable[[str], Hyperparameters]] = {
    "default": default_hyperparameters, "paper": paper_hyperparameters,
    "scratch": scratch_hyperparameters}
"""Named starting points for a run's hyperparameters (``herding train --recipe NAME``);
``--hp`` overrides apply on top."""


def recipe_hyperparameters(recipe: str, method: str) -> Hyperparameters:
    """The hyperparameters of ``recipe`` ('default', 'paper' or 'scratch') for ``method``."""
    try:
        make = RECIPES[recipe]
    except KeyError:
        raise InputError(f"unknown recipe {recipe!r}; choose one of "
                         f"{', '.join(RECIPES)}") from None
    return make(method)


# The paper's curricula (MODEL.md §4) as (fraction of the run, task fields) stages. TS: 10 M
# steps, the spawn area grows stepwise over the first 3 M. AD: 25 M steps; from 2 M to 10 M the
# spawn area and field grow; 2 targets, +1 at 10 M and 15 M; d_c and the random motion take
# 0.20/0.25, 0.16/0.5, 0.12/1 at 5, 7.5 and 10 M ([inferred] reading: the first value holds from
# the start).
def _ad_stages() -> list[tuple[float, dict[str, Any]]]:
    stages: list[tuple[float, dict[str, Any]]] = []
    for k in range(6):  # 0, then 2, 4, 6, 8, 10 M of 25 M
        grow = k / 5
        at = 0.0 if k == 0 else (2 + 2 * (k - 1)) / 25
        if k == 5:
            at = 10 / 25
        stages.append((at, {
            "field_width": round(1.2 + 0.6 * grow, 4), "field_height": round(0.8 + 0.2 * grow, 4),
            "spawn_half_x": round(0.3 + 0.15 * grow, 4),
            "spawn_half_y": round(0.15 + 0.15 * grow, 4),
        }))
    # Fold in the target count and the repulsion / noise schedule.
    extra = [(0.0, {"n_targets": 2, "repulsion_distance": 0.20, "random_scale": 0.25}),
             (7.5 / 25, {"repulsion_distance": 0.16, "random_scale": 0.5}),
             (10 / 25, {"n_targets": 3, "repulsion_distance": 0.12, "random_scale": 1.0}),
             # [inferred] the last stage is the task the agent is evaluated on, spawn included.
             (15 / 25, {"n_targets": 4, "spawn_half_x": 0.6, "spawn_half_y": 0.3})]
    times = sorted({t for t, _ in stages} | {t for t, _ in extra})
    merged = []
    for t in times:
        fields_at: dict[str, Any] = {}
        for start, change in sorted(stages + extra, key=lambda s: s[0]):
            if start <= t:
                fields_at.update(change)
        merged.append((round(t, 6), fields_at))
    return merged


CURRICULA: dict[str, list[tuple[float, dict[str, Any]]]] = {
    "ts": [
        (0.0, {"spawn_half_x": 0.3, "spawn_half_y": 0.15}),
        (0.1, {"spawn_half_x": 0.4, "spawn_half_y": 0.2}),
        (0.2, {"spawn_half_x": 0.5, "spawn_half_y": 0.25}),
        (0.3, {"spawn_half_x": 0.6, "spawn_half_y": 0.3}),
    ],
    "ad": _ad_stages(),
}
# E2E reads every target, so its target count cannot grow: it follows TS's curriculum (the
# spawn area grows over the first 30 % of the run, 4 targets throughout). [inferred]
CURRICULA["e2e"] = CURRICULA["ts"]


def _paper_ad_stages() -> list[tuple[float, dict[str, Any]]]:
    """AD's curriculum as §4.2 writes it, in fractions of its 25 M steps: the spawn area
    (±0.3 × ±0.15 → ±0.45 × ±0.3 m) and the field (1.2 × 0.8 → 1.8 × 1.0 m) grow linearly
    from 2 M to 10 M, in steps of 1 M ([inferred] granularity); 2 targets, a third at 10 M and
    a fourth at 15 M; d_c 0.20 → 0.16 → 0.12 m and the random motion × 0.25 → 0.5 → 1 at
    5, 7.5 and 10 M (the first values from the start, as in ``CURRICULA``: nothing is given
    for before 5 M). Unlike ``CURRICULA['ad']`` the spawn area stays ±0.45 × ±0.3 m to the
    end: the paper gives no step to the test task's ±0.6 × ±0.3 m."""
    changes: dict[float, dict[str, Any]] = {0.0: {
        "field_width": 1.2, "field_height": 0.8, "spawn_half_x": 0.3, "spawn_half_y": 0.15,
        "n_targets": 2, "repulsion_distance": 0.20, "random_scale": 0.25}}
    for million in range(3, 11):  # 3 … 10 M: the growth that starts at 2 M
        grow = (million - 2) / 8
        changes.setdefault(million / 25, {}).update({
            "field_width": round(1.2 + 0.6 * grow, 4), "field_height": round(0.8 + 0.2 * grow, 4),
            "spawn_half_x": round(0.3 + 0.15 * grow, 4),
            "spawn_half_y": round(0.15 + 0.15 * grow, 4)})
    changes.setdefault(7.5 / 25, {}).update({"repulsion_distance": 0.16, "random_scale": 0.5})
    changes[10 / 25].update({"n_targets": 3, "repulsion_distance": 0.12, "random_scale": 1.0})
    changes.setdefault(15 / 25, {}).update({"n_targets": 4})
    stages: list[tuple[float, dict[str, Any]]] = []
    fields_at: dict[str, Any] = {}
    for at in sorted(changes):  # each stage holds every field, as CURRICULA's do
        fields_at = {**fields_at, **changes[at]}
        stages.append((round(at, 6), dict(fields_at)))
    return stages


PAPER_CURRICULA: dict[str, list[tuple[float, dict[str, Any]]]] = {
    # TS (§4.2): the spawn area grows linearly, stepwise, over the first 3 M of 10 M steps,
    # from ±0.3 × ±0.15 to ±0.6 × ±0.3 m: CURRICULA's stages already are that.
    "ts": CURRICULA["ts"],
    "ad": _paper_ad_stages(),
    "e2e": CURRICULA["e2e"],
}
"""The curricula as the paper writes them (``--hp curriculum=paper``, the paper recipe)."""

FIRST_STAGES: dict[str, list[tuple[float, dict[str, Any]]]] = {
    method: stages[:1] for method, stages in PAPER_CURRICULA.items()}
"""Each method's first paper stage for the whole run (``--hp curriculum=first``): a reduced
budget that trains, and scores, the first thing a run from scratch must learn (AD: 2 targets
in a 1.2 × 0.8 m field); ``train`` then evaluates on that stage too."""

_CURRICULA_BY_NAME = {"default": CURRICULA, "paper": PAPER_CURRICULA, "first": FIRST_STAGES}


def curricula(name: str = "default") -> dict[str, list[tuple[float, dict[str, Any]]]]:
    """The curricula named ``name`` ('default': ``CURRICULA``, 'paper': ``PAPER_CURRICULA``,
    'first': ``FIRST_STAGES``)."""
    try:
        return _CURRICULA_BY_NAME[name]
    except KeyError:
        raise InputError(f"unknown curriculum {name!r}; choose one of "
                         f"{', '.join(_CURRICULA_BY_NAME)}") from None


def curriculum_config(method: str, fraction: float, base: TaskConfig | None = None,
                      curriculum: str = "default") -> TaskConfig:
    """The task at ``fraction`` (0–1) of a run of ``method``: the last stage started by then
    (of the curricula named ``curriculum``)."""
    base = base or preset("paper")
    changes: dict[str, Any] = {}
    for start, stage in curricula(curriculum)[method]:
        if start <= fraction + 1e-12:
            changes = stage
    return base.replace(**changes)


def training_config(method: str, fraction: float, hp: Hyperparameters) -> TaskConfig:
    """The task a training row of ``method`` plays at ``fraction`` (0–1) of the run: the
    stage of ``hp.curriculum``, its trials cut to ``hp.train_trial_s`` seconds if set."""
    config = curriculum_config(method, fraction, curriculum=hp.curriculum)
    return config.replace(trial_length_s=hp.train_trial_s) if hp.train_trial_s else config


def stage_index(method: str, fraction: float, curriculum: str = "default") -> int:
    """Which stage of the curricula ``curriculum``'s [method] is running at ``fraction``."""
    return max(i for i, (start, _) in enumerate(curricula(curriculum)[method])
               if start <= fraction + 1e-12)


def _versions() -> dict[str, str]:
    return {"python": platform.python_version(), "numpy": np.__version__,
            "torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__}


def evaluate_policy_success(policy: Any, method: str, seeds: list[int],
                            config: TaskConfig | None = None) -> dict[str, Any]:
    """Success of a pair of ``method`` herders sharing ``policy`` on ``seeds`` (paper task),
    their median completion time (s), %OSC and mean return per herder (the paper's reward
    summed over each trial, undiscounted: a graded score where none succeeds)."""
    from herding.measures import osc_fraction, trial_return
    from herding.rollout import run

    cfg = config or preset("paper")
    pair = [HybridController(policy, method, method), HybridController(policy, method, method)]
    ro = run(cfg, seeds, pair)
    ok = ro.success
    times = ro.final.success_frame[ok] * cfg.dt
    assert ro.herder_pos is not None and ro.target_pos is not None
    osc = osc_fraction(ro.herder_pos, ro.target_pos, ro.length, cfg)
    return {
        "trials": len(seeds), "success_rate": float(ok.mean()),
        "median_time_s": float(np.median(times)) if ok.any() else None,
        "osc_fraction": float(np.nanmean(osc)) if np.isfinite(osc).any() else None,
        "mean_return": float(np.mean(trial_return(ro.target_pos, ro.length, cfg))),
    }


class Curriculum(BaseCallback):
    """Switches the task at the stage boundaries of ``hp.curriculum`` (``curricula``;
    fractions of ``total``) to ``training_config``'s. The env must be built with the stage of
    the step training starts from (0, or a resumed step)."""

    def __init__(self, method: str, total: int, log: Callable[[str], None],
                 hp: Hyperparameters) -> None:
        super().__init__()
        self.method, self.total, self.log, self.stage = method, total, log, -1
        self.hp, self.curriculum = hp, hp.curriculum

    def _apply(self) -> None:
        fraction = self.num_timesteps / self.total
        i = stage_index(self.method, fraction, self.curriculum)
        if i != self.stage:
            if self.stage >= 0:  # the first stage is the task the env was built with
                cfg = training_config(self.method, fraction, self.hp)
                # The VecNormalize and LengthMonitor wrappers pass it on to HerdingVecEnv.
                cast(Any, self.training_env).set_config(cfg)
            self.stage = i
            self.log(f"curriculum stage {i} at step {self.num_timesteps:,}: "
                     f"{curricula(self.curriculum)[self.method][i][1]}")
            self.logger.record("curriculum/stage", i)

    def _on_training_start(self) -> None:
        self._apply()

    def _on_step(self) -> bool:
        self._apply()
        return True


class Evaluate(BaseCallback):
    """Held-out evaluation every ``hp.eval_every`` of the run; results appended to ``history``."""

    def __init__(self, method: str, total: int, hp: Hyperparameters,
                 eval_config: TaskConfig | None, log: Callable[[str], None],
                 history: list[dict[str, Any]], t0: float, cpu0: float) -> None:
        super().__init__()
        self.method, self.total, self.hp, self.eval_config = method, total, hp, eval_config
        self.log, self.history, self.t0, self.cpu0, self.next_at = log, history, t0, cpu0, 0.0

    def _on_training_start(self) -> None:
        done = self.num_timesteps / self.total  # > 0 when resuming: the next due evaluation
        every = self.hp.eval_every
        self.next_at = 0.0 if done == 0 else (np.floor(done / every) + 1) * every

    def _on_step(self) -> bool:
        if self.num_timesteps / self.total + 1e-12 >= self.next_at:
            self.next_at += self.hp.eval_every
            seeds = list(range(EVAL_SEEDS_START, EVAL_SEEDS_START + self.hp.eval_trials))
            r = evaluate_policy_success(self.model.policy, self.method, seeds, self.eval_config)
            r.update(steps=int(self.num_timesteps),
                     wall_s=round(time.perf_counter() - self.t0, 1),
                     cpu_s=round(time.process_time() - self.cpu0, 1))
            self.history.append(r)
            self.logger.record("eval/success_rate", r["success_rate"])
            self.log(f"eval at step {self.num_timesteps:,}: success "
                     f"{100 * r['success_rate']:.0f}% ({self.hp.eval_trials} held-out trials), "
                     f"wall {r['wall_s']} s")
        return True


class EntropySchedule(BaseCallback):
    """Sets PPO's entropy coefficient before each update to ``schedule`` at the run's progress
    (SB3 has no schedule for it): ML-Agents' linear decay of β over ``total`` steps."""

    def __init__(self, schedule: LinearDecay, total: int) -> None:
        super().__init__()
        self.schedule, self.total = schedule, total

    def _set(self) -> None:
        model = cast(PPO, self.model)  # the run's PPO
        model.ent_coef = self.schedule(1.0 - self.num_timesteps / self.total)
        self.logger.record("train/ent_coef", model.ent_coef)

    def _on_training_start(self) -> None:
        self._set()

    def _on_rollout_end(self) -> None:
        self._set()

    def _on_step(self) -> bool:
        return True


class HeldAction:
    """A decision model whose every action is held for ``hold`` of ``inner``'s decision
    periods (``Hyperparameters.train_hold``): ``inner`` decides again with the same action at
    the start of each of its periods, so one step of the learner spans ``hold`` periods. Its
    frame count is shared by every world: for ``BatchedHerding``, where all worlds decide
    together (a world that ends mid-hold restarts at the next decision)."""

    def __init__(self, inner: DecisionModel, hold: int) -> None:
        self.inner, self.hold = inner, hold
        self.frames_per_decision = inner.frames_per_decision * hold
        self.observation_space, self.action_space = inner.observation_space, inner.action_space
        self._action: Any = None
        self._mask: np.ndarray | None = None
        self._frame = 0

    def reset(self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray) -> None:
        """As ``inner``."""
        self.inner.reset(state, config, herder, mask)

    def observe(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """As ``inner``."""
        return self.inner.observe(state, config, herder)

    def decide(self, state: WorldState, config: TaskConfig, herder: int, action: Any,
               mask: np.ndarray | None = None) -> None:
        """As ``inner``; the action and mask are kept for the held periods."""
        self._action, self._mask, self._frame = action, mask, 0
        self.inner.decide(state, config, herder, action, mask)

    def command(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """``inner``'s command (m/s, world frame), its decision renewed with the held action
        at the start of each of its periods after the first (one call a frame)."""
        if self._frame and self._frame % self.inner.frames_per_decision == 0:
            self.inner.decide(state, config, herder, self._action, self._mask)
        self._frame += 1
        return self.inner.command(state, config, herder)


class TaskScaled:
    """A decision model whose observations are scaled by the field of ``scale`` (the paper's
    task) instead of the field being played, which a curriculum stage may have shrunk
    (``Hyperparameters.obs_scale='task'``); everything else is ``inner``'s."""

    def __init__(self, inner: DecisionModel, scale: TaskConfig) -> None:
        self.inner, self.scale = inner, scale
        self.frames_per_decision = inner.frames_per_decision
        self.observation_space, self.action_space = inner.observation_space, inner.action_space
        self._last: tuple[TaskConfig, TaskConfig] | None = None

    def _scaled(self, config: TaskConfig) -> TaskConfig:
        """``config`` with the scale task's field (a field only larger: it stays valid);
        the last one is kept, as every step asks for the same."""
        if self._last is None or self._last[0] is not config:
            self._last = (config, config.replace(field_width=self.scale.field_width,
                                                 field_height=self.scale.field_height))
        return self._last[1]

    def reset(self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray) -> None:
        """As ``inner``."""
        self.inner.reset(state, config, herder, mask)

    def observe(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """``inner``'s observation with positions ÷ the scale task's half field (m/m)."""
        if config.field_width == self.scale.field_width and (
                config.field_height == self.scale.field_height):
            return self.inner.observe(state, config, herder)
        return self.inner.observe(state, self._scaled(config), herder)

    def decide(self, state: WorldState, config: TaskConfig, herder: int, action: Any,
               mask: np.ndarray | None = None) -> None:
        """As ``inner``."""
        self.inner.decide(state, config, herder, action, mask)

    def command(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """As ``inner`` (m/s, world frame)."""
        return self.inner.command(state, config, herder)


def training_decision_model(method: str, config: TaskConfig, hp: Hyperparameters) -> Any:
    """The decision model a training row of ``method`` plays ``config`` with: the method's own
    (``policies.hybrid``), scaled by the paper task's field where ``hp.obs_scale == 'task'``,
    deciding every ``hp.train_period`` frames where that is set (TS only), each action held
    for ``hp.train_hold`` periods where that is set (AD and e2e)."""
    model: DecisionModel = make_decision_model(method, config)
    if hp.train_period:
        if method != "ts":
            raise InputError(f"train_period={hp.train_period}: only TS's decision period can "
                             f"change (an action of {method!r} is a motion over its period; "
                             f"hold it with train_hold)")
        model.frames_per_decision = hp.train_period
    if hp.train_hold > 1:
        if method == "ts":
            raise InputError(f"train_hold={hp.train_hold}: TS holds its choice by "
                             f"train_period (frames between decisions)")
        model = HeldAction(model, hp.train_hold)
    if hp.obs_scale == "task":
        return TaskScaled(model, preset("paper"))
    return model


def _exploration(method: str, hp: Hyperparameters) -> dict[str, Any]:
    """PPO's exploration keywords: gSDE where ``hp.sde_sample_freq`` is set (AD and e2e)."""
    if not hp.sde_sample_freq:
        return {}
    if method == "ts":
        raise InputError("sde_sample_freq: TS chooses a target (a discrete action); gSDE "
                         "explores continuous actions only")
    return {"use_sde": True, "sde_sample_freq": hp.sde_sample_freq}


def _schedules(hp: Hyperparameters) -> dict[str, Any]:
    """PPO's learning rate, clip range and value clip (None: off) as the hyperparameters set
    them: constants, or ML-Agents' linear decays (``hp.schedule == 'linear'``)."""
    if hp.schedule == "linear":
        lr: Any = LinearDecay(hp.learning_rate, ML_AGENTS_FLOORS["learning_rate"])
        clip: Any = LinearDecay(hp.clip_range, ML_AGENTS_FLOORS["clip_range"])
    else:
        lr, clip = hp.learning_rate, hp.clip_range
    return {"learning_rate": lr, "clip_range": clip,
            "clip_range_vf": clip if hp.value_clip else None}


def _save_atomically(save: Callable[[str], None], path: Path) -> None:
    """``save(name)`` through ``herding.files.atomic_write``: a run killed while writing leaves
    a hidden temporary file, never a truncated ``path``."""
    atomic_write(path, lambda tmp: save(str(tmp)))


class Checkpoints(BaseCallback):
    """Every ``every`` calls (× the VecEnv's rows in steps): the reward statistics
    ``METHOD_vecnormalize_N_steps.pkl``, the model ``METHOD_N_steps.zip`` (N: steps so far),
    then its card ``METHOD_N_steps.card.json`` (``write_card(zip)``), each written atomically, so
    that every checkpoint zip on disk is complete and has its statistics beside it, and a
    checkpoint with a card loads as a model (``herding eval --pair ZIP ZIP``, ``herding ship``)."""

    def __init__(self, every: int, folder: Path, method: str,
                 write_card: Callable[[Path], Any]) -> None:
        super().__init__()
        self.every, self.folder, self.method = every, folder, method
        self.write_card = write_card

    def _init_callback(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            n, stats = self.num_timesteps, self.model.get_vec_normalize_env()
            if stats is not None:
                _save_atomically(stats.save,
                                 self.folder / f"{self.method}_vecnormalize_{n}_steps.pkl")
            path = self.folder / f"{self.method}_{n}_steps.zip"
            _save_atomically(self.model.save, path)
            self.write_card(path)
        return True


SELECTION_WINDOW_STEPS = 250_000
"""The paper's selection window (§4.2): runs are ranked by their mean episode length over
their last 0.25 M steps (decisions summed over rows)."""


class LengthMonitor(VecMonitor):
    """SB3's VecMonitor, also keeping the episodes that ended in the last
    ``SELECTION_WINDOW_STEPS`` steps, as (step at its end, length in decisions), for the card.
    ``steps``: the run's step count at the start (a resumed run's); ``earlier``: the episodes
    its earlier part recorded (``episode_window``'s "episodes")."""

    def __init__(self, venv: Any, steps: int = 0,
                 earlier: list[list[int]] | None = None) -> None:
        super().__init__(venv)
        self.steps = steps
        self.episodes: list[tuple[int, int]] = [(int(e), int(n)) for e, n in earlier or []]

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = super().step_wait()
        self.steps += self.num_envs
        for info in infos:
            if "episode" in info:
                self.episodes.append((self.steps, int(info["episode"]["l"])))
        if len(self.episodes) > 4096 and self.episodes[0][0] <= self.steps - 2 * \
                SELECTION_WINDOW_STEPS:  # keep the list short: drop what left the window
            self.episodes = self.window()
        return obs, rewards, dones, infos

    def window(self) -> list[tuple[int, int]]:
        """The episodes that ended in the last ``SELECTION_WINDOW_STEPS`` steps."""
        return [(e, n) for e, n in self.episodes if e > self.steps - SELECTION_WINDOW_STEPS]


def episode_window(monitor: LengthMonitor) -> dict[str, Any]:
    """The card's record of the selection window: its size (steps), the mean episode length
    over it (decisions; None before any episode ended) and its episodes [[end step, length]]."""
    kept = monitor.window()
    return {"steps": SELECTION_WINDOW_STEPS,
            "mean_length": float(np.mean([n for _, n in kept])) if kept else None,
            "episodes": [[e, n] for e, n in kept]}


def train(
    method: str,
    steps: int,
    seed: int,
    out: Path,
    hp: Hyperparameters | None = None,
    resume: bool = False,
    progress_bar: bool = True,
    final_eval_seeds: list[int] | None = None,
    log: Callable[[str], None] | None = None,
    eval_config: TaskConfig | None = None,
    recipe: str = "default",
) -> dict[str, Any]:
    """Train ``method`` ('ts', 'ad' or 'e2e') for ``steps`` decisions (summed over rows);
    returns the card. ``resume`` continues from the newest checkpoint in ``out/checkpoints``.
    ``eval_config``: the task of the evaluations (default the paper's; with the 'first'
    curriculum its first stage), on the card as ``evaluation_task`` where it is not the
    paper's. ``recipe``: the name
    of the recipe ``hp`` came from (``RECIPES``), for the card; a resume must name the recipe
    the run was started with.

    Every model written gets a card beside it (``card_path``): the final ``METHOD.zip`` and each
    checkpoint, with the run's record up to it (``run_card``); a resumed run's cards span its
    earlier parts (``merge_resumed_card``)."""
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if method == "e2e" and (hp or default_hyperparameters(method)).clone_worlds:
        raise InputError("e2e has no heuristic to imitate: it trains from scratch "
                         "(clone_worlds=0)")
    if steps < 1:
        raise InputError(f"steps={steps}: must be >= 1")
    hp = hp or default_hyperparameters(method)
    if hp.train_hold > 1 and hp.clone_worlds:
        raise InputError("train_hold with the cloning warm start: the demonstrator's actions "
                         "are meant for one period each and fail when held "
                         "(benchmarks/results/ad_first_stage_landscape.txt); set "
                         "clone_worlds=0")
    _exploration(method, hp)  # an exploration TS cannot have: refused before anything is written
    if hp.radial_std_scale != 1.0 and (method != "ad" or hp.sde_sample_freq):
        raise InputError("radial_std_scale: only AD's Gaussian policy has a radial action "
                         "(not with gSDE)")
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    if eval_config is None and hp.curriculum == "first":
        eval_config = curriculum_config(method, 0.0, curriculum="first")
        log("curriculum 'first': the evaluations play the first stage, not the paper's task")
    out = Path(out)
    ckpt_dir = out / "checkpoints"
    latest, done_before = None, 0
    if resume:
        found = _latest_checkpoint(ckpt_dir, method, log)
        if found is None:
            raise FileNotFoundError(f"--resume: no checkpoint of {method!r} in {ckpt_dir} "
                                    "that can be read")
        latest, done_before = found
    before = _earlier_card(out, method, latest) if latest is not None else None
    if before is not None and before.get("recipe", "default") != recipe:
        raise InputError(f"--resume: the run in {out} was started with recipe "
                         f"{before.get('recipe', 'default')!r}, not {recipe!r}")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(hp.torch_threads)
    torch.manual_seed(seed)
    log(f"training {method} for {steps:,} steps, seed {seed}, {2 * hp.worlds} rows; "
        f"recipe {recipe}; hyperparameters: {asdict(hp)}")
    stages = curricula(hp.curriculum)[method]
    log(f"curriculum {hp.curriculum} (fraction of the run: task fields): "
        + "; ".join(f"{start:.3f}: {stage}" for start, stage in stages))

    core = BatchedHerding(training_config(method, done_before / steps, hp),
                          lambda cfg: training_decision_model(method, cfg, hp), hp.worlds, seed)
    # Returns of −25 would swamp the shared gradient-norm clip: PPO learns from rewards
    # scaled by a running estimate of the return's spread (training only; play is unchanged).
    # With normalize_reward=0 the wrapper passes the rewards through (it still keeps the
    # statistics, so checkpoints and resumes are the same either way).
    earlier = (before or {}).get("episode_window", {}).get("episodes")
    env = VecNormalize(LengthMonitor(HerdingVecEnv(core, bool(hp.success_bootstrap)),
                                     done_before, earlier),
                       norm_obs=False,
                       norm_reward=bool(hp.normalize_reward), gamma=hp.gamma)
    schedules = _schedules(hp)
    grad_clip = hp.max_grad_norm or float("inf")  # 0: no clip (a clip at ∞ changes nothing)
    if latest is not None:
        # The optimisation settings may change on resume (e.g. a lower learning rate to fine-tune).
        # Its TensorBoard log goes to this run's folder (the zip names the folder it came from).
        tuned = {"n_epochs": hp.n_epochs, "batch_size": hp.batch_size, "ent_coef": hp.ent_coef,
                 "max_grad_norm": grad_clip, "tensorboard_log": str(out / "tb"), **schedules}
        model = PPO.load(latest, env=env, device="cpu", custom_objects=tuned)
        if (model.use_sde, model.sde_sample_freq if model.use_sde else 0) != (
                bool(hp.sde_sample_freq), hp.sde_sample_freq):
            raise InputError(f"--resume: the run in {out} explores with sde_sample_freq="
                             f"{model.sde_sample_freq if model.use_sde else 0}; a resume "
                             "cannot change it")
        log(f"resuming from {latest} at step {model.num_timesteps:,}")
        stats = latest.with_name(latest.name.replace(f"{method}_", f"{method}_vecnormalize_")
                                 ).with_suffix(".pkl")
        try:
            env.ret_rms = VecNormalize.load(str(stats), env.venv).ret_rms
        except (OSError, EOFError, pickle.UnpicklingError) as e:
            # Older versions could leave a checkpoint without (whole) statistics: measure afresh.
            log(f"reward statistics {stats.name} cannot be read ({e}); measuring them afresh")
            obs: Any = env.reset()  # an array; env.step types it as any VecEnvObs
            for _ in range(hp.n_steps):
                obs, *_ = env.step(model.predict(obs)[0])
        log(f"reward scale: return spread {float(np.sqrt(env.ret_rms.var)):.3f}")
    else:
        model = PPO(
            "MlpPolicy", env, n_steps=hp.n_steps,
            batch_size=hp.batch_size, n_epochs=hp.n_epochs, gamma=hp.gamma,
            gae_lambda=hp.gae_lambda, ent_coef=hp.ent_coef,
            vf_coef=hp.vf_coef, max_grad_norm=grad_clip, seed=seed, device="cpu",
            policy_kwargs={"net_arch": {"pi": [hp.hidden] * hp.layers,
                                        "vf": [hp.hidden] * hp.layers},
                           "log_std_init": hp.log_std_init},
            tensorboard_log=str(out / "tb"), verbose=0, **schedules, **_exploration(method, hp),
        )
        if hp.radial_std_scale != 1.0:  # AD's first action is the radial displacement
            with torch.no_grad():
                model.policy.log_std[0] += float(np.log(hp.radial_std_scale))
    history: list[dict[str, Any]] = []
    t0, cpu0 = time.perf_counter(), time.process_time()
    if not resume and hp.clone_worlds:
        from policies.pretrain import clone_heuristic

        scale = clone_heuristic(model, method, preset("paper"), hp.clone_worlds,
                                hp.clone_epochs, hp.gamma, log)
        env.ret_rms.var = np.asarray(scale**2)  # VecNormalize starts at the returns' spread
        env.ret_rms.count = 1e4

    def write_card(path: Path, final: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write the card of the model just saved at ``path``: the run so far, and ``final``
        (the final evaluation) for the final model; a checkpoint's card says "checkpoint"."""
        wall = time.perf_counter() - t0
        card = run_card(method, int(model.num_timesteps), seed, hp, history,
                        episode_window(cast(LengthMonitor, env.venv)), wall,
                        time.process_time() - cpu0,
                        (model.num_timesteps - done_before) / max(wall, 1e-9), path, recipe)
        if final is None:
            card["checkpoint"] = True
        else:
            card["final_evaluation"] = final
        if eval_config is not None and eval_config != preset("paper"):
            card["evaluation_task"] = eval_config.to_dict()
        if before is not None:  # one record for the whole run, across resumes
            card = merge_resumed_card(before, card)
        elif resume:  # the earlier part was killed before it wrote a card
            card["resumed_at_steps"] = [done_before]
        atomic_write_json(card_path(path), card)
        return card

    every = max(1, int(steps * hp.checkpoint_every) // env.num_envs)
    callbacks = [Curriculum(method, steps, log, hp),
                 Evaluate(method, steps, hp, eval_config, log, history, t0, cpu0),
                 Checkpoints(every, ckpt_dir, method, write_card)]
    if hp.schedule == "linear":
        callbacks.append(EntropySchedule(LinearDecay(hp.ent_coef, ML_AGENTS_FLOORS["ent_coef"]),
                                         steps))
    model.learn(total_timesteps=max(steps - done_before, 1), callback=callbacks,
                progress_bar=progress_bar, tb_log_name=method, reset_num_timesteps=not resume)
    path = out / f"{method}.zip"
    _save_atomically(model.save, path)
    eval_seeds = final_eval_seeds or FINAL_EVAL_SEEDS
    final = evaluate_policy_success(model.policy, method, eval_seeds, eval_config)
    card = write_card(path, {**final, "seeds": [min(eval_seeds), max(eval_seeds)]})
    log(f"final evaluation on seeds {min(eval_seeds)}–{max(eval_seeds)}: "
        f"success {100 * final['success_rate']:.1f}%; wrote {path} and {card_path(path).name}")
    return card


def run_card(method: str, steps: int, seed: int, hp: Hyperparameters,
             history: list[dict[str, Any]], window: dict[str, Any], wall_s: float,
             cpu_s: float, steps_per_s: float, path: Path,
             recipe: str = "default") -> dict[str, Any]:
    """The card of a model a run has written at ``path`` after ``steps`` decisions: the method
    and task, the curriculum, the recipe and the hyperparameters, the periodic evaluations so
    far, the selection window (``episode_window``: the mean episode length in decisions over
    the last ``SELECTION_WINDOW_STEPS`` steps, and those episodes), the run's wall time and its
    process's CPU time (s; the CPU time is what a pause or other work on the machine does not
    inflate), its speed (steps/s), the package versions and the zip's SHA-256."""
    return {
        "method": method,
        "steps": steps,
        "seed": seed,
        "n_targets": preset("paper").n_targets,
        "task": "paper",
        "frames_per_decision": make_decision_model(method, preset("paper")).frames_per_decision,
        "curriculum": [{"from_fraction": s, "fields": f}
                       for s, f in curricula(hp.curriculum)[method]],
        "recipe": recipe,
        "hyperparameters": asdict(hp),
        "evaluations": list(history),
        "first_95_percent": next((h for h in history if h["success_rate"] >= 0.95), None),
        "episode_window": window,
        "wall_time_s": round(wall_s, 1),
        "cpu_time_s": round(cpu_s, 1),
        "steps_per_s": round(steps_per_s, 1),
        "versions": _versions(),
        "sha256": file_sha256(path),
    }


def _earlier_card(out: Path, method: str, resumed_from: Path) -> dict[str, Any] | None:
    """The record of the run before a resume: the card of the checkpoint it resumes from, else
    (checkpoints written before they had cards) the final model's card, else None."""
    for path in (card_path(resumed_from), card_path(out / f"{method}.zip")):
        if path.exists():
            card: dict[str, Any] = json.loads(path.read_text())
            return card
    return None


def merge_resumed_card(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """The card of a resumed run: the evaluations and wall time of both parts, the first
    95 % over both, the earlier parts' hyperparameters, everything else from the later part."""
    history = [h for h in before.get("evaluations", []) if h["steps"] < after["evaluations"][0]
               ["steps"]] if after.get("evaluations") else list(before.get("evaluations", []))
    offset, cpu_offset = before.get("wall_time_s", 0.0), before.get("cpu_time_s")
    later = [{**h, "wall_s": round(h["wall_s"] + offset, 1)} for h in after.get("evaluations", [])]
    if cpu_offset is None:  # the earlier part predates CPU accounting: no total can be given
        later = [{k: v for k, v in h.items() if k != "cpu_s"} for h in later]
    else:
        later = [{**h, "cpu_s": round(h["cpu_s"] + cpu_offset, 1)} if "cpu_s" in h else h
                 for h in later]
    merged = {**after, "evaluations": history + later,
              "wall_time_s": round(offset + after["wall_time_s"], 1),
              "cpu_time_s": None if cpu_offset is None or after.get("cpu_time_s") is None
              else round(cpu_offset + after["cpu_time_s"], 1),
              "resumed_at_steps": [*before.get("resumed_at_steps", []), before["steps"]],
              "hyperparameters_of_earlier_parts": [
                  *before.get("hyperparameters_of_earlier_parts", []), before["hyperparameters"]]}
    merged["first_95_percent"] = next(
        (h for h in merged["evaluations"] if h["success_rate"] >= 0.95), None)
    return merged


def checkpoint_step(path: Path) -> int:
    """The step count N in a checkpoint's file name (``METHOD_N_steps.zip`` or its card)."""
    return int(path.name.split("_")[-2])


def newest_checkpoint_card(checkpoints: Path, method: str = "*") -> dict[str, Any] | None:
    """The card of the newest checkpoint in ``checkpoints`` (``METHOD_N_steps.card.json``, the
    largest N; any method by default), or None if it holds none."""
    found = sorted(checkpoints.glob(f"{method}_*_steps.card.json"), key=checkpoint_step)
    if not found:
        return None
    card: dict[str, Any] = json.loads(found[-1].read_text())
    return card


def _latest_checkpoint(folder: Path, method: str,
                       log: Callable[[str], None]) -> tuple[Path, int] | None:
    """The newest checkpoint of ``method`` in ``folder`` that can be read, and its step count.
    Unreadable ones (e.g. half-written by a run killed under an older version that wrote in
    place) are skipped with a note."""
    found = sorted(folder.glob(f"{method}_*_steps.zip"), key=checkpoint_step)
    for path in reversed(found):
        try:
            data, params, _ = load_from_zip_file(path, device="cpu")
            # A truncated zip can read as the network file stored inside it: no model data.
            if data is None or "num_timesteps" not in data or "policy" not in params:
                raise InputError("no model data in it")
        except (OSError, ValueError, RuntimeError, EOFError, pickle.UnpicklingError) as e:
            log(f"skipping checkpoint {path}: cannot be read ({e})")
            continue
        return path, int(data["num_timesteps"])
    return None


def _typed(name: str, kind: type, value: Any) -> int | float | str:
    """``value`` (a number, or its text as on the command line) as field ``name``'s declared
    type ``kind`` (int, float or str, a name checked by ``Hyperparameters``); anything else,
    e.g. 12.7 for an int, is a ValueError naming the field and the value."""
    if kind is str:
        if not isinstance(value, str):
            raise InputError(f"hyperparameter {name}={value!r}: expected a name "
                             f"({', '.join(CHOICES[name])})")
        return value.strip()
    wanted = "an integer" if kind is int else "a number"
    wrong = InputError(f"hyperparameter {name}={value}: expected {wanted} "
                       f"({name} is declared {kind.__name__})")
    if isinstance(value, str):
        try:
            value = int(value.strip()) if kind is int else float(value.strip())
        except ValueError:
            raise wrong from None
    if isinstance(value, bool) or not isinstance(value, int | float) or (
            kind is int and not isinstance(value, int)):
        raise wrong
    return cast("int | float | str", kind(value))


def override(hp: Hyperparameters, **changes: Any) -> Hyperparameters:
    """``hp`` with fields changed, each value read as its field's declared type (int or
    float; text is parsed, as ``--hp NAME=VALUE`` gives it). Unknown names and values of the
    wrong type (``worlds=12.7``) raise ValueError naming the field and the value."""
    unknown = sorted(set(changes) - {f.name for f in fields(hp)})
    if unknown:
        raise InputError(f"unknown hyperparameter(s): {', '.join(unknown)}; known: "
                         f"{', '.join(f.name for f in fields(hp))}")
    types = get_type_hints(Hyperparameters)
    typed: dict[str, Any] = {k: _typed(k, types[k], v) for k, v in changes.items()}
    return replace(hp, **typed)
