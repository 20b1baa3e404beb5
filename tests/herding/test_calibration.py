"""The calibration against recorded trials: the statistics and the replay."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from herding.calibration import (
    FREE_DISTANCE,
    STATISTICS,
    calibrate,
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
    for name in STATISTICS:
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
    for name in STATISTICS:  # the replay reproduces the recording exactly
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
    assert [line.split()[0] for line in lines[1:5]] == list(STATISTICS)
    assert all(line.endswith("m/s") for line in lines[1:5])
    assert len({len(line) for line in lines[:5]}) == 1  # aligned
    assert "trials: 1" in lines[-1]


def test_calibrate_rejects_bad_input(recordings: list[Trial]) -> None:
    with pytest.raises(ValueError, match="at least one trial"):
        calibrate([])
    with pytest.raises(ValueError, match="seeds_per_trial"):
        calibrate(recordings, seeds_per_trial=0)
    foreign = Trial(**{**recordings[0].__dict__, "config": None})
    with pytest.raises(ValueError, match="no config"):
        calibrate([foreign])


def test_release_frame_skips_a_held_start(recordings: list[Trial]) -> None:
    trial = recordings[0]
    assert release_frame(trial) == 0
    held = np.concatenate([np.repeat(trial.target_pos[:1], 30, 0), trial.target_pos[30:]])
    frozen = dataclasses.replace(trial, target_pos=held)
    assert release_frame(frozen) == 29
