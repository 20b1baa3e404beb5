"""Trained agents' options (issue 13): the decision rule, AD's start delay, recorded parameters;
and the end-to-end baseline's decision model and a tiny training run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from herding.config import preset
from herding.envs.batched import BatchedHerding, SingleWorldView
from herding.rollout import run
from policies import registry
from policies.hybrid import HybridController, make_decision_model, recorded_params
from policies.train import Hyperparameters, train

SHORT = preset("paper", trial_length_s=3.0)


def test_ad_waits_its_start_delay_and_ts_keeps_its_dpmp_delay():
    seeds = [5, 6, 7, 8]
    ro = run(SHORT, seeds, [registry.make("ad"), registry.make("ad")])
    moved = np.any(np.abs(ro.herder_pos - ro.herder_pos[0]) > 0, axis=-1)  # (F, B, 2)
    first = moved.argmax(0) * SHORT.dt
    assert np.all(first >= 0.3 - 1e-9) and np.all(first <= 1.2 + 0.1 + 1e-9)
    assert len(np.unique(first)) > 1  # a delay per world and herder
    legacy = run(SHORT, seeds, [registry.make("ad", delay_min_s=0.0, delay_max_s=0.0)] * 2)
    assert np.any(np.abs(legacy.herder_pos[3] - legacy.herder_pos[0]) > 0)
    assert registry.make("ts").delay_s == (0.0, 0.0)


def test_the_decision_rule_is_an_option_recorded_with_the_agent():
    for name, decision in (("ts", "argmax"), ("ts-sampled", "sampled"),
                           ("ad-sampled", "sampled")):
        params = registry.make(name).describe()["params"]
        assert params["decision"] == decision
    with pytest.raises(ValueError, match="decision"):
        registry.make("ts", decision="greedy")
    with pytest.raises(TypeError, match="not speed"):
        registry.make("ad", speed=2)


@pytest.mark.parametrize("method", ["ts", "ad"])
def test_sampled_decisions_differ_from_argmax_and_do_not_depend_on_the_batch(method):
    seeds = [11, 12, 13]
    sampled = run(SHORT, seeds, [registry.make(f"{method}-sampled") for _ in range(2)])
    argmax = run(SHORT, seeds, [registry.make(method) for _ in range(2)])
    assert not np.array_equal(sampled.herder_pos, argmax.herder_pos)
    alone = run(SHORT, [12], [registry.make(f"{method}-sampled") for _ in range(2)])
    n = alone.herder_pos.shape[0]
    # The draws are the trial's own; AD's float32 network output may round differently in a
    # batch of another size (as with argmax), TS's discrete choice does not.
    assert np.allclose(alone.herder_pos[:, 0], sampled.herder_pos[:n, 1], atol=1e-5)
    if method == "ts":
        assert np.array_equal(alone.herder_pos[:, 0], sampled.herder_pos[:n, 1])


def test_recorded_params_rebuild_the_agent_and_legacy_hybrids_mean_no_delay():
    agent = registry.make("ad-sampled")
    again = registry.make(agent.describe()["path"], **recorded_params(agent.describe()))
    assert again.describe()["params"] == agent.describe()["params"]
    legacy = {"name": "ad", "path": "trained/ad.zip", "method": "ad", "sha256": "x"}
    assert recorded_params(legacy) == {"decision": "argmax", "delay_min_s": 0.0,
                                       "delay_max_s": 0.0, "arithmetic": "native"}
    rebuilt = registry.make_described(legacy | {"path": agent.describe()["path"]})
    assert rebuilt.delay_s == (0.0, 0.0) and rebuilt.decision == "argmax"
    assert rebuilt.arithmetic == "native"
    assert registry.make_described(agent.describe()).describe()["params"] == \
        agent.describe()["params"]


def test_the_end_to_end_model_sets_the_velocity_in_the_herders_own_frame():
    cfg = preset("paper")
    model = make_decision_model("e2e", cfg)
    assert model.observation_space.shape == (24,) and model.action_space.shape == (2,)
    core = BatchedHerding(cfg, lambda c: make_decision_model("e2e", c), 1, seed=3)
    core.reset()
    start = core.state.herder_pos.copy()
    core.step(np.array([[0.0, 1.0], [0.0, 1.0]]))  # "forwards" in each herder's own frame
    moved = core.state.herder_pos[0] - start[0]
    assert moved[0, 1] > 0.05 and moved[1, 1] < -0.05  # both towards the centre line
    from stable_baselines3.common.env_checker import check_env

    check_env(SingleWorldView(cfg, lambda c: make_decision_model("e2e", c)), warn=True)


def test_a_tiny_end_to_end_run_trains_from_scratch_and_loads(tmp_path):
    tiny = Hyperparameters(worlds=8, n_steps=16, batch_size=128, n_epochs=1, eval_every=0.5,
                           eval_trials=2, checkpoint_every=0.5, clone_worlds=0)
    card = train("e2e", 600, 0, tmp_path, tiny, progress_bar=False,
                 final_eval_seeds=[1000, 1001], log=lambda _m: None,
                 eval_config=preset("paper", trial_length_s=2.0, success_hold_s=1.0))
    assert card["method"] == "e2e" and card["hyperparameters"]["clone_worlds"] == 0
    agent = HybridController.load(tmp_path / "e2e.zip")
    assert agent.delay_s == (0.3, 1.2)
    ro = run(SHORT, [1], [agent, registry.make("dpmp")])
    assert np.all(np.isfinite(ro.herder_pos))
    with pytest.raises(ValueError, match="from scratch"):
        train("e2e", 600, 0, tmp_path / "b", replace(tiny, clone_worlds=4), progress_bar=False)
