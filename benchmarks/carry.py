"""Carry a long training job's resumable state from one machine (or session) to the next.

``herding reproduce``, ``herding tune`` and ``herding train --resume`` resume from what their
output folder holds. A folder under ``runs/`` is lost with the machine; this script copies
the part of it that a resume needs into a folder that can be committed, and back:

- every file outside ``checkpoints/`` and ``tb/`` folders (final models and their cards,
  ``plan.json``, ``setup.json``, Optuna's ``study.journal``, tables);
- in each ``checkpoints/`` folder of a run that has not finished (no final ``METHOD.zip``
  with its card beside the folder), only the newest checkpoint (its zip, card and
  statistics: every file whose name starts with ``METHOD_N_steps`` for the largest N), which
  is what a resume starts from; a finished run's checkpoints are left behind;
- no TensorBoard logs (``tb/``) and no lock files (``.lock``).

A run that had finished keeps its final model and card, so it is not trained again; a run
that had not resumes from its newest checkpoint, losing at most the steps since (a
checkpoint every tenth of a run). Usage::

    python benchmarks/carry.py runs/reproduce-scratch benchmarks/progress/reproduce-scratch
    python benchmarks/carry.py benchmarks/progress/reproduce-scratch runs/reproduce-scratch

The destination is replaced (written to a temporary folder beside it, then moved in), so a
carry stopped half-way leaves the old copy whole. Prints what it kept and its size.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

_STEP = re.compile(r"^(?P<stem>.+?_(?P<n>\d+)_steps)(\..+)?$")
_SKIP_DIRS = {"tb", "__pycache__"}
_SKIP_FILES = {".lock"}


def newest_checkpoint_files(folder: Path) -> list[Path]:
    """The files of the newest checkpoint in a ``checkpoints/`` folder, per method prefix."""
    best: dict[str, tuple[int, str]] = {}
    for f in folder.iterdir():
        m = _STEP.match(f.name)
        if f.is_file() and m:
            method = m["stem"][: -len(f"_{m['n']}_steps")]
            n = int(m["n"])
            if method not in best or n > best[method][0]:
                best[method] = (n, m["stem"])
    stems = {stem for _, stem in best.values()}
    return sorted(f for f in folder.iterdir()
                  if f.is_file() and (m := _STEP.match(f.name)) and m["stem"] in stems)


def kept_files(src: Path) -> list[Path]:
    """Every file of ``src`` that a resume needs (relative paths)."""
    out: list[Path] = []

    def walk(d: Path) -> None:
        if d.name == "checkpoints":
            out.extend(f.relative_to(src) for f in newest_checkpoint_files(d))
            return
        finished = any(f.suffix == ".zip" and f.with_name(f.stem + ".card.json").is_file()
                       for f in d.iterdir())
        for f in sorted(d.iterdir()):
            if f.is_dir():
                if f.name not in _SKIP_DIRS and not (finished and f.name == "checkpoints"):
                    walk(f)
            elif f.name not in _SKIP_FILES:
                out.append(f.relative_to(src))

    walk(src)
    return out


def carry(src: Path, dest: Path) -> tuple[int, int]:
    """Replace ``dest`` with the resumable state of ``src``; returns (files, bytes)."""
    if not src.is_dir():
        raise SystemExit(f"carry.py: {src} is not a folder")
    if dest.resolve() == src.resolve() or src.resolve() in dest.resolve().parents:
        raise SystemExit("carry.py: the destination must be outside the source")
    files = kept_files(src)
    tmp = dest.with_name(dest.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    size = 0
    for rel in files:
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / rel, tmp / rel)
        size += (src / rel).stat().st_size
    tmp.mkdir(parents=True, exist_ok=True)
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    return len(files), size


def main(argv: list[str] | None = None) -> int:
    """Command line: carry.py SRC DEST."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     epilog="See the module docstring for what is kept.")
    parser.add_argument("src", type=Path, help="the job's output folder (or a carried copy)")
    parser.add_argument("dest", type=Path, help="where its resumable state goes (replaced)")
    args = parser.parse_args(argv)
    n, size = carry(args.src, args.dest)
    print(f"{args.src} -> {args.dest}: {n} files, {size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
