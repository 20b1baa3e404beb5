"""Issue 24 part 3's acceptance, measured for fitted herder models: writes fit24.{txt,json}.

Per model (a fitted herder .json of ``herding fit``; the shipped ``trained/human-fit.json``
first as the baseline):

1. ``policies.compare.compare`` on lab-2020 with the human trials (60 trials per model from
   the 12 expert starts, seeds 1000–1059, the classifier two-sample test with 10 fold
   assignments and 100 permutations): the cross-validated accuracy against all the experts,
   each expert pair left out (a classifier fitted on the other pairs scores the pair's trials
   against the model's from the pair's starts), the features that give it away.
2. The 7 measures against the novice yardstick with a bootstrap over expert **pairs**: each
   replicate draws the 5 pairs with replacement, takes their trials as the experts and the
   model's trials from their starts, and computes W1(model, experts) − W1(novices, experts);
   a measure passes where the 95 % interval lies below 0.
3. Success on the paper preset, 60 trials on fresh seeds (20000–20059), both herders the model.
4. The held-out score of the model's own fit (its fit.json beside it, if given): the two-sample
   test of the 4 expert trials the fit never saw.

Usage (from the repository root, at low priority)::

    nice -n 19 .venv/bin/python benchmarks/results/fit24_evidence.py \\
        --model NAME=PATH[:FIT_JSON] ... --out benchmarks/results/fit24
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import preset
from herding.humans import read_human_dir
from herding.measures import MEASURES, pooled, wasserstein
from policies.compare import compare
from policies.evaluate import evaluate_pair
from policies.fitted import read_model

HUMANS = "/work/shared/human"
TRIALS = 60
SEED = 1000
PAPER_SEEDS = list(range(20_000, 20_060))
PAIR_BOOTSTRAP = 2000
ACCEPT = {"held_out": 0.65, "per_pair": 0.70, "paper_success": 0.95}


def _difference(chosen: list[str], experts: dict[str, list], agent: dict[str, list],
                novices: np.ndarray) -> float:
    """W1(agent's trials, experts' trials) − W1(novices, experts' trials) over the pairs
    ``chosen`` (repeats count again)."""
    e = pooled([x for p in chosen for x in experts[p]])
    a = pooled([x for p in chosen for x in agent[p]])
    return wasserstein(a, e) - wasserstein(novices, e)


def pair_bootstrap(groups: list[Any], agent: Any, replicates: int, seed: int
                   ) -> dict[str, Any]:
    """Per measure, W1(agent, experts) − W1(novices, experts) with a 95 % interval from
    resampling the expert pairs (the agent's trials follow their starts' pairs)."""
    experts = groups[0]
    novices = next(g for g in groups if g.name == "novices")
    pairs = sorted(set(experts.pairs))
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(pairs), (replicates, len(pairs)))
    out = {}
    for m in MEASURES:
        e_by = {p: [s[m.name] for s, q in zip(experts.samples, experts.pairs, strict=True)
                    if q == p] for p in pairs}
        a_by = {p: [s[m.name] for s, q in zip(agent.samples, agent.pairs, strict=True)
                    if q == p] for p in pairs}
        nov = pooled(novices.of(m.name))
        point = _difference(pairs, e_by, a_by, nov)
        boot = np.array([_difference([pairs[i] for i in row], e_by, a_by, nov)
                         for row in draws])
        boot = boot[np.isfinite(boot)]
        lo, hi = (np.percentile(boot, [2.5, 97.5]) if boot.size else (np.nan, np.nan))
        out[m.name] = {"difference": float(point), "ci95": [float(lo), float(hi)],
                       "closer": bool(hi < 0)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", action="append", required=True, metavar="NAME=PATH[:FIT]")
    ap.add_argument("--out", required=True, help="path stem: writes STEM.json and STEM.txt")
    ap.add_argument("--notes", default="", help="a file of notes to put at the top of the text")
    ap.add_argument("--include", action="append", default=[], metavar="EARLIER.json",
                    help="models measured by an earlier run with the same settings (each "
                    "model's figures do not depend on the others measured with it)")
    args = ap.parse_args()
    models = {}
    for item in args.model:
        name, _, rest = item.partition("=")
        path, _, fit_json = rest.partition(":")
        read_model(path)
        models[name] = (path, fit_json)
    t0 = time.time()
    humans = read_human_dir(HUMANS)
    config = preset("lab-2020")
    paths = [p for p, _ in models.values()]
    cmp = compare(humans, paths, config, TRIALS, SEED, preset="lab-2020",
                  log=lambda line: print(line, file=sys.stderr, flush=True))
    c2st = cmp.report["c2st"]
    result: dict[str, Any] = {"settings": {"humans": HUMANS, "trials": TRIALS, "seed": SEED,
                                           "paper_seeds": [PAPER_SEEDS[0], PAPER_SEEDS[-1]],
                                           "pair_bootstrap": PAIR_BOOTSTRAP,
                                           "acceptance": ACCEPT}, "models": {}}
    by_path = {g.name: g for g in cmp.groups}
    for name, (path, fit_json) in models.items():
        doc, sha = read_model(path)
        g = by_path[path]
        against = c2st["against_experts"][path]
        per_pair = {pair: row["c2st"][path] for pair, row in c2st["per_pair"].items()}
        measures = pair_bootstrap(cmp.groups, g, PAIR_BOOTSTRAP, SEED)
        p = doc["params"]
        print(f"{name}: paper preset, {len(PAPER_SEEDS)} trials", file=sys.stderr, flush=True)
        paper = evaluate_pair(["human-fit", "human-fit"], preset("paper"), PAPER_SEEDS,
                              params=(p, p))
        row: dict[str, Any] = {
            "path": path, "sha256": sha, "params": p,
            "c2st_all_experts": {k: against[k] for k in ("accuracy", "ci95", "p_permutation",
                                                         "n", "n_groups")},
            "top_features": against["top_features"],
            "per_pair": {pair: {k: d.get(k) for k in ("accuracy", "hit_rates", "ci95",
                                                      "p_permutation", "n", "skipped",
                                                      "top_features")}
                         for pair, d in per_pair.items()},
            "measures_vs_novices_by_pair": measures,
            "paper_success": float(np.mean(paper.success)),
            "lab_success": float(np.mean(g.success)),
        }
        if fit_json:
            fit = json.loads(Path(fit_json).read_text())
            held = fit["scores"].get("held_out", {})
            row["fit"] = {"settings": fit["settings"], "wall_s": fit["wall_s"],
                          "held_out_c2st": held.get("c2st"),
                          "held_out_loss": held.get("loss"),
                          "fit_c2st": fit["scores"]["fit"].get("c2st", {}).get("accuracy"),
                          "at_range_edge": fit.get("at_range_edge"),
                          "experts_held_out": fit["experts_held_out"]}
        checks = {
            "per_pair_le_70": all(d.get("accuracy", 1.0) <= ACCEPT["per_pair"]
                                  for d in per_pair.values()),
            "measures_all_closer": all(m["closer"] for m in measures.values()),
            "paper_success_ge_95": row["paper_success"] >= ACCEPT["paper_success"],
        }
        if fit_json and row["fit"]["held_out_c2st"]:
            checks["held_out_le_65"] = (row["fit"]["held_out_c2st"]["accuracy"]
                                        <= ACCEPT["held_out"])
        row["acceptance"] = checks
        result["models"][name] = row
    for earlier in args.include:
        doc = json.loads(Path(earlier).read_text())
        if doc["settings"] != result["settings"]:
            raise SystemExit(f"{earlier}: measured with other settings")
        result["models"] = {**doc["models"], **result["models"]}
    result["wall_s"] = time.time() - t0
    stem = Path(args.out)
    stem.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    notes = Path(args.notes).read_text() if args.notes else ""
    stem.with_suffix(".txt").write_text(notes + format_text(result) + "\n")
    print(format_text(result))
    return 0


def format_text(result: dict[str, Any]) -> str:
    """The measured figures per model, as text."""
    s = result["settings"]
    lines = [f"measured: lab-2020, {s['trials']} trials per model from the 12 expert starts "
             f"(seeds {s['seed']}–{s['seed'] + s['trials'] - 1}); paper preset "
             f"{s['paper_seeds'][0]}–{s['paper_seeds'][1]}; measures' intervals from "
             f"{s['pair_bootstrap']} bootstrap replicates over the 5 expert pairs", ""]
    for name, row in result["models"].items():
        a = row["c2st_all_experts"]
        lines.append(f"== {name} ({row['path']}, sha256 {row['sha256'][:12]})")
        lines.append(f"two-sample accuracy against all 12 experts: {100 * a['accuracy']:.1f}% "
                     f"[{100 * a['ci95'][0]:.1f}, {100 * a['ci95'][1]:.1f}] "
                     f"p={a['p_permutation']:.3f}")
        if "fit" in row and row["fit"]["held_out_c2st"]:
            h = row["fit"]["held_out_c2st"]
            lines.append(f"held out by its fit ({', '.join(row['fit']['experts_held_out'])}): "
                         f"{100 * h['accuracy']:.1f}% [{100 * h['ci95'][0]:.1f}, "
                         f"{100 * h['ci95'][1]:.1f}] (hits experts {100 * h['hit_rates'][0]:.0f}%"
                         f", model {100 * h['hit_rates'][1]:.0f}%); fit's own trials "
                         f"{100 * (row['fit']['fit_c2st'] or float('nan')):.1f}%; at an edge: "
                         f"{row['fit']['at_range_edge'] or 'none'}")
        for pair, d in row["per_pair"].items():
            if d.get("skipped"):
                lines.append(f"  {pair} left out: skipped ({d['skipped']})")
                continue
            lines.append(f"  {pair} left out: {100 * d['accuracy']:.1f}% (hits experts "
                         f"{100 * d['hit_rates'][0]:.0f}%, model {100 * d['hit_rates'][1]:.0f}%"
                         f"; {d['n'][0]} expert + {d['n'][1]} model trials) "
                         f"p={d['p_permutation']:.3f}")
            for f in (d.get("top_features") or [])[:3]:  # older runs did not measure them
                lines.append(f"      {f['label']}: AUC {f['auc']:.2f}, the pair's "
                             f"{_g(f['median_experts'])} vs {_g(f['median_group'])} {f['unit']}")
        lines.append("  gives it away (AUC = P(model > experts); experts' median vs model's):")
        for f in row["top_features"][:6]:
            lines.append(f"    {f['label']}: AUC {f['auc']:.2f}, {f['median_experts']:.3g} vs "
                         f"{f['median_group']:.3g} {f['unit']}")
        lines.append("  W1(model) − W1(novices) from the experts [95% over pairs] (< 0: closer):")
        for m, d in row["measures_vs_novices_by_pair"].items():
            lines.append(f"    {m}: {d['difference']:+.4g} [{d['ci95'][0]:+.4g}, "
                         f"{d['ci95'][1]:+.4g}]{' closer' if d['closer'] else ''}")
        lines.append(f"  success: paper preset {100 * row['paper_success']:.1f}%, lab-2020 "
                     f"{100 * row['lab_success']:.1f}%")
        lines.append(f"  acceptance: {row['acceptance']}")
        lines.append("")
    return "\n".join(lines)


def _g(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


if __name__ == "__main__":
    sys.exit(main())
