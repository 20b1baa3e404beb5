"""Hybrid agents: the batched training env, curricula, a tiny PPO run, its checkpoints' cards,
shipping one of its models by a rule (``herding ship``), loading and bad models."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from herding.config import preset
from herding.envs.batched import BatchedHerding, SingleWorldView
from policies.hybrid import HybridController, ModelError, card_path, make_decision_model
from policies.train import (
    CURRICULA,
    Hyperparameters,
    curriculum_config,
    stage_index,
    train,
)

SHORT = preset("paper", trial_length_s=2.0, success_hold_s=1.0)
TINY = Hyperparameters(worlds=8, n_steps=16, batch_size=128, n_epochs=1, eval_every=0.5,
                       eval_trials=2, checkpoint_every=0.5, clone_worlds=2, clone_epochs=1)
"""A tiny run that still clones its demonstrator first (2 trials, 1 epoch: the default 96
trials and 20 epochs took over a minute a method)."""


def _core(method, worlds=4, config=None):
    cfg = config or preset("paper")
    return BatchedHerding(cfg, lambda c: make_decision_model(method, c), worlds, seed=3)


@pytest.mark.parametrize("method", ["ts", "ad"])
def test_rows_share_worlds_and_auto_reset(method):
    cfg = preset("paper", trial_length_s=1.0)
    core = _core(method, 3, cfg)
    obs = core.reset()
    assert obs.shape == (6, 24 if method == "ts" else 12) and np.all(np.abs(obs) <= 1.0)
    fpd = core.frames_per_decision
    seen_end = False
    for _ in range(50 // fpd + 2):
        actions = np.array([core.action_space.sample() for _ in range(6)])
        r = core.step(actions)
        assert np.array_equal(r["reward"][0::2], r["reward"][1::2])  # one reward per world
        if r["terminal_obs"]:
            seen_end = True
            assert set(r["terminal_obs"]) == set(range(6))
            assert np.all(r["truncated"]) and not np.any(r["terminated"])
            assert np.all(core.state.frame == 0)  # restarted
    assert seen_end


def test_training_seeds_are_disjoint_from_evaluation_seeds():
    core = _core("ts")
    core.reset()
    assert core.state.seed.min() >= 10**9


def test_decision_models_move_the_herder():
    cfg = preset("paper")
    ad = _core("ad", 1, cfg)
    ad.reset()
    start = ad.state.herder_pos.copy()
    ad.step(np.array([[1.0, 0.0], [1.0, 0.0]]))  # straight out, both herders
    r0 = np.linalg.norm(start[0], axis=-1)
    r1 = np.linalg.norm(ad.state.herder_pos[0], axis=-1)
    assert np.all(r1 > r0 + 0.05)


def test_curriculum_stages_at_fractions():
    assert [s for s, _ in CURRICULA["ts"]] == [0.0, 0.1, 0.2, 0.3]
    assert curriculum_config("ts", 0.05).spawn_half_x == 0.3
    assert curriculum_config("ts", 0.25).spawn_half_x == 0.5
    assert curriculum_config("ts", 1.0) == preset("paper")
    ad = [curriculum_config("ad", f) for f in (0.0, 0.39, 0.41, 0.61)]
    assert [c.n_targets for c in ad] == [2, 2, 3, 4]
    assert ad[0].field_width == 1.2 and ad[0].repulsion_distance == 0.2
    assert ad[3] == preset("paper").replace(spawn_half_x=0.6, spawn_half_y=0.3)
    assert stage_index("ad", 0.0) == 0 and stage_index("ad", 1.0) == len(CURRICULA["ad"]) - 1


def test_sb3_check_env_on_a_single_world_view():
    from stable_baselines3.common.env_checker import check_env

    for method in ("ts", "ad"):
        view = SingleWorldView(preset("paper"), lambda c, m=method: make_decision_model(m, c))
        check_env(view, warn=True)


@pytest.fixture(scope="module")
def tiny_models(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    cards = {}
    for method in ("ts", "ad"):
        cards[method] = train(method, 600, 0, out / method, TINY, progress_bar=False,
                              final_eval_seeds=[1000, 1001], log=lambda _msg: None,
                              eval_config=SHORT)
    return out, cards


def test_tiny_training_runs_save_load_and_evaluate(tiny_models):
    from herding.rollout import run

    out, cards = tiny_models
    for method, card in cards.items():
        zip_path = out / method / f"{method}.zip"
        assert zip_path.exists() and card_path(zip_path).exists()
        on_disk = json.loads(card_path(zip_path).read_text())
        assert on_disk == json.loads(json.dumps(card))  # the returned card is the file's
        assert on_disk["method"] == method and on_disk["steps"] >= 600
        assert on_disk["hyperparameters"]["worlds"] == 8
        assert on_disk["evaluations"] and "versions" in on_disk
        assert list((out / method / "checkpoints").glob("*.zip"))
        pair = [HybridController.load(zip_path), HybridController.load(zip_path)]
        cfg = preset("paper", trial_length_s=2.0)
        r = run(cfg, [1, 2], pair)
        assert np.all(np.isfinite(r.herder_pos))
        assert np.any(r.herder_pos[-1] != r.herder_pos[0])  # the herders did move


def test_resume_continues_and_needs_a_checkpoint(tiny_models, tmp_path):
    out, _ = tiny_models
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train("ts", 600, 0, tmp_path / "empty", TINY, resume=True, progress_bar=False)
    shutil.copytree(out / "ts", tmp_path / "ts")
    card = train("ts", 900, 0, tmp_path / "ts", TINY, resume=True, progress_bar=False,
                 final_eval_seeds=[1000], log=lambda _msg: None, eval_config=SHORT)
    assert card["steps"] >= 900
    # Resumed from the newest checkpoint; its card is the record of the run up to there.
    newest = max((out / "ts" / "checkpoints").glob("ts_*_steps.zip"),
                 key=lambda p: int(p.stem.split("_")[-2]))
    assert card["resumed_at_steps"] == [json.loads(card_path(newest).read_text())["steps"]]
    assert card["wall_time_s"] > card["evaluations"][-1]["wall_s"] - 1e-9
    # The CPU time runs on across the resume: every evaluation's is at least the one before.
    cpu = [h["cpu_s"] for h in card["evaluations"]]
    assert cpu == sorted(cpu) and card["cpu_time_s"] >= cpu[-1] > 0


def test_a_resume_of_a_run_without_cpu_accounting_gives_no_cpu_total():
    from policies.train import merge_resumed_card

    before = {"steps": 100, "wall_time_s": 50.0, "hyperparameters": {},
              "evaluations": [{"steps": 0, "success_rate": 0.0, "wall_s": 1.0}]}
    after = {"steps": 200, "wall_time_s": 10.0, "cpu_time_s": 9.0, "hyperparameters": {},
             "evaluations": [{"steps": 150, "success_rate": 1.0, "wall_s": 5.0, "cpu_s": 4.0}]}
    merged = merge_resumed_card(before, after)
    assert merged["cpu_time_s"] is None and "cpu_s" not in merged["evaluations"][-1]
    assert merged["evaluations"][-1]["wall_s"] == 55.0
    with_cpu = merge_resumed_card({**before, "cpu_time_s": 40.0}, after)
    assert with_cpu["cpu_time_s"] == 49.0 and with_cpu["evaluations"][-1]["cpu_s"] == 44.0


def test_bad_models_are_clear_errors(tiny_models, tmp_path):
    out, _ = tiny_models
    with pytest.raises(ModelError, match="no such model file"):
        HybridController.load(tmp_path / "missing.zip")
    good = out / "ts" / "ts.zip"
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"not a zip at all")
    with pytest.raises(ModelError, match=r"card .* is missing"):
        HybridController.load(corrupt)
    card = json.loads(card_path(good).read_text())
    card["sha256"] = __import__("hashlib").sha256(corrupt.read_bytes()).hexdigest()
    card_path(corrupt).write_text(json.dumps(card))
    with pytest.raises(ModelError, match="cannot load the model"):
        HybridController.load(corrupt)
    other = tmp_path / "other.zip"
    shutil.copy(good, other)
    shutil.copy(card_path(good), card_path(other))
    other.write_bytes(other.read_bytes() + b"x")
    with pytest.raises(ModelError, match="sha256 differs"):
        HybridController.load(other)
    with pytest.raises(ModelError, match="not 'ad'"):
        HybridController.load(good, expect_method="ad")
    ctrl = HybridController.load(good)
    from herding.world import reset

    seven = preset("paper", n_targets=7)
    with pytest.raises(ModelError, match="7 targets"):
        ctrl.reset(reset(seven, [0]), seven, 0)


@pytest.mark.parametrize("method", ["ts", "ad"])
def test_demonstrations_are_labelled_decisions(method):
    from policies.pretrain import demonstrations

    cfg = preset("paper", trial_length_s=3.0)
    obs, act, ret = demonstrations(method, cfg, 3, gamma=0.9)
    per_trial = 150 // (15 if method == "ts" else 5)  # 3 s of 50 Hz frames, one per decision
    assert obs.shape == (2 * 3 * per_trial, 24 if method == "ts" else 12)  # 2 herders, 3 worlds
    assert len(act) == len(ret) == len(obs) and np.all(np.isfinite(ret))
    if method == "ts":
        assert set(np.unique(act)) <= {0, 1, 2, 3}
    else:
        assert act.shape[1] == 2 and np.all(np.abs(act) <= 1.0)


def test_goal_seeking_demonstrator_moves_behind_its_target():
    from herding.world import reset
    from policies.pretrain import seek_goal

    cfg = preset("paper")
    state = reset(cfg, [0])
    a = seek_goal(state, cfg, 0)
    assert a.shape == (1, 2) and np.all(np.abs(a) <= 1.0) and np.any(a != 0)


# ---------------------------------------------------------------- checkpoint cards and ship
def test_every_checkpoint_has_a_card_and_loads_as_a_model(tiny_models):
    out, _ = tiny_models
    for method in ("ts", "ad"):
        zips = sorted((out / method / "checkpoints").glob(f"{method}_*_steps.zip"))
        assert zips
        for path in zips:
            card = json.loads(card_path(path).read_text())
            assert card["checkpoint"] is True and card["steps"] == int(path.stem.split("_")[-2])
            assert card["method"] == method and card["wall_time_s"] >= 0
            assert "final_evaluation" not in card
            assert HybridController.load(path, expect_method=method).card == card


def test_ship_ranks_by_the_rule_then_by_fewer_steps():
    from policies.ship import parse_rule, rank, rule_text

    def row(steps, success, median):
        return {"steps": steps, "validation": {"success_rate": success, "median_time_s": median}}

    rows = [row(100, 0.9, 30.0), row(200, 1.0, 40.0), row(300, 1.0, 35.0), row(400, 1.0, 35.0),
            row(500, 1.0, None)]
    keys = parse_rule("success,median_time,latest")
    assert [r["steps"] for r in rank(rows, keys)] == [400, 300, 200, 500, 100]
    assert [r["steps"] for r in rank(rows, ("success", "median_time"))][:2] == [300, 400]
    assert rank(rows, ("median_time",))[0]["steps"] == 100
    assert rule_text(keys).startswith("the highest success on the validation seeds, then the "
                                      "shortest median completion time")
    for bad, needle in (("success,fastest", "unknown key 'fastest'"), ("latest,latest", "twice"),
                        ("", "at least one key")):
        with pytest.raises(ValueError, match=needle):
            parse_rule(bad)


def test_ship_chooses_by_the_rule_copies_the_zip_and_writes_the_card(tiny_models, tmp_path,
                                                                      capsys, monkeypatch):
    from policies.ship import rank
    from server.cli import main

    # the rule and the card are under test, not the task: 2 s trials, not the paper's 120 s
    monkeypatch.setattr("policies.ship._task", lambda card: SHORT)

    out, _ = tiny_models
    run = out / "ts"
    into = tmp_path / "trained"
    args = ["ship", str(run), "--name", "tiny", "--into", str(into), "--validation-seeds",
            "600000-600001", "--test-seeds", "1000-1001"]
    assert main(args) == 0
    assert "tiny: " in capsys.readouterr().out
    card = json.loads((into / "tiny.card.json").read_text())
    sel = card["selection"]
    files = sorted(p.relative_to(run).as_posix()
                   for p in [*run.glob("checkpoints/*.zip"), run / "ts.zip"])
    assert sorted(c["file"] for c in sel["candidates"]) == files
    assert sel["chosen"] == rank(sel["candidates"], sel["keys"])[0]["file"]
    assert sel["keys"] == ["success", "median_time", "latest"]
    assert sel["validation_seeds"] == [600000, 600001]
    assert all(c["validation"]["trials"] == 2 for c in sel["candidates"])
    chosen = run / sel["chosen"]
    assert (into / "tiny.zip").read_bytes() == chosen.read_bytes()
    record = json.loads(card_path(chosen).read_text())
    for key in ("method", "steps", "seed", "curriculum", "hyperparameters", "evaluations",
                "wall_time_s", "versions"):
        assert card[key] == record[key], key  # the run's own record of the model
    assert card["final_evaluation"]["seeds"] == [1000, 1001]
    assert card["shipped_by"][:3] == ["herding", "ship", str(run)]
    assert HybridController.load(into / "tiny.zip").card == card  # the sha256 matches
    # Fewer candidates, the same choice; and the same run and arguments give the same card,
    # bit for bit.
    later = [*args, "--min-steps", str(card["steps"])]
    assert main(later) == 0
    again = (into / "tiny.card.json").read_bytes()
    fewer = json.loads(again)
    assert fewer["selection"]["candidates"] == [
        c for c in sel["candidates"] if c["steps"] >= card["steps"]]
    assert fewer["selection"]["chosen"] == sel["chosen"]
    assert fewer["final_evaluation"] == card["final_evaluation"]
    assert main(later) == 0
    assert (into / "tiny.card.json").read_bytes() == again


@pytest.mark.parametrize(("extra", "needle"), [
    (["--select", "best"], "unknown key 'best'"),
    (["--validation-seeds", "10-5"], "expected FIRST-LAST"),
    (["--test-seeds", "600010-600020"], "overlap"),
    (["--min-steps", "999999999"], "no model with a card and at least"),
    (["--name", "../evil"], "no folders"),
])
def test_ship_bad_input_is_a_clear_error_and_writes_nothing(tiny_models, tmp_path, capsys,
                                                            extra, needle):
    from server.cli import main

    out, _ = tiny_models
    into = tmp_path / "trained"
    assert main(["ship", str(out / "ts"), "--name", "tiny", "--into", str(into), *extra]) == 2
    assert needle in capsys.readouterr().err
    assert not into.exists()

