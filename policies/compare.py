"""Agents against humans: the same behaviour measures on people and on herder models.

``compare`` takes human trials, split into expert and novice pairs by the drivers' type
(``herding.humans.human_group``), and agent names (``policies.registry``). Each agent drives
both herders of a pair on the task given (checked against the experts' recorded layout); its
trial i starts where expert trial i mod n started, targets and herders at rest where the
people had them, with seed ``seed + i``. Every trial, human or simulated, then goes through
``herding.measures.trial_measures``, and for each measure the Wasserstein-1 distance of each
group (novices, every agent) from the experts is taken, with a bootstrap interval that
resamples pairs, not trials (``policies.stats.cluster_resample``: people by their pair, an
agent's trials by the expert pair whose starts they had), since a pair's trials are not
independent of each other (the 49 expert trials of the lab data come from 5 pairs). The
novice–expert distance is the yardstick: an agent well below it on a measure behaves there more
like the experts than novices do.

Each group's differences from the experts are also tested, trials as the units
(``policies.stats``): success by Fisher's exact test with the difference's 95 % interval, every
measure (one value per trial: the median of its samples) and %OSC at 2, 4 and 8 s windows by a
permutation test with the difference of medians and Cliff's delta. Those treat trials as
independent; beside them, "success_by_pair" gives the difference of success rates with a 95 %
interval widened by the design effect of the pairs, and "completion_time_censored" completion
time with failures censored at the trial's duration (Kaplan–Meier medians, restricted means,
the log-rank test on trials, and the RMST difference's by-pair bootstrap interval, the one to
read).

A classifier two-sample test (``two_sample_tests``, on unless ``c2st=False``) asks whether a
classifier can tell a group's trials from the experts' by their trial-level features
(``herding.measures.features``; ``herding.measures.twosample``): cross-validated with folds that
keep every pair of people (and the agent's trials from one human start) on one side, balanced
accuracy with a bootstrap interval, a permutation p and each feature's univariate AUC. Then,
leaving out one expert pair at a time, a classifier fitted on the other pairs' trials (and the
agent's trials from their starts) scores the left-out pair's trials against the agent's trials
from that pair's starts, and the 7 measures' distances are taken against that pair alone.

``format_report`` prints the report; ``plot_distributions`` overlays each measure's
distribution functions (the W1 distance is the area between a group's curve and the experts');
``plot_c2st`` draws the two-sample tests.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import ConfigError, TaskConfig
from herding.errors import InputError
from herding.files import atomic_write
from herding.humans import human_group, lab_labels
from herding.measures import (
    MEASURES,
    OSC_WINDOW_S,
    bootstrap_distances,
    label_agreement,
    osc_fraction,
    pooled,
    pursued_targets,
    trial_measures,
    wasserstein,
)
from herding.measures.features import FEATURES, STEP_S, trial_features
from herding.measures.twosample import classifier_two_sample_test, held_out_test, univariate_auc
from herding.record import Trial, trial_from_rollout
from herding.rollout import run
from herding.world import WorldState, reset
from policies.evaluate import OSC_WINDOWS_S, _describe
from policies.registry import make
from policies.stats import (
    censored,
    cluster_resample,
    common_follow_up,
    compare_censored,
    compare_success,
    compare_success_by_design,
    compare_success_clustered,
    compare_values,
    compare_values_paired,
    is_paired,
    p_text,
    rmst,
)

__all__ = [
    "C2ST_PERMUTATIONS",
    "C2ST_REPEATS",
    "DEFAULT_AGENTS",
    "FREE_FIELDS",
    "TRIAL_MEASURES",
    "Comparison",
    "Group",
    "check_layout",
    "compare",
    "format_c2st",
    "format_report",
    "is_fitted_path",
    "make_agent",
    "measure_group",
    "pair_label",
    "plot_c2st",
    "plot_distributions",
    "require_fit_extra",
    "run_agent",
    "start_state",
    "tests_against_experts",
    "tests_between_agents",
    "two_sample_tests",
]

DEFAULT_AGENTS = ("dpmp", "dpmp-coc", "ts", "ad")
"""The herder models compared by default."""
FREE_FIELDS = frozenset({"herder_max_speed", "herder_start_y", "spawn_layout", "spawn_half_x",
                         "spawn_half_y", "spawn_hexagon_radius", "contact_friction"})
"""Task fields that may differ from the experts' files: the herders' speed limit (the agents
keep their own; a human file's is ``herding.humans.HUMAN_MAX_SPEED``), the start, which is
taken from the experts' trials, and the targets' contact friction, which a lab file cannot
state (its targets were Unity's spheres; ``herding calibrate`` measures what matches them)."""
TRIAL_MEASURES = ("completion_time", "osc", "switch_rate")
"""Measures with at most one sample per trial and herder, kept per trial in the report."""
INTERVAL = (2.5, 97.5)
"""Percentiles of the bootstrap replicates that bound the reported interval (95 %)."""
C2ST_REPEATS = 10
"""Random fold assignments of the two-sample test's cross-validation (its accuracy is their
mean)."""
C2ST_PERMUTATIONS = 100
"""Label permutations of the two-sample test (each runs the whole cross-validation again)."""
C2ST_TOP = 8
"""Features listed per comparison, by univariate AUC's distance from 0.5."""
PAIR_TOP = 4
"""How many of each left-out pair's most separating features the report shows (its JSON has
``C2ST_TOP``)."""
PAIR_MARKERS = ("v", "^", "s", "D", "P", "X", "<", ">")
"""Markers of the left-out expert pairs in ``plot_c2st``, in pair order."""


@dataclass
class Group:
    """Trials of one kind of pair: their measure samples and where they came from."""

    name: str
    kind: str
    """'human' or 'agent'."""
    samples: list[dict[str, np.ndarray]]
    """Per trial: measure name → samples (``trial_measures``)."""
    success: list[bool]
    sources: list[str]
    """Per trial: the file (humans) or 'seed N from FILE' (agents)."""
    drivers: list[dict[str, Any]] = field(default_factory=list)
    osc_by_window: dict[float, list[float]] = field(default_factory=dict)
    """Per window of ``OSC_WINDOWS_S`` (s): each trial's %OSC (NaN: no contained frame)."""
    features: np.ndarray = field(default_factory=lambda: np.zeros((0, len(FEATURES))))
    """(trials, len(FEATURES)) each trial's features (``herding.measures.features``)."""
    units: list[str] = field(default_factory=list)
    """Per trial, the unit of the two-sample test's grouping: people, their pair
    (``pair_label``); an agent, the human start it was played from."""
    pairs: list[str] = field(default_factory=list)
    """Per trial, the pair of people: their own, or (an agent) the pair whose start it had."""
    completion_s: list[float] = field(default_factory=list)
    """Per trial, the completion time, s (NaN: failed)."""
    duration_s: list[float] = field(default_factory=list)
    """Per trial, how long it was observed, s: a failure's censoring time."""
    seeds: list[int] = field(default_factory=list)
    """Per trial, an agent's seed (people: none)."""

    def of(self, measure: str) -> list[np.ndarray]:
        """Per trial, the samples of ``measure``."""
        return [s[measure] for s in self.samples]


@dataclass
class Comparison:
    """What ``compare`` found: the groups (experts first) and the JSON-ready report."""

    groups: list[Group]
    report: dict[str, Any]


def check_layout(config: TaskConfig, experts: Sequence[Trial]) -> None:
    """Raise ValueError unless ``config`` is the task of every expert trial (``FREE_FIELDS``
    aside), naming the file and the fields that differ."""
    want = config.to_dict()
    for trial in experts:
        name = trial.meta.get("file", "an expert trial")
        if trial.config is None:
            raise InputError(f"{name}: its layout makes no task ({trial.meta.get('config_error')})")
        got = trial.config.to_dict()
        diff = [f"{k} {want[k]!r} (task) vs {got[k]!r} (file)" for k in want
                if k not in FREE_FIELDS and want[k] != got[k]]
        if diff:
            raise InputError(f"the task differs from the experts' layout in {name}: "
                             + ", ".join(diff))


def pair_label(trial: Trial) -> str:
    """The pair of people of a human trial: "pair N" from the lab's pair number, else the file
    (a trial of unknown pair is a pair of its own)."""
    number = trial.meta.get("pair_num")
    return f"pair {number}" if number is not None else f"file {trial.meta.get('file')}"


def start_state(config: TaskConfig, seeds: np.ndarray, starts: Sequence[Trial]) -> WorldState:
    """``reset(config, seeds)`` with world i's targets and herders at rest where
    ``starts[i]`` had them in its first frame."""
    state = reset(config, seeds)
    return dataclasses.replace(
        state,
        target_pos=np.stack([t.target_pos[0] for t in starts]),
        herder_pos=np.stack([t.herder_pos[0] for t in starts]),
    )


FIT_EXTRA_HINT = ("install the fit extra (pip install -e '.[fit]', or pip install "
                  "scikit-learn cma)")
"""How to get the optional packages of ``herding fit`` and the two-sample test."""


def require_fit_extra(what: str, modules: Sequence[str] = ("sklearn",)) -> None:
    """Raise ConfigError naming the fit extra unless every module of ``modules`` imports;
    ``what`` says what needs them (e.g. "the classifier two-sample test (--c2st)")."""
    import importlib

    missing = []
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError:
            missing.append({"sklearn": "scikit-learn"}.get(module, module))
    if missing:
        raise ConfigError(f"{what} needs {' and '.join(missing)}, which is not installed: "
                          f"{FIT_EXTRA_HINT}")


def is_fitted_path(name: str) -> bool:
    """Whether an agent name is a fitted herder model file (``policies.fitted``, .json)."""
    return Path(name).suffix == ".json"


def make_agent(name: str) -> Any:
    """A controller by registry name, model-zip path, or fitted model file (.json; named by
    the file's stem in its recordings)."""
    if is_fitted_path(name):
        from policies.fitted import load_fitted

        return load_fitted(name, name=Path(name).stem)
    return make(name)


def run_agent(
    name: str,
    config: TaskConfig,
    starts: Sequence[Trial],
    seeds: Sequence[int],
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[Trial], list[dict[str, Any]]]:
    """Trials of the pair (name, name), world i from ``starts[i]`` with ``seeds[i]``, in one
    batch; and the two controllers' descriptions. name: as ``make_agent`` takes it."""
    controllers = [make_agent(name), make_agent(name)]
    drivers = [_describe(c) for c in controllers]
    seeds_arr = np.asarray(seeds)
    ro = run(config, seeds_arr, controllers, start=start_state(config, seeds_arr, starts),
             progress=progress)
    return [trial_from_rollout(ro, i, drivers) for i in range(len(seeds_arr))], drivers


def measure_group(
    name: str, kind: str, trials: Sequence[Trial], sources: Sequence[str],
    osc_window_s: float = OSC_WINDOW_S, drivers: list[dict[str, Any]] | None = None,
    units: Sequence[str] | None = None, pairs: Sequence[str] | None = None,
) -> Group:
    """The measures and features of every trial of one group (each trial with its own config).

    units, pairs: per trial (``Group``); default for people: their pair (``pair_label``).
    """
    samples = []
    features = []
    osc: dict[float, list[float]] = {w: [] for w in OSC_WINDOWS_S}
    for trial in trials:
        assert trial.config is not None  # checked by the caller (check_layout, the novices)
        done = trial.outcome["completion_time_s"]
        samples.append(trial_measures(trial.herder_pos, trial.target_pos, trial.time_s,
                                      trial.config, done, osc_window_s))
        features.append(trial_features(trial.herder_pos, trial.target_pos, trial.time_s,
                                       trial.config, done, osc_window_s))
        for w in OSC_WINDOWS_S:
            osc[w].append(float(osc_fraction(trial.herder_pos[:, None], trial.target_pos[:, None],
                                             np.array([trial.frames - 1]), trial.config, w)[0]))
    own = [pair_label(t) for t in trials]
    return Group(name, kind, samples, [bool(t.outcome["success"]) for t in trials],
                 list(sources), drivers or [], osc,
                 np.array(features).reshape(len(trials), len(FEATURES)),
                 list(units if units is not None else own),
                 list(pairs if pairs is not None else own),
                 [math.nan if t.outcome["completion_time_s"] is None
                  else float(t.outcome["completion_time_s"]) for t in trials],
                 [float(t.time_s[-1] - t.time_s[0]) for t in trials])


def _split_humans(humans: Sequence[Trial]) -> tuple[list[Trial], list[Trial], list[str]]:
    """(experts, novices, names of the trials that are neither)."""
    experts, novices, skipped = [], [], []
    for trial in humans:
        group = human_group(trial)
        if group == "expert":
            experts.append(trial)
        elif group == "novice":
            novices.append(trial)
        else:
            skipped.append(str(trial.meta.get("file")))
    return experts, novices, skipped


def _agreement(humans: Sequence[Trial]) -> dict[str, Any]:
    """How often the position rule for the pursued target agrees with the lab's labels."""
    agree = compared = 0
    for trial in humans:
        labels = lab_labels(trial)
        if labels is not None and trial.config is not None:
            a, n = label_agreement(pursued_targets(trial.herder_pos, trial.target_pos,
                                                   trial.config), labels)
            agree, compared = agree + a, compared + n
    return {"agreement": agree / compared if compared else None, "herder_frames": compared}


def _summary(values: np.ndarray) -> dict[str, Any]:
    if values.size == 0:
        return {"n": 0, "median": None, "q1": None, "q3": None, "mean": None, "sd": None}
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return {"n": int(values.size), "median": float(med), "q1": float(q1), "q3": float(q3),
            "mean": float(values.mean()),
            "sd": float(values.std(ddof=1)) if values.size > 1 else None}


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _interval(replicates: np.ndarray) -> list[float | None]:
    finite = replicates[np.isfinite(replicates)]
    if finite.size == 0:
        return [None, None]
    return [float(v) for v in np.percentile(finite, INTERVAL)]


def _group_report(g: Group) -> dict[str, Any]:
    return {
        "name": g.name,
        "kind": g.kind,
        "n_trials": len(g.samples),
        "success_rate": float(np.mean(g.success)) if g.success else None,
        "summary": {m.name: _summary(pooled(g.of(m.name))) for m in MEASURES},
        "per_trial": {m: [[float(v) for v in s[m]] for s in g.samples] for m in TRIAL_MEASURES},
        "sources": g.sources,
        "drivers": g.drivers,
    }


def _distances(groups: list[Group], replicates: int, seed: int
               ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Per measure: each group's W1 from the experts (groups[0]) with its interval (the
    bootstrap by pair, ``_bootstrap_by_pair``), and for each pair of agents the bootstrap
    difference of their distances (the same replicates)."""
    rng = np.random.default_rng(seed)
    experts, others = groups[0], groups[1:]
    agents = [i for i, g in enumerate(others) if g.kind == "agent"]
    distances: dict[str, Any] = {}
    contrasts: dict[str, Any] = {}
    for m in MEASURES:
        ref = experts.of(m.name)
        boot = _bootstrap_by_pair(experts, others, m.name, replicates, rng)
        point = [wasserstein(pooled(g.of(m.name)), pooled(ref)) for g in others]
        distances[m.name] = {g.name: {"w1": _finite(point[i]), "ci95": _interval(boot[:, i])}
                             for i, g in enumerate(others)}
        rows = []
        for a_pos, a in enumerate(agents):
            for b in agents[a_pos + 1:]:
                lo, hi = _interval(boot[:, a] - boot[:, b])
                closer = None
                if lo is not None and hi is not None and (lo > 0 or hi < 0):
                    closer = others[a].name if hi < 0 else others[b].name
                rows.append({"a": others[a].name, "b": others[b].name,
                             "difference": _finite(point[a] - point[b]), "ci95": [lo, hi],
                             "closer": closer})
        contrasts[m.name] = rows
    return distances, contrasts


def _bootstrap_by_pair(experts: Group, others: Sequence[Group], measure: str, replicates: int,
                       rng: np.random.Generator) -> np.ndarray:
    """(replicates, len(others)) the W1 distance of each group's ``measure`` from the experts'
    in each replicate, every group resampled by its pairs (``cluster_resample``), the
    experts first and then each group in order, independently; NaN where a draw pools no
    samples (e.g. only failed trials for completion time) or a group has no trials."""
    if replicates < 1:
        raise InputError(f"replicates must be >= 1, got {replicates}")
    ref, sets = experts.of(measure), [g.of(measure) for g in others]
    out = np.full((replicates, len(others)), np.nan)
    for r in range(replicates):
        drawn = pooled(ref, cluster_resample(experts.pairs, rng))
        for i, g in enumerate(others):
            if sets[i]:
                out[r, i] = wasserstein(pooled(sets[i], cluster_resample(g.pairs, rng)), drawn)
    return out


def _by_pair_against(g: Group, experts: Group, replicates: int, seed: int) -> dict[str, Any]:
    """g against the experts with pairs as the units: "success_by_pair", the difference of
    success rates with Newcombe's interval on the effective sizes (``compare_success_clustered``:
    a percentile bootstrap shows no variation where a group always succeeds); and
    "completion_time_censored", failures censored at their duration, up to τ =
    ``common_follow_up`` (s), ``compare_censored`` (trials as units) with the RMST
    difference's 95 % interval by the bootstrap by pair (percentiles ``INTERVAL`` of
    ``replicates``)."""
    ta, ea = censored(g.completion_s, np.asarray(g.duration_s))
    tb, eb = censored(experts.completion_s, np.asarray(experts.duration_s))
    tau = common_follow_up(ta, ea, tb, eb)
    out = compare_censored(ta, ea, tb, eb, tau, paired=False, seed=seed)
    rng = np.random.default_rng(seed)
    diffs = np.full(replicates, np.nan)
    for r in range(replicates):
        ia, ib = cluster_resample(g.pairs, rng), cluster_resample(experts.pairs, rng)
        diffs[r] = rmst(ta[ia], ea[ia], tau)[0] - rmst(tb[ib], eb[ib], tau)[0]
    out["rmst_difference_ci95_by_pair"] = _interval(diffs)
    out["bootstrap_replicates"] = replicates
    return {"completion_time_censored": out,
            "success_by_pair": compare_success_clustered(g.success, g.pairs, experts.success,
                                                         experts.pairs)}


def _per_trial(g: Group, measure: str) -> np.ndarray:
    """One value per trial: the median of its samples of ``measure`` (NaN if none)."""
    return np.array([float(np.median(v)) if v.size else np.nan for v in g.of(measure)])


def tests_against_experts(groups: Sequence[Group], seed: int, replicates: int = 500
                          ) -> dict[str, Any]:
    """Per group (not the experts, ``groups[0]``): success, each measure and %OSC at each
    window of ``OSC_WINDOWS_S`` against the experts' (``policies.stats``; trials as units),
    and, by pair (``_by_pair_against``, ``replicates`` bootstrap replicates), the success
    difference's interval and completion time censored at the trials' durations."""
    experts = groups[0]
    out = {}
    for g in groups[1:]:
        row = {"design": "unpaired, trials as units; success_by_pair and the RMST "
                         "difference's ci95_by_pair: pairs of people as units",
               "success": compare_success(g.success, experts.success),
               **_by_pair_against(g, experts, replicates, seed)}
        for m in MEASURES:
            row[m.name] = compare_values(_per_trial(g, m.name), _per_trial(experts, m.name), seed)
        for w in OSC_WINDOWS_S:
            row[f"osc_{w:g}s"] = compare_values(g.osc_by_window[w], experts.osc_by_window[w], seed)
        out[g.name] = row
    return out


def tests_between_agents(groups: Sequence[Group], seed: int) -> list[dict[str, Any]]:
    """Each pair of agents (a before b in ``groups``), a − b: paired where they played the
    same seeds from the same starts (``is_paired`` and the same starts, as ``compare`` runs
    them), else unpaired; success (paired: McNemar's exact p and the paired table), completion
    time censored at each trial's duration up to ``common_follow_up`` (``compare_censored``),
    and each measure per trial (the median of its samples; paired: the sign-flip p)."""
    agents = [g for g in groups if g.kind == "agent"]
    out = []
    for i, a in enumerate(agents):
        for b in agents[i + 1:]:
            paired = is_paired(a.seeds, b.seeds) and a.units == b.units
            values = compare_values_paired if paired else compare_values
            ta, ea = censored(a.completion_s, np.asarray(a.duration_s))
            tb, eb = censored(b.completion_s, np.asarray(b.duration_s))
            out.append({
                "a": a.name, "b": b.name, "design": "paired" if paired else "unpaired",
                "success": compare_success_by_design(a.success, b.success, paired),
                "completion_time_censored": compare_censored(
                    ta, ea, tb, eb, common_follow_up(ta, ea, tb, eb), paired, seed),
                **{m.name: values(_per_trial(a, m.name), _per_trial(b, m.name), seed)
                   for m in MEASURES}})
    return out


def _pair_key(label: str) -> tuple[int, int, str]:
    """Sort key: "pair N" by N, then other labels by name."""
    head, _, tail = label.partition(" ")
    return (0, int(tail), "") if head == "pair" and tail.isdigit() else (1, 0, label)


def _standardised_difference(a: np.ndarray, b: np.ndarray) -> float:
    """(mean of a − mean of b) / their pooled sd over the finite values (a side with one
    value adds nothing to the pooled variance: one expert trial of a pair against the
    agent's trials from its start is measured in the agent's sds); NaN if undefined."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 1 or b.size < 1 or a.size + b.size < 3:
        return float("nan")
    pooled_var = sum((x.size - 1) * x.var(ddof=1) for x in (a, b) if x.size > 1) / (
        a.size + b.size - 2)
    return float((a.mean() - b.mean()) / math.sqrt(pooled_var)) if pooled_var > 0 else float("nan")


def _top_features(auc: Sequence[float] | np.ndarray, experts: np.ndarray, group: np.ndarray
                  ) -> list[dict[str, Any]]:
    """The ``C2ST_TOP`` features whose univariate AUC is farthest from 0.5 (ties, e.g. many
    features separating perfectly, by the standardised difference of means), with both
    groups' medians and that difference (Cohen's d: group − experts, in pooled sds).
    experts, group: (trials, features) arrays."""
    d = [_standardised_difference(group[:, j], experts[:, j]) for j in range(len(FEATURES))]
    order = sorted((j for j in range(len(FEATURES)) if math.isfinite(auc[j])),
                   key=lambda j: (-abs(auc[j] - 0.5), -abs(d[j]) if math.isfinite(d[j]) else 0.0,
                                  j))
    rows = []
    for j in order[:C2ST_TOP]:
        medians = []
        for side in (experts, group):
            col = side[:, j]
            medians.append(_finite(float(np.median(col[np.isfinite(col)])))
                           if np.isfinite(col).any() else None)
        rows.append({"name": FEATURES[j].name, "label": FEATURES[j].label,
                     "unit": FEATURES[j].unit, "auc": float(auc[j]),
                     "cohens_d": _finite(d[j]), "median_experts": medians[0],
                     "median_group": medians[1]})
    return rows


def _pair_distances(ref: list[dict[str, np.ndarray]],
                    others: list[tuple[str, list[dict[str, np.ndarray]]]],
                    replicates: int, rng: np.random.Generator) -> dict[str, Any]:
    """Per measure, each of ``others`` (name, trials' samples) W1 from ``ref`` (one pair's
    trials) with its bootstrap interval: within one pair there are no pairs to resample, so
    this one resamples trials and describes that pair alone."""
    out: dict[str, Any] = {}
    for m in MEASURES:
        ref_m = [s[m.name] for s in ref]
        sets = [[s[m.name] for s in samples] for _, samples in others]
        boot = bootstrap_distances(ref_m, sets, replicates, rng)
        out[m.name] = {name: {"w1": _finite(wasserstein(pooled(sets[i]), pooled(ref_m))),
                              "ci95": _interval(boot[:, i])}
                       for i, (name, _) in enumerate(others)}
    return out


def _leave_one_pair_out(groups: Sequence[Group], seed: int, replicates: int,
                        permutations: int) -> dict[str, Any]:
    """Per expert pair: a classifier fitted without that pair's trials and without the agent's
    trials from its starts scores those against each other (``held_out_test``); and each
    measure's W1 of the novices and of the agent's trials from the pair's starts against the
    pair's trials alone."""
    experts = groups[0]
    novices = [g for g in groups[1:] if g.kind == "human"]
    agents = [g for g in groups[1:] if g.kind == "agent"]
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {}
    for pair in sorted(set(experts.pairs), key=_pair_key):
        e_in = np.array([p == pair for p in experts.pairs])
        ref = [s for s, keep in zip(experts.samples, e_in, strict=True) if keep]
        row: dict[str, Any] = {"experts": int(e_in.sum()), "c2st": {}, "agent_trials": {}}
        others: list[tuple[str, list[dict[str, np.ndarray]]]] = [
            (g.name, g.samples) for g in novices]
        for g in agents:
            a_in = np.array([p == pair for p in g.pairs])
            row["agent_trials"][g.name] = int(a_in.sum())
            others.append((g.name, [s for s, keep in zip(g.samples, a_in, strict=True) if keep]))
            if not a_in.any():
                row["c2st"][g.name] = {"skipped": "no trials of the agent from this pair's starts"}
                continue
            if e_in.all():
                row["c2st"][g.name] = {"skipped": "no other expert pair to fit on"}
                continue
            if a_in.all():
                row["c2st"][g.name] = {"skipped": "no agent trials from other pairs' starts"}
                continue
            x_train = np.vstack([experts.features[~e_in], g.features[~a_in]])
            y_train = np.r_[np.zeros(np.count_nonzero(~e_in), int),
                            np.ones(np.count_nonzero(~a_in), int)]
            x_test = np.vstack([experts.features[e_in], g.features[a_in]])
            y_test = np.r_[np.zeros(np.count_nonzero(e_in), int),
                           np.ones(np.count_nonzero(a_in), int)]
            units = [f"expert trial {i}" for i in np.flatnonzero(e_in)] + [
                f"{g.name}: {u}" for u, keep in zip(g.units, a_in, strict=True) if keep]
            row["c2st"][g.name] = {
                **held_out_test(x_train, y_train, x_test, y_test, units, seed,
                                permutations).to_dict(),
                "top_features": _top_features(univariate_auc(x_test, y_test),
                                              experts.features[e_in], g.features[a_in])}
        row["distances"] = _pair_distances(ref, others, replicates, rng)
        out[pair] = row
    return out


def two_sample_tests(
    groups: Sequence[Group], seed: int, repeats: int = C2ST_REPEATS,
    permutations: int = C2ST_PERMUTATIONS, replicates: int = 500,
) -> dict[str, Any]:
    """The classifier two-sample test of every group (not the experts, ``groups[0]``) against
    the experts, and the leave-one-expert-pair-out tests and distances (module docstring).

    The test's groups: people by pair (``Group.units``), an agent's trials by the start they
    were played from. A comparison a test cannot be run on (e.g. fewer than 2 pairs in a
    class) is reported with the reason ("skipped"). replicates: bootstrap replicates of the
    per-pair distances; permutations: also those of each left-out pair's test.
    """
    experts = groups[0]
    against: dict[str, Any] = {}
    for g in groups[1:]:
        x = np.vstack([experts.features, g.features])
        y = np.r_[np.zeros(len(experts.samples), int), np.ones(len(g.samples), int)]
        units = [f"experts: {u}" for u in experts.units] + [f"{g.name}: {u}" for u in g.units]
        try:
            result = classifier_two_sample_test(x, y, units, seed, repeats, permutations)
        except ValueError as exc:
            against[g.name] = {"skipped": str(exc)}
            continue
        against[g.name] = {**result.to_dict(), "top_features": _top_features(
            result.auc, experts.features, g.features)}
    return {
        "features": [dataclasses.asdict(f) for f in FEATURES],
        "settings": {"repeats": repeats, "permutations": permutations, "seed": seed,
                     "step_s": STEP_S, "classifier": "L2 logistic regression (C = 1) on "
                     "standardised features, classes weighted equally",
                     "accuracy": "balanced (mean of both classes' hit rates)"},
        "against_experts": against,
        "per_pair": _leave_one_pair_out(groups, seed, replicates, permutations),
    }


def compare(
    humans: Sequence[Trial],
    agents: Sequence[str],
    config: TaskConfig,
    trials: int,
    seed: int,
    osc_window_s: float = OSC_WINDOW_S,
    replicates: int = 500,
    preset: str | None = None,
    log: Callable[[str], None] | None = None,
    bar: Callable[[str], Callable[[int, int], None]] | None = None,
    c2st: bool = True,
    c2st_repeats: int = C2ST_REPEATS,
    c2st_permutations: int = C2ST_PERMUTATIONS,
) -> Comparison:
    """Measure the human trials, run ``trials`` trials of each agent pair, compare them.

    humans: the people's trials (expert and novice pairs; others are skipped and listed);
    config: the task the agents run (must be the experts' layout, see ``check_layout``);
    seed: agent trial i uses seed + i, and the bootstrap's generator is seeded with it.
    preset: the task's preset name, for the report.
    log: called with a line for each stage; bar(label): a frames-progress callback per agent.
    c2st: run the classifier two-sample tests (``two_sample_tests``) with ``c2st_repeats``
    and ``c2st_permutations``; the report's "c2st" is None without.
    Raises ValueError without expert trials or with a task that is not the experts', and
    ConfigError naming the fit extra when ``c2st`` is asked for without scikit-learn.
    """
    say = log or (lambda _line: None)
    if c2st:
        require_fit_extra("the classifier two-sample test (--c2st, on by default; --no-c2st "
                          "skips it)")
    if trials < 1:
        raise InputError(f"trials must be >= 1, got {trials}")
    if not agents:
        raise InputError("name at least one agent")
    experts, novices, skipped = _split_humans(humans)
    if not experts:
        raise InputError("no expert trials among the humans (a pair whose drivers both have "
                         "type 'human_expert')")
    check_layout(config, experts)
    for trial in novices:
        if trial.config is None:
            raise InputError(f"{trial.meta.get('file')}: its layout makes no task "
                             f"({trial.meta.get('config_error')})")
    names = [str(t.meta.get("file")) for t in experts]
    say(f"measuring {len(experts)} expert and {len(novices)} novice trials"
        + (f" ({len(skipped)} other trials skipped)" if skipped else ""))
    groups = [measure_group("experts", "human", experts, names, osc_window_s)]
    if novices:
        groups.append(measure_group("novices", "human", novices,
                                    [str(t.meta.get("file")) for t in novices], osc_window_s))
    seeds = list(range(seed, seed + trials))
    starts = [experts[i % len(experts)] for i in range(trials)]
    sources = [f"seed {s} from {names[i % len(experts)]}" for i, s in enumerate(seeds)]
    start_units = [f"start {names[i % len(experts)]}" for i in range(trials)]
    start_pairs = [groups[0].pairs[i % len(experts)] for i in range(trials)]
    for name in agents:
        say(f"running {name} + {name}: {trials} trials")
        runs, drivers = run_agent(name, config, starts, seeds,
                                  bar(f"{name} + {name}") if bar else None)
        groups.append(measure_group(name, "agent", runs, sources, osc_window_s, drivers,
                                    start_units, start_pairs))
        groups[-1].seeds = list(seeds)
    say(f"bootstrap: {replicates} replicates per measure")
    distances, contrasts = _distances(groups, replicates, seed)
    two_sample = None
    if c2st:
        say(f"classifier two-sample tests: {c2st_repeats} repeats, {c2st_permutations} "
            "permutations per comparison; then each expert pair left out")
        two_sample = two_sample_tests(groups, seed, c2st_repeats, c2st_permutations, replicates)
    report = {
        "preset": preset,
        "config": config.to_dict(),
        "osc_window_s": osc_window_s,
        "trials_per_agent": trials,
        "seeds": seeds,
        "bootstrap": {"replicates": replicates, "seed": seed, "percentiles": list(INTERVAL),
                      "resamples": "pairs of people (an agent's trials: by the expert pair "
                                   "whose starts they had)"},
        "humans": {"experts": len(experts), "novices": len(novices), "skipped": skipped},
        "pursuit_rule_vs_lab_labels": _agreement(humans),
        "measures": [dataclasses.asdict(m) for m in MEASURES],
        "groups": [_group_report(g) for g in groups],
        "distances": distances,
        "contrasts": contrasts,
        "tests_between_agents": tests_between_agents(groups, seed),
        "osc_by_window": {g.name: {f"{w:g}": _finite(float(np.nanmean(g.osc_by_window[w])))
                                   if np.isfinite(g.osc_by_window[w]).any() else None
                                   for w in OSC_WINDOWS_S} for g in groups},
        "tests_against_experts": tests_against_experts(groups, seed, replicates),
        "c2st": two_sample,
    }
    return Comparison(groups, report)


def _num(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


def _cell(d: dict[str, Any]) -> str:
    key = "w1" if "w1" in d else "difference"
    lo, hi = d["ci95"]
    return f"{_num(d[key])} [{_num(lo)}, {_num(hi)}]"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[c]) for r in [head, *rows]) for c in range(len(head))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                       for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip()
             for r in [head, *rows]]
    lines.insert(1, "-" * len(lines[0]))
    return lines


def format_report(report: dict[str, Any]) -> str:
    """The report as text: the groups, each measure's median and mean ± sd (sample sd of the
    pooled samples), the distances from the experts with their intervals, and which agent
    of each pair is closer."""
    groups = report["groups"]
    others = [g["name"] for g in groups[1:]]
    labels = {m["name"]: f"{m['label']} ({m['unit']})" for m in report["measures"]}
    rule = report["pursuit_rule_vs_lab_labels"]
    lines = [
        f"{report['humans']['experts']} expert and {report['humans']['novices']} novice trials; "
        f"{report['trials_per_agent']} trials per agent"
        + (f" on {report['preset']}" if report["preset"] else "") + f", seeds {report['seeds'][0]}–"
        f"{report['seeds'][-1]}; %OSC window {report['osc_window_s']:g} s",
    ]
    if rule["agreement"] is not None:
        lines.append(f"pursued target (nearest outside target within reach) agrees with the "
                     f"lab's labels on {100 * rule['agreement']:.1f}% of "
                     f"{rule['herder_frames']:,} labelled herder-frames")
    lines += ["", *_table(["group", "trials", "success"],
                          [[g["name"], str(g["n_trials"]), f"{100 * g['success_rate']:.1f}%"]
                           for g in groups])]
    cells: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
        ("median", lambda d: _num(d["median"])),
        ("mean ± sd", lambda d: "—" if d["mean"] is None
         else f"{_num(d['mean'])} ± {_num(d['sd'])}"))
    for title, cell in cells:
        lines += ["", f"{title} of each measure", *_table(
            ["measure", *[g["name"] for g in groups]],
            [[labels[m], *[cell(g["summary"][m]) for g in groups]] for m in labels])]
    yard = "novices" in others
    head = ["measure", *[f"{n} (yardstick)" if n == "novices" and yard else n for n in others]]
    lines += ["", f"distance from the experts: Wasserstein-1 [95% bootstrap interval over "
              f"pairs of people, {report['bootstrap']['replicates']} replicates], in the "
              "measure's unit",
              *_table(head, [[labels[m], *[_cell(report["distances"][m][n]) for n in others]]
                             for m in labels])]
    pairs = report["contrasts"][next(iter(labels))]
    if pairs:
        lines += ["", "distance of a minus distance of b (< 0: a is closer to the experts; "
                  "* where the interval excludes 0)", *_table(
                      ["measure", *[f"{p['a']} − {p['b']}" for p in pairs]],
                      [[labels[m], *[_cell(p) + ("*" if p["closer"] else " ")
                                     for p in report["contrasts"][m]]] for m in labels])]
    osc = report["osc_by_window"]
    lines += ["", "%OSC (mean over trials with contained frames, %) by spectral window",
              *_table(["window", *osc], [[f"{w} s", *["—" if osc[g][w] is None else
                                                       f"{100 * osc[g][w]:.1f}" for g in osc]]
                                         for w in next(iter(osc.values()))])]
    tests = report["tests_against_experts"]
    rows = [["success (Δ %, Fisher p)", *[
        f"{100 * t['success']['difference']:+.1f} {p_text(t['success']['p_fisher'])}"
        for t in tests.values()]]]
    if all("success_by_pair" in t for t in tests.values()):
        rows.append(["success, by pair (Δ % [95%])", *[
            f"{100 * b['difference']:+.1f} [{_signed_pct(b['ci95'][0])}, "
            f"{_signed_pct(b['ci95'][1])}]"
            for b in (t["success_by_pair"] for t in tests.values())]])
        rows.append(["time, failures censored (RMST Δ s [95% by pair], log-rank p)", *[
            f"{c['rmst_difference_s']:+.1f} [{_num(c['rmst_difference_ci95_by_pair'][0])}, "
            f"{_num(c['rmst_difference_ci95_by_pair'][1])}] {p_text(c['p_logrank'])}"
            for c in (t["completion_time_censored"] for t in tests.values())]])
        median = next(iter(tests.values()))["completion_time_censored"]["b"]["km_median_s"]
        rows.append([f"time, failures censored (KM median s; experts {_num(median['median'])})",
                     *[
            _num(t["completion_time_censored"]["a"]["km_median_s"]["median"])
            for t in tests.values()]])
    keys = [*labels, *[k for k in next(iter(tests.values())) if k.startswith("osc_")]]
    for key in keys:
        rows.append([labels.get(key, f"%OSC {key[4:]} window (fraction)"), *[
            "—" if t[key]["difference_of_medians"] is None else
            f"{_num(t[key]['difference_of_medians'])} δ={t[key]['cliffs_delta']:+.2f} "
            f"{p_text(t[key]['p_permutation'])}" for t in tests.values()]])
    lines += ["", "each group against the experts, trials as units: difference of medians, "
              "Cliff's delta, permutation p (success: difference and Fisher's exact p; "
              "p per comparison); the rows 'by pair' bootstrap pairs of people, not trials "
              "(the intervals to read: a pair's trials are not independent), and 'failures "
              "censored' count a failed trial as lasting at least its duration (restricted "
              "mean up to the shorter group's longest trial)", *_table(["measure", *tests], rows)]
    lines += _format_between_agents(report.get("tests_between_agents") or [], labels)
    if report.get("c2st"):
        lines += format_c2st(report["c2st"])
    return "\n".join(lines)


def _format_between_agents(tests: Sequence[dict[str, Any]], labels: dict[str, str]
                           ) -> list[str]:
    """The agents against each other: success (Δ, McNemar or Fisher p), the censored time's
    RMST difference [95 %] p, each measure's mean paired difference and sign-flip p (unpaired:
    the difference of medians and the permutation p)."""
    if not tests:
        return []

    def measure(d: dict[str, Any]) -> str:
        if d.get("p_sign_flip") is not None:
            return f"{_num(d['paired_mean_difference'])} {p_text(d['p_sign_flip'])}"
        if d["difference_of_medians"] is None:
            return "—"
        return f"{_num(d['difference_of_medians'])} {p_text(d['p_permutation'])}"

    rows = [["design", *[t["design"] for t in tests]],
            ["success (Δ %, McNemar / Fisher p)", *[
                f"{100 * t['success']['difference']:+.1f} "
                + p_text(t["success"].get("p_mcnemar", t["success"]["p_fisher"]))
                for t in tests]],
            ["time, failures censored (RMST Δ s [95%] p)", *[
                f"{c['rmst_difference_s']:+.1f} [{_num(c['rmst_difference_ci95'][0])}, "
                f"{_num(c['rmst_difference_ci95'][1])}] {p_text(c['p_rmst'])}"
                for c in (t["completion_time_censored"] for t in tests)]]]
    rows += [[labels[m], *[measure(t[m]) for t in tests]] for m in labels]
    return ["", "the agents against each other, a − b: paired where they played the same "
            "seeds from the same starts (McNemar; mean paired difference and sign-flip p over "
            "the trials both have), else unpaired (Fisher; difference of medians, "
            "permutation p)", *_table(["measure", *[f"{t['a']} − {t['b']}" for t in tests]],
                                      rows)]


def _signed_pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:+.1f}"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f}%"


def _accuracy_cell(d: dict[str, Any]) -> str:
    lo, hi = d["ci95"]
    return f"{_pct(d['accuracy'])} [{_pct(lo)}, {_pct(hi)}] {p_text(d['p_permutation'])}"


def format_c2st(c2st: dict[str, Any]) -> list[str]:
    """The two-sample tests as text lines: against the experts (accuracy, interval, p, the
    most separating features) and per expert pair left out (accuracy and the 7 measures)."""
    settings = c2st["settings"]
    lines = ["", f"classifier two-sample test against the experts: {len(c2st['features'])} "
             f"trial features (positions every {settings['step_s']:g} s), "
             f"{settings['classifier']}; folds keep each pair of people and each start of an "
             f"agent's trials on one side; balanced accuracy (50% = indistinguishable), mean "
             f"of {settings['repeats']} fold assignments [95% bootstrap interval over groups], "
             f"permutation p ({settings['permutations']} permutations of the labels between "
             "groups)"]
    rows = []
    for name, d in c2st["against_experts"].items():
        if "skipped" in d:
            rows.append([name, "—", "—", f"skipped: {d['skipped']}"])
            continue
        rows.append([name, f"{d['n'][0]} ({d['n_groups'][0]}) + {d['n'][1]} ({d['n_groups'][1]})",
                     str(d["folds"]), _accuracy_cell(d)])
    lines += _table(["group", "trials (groups): experts + group", "folds",
                     "accuracy [95%] p"], rows)
    for name, d in c2st["against_experts"].items():
        if "skipped" in d:
            continue
        lines += ["", f"{name}: the most separating features (univariate AUC = P({name} > "
                  "experts), 0.5 = none; d: difference of means in pooled sds)",
                  *_features_table(name, "experts", d["top_features"])]
    pairs = c2st["per_pair"]
    agents = list(dict.fromkeys(a for row in pairs.values() for a in row["c2st"]))
    if not pairs or not agents:
        return lines
    rows = []
    for pair, row in pairs.items():
        cells = [pair, str(row["experts"])]
        for a in agents:
            d = row["c2st"].get(a, {"skipped": "—"})
            cells.append(f"skipped: {d['skipped']}" if "skipped" in d else
                         f"{_accuracy_cell(d)} (hits {_pct(d['hit_rates'][0])}, "
                         f"{_pct(d['hit_rates'][1])}; n {d['n'][1]})")
        rows.append(cells)
    lines += ["", "each expert pair left out: a classifier fitted on the other pairs' trials and "
              "the agent's trials from their starts, scored on this pair's trials against the "
              "agent's trials from this pair's starts: balanced accuracy [95% bootstrap "
              "interval] permutation p (held-out labels permuted over the fixed predictions); "
              "hit rates on the experts and on the agent", *_table(["pair", "experts",
                                                                       *agents], rows)]
    for pair, row in pairs.items():
        for a, d in row["c2st"].items():
            if "top_features" in d:
                lines += ["", f"{pair} left out: what tells {a} from this pair (its trials from "
                          "the pair's starts against the pair's trials; AUC and d as above)",
                          *_features_table(a, pair, d["top_features"][:PAIR_TOP])]
    names = list(next(iter(pairs.values()))["distances"][MEASURES[0].name])
    for pair, row in pairs.items():
        head = ["measure", *[f"{n} (yardstick)" if n == "novices" else
                             f"{n} ({row['agent_trials'][n]} trials)" for n in names]]
        closer = []
        for n in names:
            if n == "novices" or "novices" not in names:
                continue
            count = sum(1 for m in MEASURES
                        if None not in (row["distances"][m.name][n]["w1"],
                                        row["distances"][m.name]["novices"]["w1"])
                        and row["distances"][m.name][n]["w1"]
                        < row["distances"][m.name]["novices"]["w1"])
            closer.append(f"{n} {count} of {len(MEASURES)}")
        lines += ["", f"{pair} left out ({row['experts']} expert trials): distance from this "
                  "pair's trials, Wasserstein-1 [95% bootstrap interval]"
                  + (f"; closer than the novices: {', '.join(closer)}" if closer else ""),
                  *_table(head, [[f"{m.label} ({m.unit})",
                                  *[_cell(row["distances"][m.name][n]) for n in names]]
                                 for m in MEASURES])]
    return lines


def _features_table(name: str, experts: str, features: Sequence[dict[str, Any]]) -> list[str]:
    """The rows of ``_top_features`` as a text table (``name``: the group's column,
    ``experts``: the experts' one)."""
    return _table(["feature", "unit", "AUC", "d", f"{experts} (median)", f"{name} (median)"],
                  [[f["label"], f["unit"], f"{f['auc']:.3f}",
                    "—" if f["cohens_d"] is None else f"{f['cohens_d']:+.1f}",
                    _num(f["median_experts"]), _num(f["median_group"])] for f in features])


def plot_c2st(c2st: dict[str, Any], path: str, title: str = "") -> None:
    """Left: each group's two-sample accuracy against the experts with its interval, the
    middle 95 % of its permuted accuracies (grey) and each left-out pair's accuracy (small
    markers). Right: the most separating features per group (by univariate AUC, written
    beside each bar), as the standardised difference of means."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    tested = {n: d for n, d in c2st["against_experts"].items() if "skipped" not in d}
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 0.9 * max(4, len(tested) * 2) + 1.5),
                                      gridspec_kw={"width_ratios": [1, 1.4]})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names = list(tested)
    for i, name in enumerate(names):
        d = tested[name]
        colour = "0.45" if name == "novices" else colours[i % len(colours)]
        if d["null_accuracies"]:
            lo, hi = np.percentile(d["null_accuracies"], INTERVAL)
            left.plot([100 * lo, 100 * hi], [i, i], color="0.8", lw=8, solid_capstyle="butt")
        left.errorbar([100 * d["accuracy"]], [i], color=colour, fmt="o", capsize=4,
                      xerr=[[100 * (d["accuracy"] - d["ci95"][0])],
                            [100 * (d["ci95"][1] - d["accuracy"])]])
        for k, row in enumerate(c2st["per_pair"].values()):
            held = row["c2st"].get(name)
            if held and "skipped" not in held:
                left.plot(100 * held["accuracy"], i + 0.15 + 0.07 * k, ls="", color=colour,
                          marker=PAIR_MARKERS[k % len(PAIR_MARKERS)], ms=5, alpha=0.8)
    left.axvline(50, color="black", lw=0.8, ls="--")
    left.set_yticks(range(len(names)), names)
    left.set_ylim(len(names) - 0.4, -0.7)
    left.set_xlim(0, 102)
    left.set_xlabel("balanced accuracy against the experts, % (50 = indistinguishable)")
    left.set_title("circle: cross-validated [95%]; grey: the middle 95% of the permuted\n"
                   "labels' accuracies; below: each expert pair left out", fontsize=9)
    pair_handles = [Line2D([], [], ls="", color="0.3", ms=5,
                           marker=PAIR_MARKERS[k % len(PAIR_MARKERS)], label=pair)
                    for k, pair in enumerate(c2st["per_pair"])]
    if pair_handles and names:
        left.legend(handles=pair_handles, fontsize=7, loc="upper left", title="left out",
                    title_fontsize=7)
    left.grid(alpha=0.3, axis="x")
    height = 0.8 / max(1, len(names))
    labels: list[str] = []
    for d in tested.values():
        for f in d["top_features"]:
            if f["label"] not in labels:
                labels.append(f["label"])
    index = {label: j for j, label in enumerate(labels)}
    for i, name in enumerate(names):
        colour = "0.45" if name == "novices" else colours[i % len(colours)]
        feats = tested[name]["top_features"]
        right.barh([index[f["label"]] + (i - (len(names) - 1) / 2) * height for f in feats],
                   [0.0 if f["cohens_d"] is None else f["cohens_d"] for f in feats],
                   height=height, color=colour, label=name)
        for f in feats:
            if f["cohens_d"] is not None:
                right.annotate(f"{f['auc']:.2f}", (f["cohens_d"], index[f["label"]]
                                                   + (i - (len(names) - 1) / 2) * height),
                               textcoords="offset points", va="center", fontsize=6,
                               xytext=(3 if f["cohens_d"] >= 0 else -3, 0),
                               ha="left" if f["cohens_d"] >= 0 else "right")
    right.axvline(0, color="black", lw=0.8)
    right.set_yticks(range(len(labels)), labels, fontsize=7)
    right.invert_yaxis()
    right.set_xlabel("difference of means, group − experts, in pooled sds (Cohen's d)")
    right.set_title("the most separating features (by univariate AUC, written beside each "
                    "bar)", fontsize=9)
    if names:
        right.legend(fontsize=8, loc="best")
    right.grid(alpha=0.3, axis="x")
    fig.suptitle(title or "Classifier two-sample tests against the experts", fontsize=11)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120))
    plt.close(fig)


def plot_distributions(groups: Sequence[Group], path: str, title: str = "") -> None:
    """One panel per measure: the empirical distribution function of each group's pooled
    samples (experts in black, novices dashed grey, agents in colour)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    cols = 4
    rows = math.ceil((len(MEASURES) + 1) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 2.9 * rows))
    flat = np.atleast_1d(axes).ravel()
    colours = iter(plt.rcParams["axes.prop_cycle"].by_key()["color"])
    style: dict[str, dict[str, Any]] = {}
    for g in groups:
        if g.name == "experts":
            style[g.name] = {"color": "black", "lw": 2.2}
        elif g.kind == "human":
            style[g.name] = {"color": "0.55", "lw": 1.8, "ls": "--"}
        else:
            style[g.name] = {"color": next(colours), "lw": 1.3}
    for ax, m in zip(flat, MEASURES, strict=False):
        for g in groups:
            x = np.sort(pooled(g.of(m.name)))
            if x.size:
                ax.step(np.r_[x[0], x], np.r_[0.0, np.arange(1, x.size + 1) / x.size],
                        where="post", **style[g.name])
        ax.set_title(m.label, fontsize=10)
        ax.set_xlabel(m.unit, fontsize=9)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    flat[0].set_ylabel("fraction of samples ≤ x")
    for ax in flat[len(MEASURES):]:
        ax.axis("off")
    handles = [Line2D([], [], **style[g.name]) for g in groups]
    flat[-1].legend(handles, [f"{g.name} ({len(g.samples)})" for g in groups], loc="center",
                    fontsize=9, title="group (trials)")
    fig.suptitle(title or "Distributions of the behaviour measures", fontsize=11)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120))
    plt.close(fig)
