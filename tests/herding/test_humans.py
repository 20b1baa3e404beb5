"""The lab's human trial reader, on small synthetic files written in the lab's layout."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from herding.calibration import replay_config, replay_start
from herding.drivers import ReplayController
from herding.humans import HUMAN_MAX_SPEED, HumanDataError, read_lab_dir, read_lab_trial
from herding.record import read_trial, write_trial
from herding.rollout import run
from tests.helpers import assert_read_fails

N_FRAMES = 300
T0 = 273.017  # the lab's clock does not start at 0


def xyz(x: float, z: float, y: float = 0.0) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def lab_dict(
    n_frames: int = N_FRAMES,
    region: tuple[float, float] = (-0.6, 0.3),
    hold_s: int = 20,
    n_targets: int = 4,
    success: int = 1,
) -> dict[str, Any]:
    """A lab trial: lab herder 1 sweeps the top at up to ≈ 1.9 m/s per axis, lab herder 2 the
    bottom; targets drift at 0.05 m/s in different directions. Unity (x, z) is the ground."""
    k = np.arange(n_frames)
    t = T0 + 0.02 * k
    paths = {
        1: np.stack([0.3 * np.sin(2 * np.pi * t), 0.44 - 0.0002 * k], -1),
        2: np.stack([-0.2 + 0.0005 * k, -0.45 + 0.02 * np.sin(t)], -1),
    }
    starts = [(0.2, 0.1), (-0.3, -0.2), (0.5, -0.3), (-0.1, 0.25), (0.0, 0.0)][:n_targets]
    angles = np.arange(n_targets) * 1.3
    n = n_frames

    def per_frame(value: Any) -> list[Any]:
        return [value] * n

    def agent_size(d: float) -> list[dict[str, float]]:
        return per_frame(xyz(d, d, d))

    herders = [
        {
            "IDNumber": i,
            "Type": "human_expert",
            "Controller": "touchpen_hand",
            "Size": agent_size(0.029999999329447746),
            "Position": [xyz(x, z, 0.015) for x, z in paths[i]],
            "TargetedTarget": [int(v) for v in (k // 50 + i) % (n_targets + 1)],
            "Behavior": per_frame("Undefined"),
        }
        for i in (1, 2)
    ]
    targets = [
        {
            "IDNumber": j + 1,
            "Controller": "brownian_dynamics",
            "RepulsionDistanceThreshold": 0.11999999731779099,
            "RepulsionForceMax": 30.0,
            "Size": agent_size(0.02500000037252903),
            "Position": [xyz(sx + 0.001 * np.cos(a) * kk, sz + 0.001 * np.sin(a) * kk, 0.0125)
                         for kk in k],
            "Contained": per_frame(False),
        }
        for j, ((sx, sz), a) in enumerate(zip(starts, angles, strict=True))
    ]
    fence = [(-0.949999988079071, 0.0), (0.0, -0.5), (0.949999988079071, 0.0), (0.0, 0.5)]
    return {
        "META": {
            "ReferenceID": "Synthetic-Pair",
            "PairNum": 7,
            "BlockNum": 0,
            "TrialNum": 3,
            "MaxTrialLength": 120,
            "FixedUpdate": 50,
            "WriteRate": 50,
            "FileLength": n,
            "TimeStamps": t.tolist(),
            "TrialSuccess": success,
            "MaxHerders": 2,
            "MaxTargets": n_targets,
            "SuccessCriteria": f"Keep TA-herd contained within containment area for {hold_s} "
                               "consecutive seconds, within the maximum 2-minute trial length.",
        },
        "Environments": {"Size": per_frame(xyz(2.0, 1.0, 1.1)), "Position": per_frame(xyz(0, 0))},
        "Fences": [{"IDNumber": i + 1, "Position": per_frame(xyz(x, z)),
                    "Size": per_frame(xyz(0.005, 1.02))} for i, (x, z) in enumerate(fence)],
        "ContainmentAreas": {
            "IDNumber": 1,
            "Position": per_frame(xyz(region[0] - 2.384e-8, region[1] + 1.192e-8)),
            "Size": per_frame(xyz(0.19200000166893005, 0.19200000166893005, 0.005)),
        },
        "Herders": herders,
        "Targets": targets,
    }


def write_lab(path: Path, data: dict[str, Any], gz: bool | None = None) -> Path:
    """Write a lab file, gzip-compressed when ``gz`` (default: when the name ends in .gz)."""
    text = json.dumps(data).encode()
    path.write_bytes(gzip.compress(text) if (path.name.endswith(".gz") if gz is None else gz)
                     else text)
    return path


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    return lab_dict()


def test_reads_plain_and_gzip_alike(tmp_path: Path, data: dict[str, Any]) -> None:
    plain = read_lab_trial(write_lab(tmp_path / "a.json", data))
    packed = read_lab_trial(write_lab(tmp_path / "a.json.gz", data))
    sniffed = read_lab_trial(write_lab(tmp_path / "b.json", data, gz=True))  # by content
    assert plain.frames == N_FRAMES
    assert np.array_equal(plain.target_pos, packed.target_pos)
    assert np.array_equal(plain.herder_pos, sniffed.herder_pos)


def test_coordinates_and_herder_order(tmp_path: Path, data: dict[str, Any]) -> None:
    trial = read_lab_trial(write_lab(tmp_path / "a.json.gz", data))
    for j, target in enumerate(data["Targets"]):
        for k in (0, 123, N_FRAMES - 1):
            p = target["Position"][k]
            assert trial.target_pos[k, j].tolist() == [p["x"], p["z"]]  # Unity (x, z) → (x, y)
    # Herder 0 is the bottom one: lab herder 2; herder 1 is lab herder 1 (top).
    assert [d["lab_id"] for d in trial.drivers] == [2, 1]
    assert trial.herder_pos[0, 0, 1] < 0 < trial.herder_pos[0, 1, 1]
    p = data["Herders"][1]["Position"][77]
    assert trial.herder_pos[77, 0].tolist() == [p["x"], p["z"]]
    assert trial.drivers[0] == {"name": "human", "type": "human_expert",
                                "controller": "touchpen_hand", "lab_id": 2}
    targeted = trial.meta["targeted_target"]
    assert targeted == [data["Herders"][1]["TargetedTarget"], data["Herders"][0]["TargetedTarget"]]


def test_config_time_and_outcome(tmp_path: Path, data: dict[str, Any]) -> None:
    trial = read_lab_trial(write_lab(tmp_path / "a.json", data))
    c = trial.config
    assert c is not None
    assert (c.field_width, c.field_height) == (1.9, 1.0)
    assert (c.region_x, c.region_y, c.region_radius) == (-0.6, 0.3, 0.096)  # off-centre
    assert c.success_hold_s == 20.0 and c.trial_length_s == 120.0 and c.dt == 0.02
    assert (c.target_diameter, c.herder_diameter, c.repulsion_distance) == (0.025, 0.03, 0.12)
    assert c.n_targets == 4 and c.herder_max_speed == HUMAN_MAX_SPEED
    # The spawn area was reduced to fit around the off-centre region.
    assert abs(c.region_x) + c.spawn_half_x <= c.half_width - c.target_radius
    assert abs(c.region_y) + c.spawn_half_y <= c.half_height - c.target_radius
    assert trial.time_s[0] == 0.0
    assert trial.time_s[-1] == pytest.approx(0.02 * (N_FRAMES - 1))
    assert trial.outcome == {"success": True, "completion_time_s": trial.time_s[-1],
                             "frames": N_FRAMES}
    assert trial.seed is None and trial.herder_vel is None and trial.target_vel is None
    assert {k: v for k, v in trial.meta.items() if k != "targeted_target"} == {
        "source": "lab", "file": "a.json", "reference_id": "Synthetic-Pair", "pair_num": 7,
        "trial_num": 3}


def test_centred_expert_layout_and_failure(tmp_path: Path) -> None:
    trial = read_lab_trial(write_lab(tmp_path / "e.json", lab_dict(region=(0, 0), hold_s=15,
                                                                  success=0)))
    c = trial.config
    assert c is not None and (c.region_x, c.region_y) == (0.0, 0.0)
    assert c.success_hold_s == 15.0 and (c.spawn_half_x, c.spawn_half_y) == (0.6, 0.3)
    assert trial.outcome["success"] is False and trial.outcome["completion_time_s"] is None


def test_unmappable_layout_gives_no_config(tmp_path: Path) -> None:
    trial = read_lab_trial(write_lab(tmp_path / "one.json", lab_dict(n_targets=1)))
    assert trial.config is None and "n_targets" in trial.meta["config_error"]
    assert trial.n_targets == 1


def test_round_trips_through_the_recording_format(tmp_path: Path, data: dict[str, Any]) -> None:
    trial = read_lab_trial(write_lab(tmp_path / "a.json", data))
    assert read_trial(write_trial(tmp_path / "a.jsonl.gz", trial)) == trial


def test_replay_follows_fast_human_herders(tmp_path: Path, data: dict[str, Any]) -> None:
    trial = read_lab_trial(write_lab(tmp_path / "a.json", data))
    assert np.abs(np.diff(trial.herder_pos, axis=0)).max() / 0.02 > 1.5  # faster than 1 m/s
    config = replay_config(trial)
    seeds = np.arange(2)
    roll = run(config, seeds, [ReplayController(trial.herder_pos[:, h]) for h in (0, 1)],
               start=replay_start(trial, config, seeds))
    assert roll.herder_pos.shape[0] == trial.frames
    np.testing.assert_allclose(roll.herder_pos[:, 1], trial.herder_pos, atol=1e-12)


def test_read_lab_dir(tmp_path: Path, data: dict[str, Any]) -> None:
    write_lab(tmp_path / "b.json.gz", data)
    write_lab(tmp_path / "a.json", lab_dict(n_frames=50))
    (tmp_path / "README.md").write_text("not a trial")
    trials = read_lab_dir(tmp_path)
    assert [t.meta["file"] for t in trials] == ["a.json", "b.json.gz"]
    assert [t.frames for t in trials] == [50, N_FRAMES]
    with pytest.raises(NotADirectoryError):
        read_lab_dir(tmp_path / "README.md")


# ---------------------------------------------------------------------------- errors
def assert_fails(path: Path, *words: str) -> None:
    assert_read_fails(read_lab_trial, HumanDataError, path, *words)


def test_truncated_gzip(tmp_path: Path, data: dict[str, Any]) -> None:
    path = write_lab(tmp_path / "t.json.gz", data)
    packed = path.read_bytes()
    path.write_bytes(packed[: len(packed) // 2])
    assert_fails(path, "truncated gzip")


def test_gz_name_without_gzip(tmp_path: Path, data: dict[str, Any]) -> None:
    assert_fails(write_lab(tmp_path / "t.json.gz", data, gz=False), "not gzip")


def test_invalid_json(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{"META": {')
    assert_fails(path, "invalid JSON")


def test_missing_herders(tmp_path: Path) -> None:
    data = lab_dict(n_frames=20)
    del data["Herders"]
    assert_fails(write_lab(tmp_path / "m.json", data), "missing key Herders")


def test_missing_nested_key(tmp_path: Path) -> None:
    data = lab_dict(n_frames=20)
    del data["Targets"][2]["Position"]
    assert_fails(write_lab(tmp_path / "m.json", data), "missing key Targets[2].Position")


def test_mismatched_frame_lists(tmp_path: Path) -> None:
    data = lab_dict(n_frames=20)
    data["Herders"][0]["Position"].pop()
    assert_fails(write_lab(tmp_path / "m.json", data), "Herders[0].Position has 19 frames",
                 "TimeStamps has 20")


def test_non_finite_position(tmp_path: Path) -> None:
    data = lab_dict(n_frames=20)
    data["Targets"][1]["Position"][5]["z"] = float("nan")
    assert_fails(write_lab(tmp_path / "m.json", data), "Targets[1].Position", "NaN")


def test_unparsed_success_criteria(tmp_path: Path) -> None:
    data = lab_dict(n_frames=20)
    data["META"]["SuccessCriteria"] = "Keep them in for a while."
    assert_fails(write_lab(tmp_path / "m.json", data), "META.SuccessCriteria")


def test_times_must_increase(tmp_path: Path) -> None:
    data = lab_dict(n_frames=20)
    data["META"]["TimeStamps"][7] = data["META"]["TimeStamps"][6]
    assert_fails(write_lab(tmp_path / "m.json", data), "time_s must be strictly increasing")
