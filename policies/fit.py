"""Fitting a herder model to human trials by simulation (``herding fit``).

The expert trials are split in two: the fit's trials and the held-out trials (``holdout`` of
them, picked by the seed). A candidate parameter set runs ``trials`` pairs on the task, world
i started where fit trial i mod n started (``policies.compare.start_state``) with seed
``seed + i``; the behaviour measures of ``herding compare`` (``herding.measures``) are taken of
every trial, and the loss is

    Σ over the 7 measures of  W1(candidate, experts) / W1(novices, experts)

with the experts those of the fit's trials: the novice–expert distance is the yardstick, so a
term below 1 is closer to the experts than the novices are, and the novices themselves score
7. A failed trial counts in the completion times at the trial's length (a censored time), so
failure costs; a measure with no sample at all scores ``EMPTY_TERM``. CMA-ES (``cma``)
minimises the loss over the parameters of ``PARAMETERS``, each within its documented
plausible range (the search runs in [0, 1] per parameter, mapped linearly onto the range).
All candidates of a generation run as one batch (each world with its candidate's herders),
every candidate on the same starts and seeds (common random numbers); or, on a Ray cluster, one
task per candidate (``--ray``), with the same results: the generations follow each other, but a
generation's time grows with its candidates, which then run side by side.

At the end the best candidate seen and CMA-ES's mean are scored again on fresh seeds from the
fit's trials, and the lower is kept; it is then scored on the held-out trials (from the
held-out starts, against the held-out experts, with the novice-to-held-out-experts
yardstick): the cross-validated score.

Same humans, settings and seed → the same fit, bit for bit. The state (the optimiser, its
random generator, the history) is written after every generation, atomically; ``resume``
carries on from it. The world is never changed: only the herder model's parameters are fitted.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import pickle
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from herding import jit
from herding.config import TaskConfig
from herding.dynamics import step
from herding.errors import InputError
from herding.measures import MEASURES, pooled, trial_measures, wasserstein
from herding.measures.features import FEATURES, trial_features
from herding.measures.twosample import (
    classifier_two_sample_test,
    held_out_test,
    univariate_auc,
)
from herding.record import Trial
from herding.rollout import command
from herding.world import WorldState
from policies.compare import (
    _split_humans,
    check_layout,
    measure_group,
    pair_label,
    start_state,
)
from policies.dpmp import DPMPCOC, DPMPParams
from policies.fitted import model_document, read_model, write_model
from policies.sweep import add_ray_option, connect, map_jobs

__all__ = ["LOSSES", "PARAMETERS", "PHASES", "ROLES", "SPACES", "WIDE", "FitSettings", "Param",
           "add_arguments", "card_leave_pair_out", "fit", "leave_pair_out", "loss_terms", "run",
           "score"]


@dataclass(frozen=True)
class Param:
    """A fitted parameter: its DPMPParams name, its plausible range, and why that range."""

    name: str
    lo: float
    hi: float
    reason: str


PARAMETERS: tuple[Param, ...] = (
    Param("omega_sr", 5.652, 16.0,
          "ω while searching & recovering, rad/s: from PNAS's 5.652 to 2.8×; the lab's "
          "2020–23 controller uses 11.304"),
    Param("b_r", 5.0, 22.0, "radial damping, s⁻¹: ½–2× PNAS's 10.9987"),
    Param("eps_r", 40.0, 200.0, "radial stiffness, s⁻²: ~0.4–2× PNAS's 98.7"),
    Param("r_min", 0.03, 0.09,
          "how far behind the target the herder aims, m: from just beyond contact (herder and "
          "target radii 0.0275 m) to 1.5× PNAS's 0.0615; experts keep ≈ 0.045"),
    Param("beta", 0.05, 0.5, "Rayleigh coefficient: ~0.3–3× PNAS's 0.1616"),
    Param("gamma", 2.0, 20.0, "van der Pol coefficient: ~0.3–3× PNAS's 7.22"),
    Param("r_c", 0.04, 0.1085,
          "containment engages when the selected target is within r_c, m: PNAS's 0.062 up to "
          "the region's inside radius (0.096 + the target radius)"),
    Param("alpha_b", 30.0, 200.0, "gain of b_θ on the target's distance, s⁻¹ m⁻¹: ~0.4–2.5× "
          "PNAS's 80.6"),
    Param("delta", 10.0, 50.0, "rate of the b_θ dynamics, s⁻¹: ~0.4–2× PNAS's 23.1"),
    Param("omega_pref", 3.5, 8.5,
          "preferred containment ω, rad/s: 0.56–1.35 Hz around PNAS's 0.9 Hz, above the 0.5 Hz "
          "at which %OSC counts a herder as oscillating"),
    Param("alpha_c", -1.0, 0.5, "coupling, linear coefficient: around PNAS's −0.2, either sign"),
    Param("beta_c", 0.0, 1.0, "coupling, coefficient on the squared phase difference: 0–5× "
          "PNAS's 0.2"),
    Param("kappa_c", 0.0, 5.0, "coupling gain of the ω dynamics: 0–2.5× PNAS's 2"),
    Param("noise", 0.0, 3.0, "ξ_r, ξ_θ amplitude: 0–3× PNAS's U(−1, 1)"),
    Param("delay_min_s", 0.0, 0.3, "shortest start delay, s: 0 to PNAS's 0.3"),
    Param("delay_max_s", 0.3, 1.5, "longest start delay, s: PNAS's 0.3–1.2 widened to 1.5 "
          "(human reaction and start-up times)"),
    Param("lookahead_s", 0.0, 1.5,
          "the selection heuristic's velocity look-ahead, s: 0 (the paper) to 1.5 (the lab's "
          "later controllers use 1)"),
)
"""What is fitted (the ``shipped`` space, ``trained/human-fit.json``'s): DPMP/COC parameters,
the start delay and the selection's look-ahead."""

_WIDENED: dict[str, tuple[float, float, str]] = {
    "omega_sr": (5.652, 30.0,
                 "ω while searching & recovering, rad/s: from PNAS's 5.652 to 5.3×; the shipped "
                 "fit ended at 15.8 of its 16 while the experts still gather twice as fast "
                 "(median herder speed while gathering 0.30 against 0.16 m/s); 10 substeps of "
                 "2 ms stay stable far beyond 30 (ω h ≪ 2)"),
    "b_r": (1.0, 22.0,
            "radial damping, s⁻¹: 0.1–2× PNAS's 10.9987; the shipped fit ended at its lower "
            "edge (5.0): experts move twice as fast and accelerate 2.5× harder, which a less "
            "damped (underdamped, overshooting) radial approach gives"),
    "eps_r": (20.0, 400.0, "radial stiffness, s⁻²: 0.2–4× PNAS's 98.7 (the radial approach's "
              "natural frequency √ε_r from 0.7 to 3.2 Hz)"),
    "beta": (0.0, 0.5,
             "Rayleigh coefficient: 0–3× PNAS's 0.1616; it damps the containment oscillation "
             "at high θ̇ (the shipped fit's 0.45 leaves it at 0.27 m/s against the experts' "
             "0.60; 0.05 gives 0.45 m/s): down to 0, where the van der Pol term alone bounds "
             "the cycle"),
    "gamma": (0.5, 20.0, "van der Pol coefficient: 0.07–3× PNAS's 7.22; it bounds the cycle's "
              "amplitude (sweep), the experts sweep ±78° (median sweep 156°)"),
    "r_c": (0.02, 0.1085,
            "containment engages when the selected target is within r_c, m: from 0.02 (the "
            "experts hold the targets at 3.0 cm from the centre, the shipped fit at 4.8) up "
            "to the region's inside radius (0.096 + the target radius)"),
    "alpha_b": (10.0, 400.0, "gain of b_θ on the target's distance, s⁻¹ m⁻¹: 0.12–5× PNAS's "
                "80.6; how strongly the cycle grows (b_θ < 0) as the target nears the centre"),
    "delta": (2.0, 100.0, "rate of the b_θ dynamics, s⁻¹: 0.09–4× PNAS's 23.1 (b_θ's time "
              "constant from 10 ms to 0.5 s)"),
    "omega_pref": (3.0, 10.0,
                   "preferred containment ω, rad/s: 0.48–1.6 Hz around PNAS's 0.9 Hz; the "
                   "experts' angular speed RMS while contained (5.2 rad/s) over their sweep "
                   "(±78°) gives ≈ 5.4 rad/s for a sine"),
    "alpha_c": (-2.0, 2.0, "coupling, linear coefficient: ±10× PNAS's −0.2, either sign; the "
                "shipped fit ended at 0.44 of its 0.5"),
    "beta_c": (0.0, 3.0, "coupling, coefficient on the squared phase difference: 0–15× PNAS's "
               "0.2; the shipped fit ended at 0.96 of its 1.0"),
    "noise": (0.0, 20.0,
              "ξ_r, ξ_θ amplitude (motor noise, m/s² and rad/s² per frame): 0–20× PNAS's "
              "U(−1, 1); the shipped fit ended at 2.6 of its 3 with a median acceleration of "
              "1.5 m/s² against the experts' 3.4"),
}

WIDE: tuple[Param, ...] = tuple(
    Param(p.name, *_WIDENED[p.name]) if p.name in _WIDENED else p for p in PARAMETERS
) + (
    Param("b_theta", 0.0, 30.0,
          "initial angular damping b_θ, s⁻¹ ([inferred] 10.9987, not published): 0–2.7×; b_θ "
          "then follows its own dynamics (rate δ), so it shapes the first approach only"),
    Param("kappa_r", 0.1, 10.0,
          "relaxation rate of the containment ω towards ω_pref, s⁻¹: 0.1–10× PNAS's 1 (how "
          "fast a herder's frequency recovers after the coupling pulls it)"),
)
"""The ``wide`` space: every parameter of ``PARAMETERS``, the ranges widened where the data
ask (where the shipped fit ended at an edge, or the experts lie beyond what a range allows;
each reason says which), and the two COC parameters the shipped fit leaves at PNAS's values,
b_θ's initial value and κ_r. Both herders share one parameter set (``roles`` adds a split)."""

ROLES: tuple[Param, ...] = (*WIDE, Param(
    "role_split", 0.0, 0.05,
    "difference of the two herders' stand-off distances (r_min ± half of it), m: 0 (PNAS: both "
    "alike) to 5 cm; the experts' two herders keep a median 2.6–3.0 cm apart in their "
    "distances from the centre, the DPMP's 1.5 cm (below 2 × the lowest r_min, 0.06)"))
"""The ``roles`` space: ``WIDE`` and the role split between the two herders
(``policies.dpmp.DPMPParams.role_split``)."""

PHASES: tuple[Param, ...] = tuple(
    Param("gamma", 0.5, 60.0, "van der Pol coefficient in containment: 0.07–8× PNAS's 7.22; "
          "the roles fit ended at 20.0 of its 20 with the sweep still wider than the experts' "
          "(179 against 156°), and with gamma_sr recovery no longer pays for it")
    if p.name == "gamma" else p for p in ROLES
) + (
    Param("gamma_sr", 0.0, 20.0,
          "van der Pol coefficient while searching & recovering: 0–2.8× PNAS's 7.22 (0: no "
          "amplitude damping on the recovery runs); with one γ the roles fit's 20 damps "
          "γ θ² θ̇ by up to 200 s⁻¹ on a target across the field"),
    Param("alpha_b_sr", 0.0, 400.0,
          "gain of b_θ on a far target's distance while recovering, s⁻¹ m⁻¹: 0–5× PNAS's "
          "80.6; the roles fit's one α_b of 344 (for a strong containment cycle) drives b_θ to "
          "≈ 100 s⁻¹ on a target 0.4 m out"),
)
"""The ``phases`` space: ``ROLES`` (γ's range widened) with γ and α_b of their own while
searching & recovering (``DPMPParams.gamma_sr``, ``alpha_b_sr``): the experts gather twice as
fast as every fit so far (0.30 against 0.14 m/s), and one γ and α_b serve both modes."""

SPACES: dict[str, tuple[Param, ...]] = {"shipped": PARAMETERS, "wide": WIDE, "roles": ROLES,
                                        "phases": PHASES}
"""The parameter spaces ``herding fit --space`` chooses from."""

LOSSES = ("measures", "measures+features", "measures+c2st")
"""The fit's losses (``herding fit --loss``; module docstring)."""
FEATURE_WEIGHT = 7.0
"""The features' share of the loss: ``FEATURE_WEIGHT`` × the mean over the trial features of
log2(1 + W1 / the experts' sd), so the features weigh like the 7 measures when each feature
lies one experts' sd away."""
FEATURE_EMPTY_SD = 10.0
"""A feature the candidate gives no finite value scores as if it lay this many sds away."""
C2ST_WEIGHT = 7.0
"""The two-sample test's share of the loss: ``C2ST_WEIGHT`` × max(0, 2 (accuracy − ½)), so
a candidate told apart every time adds 7 (the novices' measures loss)."""
C2ST_LOSS_REPEATS = 3
"""Fold assignments of the two-sample test inside the loss (no permutations)."""

EMPTY_TERM = 5.0
"""A measure's loss term when the candidate gives it no sample at all (e.g. no contained
frame for %OSC): five yardsticks."""


@dataclass(frozen=True)
class FitSettings:
    """Everything that defines a fit besides the human trials."""

    model: str = "dpmp-coc"
    cube: str = "product"
    """The full model's θ̇³ arithmetic (product: portable and compiled; see DPMPCOC)."""
    generations: int = 60
    popsize: int = 12
    trials: int = 16
    """Simulated trials per candidate (fit starts reused in turn)."""
    holdout: int = 4
    """Expert trials held out for the cross-validated score."""
    score_trials: int = 48
    """Trials of the final scores (on the fit's starts and on the held-out starts)."""
    sigma0: float = 0.2
    """CMA-ES's initial step, in units of each parameter's range."""
    seed: int = 0
    space: str = "shipped"
    """Which parameters are fitted, over which ranges (``SPACES``)."""
    loss: str = "measures"
    """What the fit minimises (``LOSSES``; module docstring)."""
    holdout_pair: str = ""
    """If set (e.g. "pair 9", ``policies.compare.pair_label``), the held-out trials are that
    pair's and ``holdout`` is not used: the fit learns nothing of the pair it is scored on."""
    start: str = ""
    """A fitted model file (``policies.fitted``) whose parameters the search starts from
    (clipped into the ranges); empty: the model's published values."""

    def check(self) -> None:
        for name in ("generations", "popsize", "trials", "score_trials"):
            if getattr(self, name) < 1:
                raise InputError(f"{name}={getattr(self, name)!r}: must be >= 1")
        if self.popsize < 2:
            raise InputError("popsize must be >= 2 (CMA-ES needs a population)")
        if self.holdout < 0:
            raise InputError(f"holdout={self.holdout!r}: must be >= 0")
        if self.model != "dpmp-coc":
            raise InputError(f"model {self.model!r}: only dpmp-coc is fitted")
        if self.cube not in DPMPCOC.CUBES:
            raise InputError(f"cube={self.cube!r}: choose one of {DPMPCOC.CUBES}")
        if not 0 < self.sigma0 <= 1:
            raise InputError(f"sigma0={self.sigma0!r}: must be in (0, 1]")
        if self.seed < 0:
            raise InputError(f"seed={self.seed!r}: must be >= 0")
        if self.space not in SPACES:
            raise InputError(f"space={self.space!r}: choose one of {list(SPACES)}")
        if self.loss not in LOSSES:
            raise InputError(f"loss={self.loss!r}: choose one of {list(LOSSES)}")

    @property
    def parameters(self) -> tuple[Param, ...]:
        """The fitted parameters (``SPACES[space]``)."""
        return SPACES[self.space]

    @property
    def features(self) -> bool:
        """Whether the loss needs the trial features."""
        return self.loss != "measures"


# ---------------------------------------------------------------------------- parameters
def to_params(x: Sequence[float], space: Sequence[Param] = PARAMETERS) -> dict[str, float]:
    """Search coordinates in [0, 1] (clipped) → parameter values."""
    out = {}
    for p, v in zip(space, x, strict=True):
        out[p.name] = float(p.lo + min(max(float(v), 0.0), 1.0) * (p.hi - p.lo))
    return out


def to_unit(params: dict[str, float], space: Sequence[Param] = PARAMETERS) -> list[float]:
    """Parameter values → search coordinates in [0, 1] (values outside a range clipped)."""
    return [min(max((params[p.name] - p.lo) / (p.hi - p.lo), 0.0), 1.0) for p in space]


def start_params(model: str = "dpmp-coc", space: Sequence[Param] = PARAMETERS,
                 start: str = "") -> dict[str, float]:
    """Where the search starts: the model's published values of the fitted parameters, or
    those of the fitted model file ``start`` (its model must be ``model``)."""
    base = DPMPCOC.default_params if model == "dpmp-coc" else DPMPParams()
    if start:
        doc, _ = read_model(start)
        if doc["model"] != model:
            raise InputError(f"--start {start}: a {doc['model']} model, not {model}")
        base = replace(base, **doc["params"])
    # a recovering value left unset (None) starts where the model has it: the shared value
    return {p.name: float(getattr(base, DPMPParams.UNSET_MEANS_SHARED[p.name])
                          if getattr(base, p.name) is None else getattr(base, p.name))
            for p in space}


# ---------------------------------------------------------------------------- simulation
def _rows(state: WorldState, rows: slice) -> WorldState:
    return WorldState(**{f.name: getattr(state, f.name)[rows] for f in fields(WorldState)})


class Population:
    """Several controllers for one herder slot, each driving its own block of worlds.

    World i belongs to block i // block. Each controller sees only its block's worlds, so a
    world's trial is the one it would be with its controller alone (batch independence).
    """

    name = "population"

    def __init__(self, controllers: Sequence[Any], block: int) -> None:
        self.controllers = list(controllers)
        self.block = block

    def _slices(self) -> list[slice]:
        return [slice(k * self.block, (k + 1) * self.block) for k in range(len(self.controllers))]

    def reset(self, state: WorldState, config: TaskConfig, herder: int,
              mask: np.ndarray | None = None) -> None:
        for c, rows in zip(self.controllers, self._slices(), strict=True):
            c.reset(_rows(state, rows), config, herder, None if mask is None else mask[rows])

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        return np.concatenate([c.act(_rows(state, rows), config, herder)
                               for c, rows in zip(self.controllers, self._slices(),
                                                  strict=True)])


def positions(config: TaskConfig, herders: Sequence[Any], state: WorldState
              ) -> tuple[np.ndarray, np.ndarray, WorldState]:
    """``herding.rollout.run`` from ``state``, keeping positions only (memory): herder_pos
    (F + 1, B, 2, 2), target_pos (F + 1, B, T, 2), and the final state."""
    for h, c in enumerate(herders):
        c.reset(state, config, h)
    hp, tp = [state.herder_pos], [state.target_pos]
    for _ in range(config.trial_frames):
        if state.done.all():
            break
        state = step(state, command(state, config, herders), config)
        hp.append(state.herder_pos)
        tp.append(state.target_pos)
    return np.stack(hp), np.stack(tp), state


def simulate(candidates: Sequence[dict[str, float]], settings: FitSettings, config: TaskConfig,
             starts: Sequence[Trial], seeds: Sequence[int], ray_address: str | None = None,
             features: bool = False) -> list[list[dict[str, np.ndarray]]]:
    """Per candidate, the measure samples of its trials: world i of each candidate starts at
    ``starts[i]`` with ``seeds[i]``. All candidates run in one batch; with ``ray_address``,
    each candidate is a Ray task on that cluster (``policies.sweep``), with the same samples
    (a candidate's worlds are the ones it would have alone). features: each trial's samples
    also hold "features", its trial features (``herding.measures.features``)."""
    start = start_state(config, np.asarray(seeds, dtype=np.int64), starts)
    if ray_address is None:
        return _simulate_batch((list(candidates), settings, config, start, features))
    jobs = [([c], settings, config, start, features) for c in candidates]
    return [block[0] for block in map_jobs(_simulate_batch, jobs, ray_address)]


def _simulate_batch(job: tuple[list[dict[str, float]], FitSettings, TaskConfig, WorldState,
                               bool]) -> list[list[dict[str, np.ndarray]]]:
    """``simulate``'s batch, job = (candidates, settings, task, the n start worlds, whether
    to take the trial features): every candidate's herders on a copy of the start worlds, all
    in one batch."""
    candidates, settings, config, start, with_features = job
    n = start.batch
    herders = [Population([DPMPCOC(cube=settings.cube, **cast(dict[str, Any], c))
                           for c in candidates], n)
               for _ in range(2)]
    worlds = WorldState(**{f.name: np.concatenate([getattr(start, f.name)] * len(candidates))
                           for f in fields(WorldState)})
    herder_pos, target_pos, final = positions(config, herders, worlds)
    dt = config.dt
    out = []
    for k in range(len(candidates)):
        samples = []
        for i in range(k * n, (k + 1) * n):
            frames = int(final.frame[i]) + 1
            done = int(final.success_frame[i])
            s = trial_measures(herder_pos[:frames, i], target_pos[:frames, i],
                               np.arange(frames) * dt, config, done * dt if done >= 0 else None)
            # A failed trial's completion time is censored at the trial's length.
            s["completion_time"] = np.array([done * dt if done >= 0 else config.trial_length_s])
            s["success"] = np.array([float(done >= 0)])
            if with_features:
                s["features"] = trial_features(herder_pos[:frames, i], target_pos[:frames, i],
                                               np.arange(frames) * dt, config,
                                               done * dt if done >= 0 else None)
            samples.append(s)
        out.append(samples)
    return out


def reference(experts: Sequence[Trial], novices: Sequence[Trial]) -> dict[str, Any]:
    """The experts' pooled samples and the novice yardstick per measure; the experts' trial
    features (trials, features), their sd per feature (over trials, NaN where fewer than two
    are finite) and their pairs (``policies.compare.pair_label``)."""
    ex = measure_group("experts", "human", experts, [""] * len(experts))
    nov = measure_group("novices", "human", novices, [""] * len(novices))
    pools = {m.name: pooled(ex.of(m.name)) for m in MEASURES}
    yard = {m.name: wasserstein(pooled(nov.of(m.name)), pools[m.name]) for m in MEASURES}
    for name, value in yard.items():
        if not math.isfinite(value) or value <= 0:
            raise InputError(f"the novice–expert distance on {name} is {value}: no yardstick "
                             "(the novices or experts give that measure no sample)")
    sd = np.full(len(FEATURES), np.nan)
    for j in range(len(FEATURES)):
        col = ex.features[:, j][np.isfinite(ex.features[:, j])]
        if col.size >= 2:
            sd[j] = col.std(ddof=1)
    return {"pools": pools, "yardstick": yard, "features": ex.features, "feature_sd": sd,
            "units": list(ex.units)}


def loss_terms(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any]
               ) -> dict[str, float]:
    """Per measure, W1(candidate, experts) / W1(novices, experts) (EMPTY_TERM where the
    candidate gives no sample)."""
    terms = {}
    for m in MEASURES:
        d = wasserstein(pooled([s[m.name] for s in samples]), ref["pools"][m.name])
        terms[m.name] = d / ref["yardstick"][m.name] if math.isfinite(d) else EMPTY_TERM
    return terms


def feature_terms(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any]
                  ) -> dict[str, float]:
    """Per trial feature (the experts' sd defined and > 0), log2(1 + W1(candidate's trials,
    experts' trials) / the experts' sd): 0 where the two agree, 1 one sd away
    (``FEATURE_EMPTY_SD`` sds where the candidate gives no finite value)."""
    x = np.array([s["features"] for s in samples]).reshape(len(samples), len(FEATURES))
    out = {}
    for j, f in enumerate(FEATURES):
        sd = ref["feature_sd"][j]
        if not (math.isfinite(sd) and sd > 0):
            continue
        e = ref["features"][:, j]
        d = wasserstein(x[:, j][np.isfinite(x[:, j])], e[np.isfinite(e)])
        out[f.name] = math.log2(1.0 + (d / sd if math.isfinite(d) else FEATURE_EMPTY_SD))
    return out


def _c2st_inputs(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any],
                 units: Sequence[str]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(features, labels, groups) of the experts (0, by pair) and a candidate's trials (1, by
    ``units``, their starts)."""
    x = np.vstack([ref["features"], np.array([s["features"] for s in samples])])
    y = np.r_[np.zeros(len(ref["features"]), int), np.ones(len(samples), int)]
    return x, y, [f"experts: {u}" for u in ref["units"]] + [f"agent: {u}" for u in units]


def c2st_accuracy(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any],
                  units: Sequence[str], seed: int) -> float:
    """The cross-validated balanced accuracy of the classifier two-sample test of the experts
    against a candidate's trials (``herding.measures.twosample``; ``C2ST_LOSS_REPEATS`` fold
    assignments from ``seed``, no permutations). units: per trial, its start."""
    x, y, groups = _c2st_inputs(samples, ref, units)
    return classifier_two_sample_test(x, y, groups, seed, C2ST_LOSS_REPEATS, 0,
                                      bootstrap=1).accuracy


def score(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any],
          loss: str = "measures", units: Sequence[str] = (), seed: int = 0) -> dict[str, Any]:
    """Loss, its terms, the raw W1 distances and the success rate of one candidate's trials.

    loss (``LOSSES``): "measures" sums the 7 measures' terms; "measures+features" adds
    ``FEATURE_WEIGHT`` × the mean of ``feature_terms``; "measures+c2st" adds to that
    ``C2ST_WEIGHT`` × max(0, 2 (accuracy − ½)), the accuracy from ``c2st_accuracy`` with
    ``units`` and ``seed``. The features' losses need each trial's "features"."""
    terms = loss_terms(samples, ref)
    w1 = {m: terms[m] * ref["yardstick"][m] if terms[m] != EMPTY_TERM else None for m in terms}
    out: dict[str, Any] = {
        "loss": float(sum(terms.values())), "terms": terms, "w1": w1,
        "yardstick": ref["yardstick"],
        "closer_than_novices": int(sum(v < 1.0 for v in terms.values())),
        "success_rate": float(np.mean([s["success"][0] for s in samples]))}
    if loss != "measures":
        feats = feature_terms(samples, ref)
        out["feature_terms"] = feats
        out["features_loss"] = FEATURE_WEIGHT * float(np.mean(list(feats.values())))
        out["loss"] += out["features_loss"]
    if loss == "measures+c2st":
        accuracy = c2st_accuracy(samples, ref, units, seed)
        out["c2st_accuracy"] = accuracy
        out["c2st_loss"] = C2ST_WEIGHT * max(0.0, 2.0 * (accuracy - 0.5))
        out["loss"] += out["c2st_loss"]
    return out


def loss_definition(loss: str) -> str:
    """The loss in words, for the fit's summary and card."""
    text = ("sum over the 7 measures of W1(agent, experts) / W1(novices, experts); failed "
            "trials' completion times censored at the trial length; a measure with no sample "
            f"scores {EMPTY_TERM}")
    if loss != "measures":
        text += (f"; plus {FEATURE_WEIGHT:g} × the mean over the {len(FEATURES)} trial features "
                 "of log2(1 + W1(agent's trials, experts' trials) / the experts' sd)")
    if loss == "measures+c2st":
        text += (f"; plus {C2ST_WEIGHT:g} × max(0, 2 (accuracy − 0.5)) of the classifier "
                 f"two-sample test against the experts ({C2ST_LOSS_REPEATS} fold assignments)")
    return text


SCORE_C2ST_PERMUTATIONS = 20
"""Label permutations of the final cross-validated two-sample test on the fit's trials."""
TOP_FEATURES = 6
"""Features listed per held-out two-sample test."""


def _median(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else None


def fit_two_sample(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any],
                   units: Sequence[str], seed: int) -> dict[str, Any]:
    """The cross-validated two-sample test (``policies.compare.C2ST_REPEATS`` fold
    assignments, ``SCORE_C2ST_PERMUTATIONS`` permutations) of the experts of ``ref`` against
    a model's trials (``units``: their starts), with each feature's univariate AUC by name;
    {"skipped": why} where it cannot run (fewer than 2 pairs)."""
    from policies.compare import C2ST_REPEATS

    x, y, groups = _c2st_inputs(samples, ref, units)
    try:
        result = classifier_two_sample_test(x, y, groups, seed, C2ST_REPEATS,
                                            SCORE_C2ST_PERMUTATIONS)
    except ValueError as exc:
        return {"skipped": str(exc)}
    out = result.to_dict()
    out["auc"] = {f.name: v for f, v in zip(FEATURES, out["auc"], strict=True)}
    return out


def held_out_two_sample(fit_samples: Sequence[dict[str, np.ndarray]], ref_fit: dict[str, Any],
                        held_samples: Sequence[dict[str, np.ndarray]], ref_held: dict[str, Any],
                        held_units: Sequence[str], seed: int) -> dict[str, Any]:
    """A classifier fitted on the fit's experts against the model's trials from their starts,
    scored on the held-out experts against the model's trials from the held-out starts
    (``herding.measures.twosample.held_out_test``); with the features that set the two apart
    most on the held-out trials (univariate AUC, model > experts, farthest from ½)."""
    x, y, _ = _c2st_inputs(fit_samples, ref_fit, [""] * len(fit_samples))
    xt, yt, _ = _c2st_inputs(held_samples, ref_held, held_units)
    units = [f"expert trial {i}" for i in range(len(ref_held["features"]))] + list(held_units)
    out = held_out_test(x, y, xt, yt, units, seed).to_dict()
    auc = univariate_auc(xt, yt)
    order = sorted((j for j in range(len(FEATURES)) if math.isfinite(auc[j])),
                   key=lambda j: (-abs(auc[j] - 0.5), j))
    out["top_features"] = [
        {"name": FEATURES[j].name, "auc": float(auc[j]),
         "median_experts": _median(xt[yt == 0, j]), "median_model": _median(xt[yt == 1, j])}
        for j in order[:TOP_FEATURES]]
    return out


# ---------------------------------------------------------------------------- the fit
def split_experts(experts: Sequence[Trial], holdout: int, seed: int, pair: str = ""
                  ) -> tuple[list[Trial], list[Trial]]:
    """(fit trials, held-out trials): ``holdout`` experts picked by the seed, or with
    ``pair`` (``policies.compare.pair_label``) that pair's trials; both in file order."""
    if pair:
        held_out = [t for t in experts if pair_label(t) == pair]
        fit_on = [t for t in experts if pair_label(t) != pair]
        if not held_out:
            known = sorted({pair_label(t) for t in experts})
            raise InputError(f"no expert trials of {pair!r}; the pairs: {', '.join(known)}")
        if not fit_on:
            raise InputError(f"all expert trials are of {pair!r}: none left to fit on")
        return fit_on, held_out
    if holdout >= len(experts):
        raise InputError(f"holdout={holdout}: only {len(experts)} expert trials; at least one "
                         "must remain to fit on")
    order = np.random.default_rng(seed).permutation(len(experts))
    held = set(order[:holdout].tolist())
    fit_on = [t for i, t in enumerate(experts) if i not in held]
    held_out = [t for i, t in enumerate(experts) if i in held]
    return fit_on, held_out


def _name(trial: Trial) -> str:
    return str(trial.meta.get("file"))


def _atomic_pickle(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "wb") as fh:
        pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)


def _load_average() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def fit(
    humans: Sequence[Trial],
    config: TaskConfig,
    settings: FitSettings,
    out: Path,
    resume: bool = False,
    log: Callable[[str], None] | None = None,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Fit ``settings.model`` to the expert trials among ``humans`` on ``config``; writes
    OUT/fit-state.pkl (every generation), OUT/fit.json, OUT/human-fit.json and its card.
    Returns the fit's summary (what fit.json holds). ray_address: each generation's
    candidates run as Ray tasks on that cluster (``simulate``); the fit is the same."""
    from policies.compare import require_fit_extra

    require_fit_extra("herding fit", ("cma", "sklearn"))
    import cma

    say = log or (lambda _line: None)
    settings.check()
    if ray_address is not None:
        connect(ray_address)  # an unreachable cluster is an error before anything is written
    experts, novices, _ = _split_humans(humans)
    if not experts:
        raise InputError("no expert trials among the humans")
    if not novices:
        raise InputError("no novice trials among the humans: the loss needs the novice "
                         "yardstick")
    check_layout(config, experts)
    fit_on, held_out = split_experts(experts, settings.holdout, settings.seed,
                                     settings.holdout_pair)
    ref_fit = reference(fit_on, novices)
    space = settings.parameters
    if settings.loss == "measures+c2st" and len(set(ref_fit["units"])) < 2:
        raise InputError("the two-sample test in the loss needs the fit's experts from at "
                         f"least 2 pairs, got {sorted(set(ref_fit['units']))}")
    seeds = list(range(settings.seed, settings.seed + settings.trials))
    starts = [fit_on[i % len(fit_on)] for i in range(settings.trials)]
    units = [f"start {_name(t)}" for t in starts]
    same = {k: v for k, v in dataclasses.asdict(settings).items() if k != "generations"}
    identity: dict[str, Any] = {  # what a resumed fit must share (it may run more generations)
        "settings": same, "config": config.to_dict(),
        "experts_fit": [_name(t) for t in fit_on], "experts_held_out": [_name(t) for t in held_out],
        "novices": [_name(t) for t in novices],
        "parameters": [dataclasses.asdict(p) for p in space],
        "start_params": start_params(settings.model, space, settings.start),
    }
    key = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "fit-state.pkl"
    started = time.time()
    if resume and state_path.exists():
        with open(state_path, "rb") as fh:
            st = pickle.load(fh)
        if st["key"] != key:
            raise InputError(f"{state_path}: a fit with other humans, settings or parameters; "
                             "start afresh in another --out (or without --resume)")
        np.random.set_state(st["np_random"])  # noqa: NPY002 (cma draws from it)
        st["es"].opts["maxiter"] = settings.generations
        say(f"resuming at generation {st['generation']} of {settings.generations}")
    else:
        x0 = to_unit(identity["start_params"], space)
        es = cma.CMAEvolutionStrategy(x0, settings.sigma0, {
            "seed": settings.seed + 1, "popsize": settings.popsize, "bounds": [0.0, 1.0],
            "verbose": -9, "maxiter": settings.generations,
        })
        st = {"key": key, "es": es, "generation": 0, "history": [], "best": None,
              "wall_s": 0.0, "np_random": np.random.get_state()}  # noqa: NPY002
    es = st["es"]
    say(f"fitting {len(space)} parameters of {settings.model} ({settings.space} space, loss "
        f"{settings.loss}) on {len(fit_on)} expert trials ({len(held_out)} held out"
        + (f": {settings.holdout_pair}" if settings.holdout_pair else "")
        + f"), {len(novices)} novice trials as the yardstick; "
        f"{settings.popsize} candidates × {settings.trials} trials a generation, "
        f"{settings.generations} generations; kernel {jit.active()}; "
        f"load average {_load_average()}")
    while st["generation"] < settings.generations:
        t0 = time.perf_counter()
        xs = es.ask()
        cands = [to_params(x, space) for x in xs]
        results = [score(s, ref_fit, settings.loss, units, settings.seed)
                   for s in simulate(cands, settings, config, starts, seeds, ray_address,
                                     settings.features)]
        losses = [r["loss"] for r in results]
        es.tell(xs, losses)
        k = int(np.argmin(losses))
        if st["best"] is None or losses[k] < st["best"]["loss"]:
            st["best"] = {"loss": losses[k], "params": cands[k], "generation": st["generation"],
                          "terms": results[k]["terms"], "success_rate": results[k]["success_rate"]}
            st["best"].update({key: results[k][key] for key in ("features_loss", "c2st_accuracy")
                               if key in results[k]})
        st["generation"] += 1
        wall = time.perf_counter() - t0
        st["wall_s"] += wall
        st["history"].append({"generation": st["generation"], "best": losses[k],
                              "median": float(np.median(losses)), "sigma": float(es.sigma),
                              "best_so_far": st["best"]["loss"], "wall_s": wall,
                              "load": _load_average()})
        st["np_random"] = np.random.get_state()  # noqa: NPY002
        _atomic_pickle(state_path, st)
        accuracy = results[k].get("c2st_accuracy")
        say(f"generation {st['generation']:>3}/{settings.generations}: best {losses[k]:.3f} "
            f"(success {100 * results[k]['success_rate']:.0f}%"
            + ("" if accuracy is None else f", two-sample accuracy {100 * accuracy:.0f}%")
            + "), median "
            f"{np.median(losses):.3f}, best so far {st['best']['loss']:.3f}, σ {es.sigma:.3f}, "
            f"{wall:.1f} s")

    # The pick: the best candidate seen and CMA-ES's mean (less favoured by the noise of one
    # evaluation), scored again on fresh seeds from the fit's starts; the lower one is kept.
    # Then the cross-validated score: the same fresh seeds from the held-out starts.
    t0 = time.perf_counter()
    n = settings.score_trials
    score_seeds = list(range(settings.seed + 100_000, settings.seed + 100_000 + n))
    fit_starts = [fit_on[i % len(fit_on)] for i in range(n)]
    fit_units = [f"start {_name(t)}" for t in fit_starts]
    finalists = {"best": st["best"]["params"], "mean": to_params(es.mean, space)}
    fit_runs = simulate(list(finalists.values()), settings, config, fit_starts, score_seeds,
                        ray_address, features=True)
    rescored = {k: score(r, ref_fit, settings.loss, fit_units, settings.seed)
                for k, r in zip(finalists, fit_runs, strict=True)}
    chosen = min(rescored, key=lambda k: rescored[k]["loss"])
    best = finalists[chosen]
    chosen_runs = fit_runs[list(finalists).index(chosen)]
    scores = {"fit": rescored[chosen]}
    say(f"fresh seeds, the fit's trials: best candidate {rescored['best']['loss']:.3f}, "
        f"CMA-ES mean {rescored['mean']['loss']:.3f}: keeping the {chosen}")
    scores["fit"]["c2st"] = fit_two_sample(chosen_runs, ref_fit, fit_units, settings.seed)
    if held_out:
        ref_held = reference(held_out, novices)
        held_starts = [held_out[i % len(held_out)] for i in range(n)]
        held_runs = simulate([best], settings, config, held_starts, score_seeds, ray_address,
                             features=True)[0]
        scores["held_out"] = score(held_runs, ref_held)
        scores["held_out"]["c2st"] = held_out_two_sample(
            chosen_runs, ref_fit, held_runs, ref_held,
            [f"start {_name(t)}" for t in held_starts], settings.seed)
    score_wall = time.perf_counter() - t0
    wall = st["wall_s"] + score_wall
    say(f"score on the fit's trials: {scores['fit']['loss']:.3f}"
        + (f"; on the held-out trials: {scores['held_out']['loss']:.3f}" if held_out else "")
        + f" (the novices: {len(MEASURES)}.0); two-sample accuracy "
        + ("— (" + scores["fit"]["c2st"]["skipped"] + ")" if "skipped" in scores["fit"]["c2st"]
           else f"{100 * scores['fit']['c2st']['accuracy']:.1f}%") + " on the fit's trials"
        + (f", {100 * scores['held_out']['c2st']['accuracy']:.1f}% held out" if held_out
           else "") + f"; fit {wall:.0f} s")

    doc = model_document(settings.model, {**dataclasses.asdict(DPMPCOC.default_params), **best},
                         settings.cube)
    sha = write_model(out / "human-fit.json", doc)
    summary = {
        "model": settings.model, "cube": settings.cube, "params": best,
        "parameters": identity["parameters"],
        "start_params": identity["start_params"],
        "settings": dataclasses.asdict(settings), "config": config.to_dict(),
        "experts_fit": identity["experts_fit"], "experts_held_out": identity["experts_held_out"],
        "novices": identity["novices"],
        "seeds": {"fit": [seeds[0], seeds[-1]], "score": [score_seeds[0], score_seeds[-1]],
                  "cma": settings.seed + 1, "split": settings.seed},
        "loss_definition": loss_definition(settings.loss),
        "best_during_fit": st["best"], "finalists": {k: {"params": finalists[k],
                                                          "fit_score": rescored[k]["loss"]}
                                                      for k in finalists},
        "chosen": chosen, "scores": scores, "history": st["history"],
        "at_range_edge": at_range_edge({"fit": {"params": best}}, space),
        "wall_s": wall, "fit_wall_s": st["wall_s"], "score_wall_s": score_wall,
        "kernel": jit.active(), "sha256": sha, "started_unix": started,
        "load_average_end": _load_average(),
    }
    (out / "fit.json").write_text(json.dumps(summary, indent=2) + "\n")
    card = {k: summary[k] for k in ("model", "cube", "params", "parameters", "settings",
                                    "experts_fit", "experts_held_out", "novices", "seeds",
                                    "loss_definition", "scores", "wall_s", "kernel", "sha256",
                                    "at_range_edge")}
    card["generations_run"] = st["generation"]
    card.update(machine_record(summary))
    (out / "human-fit.card.json").write_text(json.dumps(card, indent=2) + "\n")
    return summary


def expert_pairs(humans: Sequence[Trial]) -> list[str]:
    """The expert pairs among ``humans`` (``policies.compare.pair_label``), by number."""
    experts, _, _ = _split_humans(humans)
    labels = {pair_label(t) for t in experts}
    return sorted(labels, key=lambda label: (0, int(label.split()[1]), "")
                  if label.startswith("pair ") and label.split()[1].isdigit()
                  else (1, 0, label))


def leave_pair_out(
    humans: Sequence[Trial],
    config: TaskConfig,
    settings: FitSettings,
    out: Path,
    resume: bool = False,
    log: Callable[[str], None] | None = None,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Leave-one-pair-out cross-validation of the fit: per expert pair, ``fit`` with that
    pair held out (``FitSettings.holdout_pair``; ``settings.holdout`` unused) in
    OUT/pair-N/, and its scores on the held-out pair: the 7 measures' terms against that
    pair (the novice yardstick measured against it too), how many are closer than the
    novices, and the two-sample test of a classifier fitted on the other pairs (and the
    model's trials from their starts) scoring the pair's trials against the model's from the
    pair's starts. Writes OUT/lopo.json and OUT/lopo.txt; returns what lopo.json holds."""
    say = log or (lambda _line: None)
    pairs = expert_pairs(humans)
    if len(pairs) < 2:
        raise InputError(f"leave-one-pair-out needs at least 2 expert pairs, got {pairs}")
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, Any] = {}
    wall = 0.0
    for pair in pairs:
        say(f"--- {pair} held out")
        each = dataclasses.replace(settings, holdout_pair=pair)
        summary = fit(humans, config, each, out / pair.replace(" ", "-"), resume=resume,
                      log=log, ray_address=ray_address)
        held = summary["scores"]["held_out"]
        wall += summary["wall_s"]
        rows[pair] = {
            "experts_held_out": summary["experts_held_out"], "params": summary["params"],
            "sha256": summary["sha256"], "fit_loss": summary["scores"]["fit"]["loss"],
            "fit_c2st_accuracy": summary["scores"]["fit"]["c2st"].get("accuracy"),
            "held_out": {k: held[k] for k in ("loss", "terms", "closer_than_novices",
                                              "success_rate", "c2st")},
            "wall_s": summary["wall_s"],
        }
    settings_dict = dataclasses.asdict(settings)
    settings_dict.pop("holdout")
    settings_dict.pop("holdout_pair")
    result = {"settings": settings_dict, "config": config.to_dict(), "pairs": rows,
              "at_range_edge": at_range_edge(rows, settings.parameters), "wall_s": wall}
    (out / "lopo.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "lopo.txt").write_text(format_lopo(result) + "\n")
    return result


def card_leave_pair_out(lopo: dict[str, Any]) -> dict[str, Any]:
    """What a model's card says of its recipe's leave-one-pair-out cross-validation (from
    what ``leave_pair_out`` returns): per pair held out, the held-out loss, the measures
    closer than the novices, the two-sample accuracy with its interval, hit rates and p,
    success, and the features that gave that fit away most."""
    pairs = {}
    for pair, row in lopo["pairs"].items():
        h = row["held_out"]
        c = h["c2st"]
        pairs[pair] = {
            "experts_held_out": row["experts_held_out"], "loss": h["loss"],
            "closer_than_novices": h["closer_than_novices"], "success_rate": h["success_rate"],
            "c2st": {k: c.get(k) for k in ("accuracy", "ci95", "hit_rates", "p_permutation",
                                           "n", "skipped")},
            "gives_it_away": c.get("top_features", [])[:3], "sha256": row["sha256"]}
    return {"what": "the same recipe fitted once per expert pair with that pair held out, "
                    "scored on the pair left out (herding fit --leave-pair-out)",
            "pairs": pairs, "at_range_edge": lopo["at_range_edge"], "wall_s": lopo["wall_s"]}


EDGE = 0.02
"""A fitted value within this fraction of its range from a bound is at the range's edge."""


def at_range_edge(rows: dict[str, Any], space: Sequence[Param]) -> dict[str, list[str]]:
    """Per parameter at an edge (``EDGE``) in any fit: "PAIR: lo|hi (value)" entries."""
    out: dict[str, list[str]] = {}
    for pair, row in rows.items():
        for p in space:
            v = row["params"][p.name]
            u = (v - p.lo) / (p.hi - p.lo)
            if u <= EDGE or u >= 1 - EDGE:
                out.setdefault(p.name, []).append(
                    f"{pair}: {'lo' if u <= EDGE else 'hi'} ({v:.4g})")
    return out


def format_lopo(result: dict[str, Any]) -> str:
    """Leave-one-pair-out scores as text: per pair held out, its held-out loss, measures
    closer than the novices, the held-out two-sample accuracy with its interval and hit
    rates, and the features that give the model away most."""
    s = result["settings"]
    lines = [f"leave-one-pair-out fits ({s['space']} space, loss {s['loss']}, "
             f"{s['generations']} generations × {s['popsize']} candidates × {s['trials']} "
             f"trials, seed {s['seed']}); held-out scores: the 7 measures against the pair "
             "(W1 over the novice-to-pair yardstick; novices: 7.0), the two-sample test of a "
             "classifier fitted on the other pairs (balanced accuracy, 50% = chance)", ""]
    head = ["pair", "trials", "loss", "closer", "accuracy [95%]", "hits (experts, model)",
            "p", "success", "fit s"]
    table = []
    for pair, row in result["pairs"].items():
        h = row["held_out"]
        c = h["c2st"]
        table.append([pair, str(len(row["experts_held_out"])), f"{h['loss']:.2f}",
                      f"{h['closer_than_novices']}/{len(MEASURES)}",
                      f"{100 * c['accuracy']:.1f}% [{100 * c['ci95'][0]:.0f}, "
                      f"{100 * c['ci95'][1]:.0f}]",
                      f"{100 * c['hit_rates'][0]:.0f}%, {100 * c['hit_rates'][1]:.0f}%",
                      f"{c['p_permutation']:.3f}", f"{100 * h['success_rate']:.0f}%",
                      f"{row['wall_s']:.0f}"])
    widths = [max(len(r[i]) for r in [head, *table]) for i in range(len(head))]
    for r in [head, *table]:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(r, widths, strict=True))))
    lines.append("")
    for pair, row in result["pairs"].items():
        feats = ", ".join(f"{f['name']} {_short(f['median_model'])} vs "
                          f"{_short(f['median_experts'])} (AUC {f['auc']:.2f})"
                          for f in row["held_out"]["c2st"]["top_features"])
        lines.append(f"{pair}: model vs experts, most separating: {feats}")
    edge = result["at_range_edge"]
    lines += ["", "parameters at an edge of their range: " + (
        "; ".join(f"{k} ({', '.join(v)})" for k, v in edge.items()) if edge else "none")]
    return "\n".join(lines)


def _short(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


def machine_record(summary: dict[str, Any]) -> dict[str, Any]:
    """Where and under what load the fit ran (the wall time depends on both)."""
    import platform

    loads = [float(h["load"].split()[0]) for h in summary["history"]
             if h.get("load", "unknown") != "unknown"]
    return {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                        "numpy": np.__version__, "platform": platform.machine()},
            "load_average_1min_during_fit": {"min": min(loads), "max": max(loads),
                                             "mean": float(np.mean(loads))} if loads else None}


# ---------------------------------------------------------------------------- the command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``herding fit``."""
    d = FitSettings()
    parser.add_argument("--humans", required=True, help="folder of human trials (expert and "
                        "novice pairs, the lab's files or recordings)")
    parser.add_argument("--model", default=d.model, choices=["dpmp-coc"],
                        help="the model to fit (default dpmp-coc)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--preset", default="lab-2020", help="the experts' task (default "
                        "lab-2020)")
    parser.add_argument("--set", action="append", metavar="FIELD=VALUE",
                        help="change one task field (the task must stay the experts' layout)")
    parser.add_argument("--generations", type=int, default=d.generations,
                        help=f"CMA-ES generations (default {d.generations})")
    parser.add_argument("--popsize", type=int, default=d.popsize,
                        help=f"candidates per generation (default {d.popsize})")
    parser.add_argument("--trials", type=int, default=d.trials,
                        help=f"simulated trials per candidate (default {d.trials})")
    parser.add_argument("--holdout", type=int, default=d.holdout,
                        help=f"expert trials held out for the cross-validated score "
                        f"(default {d.holdout})")
    parser.add_argument("--score-trials", type=int, default=d.score_trials,
                        help=f"trials of the final scores (default {d.score_trials})")
    parser.add_argument("--sigma0", type=float, default=d.sigma0,
                        help=f"initial CMA-ES step per unit range (default {d.sigma0})")
    parser.add_argument("--seed", type=int, default=d.seed, help="seed of the split, the "
                        f"optimiser and the trials (default {d.seed})")
    parser.add_argument("--space", default=d.space, choices=list(SPACES),
                        help="the parameters fitted and their ranges: shipped (those of "
                        "trained/human-fit.json), wide (ranges widened where the data ask, "
                        "and b_theta, kappa_r), roles (wide and a role split between the two "
                        "herders) or phases (roles, and gamma and alpha_b of their own while "
                        "recovering a target); each reason in policies/fit.py (default "
                        f"{d.space})")
    parser.add_argument("--loss", default=d.loss, choices=list(LOSSES),
                        help="what is minimised: measures (the 7 measures over the novice "
                        "yardstick), measures+features (and the 27 trial features' distances, "
                        "speed and acceleration among them), measures+c2st (and the classifier "
                        f"two-sample test's accuracy) (default {d.loss})")
    parser.add_argument("--start", default=d.start, metavar="MODEL.json",
                        help="start the search from this fitted model's parameters (default: "
                        "the published values)")
    held = parser.add_mutually_exclusive_group()
    held.add_argument("--holdout-pair", type=int, metavar="N",
                      help="hold out the trials of expert pair N (instead of --holdout trials)")
    held.add_argument("--leave-pair-out", action="store_true",
                      help="first one fit per expert pair, each holding that pair out, in "
                      "OUT/pair-N/ (the held-out scores per pair in OUT/lopo.json and "
                      "OUT/lopo.txt), then the fit itself in OUT/, its card with those "
                      "scores (leave_pair_out)")
    parser.add_argument("--resume", action="store_true",
                        help="carry on from OUT/fit-state.pkl")
    add_ray_option(parser, "each generation's candidates")


def run(args: argparse.Namespace) -> int:
    """``herding fit``: returns the exit status."""
    from herding.config import preset
    from herding.humans import read_human_dir

    settings = FitSettings(model=args.model, generations=args.generations,
                           popsize=args.popsize, trials=args.trials, holdout=args.holdout,
                           score_trials=args.score_trials, sigma0=args.sigma0, seed=args.seed,
                           space=args.space, loss=args.loss,
                           holdout_pair="" if args.holdout_pair is None
                           else f"pair {args.holdout_pair}", start=args.start)
    settings.check()
    folder = Path(args.humans)
    if not folder.is_dir():
        raise InputError(f"--humans {folder}: not a folder")
    humans = read_human_dir(folder)
    out = Path(args.out)
    changes: dict[str, Any] = {}
    for item in args.set or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise InputError(f"--set {item!r}: expected FIELD=VALUE")
        try:
            changes[name] = json.loads(value)
        except json.JSONDecodeError:
            changes[name] = value
    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    lopo = None
    if args.leave_pair_out:
        split_experts(_split_humans(humans)[0], settings.holdout, settings.seed)  # the
        # fit on every pair, after the per-pair ones, must be possible before they begin
        lopo = leave_pair_out(humans, preset(args.preset, **changes), settings, out,
                              resume=args.resume, log=say, ray_address=args.ray)
        print(format_lopo(lopo))
        print(f"wrote {out / 'lopo.json'}, {out / 'lopo.txt'} and a fit per pair in "
              f"{out}/pair-N/ ({lopo['wall_s']:.0f} s); now the fit on every pair",
              file=sys.stderr)
    summary = fit(humans, preset(args.preset, **changes), settings, out, resume=args.resume,
                  log=say, ray_address=args.ray)
    if lopo is not None:
        card_path = out / "human-fit.card.json"
        card = json.loads(card_path.read_text())
        card["leave_pair_out"] = card_leave_pair_out(lopo)
        card_path.write_text(json.dumps(card, indent=2) + "\n")
    labels = {m.name: m.label for m in MEASURES}
    print(f"{'measure':<34} {'fit trials':>10} {'held out':>10}   (W1 / novice yardstick)")
    for m in labels:
        held = summary["scores"].get("held_out", {}).get("terms", {}).get(m)
        print(f"{labels[m]:<34} {summary['scores']['fit']['terms'][m]:>10.3f} "
              f"{'—' if held is None else f'{held:.3f}':>10}")
    held = summary["scores"].get("held_out")
    held_loss = "—" if held is None else f"{held['loss']:.3f}"
    print(f"{'loss (the novices: 7)':<34} {summary['scores']['fit']['loss']:>10.3f} "
          f"{held_loss:>10}")
    fit_c2st = summary["scores"]["fit"]["c2st"]
    held_c2st = "—" if held is None else f"{100 * held['c2st']['accuracy']:.1f}%"
    fit_acc = "—" if "skipped" in fit_c2st else f"{100 * fit_c2st['accuracy']:.1f}%"
    print(f"{'two-sample accuracy (50% = chance)':<34} {fit_acc:>10} {held_c2st:>10}")
    print(f"wrote {out / 'fit.json'}, {out / 'human-fit.json'} and {out / 'human-fit.card.json'}"
          f" ({summary['wall_s']:.0f} s)", file=sys.stderr)
    return 0
