"""The calibration against recorded trials: the statistics and the replay."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from herding.calibration import (
    CONTAINED_STATISTICS,
    FREE_DISTANCE,
    REPLAY_FIELDS,
    SPEED_STATISTICS,
    STATISTICS,
    calibrate,
    contained_speeds,
    contained_windows,
    format_table,
    release_frame,
    replay_config,
    speed_statistics,
    target_speeds,
)
from herding.config import preset
from herding.drivers import ReplayController
from herding.record import Trial, trial_from_rollout
from herding.rollout import run
from herding.world import reset

DT = 0.02


def line_trial(speeds: np.ndarray, herder_gap: float = 1.0) -> tuple[np.ndarray, ...]:
    """One target moving along (3, 4)/5 at speeds[k] (m/s) in frame k ≥ 1, one herder
    ``herder_gap`` m beside it and one far away: (target_pos, herder_pos, time_s)."""
    n = len(speeds) + 1
    direction = np.array([0.6, 0.8])
    s = np.concatenate([[0.0], np.cumsum(speeds) * DT])
    target = (s[:, None] * direction)[:, None, :]  # (F, 1, 2)
    herders = np.stack([target[:, 0] + [0.0, herder_gap], np.full((n, 2), 5.0)], 1)
    return target, herders, np.arange(n) * DT


def test_constant_velocity_speed_is_exact() -> None:
    target, herders, t = line_trial(np.full(300, 0.05))
    samples = target_speeds(target, herders, t, DT)
    assert samples.speed.shape == (300, 1)
    np.testing.assert_allclose(samples.speed, 0.05, rtol=1e-9)
    assert samples.free.all()
    stats = speed_statistics([samples])
    for name in SPEED_STATISTICS:
        assert stats[name] == pytest.approx(0.05, rel=1e-9)


def test_free_means_no_herder_within_015m() -> None:
    near = target_speeds(*line_trial(np.full(10, 0.05), FREE_DISTANCE - 0.01), DT)
    far = target_speeds(*line_trial(np.full(10, 0.05), FREE_DISTANCE + 0.01), DT)
    assert not near.free.any() and far.free.all()
    late = target_speeds(*line_trial(np.full(300, 0.05), 0.05), DT)
    assert math.isnan(speed_statistics([late])["free_p50"])  # no free target after 4 s
    assert speed_statistics([late])["ramp_1_2"] == pytest.approx(0.05)


def test_windows_and_pooling() -> None:
    t = np.arange(1, 301) * DT  # the time of each speed sample
    speeds = np.where(t <= 1.0, 0.002, np.where(t <= 2.0, 0.025, 0.08))
    speeds[t > 4.0] = np.where(np.arange((t > 4.0).sum()) % 2, 0.07, 0.09)
    a = target_speeds(*line_trial(speeds), DT)
    stats = speed_statistics([a])
    assert stats["ramp_0_1"] == pytest.approx(0.002)
    assert stats["ramp_1_2"] == pytest.approx(0.025)
    assert stats["free_p50"] == pytest.approx(0.08)
    assert stats["free_p95"] == pytest.approx(0.09)
    slow = target_speeds(*line_trial(np.full(300, 0.01)), DT)
    pooled = speed_statistics([a, slow])
    assert pooled["ramp_0_1"] == pytest.approx(0.006)  # median of 50 × 0.002 and 50 × 0.01


# ---------------------------------------------------------------------------- the replay
def simulated_recordings(seeds: list[int], seconds: float = 10.0) -> list[Trial]:
    """Trials made by our own simulator: from their start, the herders sweep x = ±0.7 m at
    y = ∓0.3 m, up to ≈ 1.5 m/s (faster than the default 1 m/s limit, as humans do)."""
    config = preset("lab-2020", herder_max_speed=10.0, trial_length_s=seconds,
                    success_hold_s=seconds)
    k = np.arange(config.trial_frames + 1)
    sweep = 0.7 * np.sin(2 * np.pi * k * config.dt / 3.0)
    paths = [np.stack([sweep, np.full(k.shape, y)], -1) for y in (-0.3, 0.3)]
    roll = run(config, seeds, [ReplayController(p) for p in paths])
    drivers = [{"name": "replay"}, {"name": "replay"}]
    return [trial_from_rollout(roll, b, drivers) for b in range(len(seeds))]


@pytest.fixture(scope="module")
def recordings() -> list[Trial]:
    return simulated_recordings(list(range(100, 108)))


def test_replay_config_runs_the_recorded_frames(recordings: list[Trial]) -> None:
    config = replay_config(recordings[0])
    assert config.trial_frames + 1 == recordings[0].frames
    assert config.end_on_success is False


def test_same_seeds_reproduce_the_recording(recordings: list[Trial]) -> None:
    result = calibrate(recordings, seeds_per_trial=1, base_seed=100)
    assert result["n_trials"] == 8
    for name in SPEED_STATISTICS:  # the replay reproduces the recording exactly
        assert result[name]["simulated"] == result[name]["recorded"]


def test_other_seeds_agree_within_noise(recordings: list[Trial]) -> None:
    # Tolerances: 4 × the standard deviation of simulated − recorded over 30 sets of 8 such
    # recordings (0.0043, < 1e-4, 0.0006, 0.0026 m/s; the mean differences were all within
    # 0.001 m/s of 0). The free median is the noisiest: about half its samples sit at the cap.
    result = calibrate(recordings, seeds_per_trial=4, base_seed=0)
    tolerance = {"free_p50": 0.017, "free_p95": 0.001, "ramp_0_1": 0.0025, "ramp_1_2": 0.011}
    for name, tol in tolerance.items():
        sim, rec = result[name]["simulated"], result[name]["recorded"]
        assert abs(sim - rec) < tol, (name, sim, rec)
    assert 0.0 < result["ramp_0_1"]["recorded"] < result["ramp_1_2"]["recorded"]
    assert result["free_p95"]["recorded"] <= preset("lab-2020").target_max_speed + 1e-12


def test_format_table(recordings: list[Trial]) -> None:
    result = calibrate(recordings[:1], seeds_per_trial=1, base_seed=100)
    table = format_table(result)
    lines = table.splitlines()
    assert lines[0].split() == ["statistic", "recorded", "simulated", "difference", "unit"]
    rows = len(STATISTICS) + 1
    assert [line.split()[0] for line in lines[1:rows]] == list(STATISTICS)
    assert all(line.endswith("m/s") for line in lines[1:rows])
    assert len({len(line) for line in lines[:rows]}) == 1  # aligned
    assert "trials: 1" in lines[-1]


def test_calibrate_rejects_bad_input(recordings: list[Trial]) -> None:
    with pytest.raises(ValueError, match="at least one trial"):
        calibrate([])
    with pytest.raises(ValueError, match="seeds_per_trial"):
        calibrate(recordings, seeds_per_trial=0)
    foreign = Trial(**{**recordings[0].__dict__, "config": None})
    with pytest.raises(ValueError, match="no config"):
        calibrate([foreign])
    for name in REPLAY_FIELDS:
        with pytest.raises(ValueError, match=name):
            calibrate(recordings[:1], changes={name: 1})
    with pytest.raises(ValueError, match="contact_friction"):
        calibrate(recordings[:1], changes={"contact_friction": -1.0})


# ------------------------------------------------------------------ contained targets
def test_contained_speeds_count_only_frames_with_every_target_inside() -> None:
    config = preset("lab-2020", n_targets=2)
    r = config.inside_radius
    centre = np.array([config.region_x, config.region_y])
    # frame by frame: both inside; one just outside; both inside (each moving 0.001 m/frame)
    a = centre + np.array([[0.0, 0.0], [0.001, 0.0], [0.002, 0.0], [0.003, 0.0]])
    b = centre + np.array([[0.0, 0.01], [0.0, r + 0.001], [0.0, r - 0.001], [0.0, 0.01]])
    speeds = contained_speeds(np.stack([a, b], 1), config)
    # a frame's speed is the step into it, counted when every target is inside at its end:
    # frame 1 has b outside; frames 2 and 3 count (a at 0.001 m a frame; b 0.002 m, then r − 0.011)
    assert speeds.size == 4
    np.testing.assert_allclose(speeds, np.array([0.001, 0.002, 0.001, r - 0.011]) / config.dt)


def held_recordings(seeds: list[int]) -> list[Trial]:
    """Trials with the targets placed inside the region, 3 cm apart, and the herders 13 cm
    either side of its centre from the first frame, swinging ±0.5 rad about it every 4 s, so
    most frames have every target contained, pushed by both herders."""
    config = preset("lab-2020", trial_length_s=8.0, success_hold_s=8.0)
    centre = np.array([config.region_x, config.region_y])
    angle = 0.5 * np.sin(2 * np.pi * np.arange(config.trial_frames + 1) * config.dt / 4.0)
    swing = 0.13 * np.stack([np.cos(angle), np.sin(angle)], -1)
    paths = [centre - swing, centre + swing]
    start = reset(config, np.array(seeds))
    square = centre + 0.015 * np.array([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])
    start = dataclasses.replace(
        start, target_pos=np.broadcast_to(square, start.target_pos.shape).copy(),
        herder_pos=np.broadcast_to(np.stack([p[0] for p in paths]),
                                   start.herder_pos.shape).copy())
    roll = run(config, None, [ReplayController(p) for p in paths], start=start)
    drivers = [{"name": "replay"}, {"name": "replay"}]
    return [trial_from_rollout(roll, b, drivers) for b in range(len(seeds))]


def test_contained_windows_start_contained_and_do_not_overlap() -> None:
    trial = held_recordings([5])[0]
    config = replay_config(trial)
    starts = contained_windows(trial, config, 0, 100)
    assert starts.size >= 1
    assert np.all(np.diff(starts) >= 100) and starts[0] >= 1
    assert np.all(starts + 100 < trial.frames)
    held = np.all(np.hypot(trial.target_pos[starts, :, 0] - config.region_x,
                           trial.target_pos[starts, :, 1] - config.region_y)
                  <= config.inside_radius, axis=1)
    assert held.all()


def test_a_window_starts_from_the_recorded_frame_and_follows_it() -> None:
    """Frame 0 of a simulated window is the recorded frame it starts at, and, with the
    recording's own physics and herders, the next frames follow the recording closely (a
    window shifted by one frame would be off by a frame's motion, ~1e-3 m)."""
    from herding.calibration import _contained_replays

    trial = held_recordings([5])[0]
    config = replay_config(trial)
    starts = contained_windows(trial, config, 0, 100)
    sim = _contained_replays(trial, config, starts, 100, np.array([5]))
    for w, k in enumerate(starts):
        np.testing.assert_array_equal(sim[0, w], trial.target_pos[k])
        np.testing.assert_allclose(sim[1:6, w], trial.target_pos[k + 1:k + 6], atol=1e-9)


def test_contained_windows_agree_with_the_recording_and_see_the_contacts() -> None:
    """Simulated from the recorded state, the windows read what the recording reads (up to
    the velocity estimated from positions and the random-walk force, which a window starts at
    0 and draws from its own frame counter); turning the contacts off moves them."""
    trials = held_recordings([5, 6, 7, 8])
    same = calibrate(trials, seeds_per_trial=1, base_seed=5)
    assert same["n_contained_windows"] > 0
    for name in CONTAINED_STATISTICS:
        sim, rec = same[name]["simulated"], same[name]["recorded"]
        assert abs(sim - rec) < 0.05 * rec, (name, sim, rec)  # measured: within 1 %
    # measured: contacts off +23 %, Unity's default friction −27 % on the median
    for change in ({"contact_model": "none"}, {"contact_friction": 0.6}):
        moved = calibrate(trials, seeds_per_trial=1, base_seed=5, changes=change)
        rec = same["contained_p50"]["recorded"]
        assert abs(moved["contained_p50"]["simulated"] - rec) > 0.1 * rec, change


def test_release_frame_skips_a_held_start(recordings: list[Trial]) -> None:
    trial = recordings[0]
    assert release_frame(trial) == 0
    held = np.concatenate([np.repeat(trial.target_pos[:1], 30, 0), trial.target_pos[30:]])
    frozen = dataclasses.replace(trial, target_pos=held)
    assert release_frame(frozen) == 29
