"""AD's first stage played by simple policies (benchmarks/ad_first_stage.py), on a few worlds."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import load_benchmark


def test_the_demonstrator_gathers_and_keeping_still_does_not():
    afs = load_benchmark("ad_first_stage")
    from policies.train import curriculum_config

    config = curriculum_config("ad", 0.0)
    policies = afs.simple_policies(config)
    still = afs.play(policies["still"], config, worlds=3)
    seek = afs.play(policies["seek_goal"], config, worlds=3)
    assert abs(still["herder_radius_m"] - config.herder_start_y) < 1e-9  # they never moved
    assert still["success"] < 1.0
    assert seek["success"] == 1.0 and seek["return"] > still["return"] + 20
    assert seek["herder_radius_m"] < 0.2  # each trial's own second half: holding near the herd


def test_a_batch_reads_as_its_trials_played_one_by_one():
    """Trials that end at different times: the batch's figures are its single trials' means
    (a world counts only while its own trial lasts, not the restarted one after it)."""
    afs = load_benchmark("ad_first_stage")
    from policies.train import curriculum_config

    config = curriculum_config("ad", 0.0)
    seek = afs.simple_policies(config)["seek_goal"]
    batch = afs.play(seek, config, worlds=3, seed=900000)
    alone = [afs.play(seek, config, worlds=1, seed=900000 + w) for w in range(3)]
    for key in ("return", "success", "herder_radius_m"):
        assert batch[key] == pytest.approx(np.mean([a[key] for a in alone]), rel=1e-9), key


def test_the_landscape_turns_at_its_actions_with_its_noise():
    afs = load_benchmark("ad_first_stage")
    from policies.train import curriculum_config

    config = curriculum_config("ad", 0.0)
    policies = afs.landscape(config)
    assert len(policies) == len(afs.NOISE_STDS) * (len(afs.TURNS) + 1) + len(afs.HOLDS)
    assert {hold for _, hold in policies.values()} == {0, *afs.HOLDS}
    obs, rng = np.zeros((4, 12)), np.random.default_rng(0)
    clean = policies["turn a_θ 0.5, noise std 0"][0](obs, None, rng)
    assert np.array_equal(clean, np.tile([0.0, 0.5], (4, 1)))
    noisy = np.concatenate([policies["turn a_θ 0.5, noise std 0.33"][0](obs, None, rng)
                            for _ in range(500)])
    assert noisy.mean(0) == pytest.approx([0.0, 0.5], abs=0.05)
    assert noisy.std(0) == pytest.approx([1 / 3, 1 / 3], rel=0.1)
    turning = afs.play(policies["turn a_θ 0.5, noise std 0"][0], config, worlds=2)
    assert turning["action_theta"] == pytest.approx(0.5) and turning["action_r"] == 0.0
