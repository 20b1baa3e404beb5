"""``herding tune`` (``policies.tune``): a seeded, pruned, resumable hyperparameter search.

The real search trains at a tiny size (2-s evaluation trials); the pruning and resuming
tests replace a run by a card with a chosen success, so that what they check is the search's
own logic."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

import policies.train
import policies.tune
from herding.config import preset
from herding.errors import InputError
from policies.tune import SPACES, TUNE_SEED_START, format_tune, tune
from server.cli import main

SHORT = preset("paper", trial_length_s=2.0, success_hold_s=1.0)
TINY = {"worlds": 4, "n_steps": 8, "batch_size": 64, "n_epochs": 1, "eval_every": 0.5,
        "eval_trials": 1, "checkpoint_every": 0.5, "hidden": 16}
"""Fixed settings that shrink every run to seconds."""


@pytest.fixture
def short_evaluations(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every evaluation plays the first 2 of its seeds, 2 s each."""
    evaluate = policies.train.evaluate_policy_success
    monkeypatch.setattr(policies.train, "evaluate_policy_success",
                        lambda policy, method, seeds, config=None: evaluate(
                            policy, method, seeds[:2], SHORT))


def test_a_tiny_search_trains_scores_and_is_the_same_from_the_same_seed(
        tmp_path: Path, short_evaluations: None) -> None:
    a = tune("ts", tmp_path / "a", candidates=2, seeds=2, steps=128, fixed=TINY,
             log=lambda _msg: None)
    for name in ("tune.json", "tune.txt", "curves.png", "study.journal", "setup.json"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    assert len(a["candidates"]) == 2
    for c in a["candidates"]:
        # everything in the space is searched, except what is fixed (n_epochs)
        assert set(c["params"]) == {d.name for d in SPACES["ts"]} - {"n_epochs"}
        assert [r["seed"] for r in c["runs"]] == [TUNE_SEED_START, TUNE_SEED_START + 1]
        assert c["value"] == pytest.approx(sum(r["success"] for r in c["runs"]) / 2)
        card = json.loads((tmp_path / "a" / c["folder"] / f"seed{TUNE_SEED_START}"
                           / "ts.card.json").read_text())
        assert card["hyperparameters"]["train_period"] == c["params"]["train_period"]
        assert card["final_evaluation"]["seeds"][0] == 700_000
    b = tune("ts", tmp_path / "b", candidates=2, seeds=2, steps=128, fixed=TINY,
             log=lambda _msg: None)
    assert [c["params"] for c in b["candidates"]] == [c["params"] for c in a["candidates"]]
    assert "best: candidate" in format_tune(a) and "--hp train_period=" in format_tune(a)


@pytest.fixture
def scripted_runs(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, int]]:
    """Runs replaced by a card: success 1.0, except 0.0 for a candidate whose learning rate is
    below 3e-4; returns the (folder, seed) of every run trained."""
    trained: list[tuple[str, int]] = []

    def run(method: str, steps: int, seed: int, folder: Path, recipe: str,
            changes: dict[str, Any], log: Any) -> dict[str, Any]:
        final = folder / f"{method}.card.json"
        if final.exists():
            return dict(json.loads(final.read_text()))
        trained.append((folder.parent.name, seed))
        card = {"seed": seed, "steps": steps, "cpu_time_s": 1.0, "evaluations": [],
                "final_evaluation": {"success_rate": 0.0 if changes["learning_rate"] < 3e-4
                                     else 1.0}}
        folder.mkdir(parents=True)
        (folder / f"{method}.zip").write_bytes(b"")
        final.write_text(json.dumps(card))
        return card

    monkeypatch.setattr(policies.tune, "_run", run)
    return trained


def test_a_candidate_below_the_median_is_pruned_after_its_first_run(
        tmp_path: Path, scripted_runs: list[tuple[str, int]]) -> None:
    summary = tune("ts", tmp_path, candidates=12, seeds=3, steps=10, log=lambda _msg: None)
    for c in summary["candidates"]:
        low = c["params"]["learning_rate"] < 3e-4
        after = c["number"] >= policies.tune.PRUNE_AFTER
        assert c["state"] == ("pruned" if low and after else "complete"), c
        assert len(c["runs"]) == (1 if low and after else 3)
    assert any(c["state"] == "pruned" for c in summary["candidates"])


def test_a_stopped_search_tries_the_running_candidate_again_and_keeps_its_runs(
        tmp_path: Path, scripted_runs: list[tuple[str, int]]) -> None:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    tune("ts", tmp_path, candidates=1, seeds=2, steps=10, log=lambda _msg: None)
    study = optuna.load_study(study_name="tune", storage=JournalStorage(
        JournalFileBackend(str(tmp_path / "study.journal"))))
    stopped = study.ask()  # the next candidate, stopped after its first run
    params = {d.name: d.suggest(stopped) for d in SPACES["ts"]}
    folder = policies.tune._folder_name(params)
    policies.tune._run("ts", 10, TUNE_SEED_START, tmp_path / folder / f"seed{TUNE_SEED_START}",
                       "paper", params, None)
    said: list[str] = []
    summary = tune("ts", tmp_path, candidates=2, seeds=2, steps=10, log=said.append)
    assert "candidate 1 was stopped while it ran: tried again" in said
    again = summary["candidates"][1]
    assert again["params"] == params and again["state"] == "complete"
    # the stopped candidate's first run was not trained again, its second was
    assert scripted_runs.count((folder, TUNE_SEED_START)) == 1
    assert scripted_runs.count((folder, TUNE_SEED_START + 1)) == 1
    assert len(summary["candidates"]) == 2


def test_a_resumed_search_draws_new_candidates_not_the_first_ones_again(
        tmp_path: Path, scripted_runs: list[tuple[str, int]]) -> None:
    tune("ts", tmp_path, candidates=2, seeds=1, steps=10, log=lambda _msg: None)
    summary = tune("ts", tmp_path, candidates=4, seeds=1, steps=10, log=lambda _msg: None)
    drawn = [json.dumps(c["params"], sort_keys=True) for c in summary["candidates"]]
    assert len(drawn) == 4 and len(set(drawn)) == 4, drawn


def test_other_settings_in_the_same_folder_are_refused(
        tmp_path: Path, scripted_runs: list[tuple[str, int]]) -> None:
    tune("ts", tmp_path, candidates=1, seeds=1, steps=10, log=lambda _msg: None)
    with pytest.raises(InputError, match="a search with other settings"):
        tune("ts", tmp_path, candidates=1, seeds=1, steps=20, log=lambda _msg: None)


@pytest.mark.parametrize(("args", "said"), [
    (["ts", "--hp", "gamma=high"], "gamma=high: expected a number"),
    (["ts", "--candidates", "0"], "must all be >= 1"),
    (["ts", "--recipe", "mine"], "unknown recipe 'mine'"),
])
def test_bad_options_are_one_line_errors_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], said: str) -> None:
    out = tmp_path / "tune"
    assert main(["tune", *args, "--out", str(out)]) == 2
    assert said in capsys.readouterr().err
    assert not out.exists()


def test_a_search_of_the_first_stage_trains_and_scores_on_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from policies.train import curriculum_config

    played: list[Any] = []
    evaluate = policies.train.evaluate_policy_success
    monkeypatch.setattr(policies.train, "evaluate_policy_success",
                        lambda policy, method, seeds, config=None: (
                            played.append(config), evaluate(policy, method, seeds[:1], (
                                config or SHORT).replace(trial_length_s=2.0)))[1])
    first = curriculum_config("ad", 0.0, curriculum="first")
    assert first == curriculum_config("ad", 0.0, curriculum="paper") and first.n_targets == 2
    summary = tune("ad", tmp_path, candidates=1, seeds=1, steps=128,
                   fixed={**TINY, "curriculum": "first"}, log=lambda _msg: None,
                   score="return")
    assert played and all(c == first for c in played)  # every evaluation, the final one too
    c = summary["candidates"][0]
    card = json.loads((tmp_path / c["folder"] / f"seed{TUNE_SEED_START}" / "ad.card.json"
                       ).read_text())
    assert card["evaluation_task"] == first.to_dict()
    assert [s["fields"] for s in card["curriculum"]] == [card["curriculum"][0]["fields"]]
    assert {"train_hold", "radial_std_scale"} <= set(c["params"])
    # scored by the return: graded where nothing succeeds
    assert c["value"] == pytest.approx(card["final_evaluation"]["mean_return"])
    assert c["runs"][0]["return"] == card["final_evaluation"]["mean_return"] < 0.01 * 2 * 100
    text = format_tune(summary)
    assert "scored by held-out return per herder in the first stage on seeds" in text
    assert f"{c['value']:+.1f}" in text.splitlines()[4]
    # a search begun before the score was recorded was scored by success, and resumes so
    setup = json.loads((tmp_path / "setup.json").read_text())
    with pytest.raises(InputError, match="other settings"):
        tune("ad", tmp_path, candidates=1, seeds=1, steps=128,
             fixed={**TINY, "curriculum": "first"}, log=lambda _msg: None)
    del setup["score"]
    (tmp_path / "setup.json").write_text(json.dumps(setup))  # as older code wrote it
    tune("ad", tmp_path, candidates=1, seeds=1, steps=128,
         fixed={**TINY, "curriculum": "first"}, log=lambda _msg: None)
    with pytest.raises(InputError, match="unknown score 'loss'"):
        tune("ad", tmp_path, score="loss")
