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
