"""The classifier two-sample test of ``herding compare``: the trial features on hand-made trials
with known values, the grouped folds, the test's null and power, and the report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from herding.config import preset
from herding.humans import read_human_dir
from herding.measures.features import FEATURES, STEP_S, feature_names, resample, trial_features
from herding.measures.twosample import (
    balanced_accuracy,
    classifier_two_sample_test,
    grouped_folds,
    held_out_test,
    univariate_auc,
)
from policies.compare import _standardised_difference, compare, format_report, plot_c2st
from server.cli import main
from tests.herding.test_humans import write_lab
from tests.policies.test_compare import CONFIG, TASK, human_trial

LAB = preset("lab-2020")


def circle_trial(radius: float, omega: float, seconds: float, target_r: float,
                 time_s: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Herder 0 on a circle of ``radius`` m about the region centre at ``omega`` rad/s,
    herder 1 diametrically opposite; four still targets at ``target_r`` m from the centre
    (inside). Returns (herder_pos, target_pos, time_s)."""
    t = np.arange(0.0, seconds + 1e-9, LAB.dt) if time_s is None else time_s
    angle = omega * t
    h0 = radius * np.stack([np.cos(angle), np.sin(angle)], -1)
    herders = np.stack([h0, -h0], 1)
    corners = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=float) * target_r
    targets = np.broadcast_to(corners, (t.size, 4, 2)).copy()
    return herders, targets, t


def values(vector: np.ndarray) -> dict[str, float]:
    return dict(zip(feature_names(), vector.tolist(), strict=True))


def test_features_of_a_herder_on_a_circle() -> None:
    radius, omega, seconds = 0.15, 2.0, 12.0
    herders, targets, t = circle_trial(radius, omega, seconds, 0.03)
    f = values(trial_features(herders, targets, t, LAB, 7.5))
    assert len(f) == len(FEATURES)
    half = omega * STEP_S / 2
    chord = 2 * radius * np.sin(half) / STEP_S  # speed over one 0.2 s step, m/s
    for q in ("q10", "q50", "q90", "q50_contained"):
        assert f[f"speed_{q}"] == pytest.approx(chord, rel=1e-9)
    assert np.isnan(f["speed_q50_gathering"])  # contained throughout
    # The velocity turns by ω·Δt each step: |Δv| = 2 |v| sin(ωΔt/2); the speed is constant.
    assert f["accel_q50"] == pytest.approx(2 * chord * np.sin(half) / STEP_S, rel=1e-9)
    assert f["speed_change_q50"] == pytest.approx(0.0, abs=1e-9)
    assert f["speed_change_q90"] == pytest.approx(0.0, abs=1e-9)
    assert f["angular_speed_rms"] == pytest.approx(omega, rel=1e-9)
    assert f["angular_speed_rms_contained"] == pytest.approx(omega, rel=1e-9)
    assert f["heading_change_q50"] == pytest.approx(omega * 0.1, rel=1e-9)  # rad per 0.1 s
    for q in ("q10", "q50", "q90"):
        assert f[f"radius_{q}"] == pytest.approx(radius, rel=1e-9)
    assert f["radius_gap_q50"] == pytest.approx(0.0, abs=1e-12)
    assert f["separation_q10"] == pytest.approx(180.0)
    assert f["separation_q50"] == pytest.approx(180.0)
    assert f["target_distance"] == pytest.approx(0.03)
    assert f["target_distance_contained"] == pytest.approx(0.03)
    # Over the 4 s window (200 frames) the unwrapped angle advances ω × 199 × 0.02 s.
    assert f["sweep_q50"] == pytest.approx(np.degrees(omega * 199 * LAB.dt), rel=1e-9)
    assert f["gather_time"] == 0.0 and f["completion_time"] == 7.5
    assert np.isnan(f["behind_q50"]) and np.isnan(f["switch_rate"])  # nothing to pursue


def test_features_of_a_straight_run_ignore_the_sampling_jitter() -> None:
    """A herder at a constant 0.4 m/s, recorded at jittered times: the resampled speed is
    exact, the acceleration zero, and a failed trial's completion time is its duration."""
    rng = np.random.default_rng(3)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.012, 0.028, 400)])
    x = 0.4 * t - 1.0
    herders = np.stack([np.stack([x, np.full_like(x, -0.3)], -1),
                        np.stack([-x, np.full_like(x, 0.3)], -1)], 1)
    targets = np.broadcast_to(np.array([0.5, 0.4]), (t.size, 4, 2)).copy()  # all outside
    f = values(trial_features(herders, targets, t, LAB, None))
    for q in ("q10", "q50", "q90", "q50_gathering"):
        assert f[f"speed_{q}"] == pytest.approx(0.4, rel=1e-9)
    assert f["accel_q90"] == pytest.approx(0.0, abs=1e-9)
    assert f["heading_change_q90"] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(f["osc"]) and np.isnan(f["target_distance_contained"])
    assert f["gather_time"] == pytest.approx(t[-1]) == f["completion_time"]
    grid, pos = resample(t, herders)
    assert np.allclose(np.diff(grid), STEP_S) and grid[-1] <= t[-1]
    assert np.allclose(pos[:, 0, 0], 0.4 * grid - 1.0)


def synthetic(n_groups: tuple[int, int], per_group: int, shift: float, seed: int,
              features: int = 8) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Trials of two classes in groups: each group has its own offset (a pair's style,
    sd 0.5) on top of trial noise (sd 1); class 1 is moved by ``shift`` on the first 3
    features."""
    rng = np.random.default_rng(seed)
    rows, labels, groups = [], [], []
    for cls, count in enumerate(n_groups):
        for g in range(count):
            style = rng.normal(0, 0.5, features)
            for _ in range(per_group):
                x = style + rng.normal(0, 1, features)
                x[:3] += shift * cls
                rows.append(x)
                labels.append(cls)
                groups.append(f"{cls}:{g}")
    return np.array(rows), np.array(labels), groups


def test_grouped_folds_never_split_a_group_and_hold_both_classes() -> None:
    rng = np.random.default_rng(0)
    sizes = [1, 1, 6, 1, 3] + [5] * 12  # the experts' pairs, then an agent's 12 starts
    groups = [f"g{i}" for i, s in enumerate(sizes) for _ in range(s)]
    labels = np.array([0 if i < 5 else 1 for i, s in enumerate(sizes) for _ in range(s)])
    for _ in range(20):
        folds = grouped_folds(labels, groups, 5, rng)
        assert sorted(np.concatenate(folds).tolist()) == list(range(len(groups)))
        for test in folds:
            train = np.setdiff1d(np.arange(len(groups)), test)
            assert not {groups[i] for i in test} & {groups[i] for i in train}
            assert set(labels[test]) == {0, 1} and set(labels[train]) == {0, 1}
    with pytest.raises(ValueError, match="fewer than 6 folds"):
        grouped_folds(labels, groups, 6, rng)
    with pytest.raises(ValueError, match="both classes"):
        grouped_folds(np.array([0, 1, 1]), ["a", "a", "b"], 1, rng)


def test_null_two_samples_of_one_distribution_read_chance() -> None:
    x, y, groups = synthetic((6, 12), 3, shift=0.0, seed=5)
    result = classifier_two_sample_test(x, y, groups, seed=1, repeats=2, permutations=19)
    assert 0.35 <= result.accuracy <= 0.65
    assert result.p_permutation > 0.05
    assert result.folds == 5 and result.n == (18, 36) and result.n_groups == (6, 12)
    lo, hi = result.ci95
    assert lo <= result.accuracy <= hi and lo < 0.5 < hi
    assert all(abs(a - 0.5) < 0.3 for a in result.auc)


def test_two_different_distributions_read_near_certainty() -> None:
    x, y, groups = synthetic((6, 12), 3, shift=3.0, seed=5)
    result = classifier_two_sample_test(x, y, groups, seed=1, repeats=2, permutations=19)
    assert result.accuracy >= 0.95
    assert result.p_permutation == pytest.approx(1 / 20)  # no permutation reaches it
    assert max(result.null_accuracies) < result.accuracy
    assert min(result.auc[:3]) > 0.9 and max(abs(a - 0.5) for a in result.auc[3:]) < 0.3


def test_same_seed_same_numbers_and_bad_input() -> None:
    x, y, groups = synthetic((5, 8), 2, shift=1.0, seed=2)
    x[3, 1] = np.nan  # a missing value is filled from the training fold
    a = classifier_two_sample_test(x, y, groups, seed=4, repeats=2, permutations=5)
    b = classifier_two_sample_test(x, y, groups, seed=4, repeats=2, permutations=5)
    assert a.to_dict() == b.to_dict()
    assert classifier_two_sample_test(x, y, groups, seed=5, repeats=2,
                                      permutations=5).to_dict() != a.to_dict()
    with pytest.raises(ValueError, match="at least 2 groups"):
        classifier_two_sample_test(x, y, ["one"] * 10 + groups[10:], seed=0)
    with pytest.raises(ValueError, match="0 or 1"):
        classifier_two_sample_test(x, y + 1, groups, seed=0)


def test_held_out_test_auc_and_balanced_accuracy() -> None:
    x, y, _ = synthetic((4, 4), 5, shift=4.0, seed=8)
    xt, yt, _ = synthetic((2, 2), 5, shift=4.0, seed=9)
    held = held_out_test(x, y, xt, yt, [f"t{i}" for i in range(yt.size)], seed=0,
                         permutations=200)
    assert held.accuracy == 1.0 and held.hit_rates == (1.0, 1.0) and held.n == (10, 10)
    assert held.p_permutation < 0.01 and held.ci95 == (1.0, 1.0)
    assert balanced_accuracy(np.array([0, 1, 1, 1]), np.array([0, 0, 0, 0])) == 0.5
    # Column 2: class 1 (2, 3) against class 0 (1, 3): 2 > 1, 3 > 1, 3 = 3 (half), 2 < 3.
    auc = univariate_auc(np.array([[0.0, 1], [0, 3], [1, 2], [2, 3]]), np.array([0, 0, 1, 1]))
    assert auc.tolist() == [1.0, 0.625]


def test_compare_reports_the_tests_per_pair(tmp_path: Path) -> None:
    folder = tmp_path / "humans"
    folder.mkdir()
    for pair, swing in enumerate((0.5, 0.6, 0.7, 0.8), start=7):
        data = human_trial(swing=swing)
        data["META"]["PairNum"] = pair
        write_lab(folder / f"e{pair}.json.gz", data)
    write_lab(folder / "n1.json.gz", human_trial("novice", swing=0.2))
    result = compare(read_human_dir(folder), ["still"], CONFIG, trials=8, seed=3,
                     replicates=20, c2st_repeats=2, c2st_permutations=9)
    c2st = result.report["c2st"]
    still = c2st["against_experts"]["still"]
    assert still["n"] == [4, 8] and still["n_groups"] == [4, 4] and still["folds"] == 4
    assert still["accuracy"] == 1.0  # still herders against swinging people
    assert still["top_features"][0]["auc"] in (0.0, 1.0)
    assert "skipped" in c2st["against_experts"]["novices"]  # one novice pair
    assert list(c2st["per_pair"]) == ["pair 7", "pair 8", "pair 9", "pair 10"]
    for row in c2st["per_pair"].values():
        assert row["experts"] == 1 and row["agent_trials"] == {"still": 2}
        assert row["c2st"]["still"]["n"] == [1, 2]
        assert set(row["distances"]["speed"]) == {"novices", "still"}
        # what tells the agent from this one pair: still herders against one swinging trial
        top = row["c2st"]["still"]["top_features"]
        assert top and top[0]["auc"] in (0.0, 1.0)
        assert top[0]["median_experts"] != top[0]["median_group"]
    text = format_report(result.report)
    assert "classifier two-sample test" in text and "pair 10 left out" in text
    assert "pair 10 left out: what tells still from this pair" in text
    plot_c2st(c2st, str(tmp_path / "c2st.png"))
    assert (tmp_path / "c2st.png").stat().st_size > 10_000
    off = compare(read_human_dir(folder), ["still"], CONFIG, trials=2, seed=3, replicates=5,
                  c2st=False)
    assert off.report["c2st"] is None
    assert "classifier two-sample" not in format_report(off.report)


def test_cli_c2st_options(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "humans"
    folder.mkdir()
    write_lab(folder / "e1.json.gz", human_trial())
    base = ["compare", "--humans", str(folder), "--agents", "still", "--trials", "2",
            "--bootstrap", "5", *TASK]
    assert main([*base, "--c2st-permutations", "-1", "--out", str(tmp_path / "x")]) == 2
    assert "--c2st-permutations=-1" in capsys.readouterr().err
    assert main([*base, "--no-c2st", "--out", str(tmp_path / "off")]) == 0
    assert json.loads((tmp_path / "off" / "compare.json").read_text())["c2st"] is None
    assert not (tmp_path / "off" / "c2st.png").exists()
    assert main([*base, "--out", str(tmp_path / "on")]) == 0
    data = json.loads((tmp_path / "on" / "compare.json").read_text())
    assert "skipped" in data["c2st"]["against_experts"]["still"]  # one pair of experts
    assert (tmp_path / "on" / "c2st.png").exists()


def test_a_standardised_difference_against_one_trial_uses_the_other_sides_spread() -> None:
    agent = np.array([1.0, 2.0, 3.0])  # sd 1
    assert _standardised_difference(agent, np.array([5.0])) == pytest.approx(-3.0)
    assert _standardised_difference(np.array([5.0]), agent) == pytest.approx(3.0)
    assert math.isnan(_standardised_difference(np.array([1.0]), np.array([2.0])))
    assert math.isnan(_standardised_difference(np.array([]), agent))
