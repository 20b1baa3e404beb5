"""Shipping a trained agent by a recorded rule: ``herding ship RUN --name NAME --select RULE``.

The candidates are the models a training run wrote that have a card (``RUN/METHOD.zip`` and
``RUN/checkpoints/METHOD_N_steps.zip``; ``policies.train`` writes a card beside each). Each
candidate plays ``validation_seeds`` (by default 600000–600079: 80 trials on seeds that neither
training, ≥ 10⁹, its periodic evaluation, from 500000, nor the test, 1000–1059, uses) as a pair
with itself on the task it was trained for. The rule ranks them by an ordered list of keys:

    success       the highest success rate on the validation seeds
    median_time   the shortest median completion time of the successful validation trials
    latest        the most training steps

(default ``success,median_time,latest``: success, ties broken by the median time, then the later
step; any tie left goes to the candidate with fewer steps). The chosen zip is copied byte for
byte to ``INTO/NAME.zip`` and its card ``INTO/NAME.card.json`` is written whole from code: the
run's own record of the candidate (config, method, steps, seed, curriculum, hyperparameters,
periodic evaluations, wall time and versions, as the run wrote them), the test evaluation
(``final_evaluation``, on ``test_seeds``, the figures ``herding eval`` prints), the selection
(rule, seeds, where the candidates came from, every candidate's validation figures, the
choice), the zip's SHA-256 and the command. Same run, same arguments: the same card.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import TaskConfig, preset
from herding.errors import InputError
from herding.files import atomic_write, atomic_write_json
from policies.evaluate import PairResult, evaluate_pair
from policies.hybrid import card_path, file_sha256

__all__ = [
    "DEFAULT_RULE",
    "KEYS",
    "TEST_SEEDS",
    "VALIDATION_SEEDS",
    "Candidate",
    "candidates",
    "figures",
    "parse_rule",
    "parse_seeds",
    "rank",
    "rule_text",
    "ship",
]

VALIDATION_SEEDS = range(600_000, 600_080)
"""The default validation trials: 80 seeds no training run or test uses."""
TEST_SEEDS = range(1000, 1060)
"""The default test trials of the shipped card (the paper's 60; ``FINAL_EVAL_SEEDS``)."""

KEYS: dict[str, tuple[str, Callable[[dict[str, Any]], float]]] = {
    "success": ("the highest success on the validation seeds",
                lambda c: -c["validation"]["success_rate"]),
    "median_time": ("the shortest median completion time (s) of the successful validation "
                    "trials", lambda c: math.inf if c["validation"]["median_time_s"] is None
                    else c["validation"]["median_time_s"]),
    "latest": ("the latest step", lambda c: -c["steps"]),
}
"""Each selection key: its description, and the sort value of a candidate (lower is better)."""
DEFAULT_RULE = ("success", "median_time", "latest")
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
"""What a shipped agent may be called (a file name without folders)."""


@dataclass(frozen=True)
class Candidate:
    """A model a run wrote, with the card the run wrote beside it."""

    path: Path
    card: dict[str, Any]

    @property
    def steps(self) -> int:
        """Training steps (decisions summed over rows) the model had when it was written."""
        return int(self.card["steps"])


def parse_rule(text: str) -> tuple[str, ...]:
    """'success,median_time,latest' → its keys; unknown or repeated keys raise ValueError."""
    keys = tuple(k.strip() for k in text.split(",") if k.strip())
    if not keys:
        raise InputError(f"--select {text!r}: name at least one key of {', '.join(KEYS)}")
    for k in keys:
        if k not in KEYS:
            raise InputError(f"--select: unknown key {k!r}; known: {', '.join(KEYS)}")
        if keys.count(k) > 1:
            raise InputError(f"--select: {k!r} is named twice")
    return keys


def rule_text(keys: Sequence[str]) -> str:
    """The rule in words: 'the highest success ..., then the latest step'."""
    return ", then ".join(KEYS[k][0] for k in keys) + "; a tie left goes to fewer steps"


def parse_seeds(text: str, flag: str) -> range:
    """'600000-600079' → range(600000, 600080) (inclusive; one seed alone also works)."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not m or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
        raise InputError(f"{flag} {text!r}: expected FIRST-LAST, e.g. 600000-600079")
    first = int(m.group(1))
    return range(first, int(m.group(2) or first) + 1)


def candidates(run: Path, min_steps: int = 0,
               log: Callable[[str], None] = lambda _line: None) -> list[Candidate]:
    """The models of the training run in ``run`` that have a card, with at least ``min_steps``
    steps, fewest steps first (the final model after a checkpoint of as many). Models without
    a card (written before checkpoints had cards) are skipped with a note to ``log``; a run of
    more than one method is a ValueError."""
    if not run.is_dir():
        raise InputError(f"{run}: not a training run folder")
    found = []
    for path in [*sorted(run.glob("checkpoints/*.zip")), *sorted(run.glob("*.zip"))]:
        card = card_path(path)
        if not card.exists():
            log(f"skipping {path}: no card beside it")
            continue
        try:
            found.append(Candidate(path, json.loads(card.read_text())))
        except json.JSONDecodeError as err:
            raise InputError(f"{card}: not a readable model card ({err})") from None
    # key=str: a card without a method gives None, which does not compare with a name.
    methods = sorted({c.card.get("method") for c in found}, key=str)
    if len(methods) > 1:
        raise InputError(f"{run}: models of several methods ({', '.join(map(str, methods))})")
    kept = [c for c in found if c.steps >= min_steps]
    if not kept:
        raise InputError(f"{run}: no model with a card" + (f" and at least {min_steps:,} steps"
                                                           if min_steps else ""))
    return sorted(kept, key=lambda c: (c.steps, c.path.parent != run))


def figures(result: PairResult) -> dict[str, Any]:
    """A pair's trials in figures: seeds (first, last), trials, success rate and its 95 %
    Wilson interval, completion time median and quartiles (s, successful trials), %OSC and
    containment (fractions, means over trials)."""
    lo, hi = result.success_interval
    quartiles = ([float(v) for v in np.percentile(result.times, [25, 50, 75])]
                 if result.times.size else None)
    return {
        "seeds": [min(result.seeds), max(result.seeds)],
        "trials": len(result.seeds),
        "success_rate": result.success_rate,
        "success_ci95": [lo, hi],
        "median_time_s": quartiles[1] if quartiles else None,
        "completion_time_quartiles_s": quartiles,
        "osc_fraction": result.mean_osc if math.isfinite(result.mean_osc) else None,
        "containment_fraction": float(result.containment_fraction.mean()),
    }


def rank(rows: list[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """``rows`` (each with "steps" and "validation" figures) best first by ``keys``; Python's
    sort is stable, so a tie left keeps the rows' order (fewest steps first)."""
    return sorted(rows, key=lambda row: tuple(KEYS[k][1](row) for k in keys))


def _task(card: dict[str, Any]) -> TaskConfig:
    """The task a card's model was trained for: the paper's, with its target count."""
    return preset("paper", n_targets=int(card["n_targets"]))


def ship(run: Path, name: str, into: Path, keys: Sequence[str] = DEFAULT_RULE,
         validation_seeds: Sequence[int] = VALIDATION_SEEDS,
         test_seeds: Sequence[int] = TEST_SEEDS, min_steps: int = 0,
         candidates_from: str | None = None, command: Sequence[str] = (),
         log: Callable[[str], None] = lambda _line: None) -> dict[str, Any]:
    """Choose a model of ``run`` by the rule ``keys`` and ship it as ``into/NAME.zip`` with its
    card ``into/NAME.card.json`` (see the module's docstring); returns the card.

    candidates_from: how the card describes where the candidates came from (default: the run
    folder and how many models it held). command: the arguments of ``herding ship``, recorded
    in the card ("shipped_by")."""
    if not NAME.fullmatch(name):
        raise InputError(f"--name {name!r}: letters, digits, '_', '-' and '.', no folders")
    found = candidates(run, min_steps, log)
    rows = []
    for c in found:
        log(f"validating {c.path} ({c.steps:,} steps) on {len(validation_seeds)} trials")
        result = evaluate_pair((str(c.path), str(c.path)), _task(c.card), list(validation_seeds))
        rows.append({"file": c.path.relative_to(run).as_posix(), "steps": c.steps,
                     "sha256": c.card["sha256"], "validation": figures(result)})
    best = rank(rows, keys)[0]
    chosen = next(c for c in found if c.path.relative_to(run).as_posix() == best["file"])
    log(f"chose {best['file']}: success {100 * best['validation']['success_rate']:.2f}% on "
        "the validation seeds; testing it")
    test = figures(evaluate_pair((str(chosen.path), str(chosen.path)), _task(chosen.card),
                                 list(test_seeds)))
    record = {k: v for k, v in chosen.card.items()
              if k not in ("final_evaluation", "checkpoint", "sha256", "evaluation_task")}
    n_ckpt = sum(c.path.parent != run for c in found)
    card = {
        **record,
        "final_evaluation": test,
        "selection": {
            "rule": rule_text(keys),
            "keys": list(keys),
            "validation_seeds": [min(validation_seeds), max(validation_seeds)],
            "min_steps": min_steps,
            "candidates_from": candidates_from or (
                f"{run}: {n_ckpt} checkpoint(s) and {len(found) - n_ckpt} final model(s) with "
                "cards" + (f", from {min_steps:,} steps on" if min_steps else "")),
            "candidates": rows,
            "chosen": best["file"],
            "chosen_was": "a checkpoint" if chosen.card.get("checkpoint") else "a final model",
        },
        "sha256": file_sha256(chosen.path),
        "shipped_by": ["herding", "ship", *command] if command else "policies.ship.ship",
    }
    zip_path = into / f"{name}.zip"
    atomic_write(zip_path, chosen.path.read_bytes())
    atomic_write_json(card_path(zip_path), card)
    log(f"wrote {zip_path} and {card_path(zip_path).name}: success "
        f"{100 * test['success_rate']:.2f}% on test seeds {test['seeds'][0]}–{test['seeds'][1]}")
    return card
