"""Recordings made by earlier versions of the server still re-run bit for bit."""

from __future__ import annotations

from pathlib import Path

import pytest

from herding.record import read_trial
from policies import registry
from server.replay import compare_frames, rerun

DATA = Path(__file__).parent / "data"
LEGACY = sorted(DATA.glob("legacy-*.jsonl.gz"))


def test_the_legacy_recordings_are_there():
    assert len(LEGACY) >= 4


@pytest.mark.parametrize("path", LEGACY, ids=[p.name for p in LEGACY])
def test_a_legacy_recording_reruns_bit_for_bit(path):
    trial = read_trial(path)
    assert trial.inputs, "a co-play recording holds its participant's input events"
    result = compare_frames(trial, rerun(trial, registry.make_described))
    assert result["identical"], result
    assert result["frames_rerun"] == trial.frames
