"""The herder-speed check against a preset's limit (benchmarks/herder_speed.py), on lab files
of known herder paths."""

from __future__ import annotations

import json
import sys
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from herding.humans import read_human_dir
from tests.helpers import load_benchmark
from tests.herding.test_humans import lab_dict, write_lab, xyz

DT = 0.02
STEP = 0.008
"""Metres per input update of the synthetic pen: 0.4 m/s when a frame carries one update."""


@pytest.fixture(scope="module")
def hs() -> ModuleType:
    return load_benchmark("herder_speed")


def lab_trial(updates: list[int], repeats: int, kind: str) -> dict[str, Any]:
    """A lab trial whose two herders (z = −0.44, +0.44) move along x by STEP per input update,
    each frame carrying the next count of ``updates``, the pattern ``repeats`` times."""
    k = np.tile(updates, repeats)
    x = -0.8 + STEP * np.concatenate([[0], np.cumsum(k)])
    data = lab_dict(n_frames=x.size)
    for herder, z in zip(data["Herders"], (0.44, -0.44), strict=True):
        herder["Type"] = kind
        herder["Position"] = [xyz(v, z, 0.015) for v in x]
    return data


def test_a_steady_pen_sampled_unevenly_exceeds_the_limit_frame_to_frame_only(hs, tmp_path):
    # A true 0.8 m/s (2 updates a frame on average) read as 0.4, 0.8, 1.2, 0.8 m/s frame to frame.
    write_lab(tmp_path / "e.json.gz", lab_trial([1, 2, 3, 2], 25, "human_expert"))
    write_lab(tmp_path / "n.json.gz", lab_trial([0, 4, 2, 2], 25, "human_novice"))
    result = hs.herder_speed(read_human_dir(tmp_path), 1.0, (0.08, 0.2))
    assert list(result) == ["expert", "novice"]
    expert = result["expert"]
    assert expert["n_trials"] == 1
    frame, four, ten = expert["windows"]
    assert frame["window_s"] is None and four["window_s"] == 0.08
    assert frame["herder_frames"] == 200
    assert frame["over_limit_frames"] == pytest.approx(0.25)
    assert frame["over_limit_axis_samples"] == pytest.approx(0.125)  # y never moves
    assert frame["faster_axis_m_s"]["max"] == pytest.approx(1.2)
    assert frame["faster_axis_m_s"]["p50"] == pytest.approx(0.8)
    assert frame["accel_p50_m_s2"] == pytest.approx(20.0)  # ±0.4 m/s every 0.02 s
    assert frame["over_limit_share_in_opening"] == 1.0  # the trial lasts 2 s
    assert frame["over_limit_frames_after_opening"] is None
    # Over whole patterns (4 frames) the pen's true speed; over 0.2 s within one update of it.
    assert four["faster_axis_m_s"]["p50"] == pytest.approx(0.8)
    assert four["faster_axis_m_s"]["max"] == pytest.approx(0.8)
    assert four["over_limit_frames"] == 0.0
    assert four["accel_p99_m_s2"] == pytest.approx(0.0, abs=1e-6)
    assert four["herder_frames"] == 2 * (101 - 4)
    assert ten["faster_axis_m_s"]["max"] == pytest.approx(0.84)
    assert ten["over_limit_frames"] == 0.0
    noise = expert["noise"]
    assert noise["over_limit_within_limit_on_mean"] == 1.0
    # The centred 0.1 s mean of frame j spans 5 frames: 8 updates and k_{j+2} again.
    assert noise["ratio_p10_p50_p90"] == pytest.approx([0.4 / 0.88, 1.0, 1.2 / 0.72])
    assert sum(noise["ratio_counts"]) == noise["ratio_samples"] == 2 * (100 - 4)
    sampling = expert["sampling"]
    assert sampling["rate_hz"] == pytest.approx(50.0)
    assert sampling["repeated_positions"] == 0.0
    assert sampling["smallest_step_m"] == pytest.approx(STEP)
    novice = result["novice"]
    assert novice["sampling"]["repeated_positions"] == pytest.approx(0.25)
    assert novice["windows"][0]["faster_axis_m_s"]["max"] == pytest.approx(1.6)
    assert novice["windows"][1]["faster_axis_m_s"]["max"] == pytest.approx(0.8)


def test_alternating_excess_is_told_from_motion_and_other_trials_are_left_out(hs, tmp_path):
    # 1 and 3 updates in turn: 0.4 and 1.2 m/s frame to frame about a true 0.8 m/s.
    write_lab(tmp_path / "e.json", lab_trial([1, 3], 30, "human_expert"))
    write_lab(tmp_path / "m.json", lab_trial([2], 60, "dpmp"))
    result = hs.herder_speed(read_human_dir(tmp_path), 1.0, (0.1,))
    assert list(result) == ["expert"] and result["expert"]["n_trials"] == 1
    frame, tenth = result["expert"]["windows"]
    assert frame["over_limit_frames"] == pytest.approx(0.5)
    assert tenth["faster_axis_m_s"]["max"] == pytest.approx(0.88)  # 11 updates in 5 frames
    assert tenth["over_limit_frames"] == 0.0
    noise = result["expert"]["noise"]
    assert noise["over_limit_within_limit_on_mean"] == 1.0
    assert noise["residual_lag1_autocorrelation"] == pytest.approx(-1.0)
    assert noise["ratio_p10_p50_p90"][0] == pytest.approx(0.4 / 0.72)
    assert noise["ratio_p10_p50_p90"][2] == pytest.approx(1.2 / 0.88)


def test_the_script_writes_its_report(hs, tmp_path, monkeypatch, capsys):
    humans, out = tmp_path / "humans", tmp_path / "results"
    humans.mkdir()
    write_lab(humans / "e.json.gz", lab_trial([1, 2, 3, 2], 10, "human_expert"))
    monkeypatch.setattr(sys, "argv", ["herder_speed.py", "--humans", str(humans),
                                      "--results", str(out), "--windows", "0.08"])
    assert hs.main() == 0
    data = json.loads((out / "herder_speed.json").read_text())
    assert data["preset"] == "lab-2020" and data["limit_m_s"] == 1.0 and data["skipped"] == 0
    assert data["groups"]["expert"]["windows"][0]["over_limit_frames"] == pytest.approx(0.25)
    text = (out / "herder_speed.txt").read_text()
    assert text.strip() == capsys.readouterr().out.strip()
    assert "expert: 1 trials" in text and "0.08 s" in text
