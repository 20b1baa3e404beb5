"""Statistics that fit the designs (issue 23, item 4): paired tests where two agents play the
same seeds, completion time as a censored outcome, human trials resampled by pair, and a
cross-play reference named before the trials. Known answers worked out by hand or published."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from herding.config import preset
from herding.humans import read_human_dir
from policies import compare as comparing  # its tests_* functions would be collected
from policies.compare import Group, _bootstrap_by_pair, compare, format_report
from policies.crossplay import cell_tests, crossplay
from policies.evaluate import evaluate_pair, format_tests, pair_tests
from policies.stats import (
    censored,
    cluster_resample,
    common_follow_up,
    compare_censored,
    compare_success_clustered,
    compare_success_paired,
    design_effect,
    intracluster_correlation,
    is_paired,
    km_median,
    logrank,
    mcnemar_exact,
    paired_success_interval,
    permutation_test,
    rmst,
    sign_flip_test,
    success_difference_interval,
)
from server.cli import main
from tests.herding.test_humans import write_lab
from tests.policies.test_compare import CONFIG, human_trial

# Freireich et al. 1963 (Gehan 1965): weeks in remission, 6-MP and placebo; 0 = censored.
MP6 = np.array([6, 6, 6, 6, 7, 9, 10, 10, 11, 13, 16, 17, 19, 20, 22, 23, 25, 32, 32, 34, 35.0])
MP6_EVENT = np.array([1, 1, 1, 0, 1, 0, 1, 0, 0, 1, 1, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0], bool)
PLACEBO = np.array([1, 1, 2, 2, 3, 4, 4, 5, 5, 8, 8, 8, 8, 11, 11, 12, 12, 15, 17, 22, 23.0])
CFG = preset("paper", trial_length_s=4, success_hold_s=1)


def test_mcnemar_is_the_exact_binomial_tail_of_the_discordant_pairs():
    # 1 against 9 discordant pairs: 2 · P(X ≤ 1), X ~ Binomial(10, ½) = 2 · 11 / 1024.
    assert mcnemar_exact(1, 9) == pytest.approx(22 / 1024, rel=1e-12)
    assert mcnemar_exact(9, 1) == mcnemar_exact(1, 9)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(5, 5) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    a = [True] * 30 + [True] * 1 + [False] * 9 + [False] * 20
    b = [True] * 30 + [False] * 1 + [True] * 9 + [False] * 20
    r = compare_success_paired(a, b)
    assert r["table"] == {"both": 30, "a_only": 1, "b_only": 9, "neither": 20}
    assert r["p_mcnemar"] == pytest.approx(22 / 1024) and r["design"] == "paired"
    assert r["p_fisher"] > 0.1  # the unpaired test on the same trials sees much less
    with pytest.raises(ValueError):
        compare_success_paired(a, b[:-1])


def test_newcombes_paired_interval():
    # Newcombe 1998 (Stat Med 17:2635), method 10, his example 36 / 12 / 2 / 0.
    lo, hi = paired_success_interval(36, 12, 2, 0)
    assert lo == pytest.approx(0.0569, abs=1e-3) and hi == pytest.approx(0.3404, abs=1e-3)
    # With no correlation (φ = 0) it is the unpaired interval.
    assert paired_success_interval(10, 10, 10, 10) == pytest.approx(
        success_difference_interval(20, 40, 20, 40))


def test_the_paired_test_finds_a_shift_that_the_unpaired_one_misses():
    rng = np.random.default_rng(4)
    start = rng.normal(30.0, 10.0, 40)  # how hard each seed is: shared by both agents
    a = start + 1.0 + rng.normal(0, 0.5, 40)
    b = start + rng.normal(0, 0.5, 40)
    assert permutation_test(a, b) > 0.3
    assert sign_flip_test(a - b) < 0.001
    # Exact on 3 differences: of the 8 sign patterns only all + and all − reach |mean| 2.
    assert sign_flip_test(np.array([1.0, 2.0, 3.0])) == pytest.approx(2 / 8)
    assert math.isnan(sign_flip_test(np.array([np.nan])))


def test_kaplan_meier_median_and_log_rank_of_the_6mp_trial():
    # The textbook answers (R: survfit, survdiff): 6-MP median 23 weeks (16, not reached),
    # placebo 8 (4, 12); log-rank χ² = 16.79, p = 4.17e-5.
    assert km_median(MP6, MP6_EVENT) == {"median": 23.0, "ci95": [16.0, None]}
    assert km_median(PLACEBO, np.ones(21, bool)) == {"median": 8.0, "ci95": [4.0, 12.0]}
    chi2, p = logrank(MP6, MP6_EVENT, PLACEBO, np.ones(21, bool))
    assert chi2 == pytest.approx(16.79, abs=0.01) and p == pytest.approx(4.17e-5, rel=0.01)
    assert km_median(np.array([5.0, 5.0]), np.zeros(2, bool))["median"] is None


def test_rmst_without_censoring_is_the_mean_and_failures_count_as_the_trial_length():
    x = np.random.default_rng(0).uniform(1, 10, 20)
    value, var = rmst(x, np.ones(20, bool), 10.0)
    assert value == pytest.approx(x.mean()) and var == pytest.approx(x.var() / 20)
    times, events = censored(np.array([10.0, np.nan, 30.0, np.nan]), 60.0)
    assert list(times) == [10.0, 60.0, 30.0, 60.0] and list(events) == [1, 0, 1, 0]
    assert rmst(times, events, 60.0)[0] == pytest.approx((10 + 60 + 30 + 60) / 4)
    paired = compare_censored(times, events, times[::-1], events[::-1], 60.0, paired=True)
    assert paired["rmst_difference_s"] == pytest.approx(0.0) and paired["p_logrank"] is None
    unpaired = compare_censored(MP6, MP6_EVENT, PLACEBO, np.ones(21, bool), 23.0)
    assert unpaired["design"] == "unpaired" and unpaired["p_logrank"] < 0.001
    assert unpaired["rmst_difference_s"] > 0 and unpaired["rmst_difference_ci95"][0] > 0


def test_the_bootstrap_by_pair_never_splits_a_pair():
    clusters = ["p1"] * 3 + ["p2"] * 5 + ["p3"] * 1 + ["p4"] * 4
    rng = np.random.default_rng(0)
    for _ in range(200):
        drawn = cluster_resample(clusters, rng)
        counts = np.bincount(drawn, minlength=len(clusters))
        for c in set(clusters):
            members = counts[[i for i, k in enumerate(clusters) if k == c]]
            assert len(set(members)) == 1  # all of a pair's trials, or none, as often
    # Two expert pairs, one always at 0 and one always at 10: drawn by pair, the experts' pool
    # is all 0, half and half, or all 10, so W1 to an agent at 0 is exactly 0, 5 or 10 (drawn
    # by trial it would take values in between).
    def group(name: str, values: list[float], pairs: list[str]) -> Group:
        return Group(name, "human" if name == "experts" else "agent",
                     [{"speed": np.array([v])} for v in values], [True] * len(values),
                     [""] * len(values), pairs=pairs)

    experts = group("experts", [0.0] * 5 + [10.0] * 5, ["a"] * 5 + ["b"] * 5)
    agent = group("agent", [0.0] * 6, ["a"] * 3 + ["b"] * 3)
    boot = _bootstrap_by_pair(experts, [agent], "speed", 300, np.random.default_rng(1))
    assert set(np.round(boot[:, 0], 9)) == {0.0, 5.0, 10.0}


def test_clustered_success_widens_by_the_design_effect():
    # Two pairs of 5 trials, one always succeeding and one never: ρ = 1, deff = 5, so 10
    # trials count as 2 (one per pair).
    clusters = ["a"] * 5 + ["b"] * 5
    both = [1.0] * 5 + [0.0] * 5
    assert intracluster_correlation(both, clusters) == pytest.approx(1.0)
    assert design_effect(both, clusters) == pytest.approx(5.0)
    assert design_effect([1.0, 0.0, 1.0, 0.0], ["a", "a", "b", "b"]) == 1.0  # ρ clipped at 0
    assert design_effect([1.0] * 4, ["a"] * 4) == 4.0  # one pair: one unit
    r = compare_success_clustered([True] * 10, [f"s{i}" for i in range(10)],
                                  [bool(v) for v in both], clusters)
    assert r["n_effective"] == pytest.approx([10.0, 2.0]) and r["pairs"] == [10, 2]
    trials = success_difference_interval(10, 10, 5, 10)
    assert r["ci95"][0] < trials[0] and r["ci95"][1] >= trials[1]  # wider than by trial
    # At 100 % against 95 % the interval still contains 0 (a percentile bootstrap would not:
    # it never draws a failure for a group that always succeeds).
    always = compare_success_clustered([True] * 12, clusters[:2] * 6, [True] * 57 + [False] * 3,
                                       ["x", "y", "z"] * 20)
    assert always["ci95"][0] < 0 < always["ci95"][1]


def test_rmst_follow_up_ends_where_a_curve_stops_being_known():
    done = np.array([10.0, 20.0]), np.ones(2, bool)
    censored_at_90 = np.array([30.0, 90.0]), np.array([True, False])
    assert common_follow_up(*done, *censored_at_90) == 90.0  # done's curve is 0 after 20 s
    assert common_follow_up(*censored_at_90, np.array([50.0]), np.zeros(1, bool)) == 50.0
    assert common_follow_up(*done, np.array([5.0]), np.ones(1, bool)) == 20.0


def test_a_design_is_paired_only_when_the_seeds_match():
    assert is_paired([1, 2, 3], [1, 2, 3])
    assert not is_paired([1, 2, 3], [3, 2, 1]) and not is_paired([1, 2, 3], [1, 2, 4])
    assert not is_paired([1, 2], [1, 2, 3]) and not is_paired([], [])
    dpmp = evaluate_pair(("dpmp", "dpmp"), CFG, [40, 41, 42])
    still = evaluate_pair(("still", "still"), CFG, [40, 41, 42])
    other = evaluate_pair(("still", "still"), CFG, [43, 44, 45])
    same = pair_tests(still, dpmp)
    assert same["design"] == "paired" and "p_mcnemar" in same["success"]
    assert same["completion_time_censored"]["design"] == "paired"
    assert "p_sign_flip" in same["containment_fraction"]
    assert same["success"]["p_fisher"] == pair_tests(other, dpmp)["success"]["p_fisher"]
    apart = pair_tests(other, dpmp)
    assert apart["design"] == "unpaired" and "p_mcnemar" not in apart["success"]
    assert apart["completion_time_censored"]["p_logrank"] is not None
    assert "p_sign_flip" not in apart["containment_fraction"]
    text = format_tests([same, apart])
    assert "paired" in text and "unpaired" in text and "McNemar" in text


def test_crossplay_tests_against_a_reference_named_before_the_trials(tmp_path, capsys):
    results = crossplay(["still", "dpmp"], ["dpmp"], CFG, [40, 41, 42])
    (test,) = cell_tests(results)
    assert test["reference"] == "still" and test["b"] == "still + dpmp"
    assert test["reference_rule"] == "the first agent" and test["design"] == "paired"
    assert "best" in test  # kept, as a description
    (named,) = cell_tests(results, reference="dpmp")
    assert named["b"] == "dpmp + dpmp" and named["reference_rule"] == "named"
    with pytest.raises(ValueError, match="not one of the agents"):
        cell_tests(results, reference="ts")
    short = ["--set", "trial_length_s=4", "--set", "success_hold_s=1", "--trials", "2"]
    assert main(["crossplay", "--agents", "dpmp,still", "--partners", "dpmp",
                 "--reference", "ts", *short, "--out", str(tmp_path)]) == 2
    assert "--reference" in capsys.readouterr().err
    assert main(["crossplay", "--agents", "dpmp,still", "--partners", "dpmp",
                 "--reference", "still", *short, "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "crossplay.json").read_text())
    assert data["tests"][0]["reference"] == "still"
    assert data["cells"][0]["completion_time_censored"]["tau_s"] == 4.0


def test_compare_reports_success_and_censored_time_by_pair(tmp_path):
    for i, swing in enumerate((0.5, 0.6, 0.7)):
        write_lab(tmp_path / f"e{i}.json.gz", human_trial(swing=swing))
    result = compare(read_human_dir(tmp_path), ["still", "dpmp"], CONFIG, 3, 7, replicates=20,
                     c2st=False)
    still = result.report["tests_against_experts"]["still"]
    assert still["success"]["p_fisher"] is not None  # the trials-as-units figures stay
    assert still["success_by_pair"]["difference"] == -1.0
    assert still["success_by_pair"]["pairs"] == [1, 1]
    assert still["success_by_pair"]["design_effect"] == [3.0, 3.0]  # one pair: one unit
    censored_time = still["completion_time_censored"]
    assert censored_time["a"]["events"] == 0 and censored_time["b"]["events"] == 3
    assert len(censored_time["rmst_difference_ci95_by_pair"]) == 2
    assert "by pair" in format_report(result.report)
    (between,) = result.report["tests_between_agents"]  # the same seeds from the same starts
    assert (between["a"], between["b"], between["design"]) == ("still", "dpmp", "paired")
    assert "p_mcnemar" in between["success"] and "p_sign_flip" in between["speed"]
    assert between["completion_time_censored"]["design"] == "paired"
    still_group, dpmp_group = result.groups[-2:]
    dpmp_group.seeds = dpmp_group.seeds[::-1]
    (apart,) = comparing.tests_between_agents([still_group, dpmp_group], 7)
    assert apart["design"] == "unpaired" and "p_mcnemar" not in apart["success"]
    assert "agents against each other" in format_report(result.report)
