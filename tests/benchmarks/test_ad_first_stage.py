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
    assert len(policies) == (len(afs.NOISE_STDS) * (len(afs.TURNS) + 1) + len(afs.HOLDS)
                             + len(afs.SPLIT_NOISES) * (len(afs.TURNS) + 1))
    assert {hold for _, hold in policies.values()} == {0, *afs.HOLDS}
    obs, rng = np.zeros((4, 12)), np.random.default_rng(0)
    clean = policies["turn a_θ 0.5, noise std 0"][0](obs, None, rng)
    assert np.array_equal(clean, np.tile([0.0, 0.5], (4, 1)))
    noisy = np.concatenate([policies["turn a_θ 0.5, noise std 0.33"][0](obs, None, rng)
                            for _ in range(500)])
    assert noisy.mean(0) == pytest.approx([0.0, 0.5], abs=0.05)
    assert noisy.std(0) == pytest.approx([1 / 3, 1 / 3], rel=0.1)
    split = np.concatenate([policies["turn a_θ 0.5, noise std 0 radial, 0.33 angular"][0](
        obs, None, rng) for _ in range(500)])
    assert split[:, 0].tolist() == [0.0] * len(split)  # no radial noise at all
    assert split[:, 1].std() == pytest.approx(1 / 3, rel=0.1)
    turning = afs.play(policies["turn a_θ 0.5, noise std 0"][0], config, worlds=2)
    assert turning["action_theta"] == pytest.approx(0.5) and turning["action_r"] == 0.0


def test_the_curve_plays_every_checkpoint_of_a_run_in_step_order(tmp_path, monkeypatch):
    import json

    import policies.train
    from herding.config import preset
    from policies.train import curriculum_config, override, paper_hyperparameters, train

    evaluate = policies.train.evaluate_policy_success  # one short held-out trial a time
    monkeypatch.setattr(policies.train, "evaluate_policy_success",
                        lambda policy, method, seeds, config=None: evaluate(
                            policy, method, seeds[:1], preset("paper", trial_length_s=1.0)))
    hp = override(paper_hyperparameters("ad"), worlds=4, n_steps=16, batch_size=32, hidden=16,
                  eval_trials=1, eval_every=0.5, checkpoint_every=0.3, torch_threads=1)
    train("ad", 1280, 0, tmp_path / "run", hp, progress_bar=False, log=lambda _m: None,
          recipe="paper")
    afs = load_benchmark("ad_first_stage")
    config = curriculum_config("ad", 0.0).replace(trial_length_s=2.0)
    data = afs.write_curves([("tiny", tmp_path / "run")], config, 2, tmp_path / "curve")
    rows = data["runs"][0]["first_stage"]
    steps = [int(s) for s, _, _ in rows]
    assert len(steps) >= 3 and steps == sorted(steps)  # 384 before 1024, not as text
    assert all(0.0 <= won <= 1.0 and np.isfinite(ret) for _, ret, won in rows)
    assert data["runs"][0]["recipe"] == "paper" and set(data["references"]) == {
        "still", "seek_goal"}
    assert json.loads((tmp_path / "curve.json").read_text()) == data
    assert (tmp_path / "curve.png").stat().st_size > 0
