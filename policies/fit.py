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
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from herding import kernels
from herding.config import TaskConfig
from herding.dynamics import step
from herding.measures import MEASURES, pooled, trial_measures, wasserstein
from herding.record import Trial
from herding.rollout import command
from herding.world import WorldState
from policies.compare import _split_humans, check_layout, measure_group, start_state
from policies.dpmp import DPMPCOC, DPMPParams
from policies.fitted import model_document, write_model
from policies.sweep import add_ray_option, connect, map_jobs

__all__ = ["PARAMETERS", "FitSettings", "Param", "add_arguments", "fit", "loss_terms", "run"]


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
"""What is fitted: DPMP/COC parameters, the start delay and the selection's look-ahead."""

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

    def check(self) -> None:
        for name in ("generations", "popsize", "trials", "score_trials"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r}: must be >= 1")
        if self.popsize < 2:
            raise ValueError("popsize must be >= 2 (CMA-ES needs a population)")
        if self.holdout < 0:
            raise ValueError(f"holdout={self.holdout!r}: must be >= 0")
        if self.model != "dpmp-coc":
            raise ValueError(f"model {self.model!r}: only dpmp-coc is fitted")
        if self.cube not in DPMPCOC.CUBES:
            raise ValueError(f"cube={self.cube!r}: choose one of {DPMPCOC.CUBES}")
        if not 0 < self.sigma0 <= 1:
            raise ValueError(f"sigma0={self.sigma0!r}: must be in (0, 1]")
        if self.seed < 0:
            raise ValueError(f"seed={self.seed!r}: must be >= 0")


# ---------------------------------------------------------------------------- parameters
def to_params(x: Sequence[float]) -> dict[str, float]:
    """Search coordinates in [0, 1] (clipped) → parameter values."""
    out = {}
    for p, v in zip(PARAMETERS, x, strict=True):
        out[p.name] = float(p.lo + min(max(float(v), 0.0), 1.0) * (p.hi - p.lo))
    return out


def to_unit(params: dict[str, float]) -> list[float]:
    """Parameter values → search coordinates in [0, 1] (values outside a range clipped)."""
    return [min(max((params[p.name] - p.lo) / (p.hi - p.lo), 0.0), 1.0) for p in PARAMETERS]


def start_params(model: str = "dpmp-coc") -> dict[str, float]:
    """The model's published values of the fitted parameters (where the search starts)."""
    base = DPMPCOC.default_params if model == "dpmp-coc" else DPMPParams()
    return {p.name: float(getattr(base, p.name)) for p in PARAMETERS}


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
             starts: Sequence[Trial], seeds: Sequence[int], ray_address: str | None = None
             ) -> list[list[dict[str, np.ndarray]]]:
    """Per candidate, the measure samples of its trials: world i of each candidate starts at
    ``starts[i]`` with ``seeds[i]``. All candidates run in one batch; with ``ray_address``,
    each candidate is a Ray task on that cluster (``policies.sweep``), with the same samples
    (a candidate's worlds are the ones it would have alone)."""
    start = start_state(config, np.asarray(seeds, dtype=np.int64), starts)
    if ray_address is None:
        return _simulate_batch((list(candidates), settings, config, start))
    jobs = [([c], settings, config, start) for c in candidates]
    return [block[0] for block in map_jobs(_simulate_batch, jobs, ray_address)]


def _simulate_batch(job: tuple[list[dict[str, float]], FitSettings, TaskConfig, WorldState]
                    ) -> list[list[dict[str, np.ndarray]]]:
    """``simulate``'s batch, job = (candidates, settings, task, the n start worlds): every
    candidate's herders on a copy of the start worlds, all in one batch."""
    candidates, settings, config, start = job
    n = start.batch
    herders = [Population([DPMPCOC(cube=settings.cube, **c) for c in candidates], n)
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
            samples.append(s)
        out.append(samples)
    return out


def reference(experts: Sequence[Trial], novices: Sequence[Trial]) -> dict[str, Any]:
    """The experts' pooled samples and the novice yardstick per measure."""
    ex = measure_group("experts", "human", experts, [""] * len(experts))
    nov = measure_group("novices", "human", novices, [""] * len(novices))
    pools = {m.name: pooled(ex.of(m.name)) for m in MEASURES}
    yard = {m.name: wasserstein(pooled(nov.of(m.name)), pools[m.name]) for m in MEASURES}
    for name, value in yard.items():
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"the novice–expert distance on {name} is {value}: no yardstick "
                             "(the novices or experts give that measure no sample)")
    return {"pools": pools, "yardstick": yard}


def loss_terms(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any]
               ) -> dict[str, float]:
    """Per measure, W1(candidate, experts) / W1(novices, experts) (EMPTY_TERM where the
    candidate gives no sample)."""
    terms = {}
    for m in MEASURES:
        d = wasserstein(pooled([s[m.name] for s in samples]), ref["pools"][m.name])
        terms[m.name] = d / ref["yardstick"][m.name] if math.isfinite(d) else EMPTY_TERM
    return terms


def score(samples: Sequence[dict[str, np.ndarray]], ref: dict[str, Any]) -> dict[str, Any]:
    """Loss, its terms, the raw W1 distances and the success rate of one candidate's trials."""
    terms = loss_terms(samples, ref)
    w1 = {m: terms[m] * ref["yardstick"][m] if terms[m] != EMPTY_TERM else None for m in terms}
    return {"loss": float(sum(terms.values())), "terms": terms, "w1": w1,
            "yardstick": ref["yardstick"],
            "closer_than_novices": int(sum(v < 1.0 for v in terms.values())),
            "success_rate": float(np.mean([s["success"][0] for s in samples]))}


# ---------------------------------------------------------------------------- the fit
def split_experts(experts: Sequence[Trial], holdout: int, seed: int
                  ) -> tuple[list[Trial], list[Trial]]:
    """(fit trials, held-out trials): ``holdout`` experts picked by the seed; both in file
    order."""
    if holdout >= len(experts):
        raise ValueError(f"holdout={holdout}: only {len(experts)} expert trials; at least one "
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
    import cma

    say = log or (lambda _line: None)
    settings.check()
    if ray_address is not None:
        connect(ray_address)  # an unreachable cluster is an error before anything is written
    experts, novices, _ = _split_humans(humans)
    if not experts:
        raise ValueError("no expert trials among the humans")
    if not novices:
        raise ValueError("no novice trials among the humans: the loss needs the novice "
                         "yardstick")
    check_layout(config, experts)
    fit_on, held_out = split_experts(experts, settings.holdout, settings.seed)
    ref_fit = reference(fit_on, novices)
    seeds = list(range(settings.seed, settings.seed + settings.trials))
    starts = [fit_on[i % len(fit_on)] for i in range(settings.trials)]
    same = {k: v for k, v in dataclasses.asdict(settings).items() if k != "generations"}
    identity = {  # what a resumed fit must share (it may run more generations)
        "settings": same, "config": config.to_dict(),
        "experts_fit": [_name(t) for t in fit_on], "experts_held_out": [_name(t) for t in held_out],
        "novices": [_name(t) for t in novices],
        "parameters": [dataclasses.asdict(p) for p in PARAMETERS],
    }
    key = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "fit-state.pkl"
    started = time.time()
    if resume and state_path.exists():
        with open(state_path, "rb") as fh:
            st = pickle.load(fh)
        if st["key"] != key:
            raise ValueError(f"{state_path}: a fit with other humans, settings or parameters; "
                             "start afresh in another --out (or without --resume)")
        np.random.set_state(st["np_random"])  # noqa: NPY002 (cma draws from it)
        st["es"].opts["maxiter"] = settings.generations
        say(f"resuming at generation {st['generation']} of {settings.generations}")
    else:
        x0 = to_unit(start_params(settings.model))
        es = cma.CMAEvolutionStrategy(x0, settings.sigma0, {
            "seed": settings.seed + 1, "popsize": settings.popsize, "bounds": [0.0, 1.0],
            "verbose": -9, "maxiter": settings.generations,
        })
        st = {"key": key, "es": es, "generation": 0, "history": [], "best": None,
              "wall_s": 0.0, "np_random": np.random.get_state()}  # noqa: NPY002
    es = st["es"]
    say(f"fitting {len(PARAMETERS)} parameters of {settings.model} on {len(fit_on)} expert "
        f"trials ({len(held_out)} held out), {len(novices)} novice trials as the yardstick; "
        f"{settings.popsize} candidates × {settings.trials} trials a generation, "
        f"{settings.generations} generations; kernel {kernels.active()}; "
        f"load average {_load_average()}")
    while st["generation"] < settings.generations:
        t0 = time.perf_counter()
        xs = es.ask()
        cands = [to_params(x) for x in xs]
        results = [score(s, ref_fit) for s in simulate(cands, settings, config, starts, seeds,
                                                       ray_address)]
        losses = [r["loss"] for r in results]
        es.tell(xs, losses)
        k = int(np.argmin(losses))
        if st["best"] is None or losses[k] < st["best"]["loss"]:
            st["best"] = {"loss": losses[k], "params": cands[k], "generation": st["generation"],
                          "terms": results[k]["terms"], "success_rate": results[k]["success_rate"]}
        st["generation"] += 1
        wall = time.perf_counter() - t0
        st["wall_s"] += wall
        st["history"].append({"generation": st["generation"], "best": losses[k],
                              "median": float(np.median(losses)), "sigma": float(es.sigma),
                              "best_so_far": st["best"]["loss"], "wall_s": wall,
                              "load": _load_average()})
        st["np_random"] = np.random.get_state()  # noqa: NPY002
        _atomic_pickle(state_path, st)
        say(f"generation {st['generation']:>3}/{settings.generations}: best {losses[k]:.3f} "
            f"(success {100 * results[k]['success_rate']:.0f}%), median "
            f"{np.median(losses):.3f}, best so far {st['best']['loss']:.3f}, σ {es.sigma:.3f}, "
            f"{wall:.1f} s")

    # The pick: the best candidate seen and CMA-ES's mean (less favoured by the noise of one
    # evaluation), scored again on fresh seeds from the fit's starts; the lower one is kept.
    # Then the cross-validated score: the same fresh seeds from the held-out starts.
    t0 = time.perf_counter()
    n = settings.score_trials
    score_seeds = list(range(settings.seed + 100_000, settings.seed + 100_000 + n))
    fit_starts = [fit_on[i % len(fit_on)] for i in range(n)]
    finalists = {"best": st["best"]["params"], "mean": to_params(es.mean)}
    rescored = {k: score(r, ref_fit) for k, r in zip(
        finalists, simulate(list(finalists.values()), settings, config, fit_starts,
                            score_seeds, ray_address), strict=True)}
    chosen = min(rescored, key=lambda k: rescored[k]["loss"])
    best = finalists[chosen]
    scores = {"fit": rescored[chosen]}
    say(f"fresh seeds, the fit's trials: best candidate {rescored['best']['loss']:.3f}, "
        f"CMA-ES mean {rescored['mean']['loss']:.3f}: keeping the {chosen}")
    if held_out:
        ref_held = reference(held_out, novices)
        scores["held_out"] = score(simulate([best], settings, config,
                                            [held_out[i % len(held_out)] for i in range(n)],
                                            score_seeds, ray_address)[0], ref_held)
    score_wall = time.perf_counter() - t0
    wall = st["wall_s"] + score_wall
    say(f"score on the fit's trials: {scores['fit']['loss']:.3f}"
        + (f"; on the held-out trials: {scores['held_out']['loss']:.3f}" if held_out else "")
        + f" (the novices: {len(MEASURES)}.0); fit {wall:.0f} s")

    doc = model_document(settings.model, {**dataclasses.asdict(DPMPCOC.default_params), **best},
                         settings.cube)
    sha = write_model(out / "human-fit.json", doc)
    summary = {
        "model": settings.model, "cube": settings.cube, "params": best,
        "parameters": [dataclasses.asdict(p) for p in PARAMETERS],
        "start_params": start_params(settings.model),
        "settings": dataclasses.asdict(settings), "config": config.to_dict(),
        "experts_fit": identity["experts_fit"], "experts_held_out": identity["experts_held_out"],
        "novices": identity["novices"],
        "seeds": {"fit": [seeds[0], seeds[-1]], "score": [score_seeds[0], score_seeds[-1]],
                  "cma": settings.seed + 1, "split": settings.seed},
        "loss_definition": "sum over the 7 measures of W1(agent, experts) / W1(novices, "
                           "experts); failed trials' completion times censored at the trial "
                           f"length; a measure with no sample scores {EMPTY_TERM}",
        "best_during_fit": st["best"], "finalists": {k: {"params": finalists[k],
                                                          "fit_score": rescored[k]["loss"]}
                                                      for k in finalists},
        "chosen": chosen, "scores": scores, "history": st["history"],
        "wall_s": wall, "fit_wall_s": st["wall_s"], "score_wall_s": score_wall,
        "kernel": kernels.active(), "sha256": sha, "started_unix": started,
        "load_average_end": _load_average(),
    }
    (out / "fit.json").write_text(json.dumps(summary, indent=2) + "\n")
    card = {k: summary[k] for k in ("model", "cube", "params", "parameters", "settings",
                                    "experts_fit", "experts_held_out", "novices", "seeds",
                                    "loss_definition", "scores", "wall_s", "kernel", "sha256")}
    card["generations_run"] = st["generation"]
    card.update(machine_record(summary))
    (out / "human-fit.card.json").write_text(json.dumps(card, indent=2) + "\n")
    return summary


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
    parser.add_argument("--resume", action="store_true",
                        help="carry on from OUT/fit-state.pkl")
    add_ray_option(parser, "each generation's candidates")


def run(args: argparse.Namespace) -> int:
    """``herding fit``: returns the exit status."""
    from herding.config import preset
    from herding.humans import read_human_dir

    settings = FitSettings(model=args.model, generations=args.generations,
                           popsize=args.popsize, trials=args.trials, holdout=args.holdout,
                           score_trials=args.score_trials, sigma0=args.sigma0, seed=args.seed)
    settings.check()
    folder = Path(args.humans)
    if not folder.is_dir():
        raise ValueError(f"--humans {folder}: not a folder")
    humans = read_human_dir(folder)
    out = Path(args.out)
    changes: dict[str, Any] = {}
    for item in args.set or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE")
        try:
            changes[name] = json.loads(value)
        except json.JSONDecodeError:
            changes[name] = value
    summary = fit(humans, preset(args.preset, **changes), settings, out, resume=args.resume,
                  log=lambda line: print(line, file=sys.stderr, flush=True),
                  ray_address=args.ray)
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
    print(f"wrote {out / 'fit.json'}, {out / 'human-fit.json'} and {out / 'human-fit.card.json'}"
          f" ({summary['wall_s']:.0f} s)", file=sys.stderr)
    return 0
