"""The world's own ``herding`` subcommands (presets, calibrate) and the helpers every package's
subcommands share (NAME=VALUE options, the task preset, seeds, progress).

Each package owns its subcommands: this module, ``policies.commands`` (eval, compare, train,
reproduce, ship) and ``server.commands`` (serve, replay); ``server.cli`` is the entry point
that puts them together. Nothing here imports ``policies`` or ``server``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from herding.config import PRESETS, ConfigError, TaskConfig, preset
from herding.files import atomic_write_json

__all__ = [
    "assignments",
    "check_seed",
    "progress_bar",
    "register",
    "task_config",
]

def progress_bar(label: str, unit: str = "frame") -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback (counting ``unit``s: frames, runs, cells) that
    draws a tqdm bar on stderr. tqdm decides whether to draw (``disable=None``: only when
    stderr is a terminal); the bar is opened at the first call and closed when ``done``
    reaches ``total``."""
    from tqdm import tqdm

    bar: tqdm[Any] | None = None

    def show(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=label, unit=unit, unit_scale=True, file=sys.stderr,
                       disable=None, leave=True, dynamic_ncols=True)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return show


def parse_value(text: str) -> Any:
    """'0.1' → 0.1, 'true' → True, 'centre' → 'centre' (JSON where it parses, else the text)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def assignments(items: list[str] | None, what: str, parse: bool = True) -> dict[str, Any]:
    """``["a=1", "b=x"]`` → ``{"a": 1, "b": "x"}``; ``what`` names the option in errors.
    parse: read each value with ``parse_value``; False keeps the text as given."""
    out: dict[str, Any] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"{what} {item!r}: expected NAME=VALUE")
        out[name.strip()] = parse_value(value.strip()) if parse else value.strip()
    return out


def task_config(args: argparse.Namespace) -> TaskConfig:
    """The task of ``--preset`` with every ``--set FIELD=VALUE`` applied."""
    return preset(args.preset, **assignments(args.set, "--set"))


def check_seed(seed: int) -> None:
    """Seeds are non-negative integers."""
    if seed < 0:
        raise ConfigError(f"--seed={seed}: must be >= 0")


# ---------------------------------------------------------------------------------- calibrate
def _cmd_calibrate(args: argparse.Namespace) -> int:
    from herding.calibration import calibrate, format_table
    from herding.humans import read_lab_dir

    folder = Path(args.humans)
    if not folder.is_dir():
        raise ConfigError(f"--humans {folder}: not a folder")
    trials = read_lab_dir(folder)
    if not trials:
        raise ConfigError(f"--humans {folder}: no *.json or *.json.gz trials found")
    print(f"replaying {len(trials)} human trials × {args.seeds_per_trial} seeds", file=sys.stderr)
    result = calibrate(trials, seeds_per_trial=args.seeds_per_trial, base_seed=args.seed,
                       changes=assignments(args.set, "--set"))
    print(format_table(result))
    out = Path(args.out)
    atomic_write_json(out / "calibration.json", result)
    print(f"wrote {out / 'calibration.json'}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- presets
def _cmd_presets(args: argparse.Namespace) -> int:
    chosen = [args.name] if args.name else sorted(PRESETS)
    for name in chosen:
        cfg = preset(name)
        print(f"[{name}]")
        for key, value in cfg.to_dict().items():
            print(f"  {key} = {value}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``presets`` and ``calibrate`` to the ``herding`` command's subparsers ``sub``."""
    pr = sub.add_parser(
        "presets", help="list the task presets and their values",
        description="Print every field of each task preset (or of the one named). A run "
        "changes one with --set FIELD=VALUE.",
    )
    pr.add_argument("name", nargs="?", choices=sorted(PRESETS), help="one preset only")
    pr.set_defaults(func=_cmd_presets)

    ca = sub.add_parser(
        "calibrate", help="check the target physics against recorded human trials",
        description="For each human trial, replay the recorded herder paths against simulated "
        "targets that start where the recorded ones did, and compare target speed statistics "
        "(free targets after 4 s: p50, p95; the ramp from rest: median in 0–1 s, 1–2 s; "
        "contained targets: p50, p95 over 2 s windows simulated from each recorded frame with "
        "every target inside). Writes OUT/calibration.json.",
    )
    ca.add_argument("--humans", required=True,
                    help="folder of lab-format trials (*.json or *.json.gz)")
    ca.add_argument("--out", required=True, help="output folder (created if missing)")
    ca.add_argument("--seeds-per-trial", type=int, default=4,
                    help="simulated repeats of each human trial (default 4)")
    ca.add_argument("--seed", type=int, default=0, help="first seed of the repeats (default 0)")
    ca.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="simulate with this task field changed (repeatable; e.g. "
                    "contact_friction=0.6); the recording's timing and counts stay its own")
    ca.set_defaults(func=_cmd_calibrate)
