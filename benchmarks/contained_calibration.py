"""Contained targets, the world against the lab: ``herding calibrate``'s contained windows per
physics variant, with intervals resampled by pair, and the method's own bias on this world.

For every variant (a name and task-field changes) the expert trials of --humans are split into
their contained windows (``herding.calibration.contained_samples``: 2 s simulated from each
recorded frame with every target inside, the herders replaying their recorded paths) and the
p50 / p95 of target speed compared, simulated − recorded. The 95 % intervals resample the
pairs (the lab's ``pair_num``) with replacement, pooling each drawn pair's windows, so a pair
with many windows weighs as much as it has, and the trials of one pair never count as
independent. With 5 pairs (one of them holding half the trials) a percentile bootstrap has
few distinct resamples and tends to cover less than 95 %: read the intervals as rough.
``--null AGENT`` makes 12 closed-loop lab-2020 trials of AGENT on both herders
in this world and calibrates them against the same world: any difference there is the
method's (resampled by trial).

    .venv/bin/python benchmarks/contained_calibration.py --humans ../shared/human
    .venv/bin/python benchmarks/contained_calibration.py --variant rough:contact_friction=1.0
    .venv/bin/python benchmarks/contained_calibration.py --null dpmp-coc --json out.json
    .venv/bin/python benchmarks/contained_calibration.py --horizon 4 --variant today: \
        --variant rough:contact_friction=0.45
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from herding.calibration import (
    CONTAINED_HORIZON_S,
    ContainedSamples,
    contained_samples,
    release_frame,
    replay_config,
)
from herding.commands import assignments
from herding.config import preset
from herding.humans import human_group, read_human_dir
from herding.record import Trial, trial_from_rollout
from herding.rollout import run
from policies.registry import make

VARIANTS = {
    "today": {},
    "no contacts": {"contact_model": "none"},
    "friction 0.3": {"contact_friction": 0.3},
    "friction 0.45": {"contact_friction": 0.45},
    "friction 0.6 (Unity's default)": {"contact_friction": 0.6},
    "friction 0.8": {"contact_friction": 0.8},
}
"""The physics variants compared by default: name → task-field changes."""
RESAMPLES = 2000
"""Bootstrap resamples of the groups (pairs, or trials for --null)."""


def differences(samples: list[ContainedSamples], groups: list[Any], rng: np.random.Generator,
                resamples: int = RESAMPLES) -> dict[str, Any]:
    """Simulated − recorded p50 and p95, m/s, of the pooled ``samples`` (one per trial), with
    95 % intervals from resampling the ``groups`` (one label per trial) with replacement."""
    labels = sorted(set(groups), key=str)
    by_group = {g: [s for s, h in zip(samples, groups, strict=True) if h == g] for g in labels}

    def stats(chosen: list[Any]) -> np.ndarray:
        drawn = [s for g in chosen for s in by_group[g]]
        sim = np.concatenate([np.zeros(0), *(s.simulated for s in drawn)])
        rec = np.concatenate([np.zeros(0), *(s.recorded for s in drawn)])
        if not sim.size or not rec.size:
            return np.full(6, np.nan)
        qs, qr = np.percentile(sim, [50, 95]), np.percentile(rec, [50, 95])
        return np.concatenate([qr, qs, qs - qr])

    point = stats(labels)
    boot = np.array([stats(list(rng.choice(np.array(labels, dtype=object), len(labels))))
                     for _ in range(resamples)])
    lo, hi = np.nanpercentile(boot, [2.5, 97.5], axis=0)
    out: dict[str, Any] = {"groups": len(labels), "windows": sum(s.windows for s in samples)}
    for i, name in enumerate(["recorded_p50", "recorded_p95", "simulated_p50",
                              "simulated_p95", "difference_p50", "difference_p95"]):
        out[name] = float(point[i])
        out[name + "_ci95"] = [float(lo[i]), float(hi[i])]
    return out


def trial_samples(trials: list[Trial], changes: dict[str, Any], seeds_per_trial: int,
                  horizon_s: float = CONTAINED_HORIZON_S) -> list[ContainedSamples]:
    """Each trial's contained windows of ``horizon_s`` s simulated with ``changes`` (seeds as
    ``calibrate``)."""
    out = []
    for i, trial in enumerate(trials):
        k = release_frame(trial)
        config = replay_config(trial, k).replace(**changes)
        out.append(contained_samples(trial, config, k,
                                     i * seeds_per_trial + np.arange(seeds_per_trial),
                                     horizon_s))
    return out


def world_trials(agent: str, trials: int) -> list[Trial]:
    """``trials`` closed-loop lab-2020 trials of 60 s (seeds 3000 on) of ``agent`` on both
    herders, as recordings."""
    config = preset("lab-2020", trial_length_s=60.0, end_on_success=False)
    roll = run(config, np.arange(3000, 3000 + trials), [make(agent), make(agent)])
    drivers = [{"name": agent}, {"name": agent}]
    return [trial_from_rollout(roll, b, drivers) for b in range(trials)]


def _row(name: str, r: dict[str, Any]) -> str:
    def cell(key: str) -> str:
        lo, hi = r[key + "_ci95"]
        return f"{r[key]:+.4f} [{lo:+.4f}, {hi:+.4f}]"

    return (f"{name} | {r['windows']} | {r['recorded_p50']:.4f} | {r['simulated_p50']:.4f} | "
            f"{cell('difference_p50')} | {r['recorded_p95']:.4f} | {r['simulated_p95']:.4f} | "
            f"{cell('difference_p95')}")


def main() -> int:
    """Print the table (and write --json)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--humans", default="../shared/human", help="folder of human trials")
    ap.add_argument("--variant", action="append", metavar="NAME:FIELD=VALUE[,FIELD=VALUE]",
                    help="a physics variant to compare (repeatable; default: today's world, "
                    "no contacts, friction 0.3, 0.45, 0.6 and 0.8)")
    ap.add_argument("--seeds-per-trial", type=int, default=4,
                    help="simulated repeats of each window (default 4)")
    ap.add_argument("--null", metavar="AGENT", action="append",
                    help="also calibrate 12 closed-loop trials of AGENT made by this world "
                    "against it (the method's own bias; repeatable)")
    ap.add_argument("--horizon", type=float, default=CONTAINED_HORIZON_S,
                    help=f"window length, s (default {CONTAINED_HORIZON_S:g}, herding "
                    "calibrate's)")
    ap.add_argument("--seed", type=int, default=0, help="the bootstrap's seed (default 0)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    if args.seeds_per_trial < 1:
        ap.error("--seeds-per-trial must be >= 1")
    if args.horizon < 0.02:
        ap.error("--horizon must be at least one frame (0.02 s)")
    variants = dict(VARIANTS)
    if args.variant:
        variants = {}
        for item in args.variant:
            name, sep, fields = item.partition(":")
            if not sep or not name:
                ap.error(f"--variant {item!r}: expected NAME:FIELD=VALUE[,FIELD=VALUE]")
            variants[name] = assignments([f for f in fields.split(",") if f], "--variant")
    experts = [t for t in read_human_dir(args.humans) if human_group(t) == "expert"]
    if not experts:
        ap.error(f"{args.humans} holds no expert trials")
    pairs = [t.meta.get("pair_num") for t in experts]
    if any(p is None for p in pairs):
        ap.error(f"{args.humans}: an expert trial has no pair_num, so its pair is unknown")
    rng = np.random.default_rng(args.seed)
    rows: dict[str, Any] = {}
    for name, changes in variants.items():
        print(f"{name}: {len(experts)} expert trials", file=sys.stderr)
        rows[name] = {"changes": changes, **differences(
            trial_samples(experts, changes, args.seeds_per_trial, args.horizon), pairs, rng)}
    nulls: dict[str, Any] = {}
    for agent in args.null or []:
        print(f"null check: {agent}", file=sys.stderr)
        made = world_trials(agent, 12)
        nulls[agent] = differences(trial_samples(made, {}, args.seeds_per_trial, args.horizon),
                                   list(range(len(made))), rng)
    print(f"contained targets, simulated − recorded (m/s), {args.horizon:g} s windows from "
          "every recorded "
          f"frame with every target inside; {len(experts)} expert trials of "
          f"{len(set(pairs))} pairs, 95 % intervals resampled by pair ({RESAMPLES})")
    print("variant | windows | recorded p50 | simulated p50 | difference p50 [95 %] | "
          "recorded p95 | simulated p95 | difference p95 [95 %]")
    for name, r in rows.items():
        print(_row(name, r))
    if nulls:
        print("\nnull check: this world's closed-loop trials against this world "
              "(intervals resampled by trial)")
        for agent, r in nulls.items():
            print(_row(agent, r))
    if args.json:
        Path(args.json).write_text(json.dumps({"variants": rows, "null": nulls,
                                               "horizon_s": args.horizon,
                                               "resamples": RESAMPLES}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
