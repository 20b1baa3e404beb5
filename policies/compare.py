"""Agents against humans: the same behaviour measures on people and on herder models.

``compare`` takes human trials, split into expert and novice pairs by the drivers' type
(``herding.humans.human_group``), and agent names (``policies.registry``). Each agent drives
both herders of a pair on the task given (checked against the experts' recorded layout); its
trial i starts where expert trial i mod n started, targets and herders at rest where the
people had them, with seed ``seed + i``. Every trial, human or simulated, then goes through
``herding.measures.trial_measures``, and for each measure the Wasserstein-1 distance of each
group (novices, every agent) from the experts is taken, with a bootstrap interval over trials
(``herding.measures.distance``). The novice–expert distance is the yardstick: an agent well
below it on a measure behaves there more like the experts than novices do.

``format_report`` prints the report; ``plot_distributions`` overlays each measure's
distribution functions (the W1 distance is the area between a group's curve and the experts').
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.files import atomic_write
from herding.humans import human_group, lab_labels
from herding.measures import (
    MEASURES,
    OSC_WINDOW_S,
    bootstrap_distances,
    label_agreement,
    pooled,
    pursued_targets,
    trial_measures,
    wasserstein,
)
from herding.record import Trial, trial_from_rollout
from herding.rollout import run
from herding.world import WorldState, reset
from policies.evaluate import _describe
from policies.registry import make

__all__ = [
    "DEFAULT_AGENTS",
    "FREE_FIELDS",
    "TRIAL_MEASURES",
    "Comparison",
    "Group",
    "check_layout",
    "compare",
    "format_report",
    "measure_group",
    "plot_distributions",
    "run_agent",
    "start_state",
]

DEFAULT_AGENTS = ("dpmp", "dpmp-coc", "ts", "ad")
"""The herder models compared by default."""
FREE_FIELDS = frozenset({"herder_max_speed", "herder_start_y", "spawn_layout", "spawn_half_x",
                         "spawn_half_y", "spawn_hexagon_radius"})
"""Task fields that may differ from the experts' files: the herders' speed limit (the agents
keep their own; a human file's is ``herding.humans.HUMAN_MAX_SPEED``) and the start, which is
taken from the experts' trials."""
TRIAL_MEASURES = ("completion_time", "osc", "switch_rate")
"""Measures with at most one sample per trial and herder, kept per trial in the report."""
INTERVAL = (2.5, 97.5)
"""Percentiles of the bootstrap replicates that bound the reported interval (95 %)."""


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
            raise ValueError(f"{name}: its layout makes no task ({trial.meta.get('config_error')})")
        got = trial.config.to_dict()
        diff = [f"{k} {want[k]!r} (task) vs {got[k]!r} (file)" for k in want
                if k not in FREE_FIELDS and want[k] != got[k]]
        if diff:
            raise ValueError(f"the task differs from the experts' layout in {name}: "
                             + ", ".join(diff))


def start_state(config: TaskConfig, seeds: np.ndarray, starts: Sequence[Trial]) -> WorldState:
    """``reset(config, seeds)`` with world i's targets and herders at rest where
    ``starts[i]`` had them in its first frame."""
    state = reset(config, seeds)
    return dataclasses.replace(
        state,
        target_pos=np.stack([t.target_pos[0] for t in starts]),
        herder_pos=np.stack([t.herder_pos[0] for t in starts]),
    )


def run_agent(
    name: str,
    config: TaskConfig,
    starts: Sequence[Trial],
    seeds: Sequence[int],
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[Trial], list[dict[str, Any]]]:
    """Trials of the pair (name, name), world i from ``starts[i]`` with ``seeds[i]``, in one
    batch; and the two controllers' descriptions."""
    controllers = [make(name), make(name)]
    drivers = [_describe(c) for c in controllers]
    seeds_arr = np.asarray(seeds)
    ro = run(config, seeds_arr, controllers, start=start_state(config, seeds_arr, starts),
             progress=progress)
    return [trial_from_rollout(ro, i, drivers) for i in range(len(seeds_arr))], drivers


def measure_group(
    name: str, kind: str, trials: Sequence[Trial], sources: Sequence[str],
    osc_window_s: float = OSC_WINDOW_S, drivers: list[dict[str, Any]] | None = None,
) -> Group:
    """The measures of every trial of one group (each trial with its own config)."""
    samples = []
    for trial in trials:
        assert trial.config is not None  # checked by the caller (check_layout, the novices)
        samples.append(trial_measures(trial.herder_pos, trial.target_pos, trial.time_s,
                                      trial.config, trial.outcome["completion_time_s"],
                                      osc_window_s))
    return Group(name, kind, samples, [bool(t.outcome["success"]) for t in trials],
                 list(sources), drivers or [])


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


def _distances(groups: list[Group], replicates: int, seed: int) -> tuple[dict, dict]:
    """Per measure: each group's W1 from the experts (groups[0]) with its interval, and for
    each pair of agents the paired-bootstrap difference of their distances."""
    rng = np.random.default_rng(seed)
    experts, others = groups[0], groups[1:]
    agents = [i for i, g in enumerate(others) if g.kind == "agent"]
    distances: dict[str, Any] = {}
    contrasts: dict[str, Any] = {}
    for m in MEASURES:
        ref = experts.of(m.name)
        boot = bootstrap_distances(ref, [g.of(m.name) for g in others], replicates, rng)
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
) -> Comparison:
    """Measure the human trials, run ``trials`` trials of each agent pair, compare them.

    humans: the people's trials (expert and novice pairs; others are skipped and listed);
    config: the task the agents run (must be the experts' layout, see ``check_layout``);
    seed: agent trial i uses seed + i, and the bootstrap's generator is seeded with it.
    preset: the task's preset name, for the report.
    log: called with a line for each stage; bar(label): a frames-progress callback per agent.
    Raises ValueError without expert trials or with a task that is not the experts'.
    """
    say = log or (lambda _line: None)
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if not agents:
        raise ValueError("name at least one agent")
    experts, novices, skipped = _split_humans(humans)
    if not experts:
        raise ValueError("no expert trials among the humans (a pair whose drivers both have "
                         "type 'human_expert')")
    check_layout(config, experts)
    for trial in novices:
        if trial.config is None:
            raise ValueError(f"{trial.meta.get('file')}: its layout makes no task "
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
    for name in agents:
        say(f"running {name} + {name}: {trials} trials")
        runs, drivers = run_agent(name, config, starts, seeds,
                                  bar(f"{name} + {name}") if bar else None)
        groups.append(measure_group(name, "agent", runs, sources, osc_window_s, drivers))
    say(f"bootstrap: {replicates} replicates per measure")
    distances, contrasts = _distances(groups, replicates, seed)
    report = {
        "preset": preset,
        "config": config.to_dict(),
        "osc_window_s": osc_window_s,
        "trials_per_agent": trials,
        "seeds": seeds,
        "bootstrap": {"replicates": replicates, "seed": seed, "percentiles": list(INTERVAL)},
        "humans": {"experts": len(experts), "novices": len(novices), "skipped": skipped},
        "pursuit_rule_vs_lab_labels": _agreement(humans),
        "measures": [dataclasses.asdict(m) for m in MEASURES],
        "groups": [_group_report(g) for g in groups],
        "distances": distances,
        "contrasts": contrasts,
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
    for title, cell in (("median", lambda d: _num(d["median"])),
                        ("mean ± sd", lambda d: "—" if d["mean"] is None
                         else f"{_num(d['mean'])} ± {_num(d['sd'])}")):
        lines += ["", f"{title} of each measure", *_table(
            ["measure", *[g["name"] for g in groups]],
            [[labels[m], *[cell(g["summary"][m]) for g in groups]] for m in labels])]
    yard = "novices" in others
    head = ["measure", *[f"{n} (yardstick)" if n == "novices" and yard else n for n in others]]
    lines += ["", f"distance from the experts: Wasserstein-1 [95% bootstrap interval over "
              f"trials, {report['bootstrap']['replicates']} replicates], in the measure's unit",
              *_table(head, [[labels[m], *[_cell(report["distances"][m][n]) for n in others]]
                             for m in labels])]
    pairs = report["contrasts"][next(iter(labels))]
    if pairs:
        lines += ["", "distance of a minus distance of b (< 0: a is closer to the experts; "
                  "* where the interval excludes 0)", *_table(
                      ["measure", *[f"{p['a']} − {p['b']}" for p in pairs]],
                      [[labels[m], *[_cell(p) + ("*" if p["closer"] else " ")
                                     for p in report["contrasts"][m]]] for m in labels])]
    return "\n".join(lines)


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
    style = {}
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
