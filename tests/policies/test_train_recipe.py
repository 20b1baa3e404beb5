"""The paper recipe (issue 23): ``herding train --recipe paper`` trains as the paper states it
(from scratch, §4.2's curricula as written, PPO with Unity ML-Agents' defaults), beside the
unchanged default recipe. Tiny runs, seconds each."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO

import policies.train
from herding.config import preset
from herding.envs.batched import BatchedHerding
from herding.frames import own_frame
from policies.hybrid import card_path, make_decision_model
from policies.train import (
    CURRICULA,
    PAPER_CURRICULA,
    SELECTION_WINDOW_STEPS,
    Hyperparameters,
    LinearDecay,
    TaskScaled,
    curriculum_config,
    default_hyperparameters,
    override,
    paper_hyperparameters,
    recipe_hyperparameters,
    stage_index,
    train,
    training_config,
    training_decision_model,
)
from server.cli import main

SHORT = preset("paper", trial_length_s=2.0, success_hold_s=1.0)
TINY = {"worlds": 4, "n_steps": 16, "batch_size": 32, "hidden": 16, "eval_trials": 1,
        "eval_every": 0.5, "checkpoint_every": 0.25, "torch_threads": 1}
"""Overrides that shrink a paper-recipe run to seconds (everything else is the recipe's)."""


def test_the_paper_recipe_is_ml_agents_default_ppo_from_scratch():
    for method in ("ts", "ad", "e2e"):
        hp = paper_hyperparameters(method)
        assert hp.n_steps * 2 * hp.worlds == 10240  # ML-Agents' buffer, time horizon 64
        assert (hp.n_steps, hp.batch_size, hp.n_epochs) == (64, 1024, 3)
        assert (hp.hidden, hp.layers) == (128, 2)
        assert (hp.learning_rate, hp.ent_coef, hp.clip_range) == (3e-4, 5e-3, 0.2)
        assert (hp.gae_lambda, hp.gamma, hp.vf_coef) == (0.95, 0.99, 0.5)
        assert hp.clone_worlds == 0 and hp.normalize_reward == 0 and hp.max_grad_norm == 0
        assert (hp.schedule, hp.value_clip, hp.curriculum) == ("linear", 1, "paper")
        assert np.exp(hp.log_std_init) == pytest.approx(1 / 3)  # ML-Agents' σ = 1, ÷ 3
        assert recipe_hyperparameters("paper", method) == hp
        assert recipe_hyperparameters("default", method) == default_hyperparameters(method)
    with pytest.raises(ValueError, match="unknown recipe 'ml-agents'"):
        recipe_hyperparameters("ml-agents", "ts")


def test_the_default_recipe_keeps_its_behaviour():
    hp = Hyperparameters()
    assert (hp.schedule, hp.normalize_reward, hp.value_clip) == ("constant", 1, 0)
    assert (hp.curriculum, hp.obs_scale) == ("default", "stage")
    assert hp.max_grad_norm == 0.5 and hp.clone_worlds == 96 and hp.log_std_init == 0.0
    assert curriculum_config("ad", 0.61) == preset("paper")  # its last stage: the test task


def test_named_hyperparameters_are_checked():
    hp = override(Hyperparameters(), schedule="linear", obs_scale=" task ", value_clip="1")
    assert (hp.schedule, hp.obs_scale, hp.value_clip) == ("linear", "task", 1)
    with pytest.raises(ValueError, match="schedule='cosine': choose one of constant, linear"):
        override(Hyperparameters(), schedule="cosine")
    with pytest.raises(ValueError, match="normalize_reward=2"):
        override(Hyperparameters(), normalize_reward=2)
    with pytest.raises(ValueError, match="expected a name"):
        override(Hyperparameters(), curriculum=1)


def test_linear_decay_runs_from_start_to_ml_agents_floor():
    lr = LinearDecay(3e-4, 1e-10)
    assert lr(1.0) == 3e-4 and lr(0.0) == 1e-10
    assert lr(0.5) == pytest.approx((3e-4 + 1e-10) / 2)
    assert lr(-0.1) == 1e-10 and lr(1.5) == 3e-4


def test_paper_curricula_as_section_4_2_writes_them():
    assert PAPER_CURRICULA["ts"] == CURRICULA["ts"]  # 0.3 → 0.6 m over the first 3 of 10 M
    ad = PAPER_CURRICULA["ad"]
    at = {round(start * 25, 3): fields for start, fields in ad}
    assert sorted(at) == [0.0, 3.0, 4.0, 5.0, 6.0, 7.0, 7.5, 8.0, 9.0, 10.0, 15.0]
    first, grown, last = at[0.0], at[10.0], at[15.0]
    assert (first["field_width"], first["field_height"]) == (1.2, 0.8)
    assert (first["spawn_half_x"], first["spawn_half_y"], first["n_targets"]) == (0.3, 0.15, 2)
    assert (first["repulsion_distance"], first["random_scale"]) == (0.20, 0.25)
    assert at[7.5]["repulsion_distance"] == 0.16 and at[7.5]["random_scale"] == 0.5
    assert (grown["field_width"], grown["field_height"]) == (1.8, 1.0)
    assert (grown["spawn_half_x"], grown["spawn_half_y"], grown["n_targets"]) == (0.45, 0.3, 3)
    assert (grown["repulsion_distance"], grown["random_scale"]) == (0.12, 1.0)
    assert last == {**grown, "n_targets": 4}  # the spawn stays ±0.45 × ±0.3 m to the end
    widths = [fields["field_width"] for _, fields in ad]
    assert widths == sorted(widths)
    for start, _ in ad:  # every stage is a valid task
        curriculum_config("ad", start, curriculum="paper")
    assert stage_index("ad", 1.0, "paper") == len(ad) - 1


def test_task_scaled_observations_keep_their_meaning_in_a_smaller_field():
    stage = curriculum_config("ad", 0.0, curriculum="paper")  # a 1.2 × 0.8 m field
    hp = override(Hyperparameters(), obs_scale="task")
    model = training_decision_model("ad", stage, hp)
    assert isinstance(model, TaskScaled)
    assert isinstance(training_decision_model("ad", stage, Hyperparameters()),
                      type(make_decision_model("ad", stage)))
    core = BatchedHerding(stage, lambda c: training_decision_model("ad", c, hp), 3, seed=1)
    obs = core.reset()
    for h in (0, 1):
        own = own_frame(core.state.herder_pos[:, h], h)
        paper = preset("paper")  # positions ÷ the paper task's half field, whatever the stage
        assert np.allclose(obs[h::2, 0] * paper.half_width, own[:, 0], atol=1e-6)
        assert np.allclose(obs[h::2, 1] * paper.half_height, own[:, 1], atol=1e-6)
        stage_obs = make_decision_model("ad", stage).observe(core.state, stage, h)
        assert np.allclose(stage_obs[:, 0] * stage.half_width, own[:, 0], atol=1e-6)


def test_success_can_bootstrap_like_a_time_out():
    from policies.vec import HerdingVecEnv

    quick = preset("paper", n_targets=2, spawn_half_x=0.03, spawn_half_y=0.03,
                   success_hold_s=0.1)
    for bootstraps in (False, True):  # two targets spawn inside: success after 0.1 s
        core = BatchedHerding(quick, lambda c: make_decision_model("ts", c), 2, seed=0)
        env = HerdingVecEnv(core, bootstraps)
        env.reset()
        for _ in range(3):
            env.step_async(np.zeros(4, dtype=np.int64))
            _, _, dones, infos = env.step_wait()
            if dones.any():
                break
        ended = [i for i in infos if "terminal_observation" in i]
        assert ended and all(i["success"] for i in ended)
        assert all(i["TimeLimit.truncated"] is bootstraps for i in ended)
    assert Hyperparameters().success_bootstrap == 0
    assert paper_hyperparameters("ts").success_bootstrap == 0


def test_training_trials_can_be_cut_short(tmp_path, monkeypatch):
    for fraction in (0.0, 0.15, 1.0):  # every stage: its own spawn, trials cut to 0.6 s
        cut = training_config("ts", fraction, override(paper_hyperparameters("ts"),
                                                       train_trial_s=0.6))
        stage = curriculum_config("ts", fraction, curriculum="paper")
        assert cut == stage.replace(trial_length_s=0.6)
        assert training_config("ts", fraction, paper_hyperparameters("ts")) == stage
    assert Hyperparameters().train_trial_s == paper_hyperparameters("ts").train_trial_s == 0.0
    from policies.vec import HerdingVecEnv

    _short_evaluations(monkeypatch)  # 0.6 s is 2 decisions of TS (15 frames of 0.02 s)
    stages: list = []  # the tasks the curriculum switches to: each stage's trials cut too
    switch = HerdingVecEnv.set_config
    monkeypatch.setattr(HerdingVecEnv, "set_config",
                        lambda env, config: (stages.append(config), switch(env, config))[1])
    card = train("ts", 1500, 0, tmp_path, override(paper_hyperparameters("ts"), **TINY,
                                                   train_trial_s=0.6),
                 progress_bar=False, log=lambda _msg: None, recipe="paper")
    window = card["episode_window"]
    assert window["mean_length"] <= 2.0 and window["steps"] == SELECTION_WINDOW_STEPS
    assert all(n <= 2 and 0 < end <= card["steps"] for end, n in window["episodes"])
    assert len(stages) == 3 and all(c.trial_length_s == 0.6 for c in stages)


def test_the_selection_window_spans_a_resume(tmp_path, monkeypatch):
    _short_evaluations(monkeypatch)
    hp = override(paper_hyperparameters("ts"), **TINY, train_trial_s=0.6)
    first = train("ts", 1024, 0, tmp_path, hp, progress_bar=False, log=lambda _msg: None,
                  recipe="paper")
    assert first["episode_window"]["episodes"]
    resumed = train("ts", 2048, 0, tmp_path, hp, resume=True, progress_bar=False,
                    log=lambda _msg: None, recipe="paper")
    kept = resumed["episode_window"]["episodes"]
    # The episodes the first part recorded are still in the window, then the later ones.
    assert kept[:len(first["episode_window"]["episodes"])] == first["episode_window"]["episodes"]
    assert kept[-1][0] > first["steps"] and kept == sorted(kept)
    lengths = [n for _, n in kept]
    assert resumed["episode_window"]["mean_length"] == pytest.approx(np.mean(lengths))


def test_ts_can_train_with_a_longer_decision_period():
    paper, hp = preset("paper"), override(paper_hyperparameters("ts"), train_period=45)
    assert training_decision_model("ts", paper, paper_hyperparameters("ts")
                                   ).frames_per_decision == 15
    core = BatchedHerding(paper, lambda c: training_decision_model("ts", c, hp), 2, seed=0)
    core.reset()
    core.step(np.zeros(4, dtype=np.int64))
    assert core.frames_per_decision == 45
    assert core.state is not None and (core.state.frame == 45).all()  # one decision: 45 frames
    with pytest.raises(ValueError, match="only TS's decision period"):
        training_decision_model("ad", paper, override(paper_hyperparameters("ad"),
                                                      train_period=15))
    assert Hyperparameters().train_period == paper_hyperparameters("ts").train_period == 0


def _short_evaluations(monkeypatch):
    """Periodic and final evaluations of one 2-s trial, as tests/policies/test_train_resume.py
    does."""
    evaluate = policies.train.evaluate_policy_success
    monkeypatch.setattr(policies.train, "evaluate_policy_success",
                        lambda policy, method, seeds, config=None: evaluate(
                            policy, method, seeds[:1], SHORT))


def test_train_recipe_paper_through_the_command_line(tmp_path, monkeypatch, capsys):
    _short_evaluations(monkeypatch)
    out = tmp_path / "ad"
    args = ["train", "ad", "--recipe", "paper", "--steps", "1500", "--seed", "0",
            "--out", str(out), *[a for k, v in TINY.items() for a in ("--hp", f"{k}={v}")]]
    assert main(args) == 0
    assert "ad: " in capsys.readouterr().out
    card = json.loads(card_path(out / "ad.zip").read_text())
    assert card["recipe"] == "paper"
    assert card["hyperparameters"] == {**vars(paper_hyperparameters("ad")), **TINY}
    assert card["curriculum"] == [{"from_fraction": s, "fields": f}
                                  for s, f in PAPER_CURRICULA["ad"]]
    model = PPO.load(out / "ad.zip", device="cpu")
    assert isinstance(model.learning_rate, LinearDecay)
    assert model.learning_rate(1.0) == 3e-4
    assert 1e-5 <= model.ent_coef < 5e-3 * 0.2  # β decayed with the run's progress
    assert model.clip_range_vf is not None and model.max_grad_norm == float("inf")
    assert model.policy.log_std.detach().numpy() == pytest.approx([-np.log(3.0)] * 2, abs=0.05)
    # A resume names the recipe the run was started with.
    with pytest.raises(ValueError, match="started with recipe 'paper', not 'default'"):
        train("ad", 2000, 0, out, override(default_hyperparameters("ad"), **TINY),
              resume=True, progress_bar=False, log=lambda _msg: None)
    resumed = train("ad", 2000, 0, out, override(paper_hyperparameters("ad"), **TINY),
                    resume=True, progress_bar=False, log=lambda _msg: None, recipe="paper")
    assert resumed["recipe"] == "paper" and resumed["steps"] >= 2000
    assert resumed["resumed_at_steps"]
    # After the resume the schedules go on from the run's progress, not from their start:
    # each new checkpoint's learning-rate progress and β are those of its step (within the
    # one rollout of 128 decisions that the last update lags behind the save).
    beta = LinearDecay(5e-3, 1e-5)
    new = [p for p in (out / "checkpoints").glob("ad_*_steps.zip")
           if int(p.stem.split("_")[-2]) > resumed["resumed_at_steps"][0]]
    assert new
    for path in new:
        n = int(path.stem.split("_")[-2])
        ckpt = PPO.load(path, device="cpu")
        assert abs(ckpt._current_progress_remaining - (1 - n / 2000)) <= 128 / 2000 + 1e-9
        assert beta(1 - n / 2000) <= ckpt.ent_coef <= beta(1 - (n - 128) / 2000) + 1e-12


def test_the_scratch_recipe_is_the_paper_s_with_what_the_search_found(capsys):
    from dataclasses import replace as changed

    from policies.train import SEARCHED_TS, scratch_hyperparameters

    assert scratch_hyperparameters("ts") == changed(paper_hyperparameters("ts"), **SEARCHED_TS)
    assert scratch_hyperparameters("ts").clone_worlds == 0  # from scratch
    for method in ("ad", "e2e"):  # not searched: the paper's
        assert recipe_hyperparameters("scratch", method) == paper_hyperparameters(method)
    assert main(["train", "ts", "--recipe", "mine", "--out", "/nonexistent/x"]) == 2
    assert "unknown recipe 'mine'; choose one of default, paper, scratch" in \
        capsys.readouterr().err


def test_ads_default_decays_its_schedules_and_the_others_keep_a_constant_rate():
    from policies.train import default_hyperparameters

    assert default_hyperparameters("ad").schedule == "linear"  # 2 of 2 fresh seeds to 95 %
    assert default_hyperparameters("ts").schedule == "constant"
    assert default_hyperparameters("e2e").schedule == "constant"


@pytest.mark.parametrize("method", ["ad", "e2e"])
def test_a_held_action_is_the_same_action_decided_every_period(method):
    paper = preset("paper")
    hp = override(paper_hyperparameters(method), train_hold=3, obs_scale="stage")
    held = BatchedHerding(paper, lambda c: training_decision_model(method, c, hp), 3, seed=4)
    plain = BatchedHerding(paper, lambda c: make_decision_model(method, c), 3, seed=4)
    assert held.frames_per_decision == 15 and plain.frames_per_decision == 5
    held.reset(), plain.reset()
    rng = np.random.default_rng(0)
    for _ in range(4):
        action = rng.uniform(-1, 1, (6, 2)).astype(np.float32)
        one = held.step(action)
        rewards = [plain.step(action)["reward"] for _ in range(3)]  # decided anew each period
        assert held.state is not None and plain.state is not None
        assert np.array_equal(held.state.herder_pos, plain.state.herder_pos)
        assert np.array_equal(held.state.target_pos, plain.state.target_pos)
        assert np.allclose(one["reward"], np.sum(rewards, 0), rtol=1e-5)
    with pytest.raises(ValueError, match="train_hold with the cloning warm start"):
        policies.train.train("ad", 64, 0, Path("/nonexistent/never-written"), override(
            default_hyperparameters("ad"), train_hold=3, clone_worlds=8), log=print)
    with pytest.raises(ValueError, match="TS holds its choice by train_period"):
        training_decision_model("ts", paper, override(paper_hyperparameters("ts"), train_hold=2))
    assert Hyperparameters().train_hold == paper_hyperparameters("ad").train_hold == 0


def test_ad_can_explore_by_gsde(tmp_path, monkeypatch):
    _short_evaluations(monkeypatch)
    hp = override(paper_hyperparameters("ad"), **TINY, sde_sample_freq=4, log_std_init=-1.5)
    card = train("ad", 1024, 0, tmp_path, hp, progress_bar=False, log=lambda _msg: None,
                 recipe="paper")
    assert card["hyperparameters"]["sde_sample_freq"] == 4
    model = PPO.load(str(tmp_path / "ad.zip"), device="cpu")
    assert model.use_sde and model.sde_sample_freq == 4
    assert "final_evaluation" in card  # it plays as any AD model
    with pytest.raises(ValueError, match="gSDE explores continuous actions only"):
        train("ts", 1024, 0, tmp_path / "ts", override(paper_hyperparameters("ts"), **TINY,
                                                       sde_sample_freq=4),
              progress_bar=False, log=lambda _msg: None, recipe="paper")
    assert not (tmp_path / "ts").exists()  # refused before anything was written
    for changed in (0, 8):  # a resume cannot change the exploration
        with pytest.raises(ValueError, match="explores with sde_sample_freq=4"):
            train("ad", 2048, 0, tmp_path, override(hp, sde_sample_freq=changed),
                  resume=True, progress_bar=False, log=lambda _msg: None, recipe="paper")
    assert Hyperparameters().sde_sample_freq == paper_hyperparameters("ad").sde_sample_freq == 0
    from policies.hybrid import HybridController

    HybridController.load(tmp_path / "ad.zip", decision="sampled", arithmetic="native")
    with pytest.raises(ValueError, match="samples in native arithmetic only"):
        HybridController.load(tmp_path / "ad.zip", decision="sampled")


def test_ad_can_start_with_less_radial_noise(tmp_path, monkeypatch):
    _short_evaluations(monkeypatch)
    hp = override(paper_hyperparameters("ad"), **TINY, radial_std_scale=0.15)
    card = train("ad", 64, 0, tmp_path, hp, progress_bar=False, log=lambda _msg: None,
                 recipe="paper")
    assert card["hyperparameters"]["radial_std_scale"] == 0.15
    fresh = train("ad", 64, 0, tmp_path / "plain", override(hp, radial_std_scale=1.0),
                  progress_bar=False, log=lambda _msg: None, recipe="paper")
    assert fresh["hyperparameters"]["radial_std_scale"] == 1.0
    # 64 steps are less than one rollout of 128: its one update runs at the linear schedule's
    # floor rate (1e-10), so the std is where it started
    std = np.exp(PPO.load(str(tmp_path / "ad.zip"), device="cpu").policy.log_std.detach().numpy())
    assert std == pytest.approx([0.15 / 3, 1 / 3], rel=1e-5)
    plain = PPO.load(str(tmp_path / "plain" / "ad.zip"), device="cpu").policy.log_std
    assert np.exp(plain.detach().numpy()) == pytest.approx([1 / 3, 1 / 3], rel=1e-5)
    for method, extra in (("ts", {}), ("e2e", {}), ("ad", {"sde_sample_freq": 4})):
        with pytest.raises(ValueError, match="radial_std_scale: only AD's Gaussian policy"):
            train(method, 64, 0, tmp_path / "no", override(
                paper_hyperparameters(method), **TINY, radial_std_scale=0.5, **extra),
                progress_bar=False, log=lambda _msg: None, recipe="paper")
