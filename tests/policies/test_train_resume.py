"""Training killed mid-run (issue 5, faults): ``herding train --resume`` goes on from the newest
complete checkpoint, in the curriculum stage an uninterrupted run has at that step.

A tiny AD run (its curriculum crosses 8 stages; 2 targets at first, 3 from 40 % of the run) is
started as a separate process through the command line, killed with SIGKILL once a checkpoint
past 40 % is on disk, and resumed. To keep this to seconds, the child process shortens the
evaluations (periodic and final) to one 2-s trial; everything else is ``herding train`` as run.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import policies.train
from herding.config import preset
from herding.envs.batched import BatchedHerding
from policies.hybrid import HybridController, card_path
from policies.train import (
    CURRICULA,
    _latest_checkpoint,
    curriculum_config,
    default_hyperparameters,
    override,
    stage_index,
    train,
)
from tests.helpers import ROOT

SHORT = preset("paper", trial_length_s=2.0, success_hold_s=1.0)
STEPS = 4000
"""Decisions (summed over the 8 rows), about 4 s; a checkpoint every 240 of them (6 %), none
on a stage boundary, and the kill 2 s before the run's end."""
HP = {"n_steps": 16, "batch_size": 64, "n_epochs": 1, "hidden": 16, "clone_worlds": 0,
      "eval_trials": 1, "eval_every": 0.5, "checkpoint_every": 0.06, "torch_threads": 1}
ARGS = ["train", "ad", "--steps", str(STEPS), "--seed", "0", "--envs", "4",
        *[a for k, v in HP.items() for a in ("--hp", f"{k}={v}")]]
KILL_AT = 0.4
"""Kill once a checkpoint at or past this fraction of the run exists (AD's 3-target stage)."""
CHILD = """
import sys
import policies.train as t
from herding.config import preset
short = preset("paper", trial_length_s=2.0, success_hold_s=1.0)
evaluate = t.evaluate_policy_success
t.evaluate_policy_success = lambda policy, method, seeds, config=None: evaluate(
    policy, method, seeds[:1], short)
from server.cli import main
sys.exit(main(sys.argv[1:]))
"""
STAGE_LINE = re.compile(r"curriculum stage (\d+) at step ([\d,]+)")


def _herding(*args: str, log: Path) -> subprocess.Popen:
    """``herding ARGS`` (with short evaluations) as a child process writing to ``log``."""
    with log.open("w") as f:
        return subprocess.Popen([sys.executable, "-c", CHILD, *args], cwd=ROOT, stdout=f,
                                stderr=subprocess.STDOUT)


def _steps(folder: Path) -> list[int]:
    """The step counts of the checkpoint zips in ``folder``, ascending."""
    return sorted(int(p.stem.split("_")[-2]) for p in folder.glob("ad_*_steps.zip"))


def _stages(log: str) -> list[tuple[int, int]]:
    """(stage, step) of every 'curriculum stage' line of a training log."""
    return [(int(i), int(s.replace(",", ""))) for i, s in STAGE_LINE.findall(log)]


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A run killed with SIGKILL after its first checkpoint past KILL_AT: (out, its log)."""
    out = tmp_path_factory.mktemp("killed") / "ad"
    log = out.parent / "killed.log"
    proc = _herding(*ARGS, "--out", str(out), log=log)
    deadline = time.monotonic() + 120
    try:
        while not any(s >= KILL_AT * STEPS for s in _steps(out / "checkpoints")):
            assert proc.poll() is None, f"the run ended early:\n{log.read_text()}"
            assert time.monotonic() < deadline, f"no checkpoint in 120 s:\n{log.read_text()}"
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, log.read_text()
    assert not (out / "ad.zip").exists() and not card_path(out / "ad.zip").exists()
    return out, log.read_text()


def _copy(killed, tmp_path: Path) -> tuple[Path, int]:
    """A copy of the killed run's folder, and its newest checkpoint's step count."""
    out = tmp_path / "ad"
    shutil.copytree(killed[0], out)
    return out, _steps(out / "checkpoints")[-1]


def test_killed_run_resumes_from_its_newest_checkpoint_in_the_same_stage(killed, tmp_path):
    out, newest = _copy(killed, tmp_path)
    ckpts = out / "checkpoints"
    assert newest >= KILL_AT * STEPS
    # The stage the uninterrupted run was in at `newest`, from its own log (it ran past it).
    before = _stages(killed[1])
    assert before[0] == (0, 0) and all(i == stage_index("ad", s / STEPS) for i, s in before)
    stage_then = [i for i, s in before if s <= newest][-1]
    assert curriculum_config("ad", newest / STEPS).n_targets == 3  # past stage 0's 2 targets

    log = tmp_path / "resumed.log"
    events_there, events_here = (sorted((d / "tb").rglob("events*")) for d in (killed[0], out))
    proc = _herding(*ARGS, "--out", str(out), "--resume", log=log)
    assert proc.wait(timeout=120) == 0, log.read_text()
    # its TensorBoard log is the copy's, not that of the folder the checkpoint came from
    assert sorted((killed[0] / "tb").rglob("events*")) == events_there
    assert len(list((out / "tb").rglob("events*"))) > len(events_here)
    text = log.read_text()
    assert f"resuming from {ckpts / f'ad_{newest}_steps.zip'} at step {newest:,}\n" in text
    assert "skipping" not in text and "afresh" not in text  # complete, with its statistics
    after = _stages(text)
    assert after[0] == (stage_then, newest)  # not from step 0, nor from stage 0
    assert all(i == stage_index("ad", s / STEPS) for i, s in after)
    later = [k for k, (start, _) in enumerate(CURRICULA["ad"]) if start > newest / STEPS]
    assert [i for i, _ in after] == [stage_then, *later]  # and the rest of the schedule

    card = json.loads(card_path(out / "ad.zip").read_text())
    assert card["resumed_at_steps"] == [newest] and card["steps"] >= STEPS
    assert _steps(ckpts)[-1] > newest and not list(out.glob("*.part"))
    HybridController.load(out / "ad.zip", expect_method="ad")  # the card matches the zip


def test_resume_skips_a_corrupt_newest_checkpoint(killed, tmp_path, monkeypatch):
    out, newest = _copy(killed, tmp_path)
    ckpts = out / "checkpoints"
    *_, previous, _ = _steps(ckpts)
    corrupt = ckpts / f"ad_{2 * newest - previous}_steps.zip"  # the next checkpoint's name
    corrupt.write_bytes(b"half a checkpoint")
    tasks = []

    class Recorded(BatchedHerding):
        def step(self, actions):
            tasks.append(self.config)
            return super().step(actions)

    monkeypatch.setattr(policies.train, "BatchedHerding", Recorded)
    notes: list[str] = []
    hp = override(default_hyperparameters("ad"), worlds=4, **HP)
    card = train("ad", STEPS, 0, out, hp, resume=True, progress_bar=False,
                 final_eval_seeds=[1000], log=notes.append, eval_config=SHORT)
    assert notes[0].startswith(f"skipping checkpoint {corrupt}: cannot be read (")
    assert f"resuming from {ckpts / f'ad_{newest}_steps.zip'} at step {newest:,}" in notes
    assert card["resumed_at_steps"] == [newest] and card["steps"] >= STEPS
    # The first decision after the resume is already in the resumed stage's task.
    assert tasks[0] == curriculum_config("ad", newest / STEPS) != curriculum_config("ad", 0.0)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_an_unreadable_checkpoint_is_skipped_with_a_note(killed, tmp_path, damage):
    out, newest = _copy(killed, tmp_path)
    ckpts = out / "checkpoints"
    *_, previous, _ = _steps(ckpts)
    whole = (ckpts / f"ad_{newest}_steps.zip").read_bytes()
    # A zip cut short can read as the network file stored inside it: still unreadable here.
    broken = {"garbage": b"not a zip", "truncated": whole[: len(whole) // 2], "empty": b""}
    (ckpts / f"ad_{newest}_steps.zip").write_bytes(broken[damage])
    notes: list[str] = []
    assert _latest_checkpoint(ckpts, "ad", notes.append) == (
        ckpts / f"ad_{previous}_steps.zip", previous)
    assert len(notes) == 1
    assert notes[0].startswith(f"skipping checkpoint {ckpts / f'ad_{newest}_steps.zip'}: cannot "
                               "be read (")


def test_resume_with_no_readable_checkpoint_is_a_clear_error(killed, tmp_path):
    out, _ = _copy(killed, tmp_path)
    for zip_path in (out / "checkpoints").glob("ad_*_steps.zip"):
        zip_path.write_bytes(b"")
    notes: list[str] = []
    with pytest.raises(FileNotFoundError, match=r"no checkpoint of 'ad' .* that can be read"):
        train("ad", STEPS, 0, out, resume=True, progress_bar=False, log=notes.append)
    assert len(notes) == len(_steps(out / "checkpoints")) and all("skipping" in n for n in notes)
