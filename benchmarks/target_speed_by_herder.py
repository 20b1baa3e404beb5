"""Target speed by the distance to the nearest herder: the expert pairs' trials against agents.

``herding calibrate`` checks the world's targets against the lab's where no herder is near (the
free cruise and the ramp from rest); MODEL.md §2 also gives the speed of contained targets
(p50 0.017 m/s with all targets contained). This script measures the speed of targets as a
function of how far the nearest herder is, on the recorded expert trials of --humans and on
closed-loop trials of each --agent pair in the same task (lab-2020; --trials starts from seed
3000, --seconds each, not ending on success), so a difference in how targets move near herders
shows whichever herders drive them:

- a target's speed in frame k = |x_{k+1} − x_k| / (t_{k+1} − t_k), m/s, binned by the distance
  from its centre to the nearest herder's centre in frame k, m;
- per bin: the median speed over all frames and targets, and over the frames in which every
  target is inside the region (``config.inside_rule``), with the sample counts;
- then, for the contained frames with the nearest herder 9–15 cm away, the median speed by the
  distance to the nearest other target (touching or not).

    .venv/bin/python benchmarks/target_speed_by_herder.py               # experts, human-fit, ts
    .venv/bin/python benchmarks/target_speed_by_herder.py --agent dpmp-coc --json out.json
    .venv/bin/python benchmarks/target_speed_by_herder.py --set contact_model=none
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from herding.commands import assignments
from herding.config import TaskConfig, preset
from herding.humans import human_group, read_human_dir
from herding.measures.containment import inside
from herding.rollout import run
from policies.registry import make

EDGES_M = (0.0, 0.03, 0.05, 0.07, 0.09, 0.12, 0.15, 0.30, 2.0)
"""Bin edges of the nearest herder's distance, m (0.12: the repulsion's reach d_c)."""


def _frame_terms(herder_pos: np.ndarray, target_pos: np.ndarray, time_s: np.ndarray,
                 config: TaskConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per target-frame k (all frames but the last): the nearest herder's distance (F − 1, T),
    m, the speed to frame k + 1 (F − 1, T), m/s, and whether every target is inside in frame
    k (F − 1, 1)."""
    d = np.linalg.norm(target_pos[:, :, None] - herder_pos[:, None], axis=-1).min(-1)[:-1]
    v = np.linalg.norm(np.diff(target_pos, axis=0), axis=-1) / np.diff(time_s)[:, None]
    return d, v, np.all(inside(target_pos, config), -1)[:-1, None]


def speeds_by_distance(herder_pos: np.ndarray, target_pos: np.ndarray, time_s: np.ndarray,
                       config: TaskConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per bin of ``EDGES_M``: (speeds of all target-frames, speeds of those in frames with
    every target inside), m/s. herder_pos (F, 2, 2), target_pos (F, T, 2), m; time_s (F,), s."""
    d, v, all_in = _frame_terms(herder_pos, target_pos, time_s, config)
    return [(v[(d >= lo) & (d < hi)], v[(d >= lo) & (d < hi) & all_in])
            for lo, hi in itertools.pairwise(EDGES_M)]


NEIGHBOUR_EDGES_M = (0.0, 0.03, 0.04, 2.0)
"""Bin edges of the nearest other target's distance, m (0.025: two targets touch)."""
HELD_AWAY_M = (0.09, 0.15)
"""The nearest herder's distance of the contained frames split by neighbour, m (where most
contained frames are)."""


def speeds_by_neighbour(herder_pos: np.ndarray, target_pos: np.ndarray, time_s: np.ndarray,
                        config: TaskConfig) -> list[np.ndarray]:
    """Per bin of ``NEIGHBOUR_EDGES_M``: the speeds, m/s, of targets in frames with every
    target inside and the nearest herder ``HELD_AWAY_M`` away, binned by the distance to the
    nearest other target (centre to centre, m)."""
    d, v, all_in = _frame_terms(herder_pos, target_pos, time_s, config)
    gaps = np.linalg.norm(target_pos[:, :, None] - target_pos[:, None], axis=-1)
    n = target_pos.shape[1]
    gaps[:, np.arange(n), np.arange(n)] = np.inf
    near = gaps.min(-1)[:-1]
    held = all_in & (d >= HELD_AWAY_M[0]) & (d < HELD_AWAY_M[1])
    return [v[held & (near >= lo) & (near < hi)]
            for lo, hi in itertools.pairwise(NEIGHBOUR_EDGES_M)]


def pooled_by_neighbour(trials: list[list[np.ndarray]]) -> list[dict[str, Any]]:
    """Per bin: median speed and count."""
    rows = []
    for i, (lo, hi) in enumerate(itertools.pairwise(NEIGHBOUR_EDGES_M)):
        v = np.concatenate([t[i] for t in trials])
        rows.append({"from_m": lo, "to_m": hi, "n": int(v.size),
                     "median_m_s": float(np.median(v)) if v.size else None})
    return rows


def pooled(trials: list[list[tuple[np.ndarray, np.ndarray]]]) -> list[dict[str, Any]]:
    """Per bin: median speed and count over all target-frames and over the contained ones."""
    rows = []
    for i in range(len(EDGES_M) - 1):
        every = np.concatenate([t[i][0] for t in trials])
        held = np.concatenate([t[i][1] for t in trials])
        rows.append({"from_m": EDGES_M[i], "to_m": EDGES_M[i + 1],
                     "median_m_s": float(np.median(every)) if every.size else None,
                     "n": int(every.size),
                     "contained_median_m_s": float(np.median(held)) if held.size else None,
                     "contained_n": int(held.size)})
    return rows


def _cell(value: float | None, n: int) -> str:
    return f"{value:.3f} ({n})" if value is not None else f"– ({n})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--humans", default=str(Path(__file__).resolve().parents[2] / "shared"
                                            / "human"), help="folder of human trials")
    ap.add_argument("--agent", action="append", help="an agent playing both herders "
                    "(repeatable; default human-fit and ts)")
    ap.add_argument("--trials", type=int, default=12, help="trials per agent (default 12)")
    ap.add_argument("--seconds", type=float, default=60.0, help="trial length, s (default 60)")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="change a task field of the agents' trials (repeatable; e.g. "
                    "contact_model=none, to see what the targets' contacts do)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    if args.trials < 1 or args.seconds <= 0:
        ap.error("--trials must be >= 1 and --seconds > 0")
    experts = [t for t in read_human_dir(args.humans) if human_group(t) == "expert"]
    if not experts:
        ap.error(f"{args.humans} holds no expert trials")
    def both(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray, TaskConfig]]
             ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        return (pooled([speeds_by_distance(*f) for f in frames]),
                pooled_by_neighbour([speeds_by_neighbour(*f) for f in frames]))

    tables, neighbours = {}, {}
    tables["experts"], neighbours["experts"] = both(
        [(t.herder_pos, t.target_pos, t.time_s, t.config) for t in experts])
    cfg = preset("lab-2020", **{"trial_length_s": args.seconds, "end_on_success": False,
                                **assignments(args.set, "--set")})
    for name in args.agent or ["human-fit", "ts"]:
        roll = run(cfg, np.arange(3000, 3000 + args.trials), [make(name), make(name)])
        t = np.arange(roll.herder_pos.shape[0]) * cfg.dt
        tables[name], neighbours[name] = both(
            [(roll.herder_pos[:, b], roll.target_pos[:, b], t, cfg)
             for b in range(args.trials)])
    print(f"target speed by the nearest herder's distance: median m/s (target-frames); "
          f"{len(experts)} expert trials, {args.trials} trials of {args.seconds:g} s per agent"
          + (f" with {', '.join(args.set)}" if args.set else ""))
    print("all frames / frames with every target inside")
    head = ["herder within"] + list(tables)
    print(" | ".join(head))
    for i in range(len(EDGES_M) - 1):
        lo, hi = EDGES_M[i], EDGES_M[i + 1]
        cells = [f"{100 * lo:.0f}–{100 * hi:.0f} cm"]
        for rows in tables.values():
            r = rows[i]
            cells.append(f"{_cell(r['median_m_s'], r['n'])} / "
                         f"{_cell(r['contained_median_m_s'], r['contained_n'])}")
        print(" | ".join(cells))
    lo, hi = HELD_AWAY_M
    print(f"\nevery target inside, the nearest herder {100 * lo:.0f}–{100 * hi:.0f} cm away, by "
          "the nearest other target: median m/s (target-frames)")
    print(" | ".join(["other target within"] + list(neighbours)))
    for i, (a, b) in enumerate(itertools.pairwise(NEIGHBOUR_EDGES_M)):
        print(" | ".join([f"{100 * a:.0f}–{100 * b:.0f} cm"]
                         + [_cell(rows[i]["median_m_s"], rows[i]["n"])
                            for rows in neighbours.values()]))
    if args.json:
        Path(args.json).write_text(json.dumps({
            "edges_m": EDGES_M, "tables": tables, "neighbour_edges_m": NEIGHBOUR_EDGES_M,
            "held_away_m": HELD_AWAY_M, "by_neighbour": neighbours, "trials": args.trials,
            "seconds": args.seconds, "set": args.set or []}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
