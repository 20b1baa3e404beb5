"""What moves the hold: a fitted DPMP's parameters changed one at a time, and how the pair then
holds a contained herd (issue 24).

For the fitted herder of --fitted (default trained/human-fit.json) on both herders, each
--param is scaled by each --factor in turn (the others as fitted), and --trials closed-loop
lab-2020 trials of --seconds (seeds from 3000, not ending on success) are measured over the
frames with every target inside:

- hold: the targets' mean distance from the centre, cm;
- herder radius: the herders' mean distance from the centre, cm;
- target speed: the median, over the steps from one such frame to the next, of the targets'
  mean speed, m/s;
- contained: the share of all frames with every target inside.

The first row measures the expert trials of --humans the same way (every row pools its
trials' frames).

    .venv/bin/python benchmarks/hold_probe.py
    .venv/bin/python benchmarks/hold_probe.py --param r_min --param r_c --factor 0.5 --factor 1.5
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import preset
from herding.humans import human_group, read_human_dir
from herding.measures.containment import inside
from herding.rollout import run
from policies.fitted import load_fitted

PARAMS = ("r_c", "r_min", "alpha_c", "beta_c", "kappa_c", "omega_pref", "eps_r", "b_r",
          "alpha_b", "delta", "noise", "lookahead_s", "gamma", "beta")
"""The parameters probed by default: the containment, radial and angular terms."""


def hold(trials: list[tuple[np.ndarray, np.ndarray]], dt: float,
         config: Any) -> dict[str, float]:
    """The hold measures of ``trials``, each (target_pos (F, T, 2), herder_pos (F, 2, 2)), m,
    their frames pooled: the distances over the frames with every target inside, the speed
    over the steps between two such frames."""
    centre = np.array([config.region_x, config.region_y])
    r, hr, speed = [], [], []
    frames = contained = 0
    for target_pos, herder_pos in trials:
        held = np.all(inside(target_pos, config), -1)  # (F,)
        frames += held.size
        contained += int(held.sum())
        r.append(np.linalg.norm(target_pos - centre, axis=-1).mean(-1)[held])
        hr.append(np.linalg.norm(herder_pos - centre, axis=-1).mean(-1)[held])
        step = np.linalg.norm(np.diff(target_pos, axis=0), axis=-1).mean(-1) / dt
        speed.append(step[held[:-1] & held[1:]])
    r_all, hr_all, v_all = (np.concatenate(x) for x in (r, hr, speed))
    nan = float("nan")
    return {"hold_cm": float(100 * r_all.mean()) if r_all.size else nan,
            "herder_radius_cm": float(100 * hr_all.mean()) if hr_all.size else nan,
            "target_speed_m_s": float(np.median(v_all)) if v_all.size else nan,
            "contained": contained / frames if frames else 0.0}


def main() -> int:
    """Print the table (and write --json)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fitted", default="trained/human-fit.json", help="a fitted herder file")
    ap.add_argument("--humans", default="../shared/human", help="folder of human trials")
    ap.add_argument("--param", action="append", help="a parameter to scale (repeatable; "
                    f"default: {', '.join(PARAMS)})")
    ap.add_argument("--factor", action="append", type=float,
                    help="a scale factor (repeatable; default 0.5 and 2)")
    ap.add_argument("--trials", type=int, default=12, help="trials per row (default 12)")
    ap.add_argument("--seconds", type=float, default=60.0, help="trial length, s (default 60)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    if args.trials < 1 or args.seconds <= 0:
        ap.error("--trials must be >= 1 and --seconds > 0")
    fitted = json.loads(Path(args.fitted).read_text())["params"]
    names = args.param or list(PARAMS)
    unknown = [n for n in names if n not in fitted]
    if unknown:
        ap.error(f"--param {', '.join(unknown)}: not parameters of {args.fitted}")
    config = preset("lab-2020", trial_length_s=args.seconds, end_on_success=False)
    seeds = np.arange(3000, 3000 + args.trials)

    def row(**change: float) -> dict[str, float]:
        pair = [load_fitted(args.fitted, **change), load_fitted(args.fitted, **change)]
        roll = run(config, seeds, pair)
        tp, hp = np.asarray(roll.target_pos), np.asarray(roll.herder_pos)
        return hold([(tp[:, b], hp[:, b]) for b in range(seeds.size)], config.dt, config)

    experts = [t for t in read_human_dir(args.humans) if human_group(t) == "expert"]
    if not experts:
        ap.error(f"{args.humans} holds no expert trials")
    if any(t.config is None for t in experts):
        ap.error(f"{args.humans}: an expert trial's layout makes no task")
    measured = hold([(t.target_pos, t.herder_pos) for t in experts], config.dt, config)
    rows: list[dict[str, Any]] = [
        {"param": f"experts ({len(experts)} trials)", "value": None, **measured},
        {"param": "as fitted", "value": None, **row()}]
    for name in names:
        for factor in args.factor or [0.5, 2.0]:
            value = fitted[name] * factor
            print(f"{name} × {factor:g}", file=sys.stderr)
            rows.append({"param": name, "factor": factor, "value": value,
                         **row(**{name: value})})
    print(f"the hold of {args.fitted} on both herders: {args.trials} lab-2020 trials of "
          f"{args.seconds:g} s per row")
    print("parameter | value | hold, cm | herder radius, cm | target speed, m/s | contained")
    for r in rows:
        value = "" if r["value"] is None else f"{r['value']:.4g} (× {r['factor']:g})"
        print(f"{r['param']} | {value} | {r['hold_cm']:.2f} | {r['herder_radius_cm']:.2f} | "
              f"{r['target_speed_m_s']:.3f} | {100 * r['contained']:.0f} %")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "trials": args.trials,
                                               "seconds": args.seconds}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
