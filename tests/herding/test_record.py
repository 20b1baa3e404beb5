"""The trial recording format: Trial, the streaming writer, the validating reader."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from herding.config import preset
from herding.drivers import ReplayController, StillController
from herding.record import (
    FORMAT_VERSION,
    RecordingError,
    RecordingWriter,
    Trial,
    read_trial,
    trial_from_rollout,
    write_trial,
)
from herding.rollout import run
from tests.helpers import assert_read_fails

DRIVERS = [{"name": "replay", "params": {"path": "sweep"}}, {"name": "still"}]


@pytest.fixture(scope="module")
def trial() -> Trial:
    """A short simulated trial with velocities: herder 0 sweeps, herder 1 stands still."""
    config = preset("paper")
    k = np.arange(80)
    path = np.stack([0.3 * np.sin(k / 10.0), -config.herder_start_y + 0.002 * k], -1)
    roll = run(config, [11], [ReplayController(path), StillController()], max_frames=79)
    return trial_from_rollout(roll, 0, DRIVERS, {"source": "test", "note": "ünïcode"})


def bare_trial(frames: int = 5) -> Trial:
    """A foreign-data trial: no config, no seed, no velocities, 3 targets."""
    rng = np.random.default_rng(0)
    return Trial(
        config=None,
        seed=None,
        drivers=[{"name": "human"}, {"name": "human"}],
        time_s=np.cumsum(rng.uniform(0.01, 0.03, frames)),
        herder_pos=rng.normal(size=(frames, 2, 2)),
        target_pos=rng.normal(size=(frames, 3, 2)),
        outcome={"success": False, "completion_time_s": None, "frames": frames},
    )


def lines_of(path: Path) -> list[str]:
    return path.read_text().splitlines()


def write_lines(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


def assert_fails(path: Path, *words: str) -> str:
    return assert_read_fails(read_trial, RecordingError, path, *words)


# ---------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("name", ["t.jsonl", "t.jsonl.gz"])
def test_round_trip_is_bit_for_bit(tmp_path: Path, trial: Trial, name: str) -> None:
    path = write_trial(tmp_path / name, trial)
    back = read_trial(path)
    assert back == trial
    for field in ("time_s", "herder_pos", "target_pos", "herder_vel", "target_vel"):
        assert getattr(back, field).tobytes() == getattr(trial, field).tobytes()
    assert back.config == trial.config and back.seed == 11
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    if name.endswith(".gz"):
        assert gzip.decompress(path.read_bytes()).startswith(b'{"format":"herding-trial"')


def test_round_trip_without_config_or_velocities(tmp_path: Path) -> None:
    trial = bare_trial()
    back = read_trial(write_trial(tmp_path / "b.jsonl.gz", trial))
    assert back == trial and back.config is None and back.herder_vel is None


def test_file_layout(tmp_path: Path, trial: Trial) -> None:
    lines = [json.loads(x) for x in lines_of(write_trial(tmp_path / "t.jsonl", trial))]
    head, first, end = lines[0], lines[1], lines[-1]
    assert head["format"] == "herding-trial" and head["version"] == FORMAT_VERSION == 1
    assert set(head) == {"format", "version", "config", "seed", "drivers", "meta"}
    assert set(first) == {"k", "t", "h", "ta", "hv", "tv"} and first["k"] == 0
    assert end == {"end": trial.outcome, "frames": trial.frames}
    assert len(lines) == trial.frames + 2


def test_equality_sees_one_bit(trial: Trial) -> None:
    pos = trial.target_pos.copy()
    pos[3, 1, 0] = np.nextafter(pos[3, 1, 0], 1.0)
    other = Trial(**{**trial.__dict__, "target_pos": pos})
    assert other != trial
    assert Trial(**trial.__dict__) == trial


def test_trial_validates_and_is_read_only(trial: Trial) -> None:
    assert not trial.target_pos.flags.writeable
    base = trial.__dict__
    with pytest.raises(ValueError, match="herder_pos has shape"):
        Trial(**{**base, "herder_pos": np.zeros((trial.frames, 3, 2))})
    with pytest.raises(ValueError, match="NaN"):
        Trial(**{**base, "time_s": np.full(trial.frames, np.nan)})
    with pytest.raises(ValueError, match="strictly increasing"):
        Trial(**{**base, "time_s": np.zeros(trial.frames)})
    with pytest.raises(ValueError, match="frames"):
        Trial(**{**base, "outcome": {**trial.outcome, "frames": 3}})
    with pytest.raises(ValueError, match="drivers"):
        Trial(**{**base, "drivers": [{}]})


# ---------------------------------------------------------------------------- writer
def test_streaming_writer(tmp_path: Path, trial: Trial) -> None:
    path = tmp_path / "s.jsonl.gz"
    with RecordingWriter(path, trial.config, trial.seed, trial.drivers, trial.meta) as w:
        for k in range(trial.frames):
            w.append(trial.time_s[k], trial.herder_pos[k], trial.target_pos[k],
                     trial.herder_vel[k], trial.target_vel[k])
            assert not path.exists()
        assert w.close(trial.outcome) == path
    assert read_trial(path) == trial
    assert not w.partial_path.exists()


def test_crash_leaves_only_the_partial_file(tmp_path: Path, trial: Trial) -> None:
    path = tmp_path / "c.jsonl.gz"
    with pytest.raises(KeyError), RecordingWriter(path, trial.config, 1, DRIVERS, {}) as w:
        for k in range(10):
            w.append(k * 0.02, trial.herder_pos[k], trial.target_pos[k])
        raise KeyError("crash")
    assert not path.exists()
    assert w.partial_path.exists()
    # The partial file is a complete gzip stream of the frames so far, reported as truncated.
    recovered = tmp_path / "recovered.jsonl.gz"
    recovered.write_bytes(w.partial_path.read_bytes())
    assert_fails(recovered, "line 11", "truncated", "10 frame")
    # A second writer never overwrites the recovery data.
    with pytest.raises(FileExistsError):
        RecordingWriter(path, trial.config, 1, DRIVERS, {})


def test_partial_file_is_flushed_per_frame(tmp_path: Path, trial: Trial) -> None:
    w = RecordingWriter(tmp_path / "f.jsonl", None, None, DRIVERS, {})
    w.append(0.0, trial.herder_pos[0], trial.target_pos[0])
    w.append(0.02, trial.herder_pos[1], trial.target_pos[1])
    assert len(lines_of(w.partial_path)) == 3  # readable while the trial is still running
    w.close({"success": True, "completion_time_s": 0.02})


def test_block_without_close_keeps_partial(tmp_path: Path, trial: Trial) -> None:
    path = tmp_path / "n.jsonl"
    with pytest.raises(RuntimeError, match="without close"), \
            RecordingWriter(path, None, None, DRIVERS, {}) as w:
        w.append(0.0, trial.herder_pos[0], trial.target_pos[0])
    assert not path.exists() and w.partial_path.exists()


def test_writer_rejects_bad_frames(tmp_path: Path, trial: Trial) -> None:
    w = RecordingWriter(tmp_path / "w.jsonl", trial.config, 0, DRIVERS, {})
    h, ta = trial.herder_pos[0], trial.target_pos[0]
    with pytest.raises(ValueError, match="target_pos has shape"):
        w.append(0.0, h, ta[:3])
    with pytest.raises(ValueError, match="NaN"):
        w.append(0.0, np.full((2, 2), np.nan), ta)
    w.append(0.0, h, ta)
    with pytest.raises(ValueError, match="after the last frame"):
        w.append(0.0, h, ta)
    with pytest.raises(ValueError, match="every frame or in none"):
        w.append(0.02, h, ta, np.zeros((2, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="success"):
        w.close({"completion_time_s": None})
    w.close({"success": False, "completion_time_s": None})
    with pytest.raises(RuntimeError, match="closed"):
        w.append(1.0, h, ta)


def test_a_live_frame_line_is_the_compact_json_of_its_values(tmp_path: Path) -> None:
    """The line of a live frame, written from float64 arrays and a tuple of floats without
    copies, is the one compact JSON object of the values, key by key (the format unchanged)."""
    rng = np.random.default_rng(3)
    h, ta, hv, tv, c = (rng.normal(size=s) for s in ((2, 2), (4, 2), (2, 2), (4, 2), (2, 2)))
    tick = (0.02, float(rng.uniform(0.02, 0.03)))
    w = RecordingWriter(tmp_path / "w.jsonl", preset("paper"), 0, DRIVERS, {})
    w.append(0.0, h, ta, hv, tv, c, tick)
    w.append(0.02, h.astype(np.float32), ta.tolist(), hv, tv, c.astype(int), [0.04, 0.05])
    w.close({"success": False, "completion_time_s": None})
    lines = lines_of(tmp_path / "w.jsonl")
    assert lines[1] == json.dumps(
        {"k": 0, "t": 0.0, "h": h.tolist(), "ta": ta.tolist(), "hv": hv.tolist(),
         "tv": tv.tolist(), "c": c.tolist(), "ts": list(tick)}, separators=(",", ":"))
    second = json.loads(lines[2])
    assert second["h"] == h.astype(np.float32).astype(np.float64).tolist()
    assert second["c"] == c.astype(int).astype(float).tolist() and second["ts"] == [0.04, 0.05]


@pytest.mark.parametrize("field", ["herder_vel", "target_vel", "command", "tick"])
def test_a_nan_in_any_part_of_a_frame_is_refused_by_name_and_nothing_written(tmp_path, field):
    w = RecordingWriter(tmp_path / "w.jsonl", preset("paper"), 0, DRIVERS, {})
    parts = {"herder_vel": np.zeros((2, 2)), "target_vel": np.zeros((4, 2)),
             "command": np.zeros((2, 2)), "tick": (0.0, 0.0)}
    parts[field] = (0.0, np.inf) if field == "tick" else np.full_like(parts[field], np.nan)
    with pytest.raises(ValueError, match=f"{field} holds NaN"):
        w.append(0.0, np.zeros((2, 2)), np.zeros((4, 2)), **parts)
    assert w.frames == 0
    w.abandon()
    assert (tmp_path / "w.jsonl.partial").read_text().count("\n") == 1  # the header alone


def test_write_trial_failure_leaves_nothing(tmp_path: Path) -> None:
    trial = bare_trial()
    bad = Trial(**{**trial.__dict__, "meta": {"x": np.arange(2)}})  # not JSON-native
    with pytest.raises(TypeError):
        write_trial(tmp_path / "x.jsonl", bad)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- reader errors
@pytest.fixture
def good(tmp_path: Path) -> Path:
    return write_trial(tmp_path / "g.jsonl", bare_trial())


def test_not_json(good: Path) -> None:
    lines = lines_of(good)
    lines[2] = lines[2][:-5]
    assert_fails(write_lines(good, lines), "line 3", "not JSON")


def test_not_gzip_when_named_gz(tmp_path: Path, good: Path) -> None:
    fake = tmp_path / "fake.jsonl.gz"
    fake.write_bytes(good.read_bytes())
    assert_fails(fake, "not gzip")


def test_truncated_gzip(tmp_path: Path) -> None:
    path = write_trial(tmp_path / "t.jsonl.gz", bare_trial(200))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert_fails(path, "truncated gzip")


def test_missing_end_line(good: Path) -> None:
    assert_fails(write_lines(good, lines_of(good)[:-1]), "line 6", "truncated", "5 frame")


def test_empty_file(tmp_path: Path) -> None:
    assert_fails(write_lines(tmp_path / "e.jsonl", []), "line 1", "empty")


def edit_header(path: Path, **changes: object) -> Path:
    lines = lines_of(path)
    head = json.loads(lines[0])
    head.update(changes)
    for key in [k for k, v in changes.items() if v is ...]:
        del head[key]
    lines[0] = json.dumps(head)
    return write_lines(path, lines)


def test_wrong_version(good: Path) -> None:
    assert_fails(edit_header(good, version=2), "line 1", "unknown format version 2")


def test_wrong_format(good: Path) -> None:
    assert_fails(edit_header(good, format="other"), "line 1", "not a herding-trial file")


def test_missing_header_key(good: Path) -> None:
    assert_fails(edit_header(good, drivers=...), "line 1", "header lacks drivers")


def test_invalid_config(good: Path) -> None:
    assert_fails(edit_header(good, config={"n_targets": 99}), "line 1", "invalid config")


def test_frames_out_of_order(good: Path) -> None:
    lines = lines_of(good)
    lines[2], lines[3] = lines[3], lines[2]
    assert_fails(write_lines(good, lines), "line 3", "frame 2 out of order", "expected frame 1")


def edit_frame(path: Path, index: int, **changes: object) -> Path:
    lines = lines_of(path)
    frame = json.loads(lines[1 + index])
    frame.update(changes)
    lines[1 + index] = json.dumps(frame)
    return write_lines(path, lines)


def test_three_herders(good: Path) -> None:
    assert_fails(edit_frame(good, 2, h=[[0, 0], [0, 0], [0, 0]]), "line 4", '"h" has 3 points')


def test_target_count_changes(good: Path) -> None:
    assert_fails(edit_frame(good, 3, ta=[[0, 0], [1, 1]]), "line 5", '"ta" has 2 points',
                 "expected 3")


def test_target_count_must_match_config(tmp_path: Path, trial: Trial) -> None:
    path = write_trial(tmp_path / "c.jsonl", trial)
    assert_fails(edit_frame(path, 0, ta=[[0, 0]] * 3), "line 2", "expected 4")


def test_not_a_point(good: Path) -> None:
    assert_fails(edit_frame(good, 0, h=[[0, "x"], [0, 0]]), "line 2", "not an [x, y] pair")


def test_nan(good: Path) -> None:
    lines = lines_of(good)
    frame = json.loads(lines[2])
    lines[2] = json.dumps({**frame, "ta": [[float("nan"), 0.0]] + frame["ta"][1:]})
    assert "NaN" in lines[2]
    assert_fails(write_lines(good, lines), "line 3", "non-finite number NaN")


def test_overflowing_number(good: Path) -> None:
    lines = lines_of(good)
    lines[1] = json.dumps({**json.loads(lines[1]), "t": 12345.5}).replace("12345.5", "1e999")
    assert_fails(write_lines(good, lines), "line 2", '"t" must be a finite number')


def test_frame_count_mismatch(good: Path) -> None:
    lines = lines_of(good)
    end = json.loads(lines[-1])
    lines[-1] = json.dumps({**end, "frames": 4})
    assert_fails(write_lines(good, lines), "line 7", "4 frames", "has 5")
    lines[-1] = json.dumps({"end": {**end["end"], "frames": 4}, "frames": 5})
    assert_fails(write_lines(good, lines), "line 7", "outcome frames=4")


def test_data_after_end(good: Path) -> None:
    lines = lines_of(good)
    assert_fails(write_lines(good, [*lines, lines[1]]), "line 8", "after the end line")


def test_time_goes_backwards(good: Path) -> None:
    assert_fails(edit_frame(good, 2, t=-1.0), "line 4", "not after the previous frame")


# ---------------------------------------------------------------------------- from a rollout
def test_trial_from_rollout_still() -> None:
    config = preset("paper")
    roll = run(config, [5, 6], [StillController(), StillController()], max_frames=50)
    trial = trial_from_rollout(roll, 1, [{"name": "still"}, {"name": "still"}])
    assert trial.frames == 51 and trial.seed == 6 and trial.config == config
    assert np.array_equal(trial.time_s, np.arange(51) * config.dt)
    assert np.array_equal(trial.target_pos, roll.target_pos[:, 1])
    assert np.all(trial.herder_pos == roll.herder_pos[0, 1])
    assert trial.outcome == {"success": False, "completion_time_s": None, "ended": "aborted",
                             "abort_reason": "the run stopped at frame 50", "frames": 51}
    assert trial.meta == {}
    with pytest.raises(IndexError):
        trial_from_rollout(roll, 2, DRIVERS)
    bare = run(config, [5], [StillController(), StillController()], max_frames=5, record=False)
    with pytest.raises(ValueError, match="record=False"):
        trial_from_rollout(bare, 0, DRIVERS)


def test_trial_from_rollout_success() -> None:
    # Targets spawned inside the region and herders far away: success after the hold time.
    config = preset("pnas-exp1", end_on_success=True, success_hold_s=0.5, random_scale=0.0,
                    herder_start_y=0.29)
    roll = run(config, [1], [StillController(), StillController()])
    trial = trial_from_rollout(roll, 0, DRIVERS)
    assert trial.outcome["success"] is True and trial.outcome["ended"] == "success"
    assert trial.frames == 26 and trial.outcome["completion_time_s"] == 25 * config.dt


def test_a_cut_off_recording_is_read_up_to_its_last_whole_frame(tmp_path, paper):
    from herding.record import read_partial_trial

    path = tmp_path / "cut.jsonl.gz"
    with pytest.raises(KeyboardInterrupt), RecordingWriter(path, paper, 3, [{"name": "a"},
                                                                            {"name": "b"}],
                                                            {}) as w:
        for k in range(50):
            w.append(0.02 * k, np.zeros((2, 2)) + k, np.zeros((4, 2)))
        raise KeyboardInterrupt  # a crash: the partial file stays, without its end line
    partial = path.with_name(path.name + ".partial")
    whole = read_partial_trial(partial)
    assert whole.frames == 50 and whole.outcome["ended"] == "incomplete"
    assert not whole.outcome["success"]
    data = partial.read_bytes()
    partial.write_bytes(data[: len(data) * 2 // 3])  # and the last block half written
    cut = read_partial_trial(partial)
    assert 0 < cut.frames < 50
    assert np.array_equal(cut.herder_pos, whole.herder_pos[: cut.frames])
    with pytest.raises(RecordingError, match=r"truncated|gzip"):
        read_trial(partial)
    partial.write_bytes(data[:5])
    with pytest.raises(RecordingError):
        read_partial_trial(partial)


# ---------------------------------------------------------------------------- input events
def with_inputs(tmp_path: Path, trial: Trial, inputs: list) -> Path:
    """A plain-text recording of ``trial`` with input lines after frame 2 (bypassing the
    writer's own checks)."""
    lines = lines_of(write_trial(tmp_path / "i.jsonl", trial))
    return write_lines(tmp_path / "i.jsonl", lines[:4] + [json.dumps({"in": e}) for e in inputs]
                       + lines[4:])


GOOD_EVENTS = [
    {"kind": "state", "keys": ["up"], "pointer": None, "stick": [0.0, 0.0],
     "device": "keyboard", "k": 2, "herder": 0},
    {"kind": "key", "key": "right", "down": True, "t_page": 17.5, "k": 2, "herder": 0,
     "arrive_s": 0.04},
    {"kind": "pointer", "x": None, "y": None, "t_page": 18.0, "k": 2, "herder": 1,
     "arrive_s": 0.041},
    {"kind": "gamepad", "x": -0.5, "y": 1, "t_page": 18.5, "k": 2, "herder": 1,
     "arrive_s": 0.042},
    {"kind": "release", "k": 2, "herder": 0, "arrive_s": 0.043},
]


def test_input_events_are_read_back_as_written(tmp_path: Path, trial: Trial) -> None:
    assert read_trial(with_inputs(tmp_path, trial, GOOD_EVENTS)).inputs == GOOD_EVENTS


@pytest.mark.parametrize("change, words", [
    ({"kind": "teleport"}, ["kind", "teleport"]),
    ({"key": "space"}, ["'key' must be up, down, left or right"]),
    ({"down": "yes"}, ["'down' must be true or false"]),
    ({"herder": 2}, ["'herder' must be 0 or 1"]),
    ({"t_page": "soon"}, ["'t_page'"]),
    ({"colour": "red"}, ["unknown field(s) colour"]),
    ({"k": 1}, ["input event for frame 1 after frame 2"]),
])
def test_a_malformed_input_event_is_refused_naming_its_line(tmp_path, trial, change, words):
    bad = {**GOOD_EVENTS[1], **change}
    assert_fails(with_inputs(tmp_path, trial, [bad]), "line 5", *words)


def test_input_events_of_every_kind_are_checked(tmp_path: Path, trial: Trial) -> None:
    for bad, words in (
        ({**GOOD_EVENTS[0], "device": "mouse"}, ["'device'"]),
        ({**GOOD_EVENTS[0], "t_page": 3.0}, ["unknown field(s) t_page"]),
        ({**GOOD_EVENTS[2], "x": 0.1}, ["must both be numbers or both null"]),
        ({**GOOD_EVENTS[3], "y": 2.0}, ["'y' must be a number in −1..1"]),
        ({k: v for k, v in GOOD_EVENTS[1].items() if k != "herder"}, ["lacks herder"]),
    ):
        assert_fails(with_inputs(tmp_path, trial, [bad]), "line 5", *words)


def test_lines_a_failed_flush_lost_are_not_written_again(tmp_path):
    """A flush that fails (a full disk) loses its lines; abandoning the writer afterwards
    keeps every line flushed before, once, and none of the lost ones."""
    config = preset("paper")
    path = tmp_path / "t.jsonl"
    writer = RecordingWriter(path, config, 1, DRIVERS, {}, flush_every=1)
    zeros = (np.zeros((2, 2)), np.zeros((config.n_targets, 2)))
    writer.append(0.0, *zeros)
    write = writer._stream.write

    def full(data: bytes) -> int:
        raise OSError(28, "No space left on device")

    writer._stream.write = full
    with pytest.raises(OSError):
        writer.append(0.02, *zeros)
    writer._stream.write = write
    writer.abandon()
    lines = writer.partial_path.read_text().splitlines()
    assert len(lines) == 2 and all(lines)  # the header and frame 0, each once
    assert json.loads(lines[1])["k"] == 0
