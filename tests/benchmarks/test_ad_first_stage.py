"""AD's first stage played by simple policies (benchmarks/ad_first_stage.py), on a few worlds."""

from __future__ import annotations

from tests.helpers import load_benchmark


def test_the_demonstrator_gathers_and_keeping_still_does_not():
    afs = load_benchmark("ad_first_stage")
    from policies.train import curriculum_config

    config = curriculum_config("ad", 0.0)
    policies = afs.simple_policies(config)
    still = afs.play(policies["still"], config, worlds=3)
    seek = afs.play(policies["seek_goal"], config, worlds=3)
    assert still["action_r"] == 0.0 and still["action_theta"] == 0.0
    assert abs(still["herder_radius_m"] - config.herder_start_y) < 1e-9  # they never moved
    assert seek["success"] > still["success"] and seek["return"] > still["return"] + 20
