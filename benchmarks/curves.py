"""Learning curves of training runs side by side: held-out success by step, from the runs' cards.

    python benchmarks/curves.py LABEL=RUN_FOLDER ... --out benchmarks/results/NAME

Each RUN_FOLDER is a ``herding train --out`` folder; its record is the final card
(``METHOD.card.json``) or, for a run stopped before its end, its newest checkpoint's card. A
resumed run's card spans its parts. Writes ``NAME.json`` (per run: the label, the folder, the
steps reached, CPU seconds, the hyperparameters that differ from the run's recipe, and the
curve as [step, held-out success] pairs) and ``NAME.png`` (one line per run); prints a line per
run. The JSON is what a reader needs to redraw the figure without the run folders.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from functools import partial
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from herding.files import atomic_write, atomic_write_json


def newest_card(folder: Path) -> dict[str, Any]:
    """The run's record: its final card, else its newest checkpoint's."""
    finals = sorted(folder.glob("*.card.json"))
    if finals:
        card: dict[str, Any] = json.loads(finals[0].read_text())
        return card
    from policies.train import newest_checkpoint_card

    newest = newest_checkpoint_card(folder / "checkpoints")
    if newest is None:
        raise SystemExit(f"{folder}: no card (not a training run's folder?)")
    return newest


def run_record(label: str, folder: Path) -> dict[str, Any]:
    """One run's curve and what sets it apart from its recipe."""
    from policies.train import recipe_hyperparameters

    card = newest_card(folder)
    base = asdict(recipe_hyperparameters(card.get("recipe", "default"), card["method"]))
    skip = {"torch_threads", "eval_every", "checkpoint_every"}
    changes = {k: v for k, v in card["hyperparameters"].items()
               if k not in skip and base.get(k) != v}
    return {"label": label, "folder": str(folder), "method": card["method"],
            "recipe": card.get("recipe", "default"), "seed": card["seed"],
            "steps": card["steps"], "finished": "final_evaluation" in card,
            "cpu_s": card.get("cpu_time_s"), "changes": changes,
            "earlier_parts": card.get("hyperparameters_of_earlier_parts", []),
            "curve": [[h["steps"], h["success_rate"]] for h in card["evaluations"]]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN_FOLDER")
    parser.add_argument("--out", required=True, help="output path without extension")
    parser.add_argument("--title", default="held-out success by step (20 trials a point)")
    args = parser.parse_args()
    records = []
    for item in args.runs:
        label, sep, folder = item.partition("=")
        if not sep or not Path(folder).is_dir():
            raise SystemExit(f"{item!r}: expected LABEL=RUN_FOLDER, an existing folder")
        records.append(run_record(label, Path(folder)))
    out = Path(args.out)
    atomic_write_json(out.with_suffix(".json"), {"title": args.title, "runs": records})

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(9, 5))
    colours = plt.get_cmap("tab20")
    for i, r in enumerate(records):
        if r["curve"]:
            x, y = zip(*r["curve"], strict=True)
            ax.plot(np.array(x) / 1e6, 100 * np.array(y), lw=1.4, color=colours(i % 20),
                    linestyle=("-", "--", ":")[i // 20 % 3], label=r["label"])
        best = max((s for _, s in r["curve"]), default=0.0)
        cpu = "—" if r["cpu_s"] is None else f"{r['cpu_s']:.0f}"
        print(f"{r['label']:<28} {r['steps']:>11,} steps  best {100 * best:5.1f}%  "
              f"CPU {cpu:>6} s  {r['changes']}")
    ax.set(xlabel="steps (M)", ylabel="held-out success (%)", ylim=(-3, 103), title=args.title)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    atomic_write(out.with_suffix(".png"), partial(fig.savefig, dpi=110))
    plt.close(fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
