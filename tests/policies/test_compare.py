"""Agents against humans: the mixed human reader, the comparison and ``herding compare``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from herding.config import preset
from herding.humans import HumanDataError, human_group, lab_labels, read_human_dir
from herding.measures import MEASURES
from herding.record import RecordingError, write_trial
from policies.compare import check_layout, compare, run_agent
from server.cli import main
from tests.helpers import assert_read_fails
from tests.herding.test_humans import lab_dict, write_lab

N_FRAMES = 200  # 4 s at 50 Hz
TASK = ["--set", "trial_length_s=4", "--set", "success_hold_s=1"]
CONFIG = preset("lab-2020", trial_length_s=4.0, success_hold_s=1.0)


def human_trial(kind: str = "expert", swing: float = 0.6) -> dict[str, Any]:
    """A 4 s lab trial on the centred layout (1 s hold within 4 s): the targets are brought to
    the centre over the first 2 s, then both herders swing ±``swing`` rad about it at 1 Hz."""
    data = lab_dict(n_frames=N_FRAMES, region=(0, 0), hold_s=1)
    data["META"]["MaxTrialLength"] = 4
    k = np.arange(N_FRAMES)
    th = swing * np.sin(2 * np.pi * 0.02 * k)
    for i, herder in enumerate(data["Herders"]):
        side = 1.0 if herder["IDNumber"] == 1 else -1.0  # lab herder 1 is at the top
        herder["Type"] = f"human_{kind}"
        herder["Position"] = [{"x": side * 0.18 * np.sin(a), "y": 0.015,
                               "z": side * 0.18 * np.cos(a) + 0.001 * i} for a in th]
    for j, target in enumerate(data["Targets"]):
        start = np.array([target["Position"][0]["x"], target["Position"][0]["z"]])
        end = np.array([0.02 * (j - 1.5), 0.0])
        w = np.clip(k / 100, 0, 1)[:, None]
        path = (1 - w) * start + w * end
        target["Position"] = [{"x": x, "y": 0.0125, "z": z} for x, z in path]
    return data


@pytest.fixture
def humans(tmp_path: Path) -> Path:
    folder = tmp_path / "humans"
    folder.mkdir()
    write_lab(folder / "e1.json.gz", human_trial())
    write_lab(folder / "e2.json", human_trial(swing=0.9))
    write_lab(folder / "n1.json.gz", human_trial("novice", swing=0.2))
    return folder


def test_reads_lab_files_and_recordings_alike(humans: Path, tmp_path: Path) -> None:
    (humans / "notes.txt").write_text("not a trial")
    expert = read_human_dir(humans)[0]
    write_trial(humans / "r1.jsonl.gz", expert)  # our own recording of the same trial
    unnamed = {k: v for k, v in expert.meta.items() if k != "file"}
    write_trial(humans / "r2.jsonl", dataclasses.replace(expert, meta=unnamed))
    trials = read_human_dir(humans)
    assert [t.meta["file"] for t in trials] == ["e1.json.gz", "e2.json", "n1.json.gz",
                                                "e1.json.gz", "r2.jsonl"]
    assert [human_group(t) for t in trials] == ["expert", "expert", "novice", "expert", "expert"]
    labels = lab_labels(trials[3])
    assert labels is not None and labels.shape == (N_FRAMES, 2)
    assert np.array_equal(labels, lab_labels(trials[0]))
    raw = expert.meta["targeted_target"]  # herder 0 first, 1-based, 0 = none
    assert labels[:, 0].tolist() == [v - 1 for v in raw[0]]
    with pytest.raises(NotADirectoryError):
        read_human_dir(tmp_path / "missing")


def test_human_group_needs_both_drivers_of_one_kind(humans: Path) -> None:
    trial = read_human_dir(humans)[0]
    mixed = [trial.drivers[0], {"name": "ts"}]
    assert human_group(dataclasses.replace(trial, drivers=mixed)) is None


def test_malformed_labels_in_a_recording_name_file_and_field(humans: Path) -> None:
    trial = read_human_dir(humans)[0]
    bad = dict(trial.meta, targeted_target=[[9] * N_FRAMES, [0] * N_FRAMES])
    path = write_trial(humans / "bad.jsonl", dataclasses.replace(trial, meta=bad))
    assert_read_fails(lambda p: read_human_dir(p.parent), HumanDataError, path,
                      "meta.targeted_target", "0..4")


def test_malformed_lab_file_names_file_and_field(humans: Path) -> None:
    data = human_trial()
    data["Herders"][1]["TargetedTarget"][3] = "two"
    path = write_lab(humans / "e3.json", data)
    assert_read_fails(lambda p: read_human_dir(p.parent), HumanDataError, path,
                      "Herders[1].TargetedTarget")


def test_truncated_recording_names_file(humans: Path) -> None:
    path = humans / "cut.jsonl"
    write_trial(path, read_human_dir(humans)[0])
    path.write_text("\n".join(path.read_text().splitlines()[:10]) + "\n")
    assert_read_fails(lambda p: read_human_dir(p.parent), RecordingError, path, "truncated")


def test_agents_start_where_the_experts_did(humans: Path) -> None:
    experts = read_human_dir(humans)[:2]
    runs, drivers = run_agent("still", CONFIG, [experts[1], experts[0], experts[1]], [5, 6, 7])
    assert [t.seed for t in runs] == [5, 6, 7] and drivers == [{"name": "still"}] * 2
    for run, start in zip(runs, [experts[1], experts[0], experts[1]], strict=True):
        assert np.array_equal(run.target_pos[0], start.target_pos[0])
        assert np.array_equal(run.herder_pos[-1], start.herder_pos[0])  # still herders


def test_layout_must_be_the_experts(humans: Path) -> None:
    experts = read_human_dir(humans)[:2]
    check_layout(CONFIG, experts)
    check_layout(CONFIG.replace(herder_start_y=0.3, spawn_half_x=0.2, contact_friction=0.45),
                 experts)  # free fields
    with pytest.raises(ValueError, match=r"e1\.json\.gz: .*field_width 1\.8 \(task\) vs 1\.9"):
        check_layout(preset("paper", trial_length_s=4.0, success_hold_s=1.0), experts)


def test_compare_measures_every_group(humans: Path) -> None:
    result = compare(read_human_dir(humans), ["dpmp", "still"], CONFIG, trials=3, seed=11,
                     replicates=30)
    report = result.report
    assert [g["name"] for g in report["groups"]] == ["experts", "novices", "dpmp", "still"]
    experts = report["groups"][0]
    assert experts["n_trials"] == 2 and experts["success_rate"] == 1.0
    assert experts["per_trial"]["completion_time"] == [[pytest.approx(3.98)]] * 2
    assert experts["summary"]["osc"]["median"] == pytest.approx(1.0, abs=0.05)
    # The swing of ±0.6 and ±0.9 rad: sweeps of 2 × 34.4° and 2 × 51.6°.
    assert experts["summary"]["sweep"]["q1"] == pytest.approx(68.8, abs=0.5)
    assert experts["summary"]["sweep"]["q3"] == pytest.approx(103.1, abs=0.5)
    assert report["seeds"] == [11, 12, 13]
    assert report["groups"][3]["sources"] == ["seed 11 from e1.json.gz", "seed 12 from e2.json",
                                              "seed 13 from e1.json.gz"]
    for m in MEASURES:
        assert set(report["distances"][m.name]) == {"novices", "dpmp", "still"}
        (pair,) = report["contrasts"][m.name]
        assert (pair["a"], pair["b"]) == ("dpmp", "still")
    # Still herders never move: the whole expert speed distribution away from 0.
    still = report["distances"]["speed"]["still"]
    assert still["w1"] == pytest.approx(experts["summary"]["speed"]["mean"])
    lo, hi = still["ci95"]
    assert lo <= still["w1"] <= hi
    assert report["pursuit_rule_vs_lab_labels"]["herder_frames"] > 0


def test_compare_needs_experts(humans: Path) -> None:
    novices = [t for t in read_human_dir(humans) if human_group(t) == "novice"]
    with pytest.raises(ValueError, match="no expert trials"):
        compare(novices, ["dpmp"], CONFIG, trials=1, seed=0)


def test_cli_compare_writes_report_table_and_plot(humans: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "a"
    args = ["compare", "--humans", str(humans), "--agents", "dpmp,dpmp-coc", "--trials", "2",
            "--bootstrap", "20", "--seed", "4", *TASK]
    assert main([*args, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "novices (yardstick)" in text and "dpmp − dpmp-coc" in text and "%OSC" in text
    assert (out / "compare.txt").read_text() == text
    assert (out / "distributions.png").stat().st_size > 10_000
    data = json.loads((out / "compare.json").read_text())
    assert data["preset"] == "lab-2020" and data["humans_folder"] == str(humans)
    assert main([*args, "--out", str(tmp_path / "b")]) == 0  # same seed, same report
    assert (tmp_path / "b" / "compare.json").read_text() == (out / "compare.json").read_text()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--agents", "dpmp,robot"], "unknown agent 'robot'"),
        (["--agents", "dpmp,dpmp"], "'dpmp' is named twice"),
        (["--agents", ","], "name at least one agent"),
        (["--trials", "0"], "--trials=0"),
        (["--bootstrap", "0"], "--bootstrap=0"),
        (["--preset", "paper"], "field_width 1.8 (task) vs 1.9 (file)"),
    ],
)
def test_cli_bad_input_is_a_clear_error_and_writes_nothing(humans, tmp_path, capsys, args,
                                                           needle) -> None:
    out = tmp_path / "out"
    assert main(["compare", "--humans", str(humans), "--agents", "dpmp", *TASK, *args,
                 "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_cli_missing_empty_or_malformed_humans(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    base = ["compare", "--agents", "dpmp", *TASK, "--out", str(out)]
    assert main([*base, "--humans", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main([*base, "--humans", str(tmp_path / "empty")]) == 2
    assert "no trials found" in capsys.readouterr().err
    data = human_trial()
    del data["Targets"][1]["Position"]
    bad = write_lab(tmp_path / "empty" / "broken.json", data)
    assert main([*base, "--humans", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "missing key Targets[1].Position" in err
    assert not out.exists()
