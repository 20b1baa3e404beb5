"""``herding reproduce`` (``policies.reproduce``): the protocols at their smallest, the
paper's rule of selection, per-method budgets, the table's record of every run's cost and
curve, resuming a stopped protocol, and refusing to mix two protocols in one folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from herding.config import preset
from herding.errors import InputError
from policies.hybrid import card_path
from server.cli import main

SHORT = preset("paper", trial_length_s=2.0, success_hold_s=1.0)
TINY_HP = {"worlds": 4, "n_steps": 8, "batch_size": 64, "n_epochs": 1, "eval_every": 0.5,
           "eval_trials": 1, "clone_worlds": 0, "checkpoint_every": 0.5,
           "train_trial_s": 0.6}
TINY_REPRODUCE: dict[str, Any] = {"seeds": 2, "steps": 200, "keep": 1, "trials": 2,
                                  "dpmp_trials": 2, "config": SHORT, "hp_overrides": TINY_HP}
"""The quick protocol at its smallest: ``reproduce(out, **TINY_REPRODUCE)``."""
TINY_PAPER: dict[str, Any] = {
    "protocol": "paper", "seeds": {"ts": 3, "ad": 1, "e2e": 1},
    "steps": {"ts": 256, "ad": 128, "e2e": 64}, "keep": 1, "trials": 2, "dpmp_trials": 2,
    "config": SHORT, "hp_overrides": TINY_HP}
"""The paper's protocol at its smallest: its methods and recipe, each budget its own."""


def test_quick_protocol_end_to_end(tmp_path: Path) -> None:
    from policies.reproduce import format_reproduce, reproduce

    table = reproduce(tmp_path, workers=2, **TINY_REPRODUCE)
    assert table["protocol"] == "quick" and list(table["methods"]) == ["ts", "ad"]
    assert table["dpmp"]["trials"] == 2 and table["methods"]["ts"]["trials"] == 2
    assert table["recipe"] == "default" and any("steps" in d for d in table["deviations"])
    for name in ("table.json", "table.txt", "figure.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "table.json").read_text()) == json.loads(json.dumps(table))
    assert "dpmp" in format_reproduce(table)


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    from policies.reproduce import reproduce

    out = tmp_path_factory.mktemp("paper")
    return out, reproduce(out, workers=2, **TINY_PAPER)


def test_the_paper_protocol_trains_each_method_on_its_own_budget(paper) -> None:
    _, table = paper
    assert table["protocol"] == "paper" and table["recipe"] == "paper"
    assert list(table["methods"]) == ["ts", "ad", "e2e"]
    for method, n in TINY_PAPER["seeds"].items():
        row = table["methods"][method]
        assert row["runs"] == n and row["steps"] == TINY_PAPER["steps"][method]
        assert row["from_scratch"] is True and len(row["selected"]) == 1
        assert 0 <= row["ci95"][0] <= row["success_rate"] <= row["ci95"][1] <= 1
        runs = [t for t in table["runs"] if t["method"] == method]
        assert len(runs) == n and all(t["steps"] >= row["steps"] for t in runs)
        assert row["cpu_s"] == pytest.approx(sum(t["cpu_s"] for t in runs), abs=0.1)
        assert row["cpu_s"] > 0
        # the comparison is paired with the DPMP's: the same seeds, one each
        assert row["vs_dpmp"]["design"] == "paired"
    for t in table["runs"]:  # every run's learning curve and card are recorded
        assert [s for s, _ in t["curve"]] == sorted(s for s, _ in t["curve"]) and t["curve"]
        card = json.loads(card_path(Path(t["path"])).read_text())
        assert card["recipe"] == "paper" and card["cpu_time_s"] == t["cpu_s"]
        assert card["episode_window"]["mean_length"] == t["mean_episode_length"]
    deviations = " ".join(table["deviations"])
    assert "runs" in deviations and "steps" in deviations and "recipe" not in deviations


def test_the_kept_runs_are_those_with_the_shortest_episodes(paper) -> None:
    _, table = paper
    ts = [t for t in table["runs"] if t["method"] == "ts"]
    assert all(t["mean_episode_length"] is not None for t in ts)  # 0.6-s training trials
    best = min(ts, key=lambda t: (t["mean_episode_length"], t["seed"]))
    assert table["methods"]["ts"]["selected"] == [best["seed"]]


def test_a_stopped_protocol_resumes_and_a_finished_run_is_not_trained_again(paper) -> None:
    from policies.reproduce import reproduce

    out, table = paper
    copy = out.parent / "paper-resumed"
    shutil.copytree(out, copy)
    kept = copy / "ts_seed1"
    stamp = {p: p.stat().st_mtime_ns for p in (copy / "ad_seed0").rglob("*.zip")}
    # ts seed 1 stopped before its final model: only its checkpoints are there
    (kept / "ts.zip").unlink()
    card_path(kept / "ts.zip").unlink()
    again = reproduce(copy, workers=2, beside=[str(copy / "ad_seed0" / "ad.zip")],
                      **TINY_PAPER)
    resumed = json.loads(card_path(kept / "ts.zip").read_text())
    assert resumed["resumed_at_steps"] == [256]  # from its newest checkpoint
    assert {p: p.stat().st_mtime_ns for p in (copy / "ad_seed0").rglob("*.zip")} == stamp
    assert again["methods"]["ad"] == table["methods"]["ad"]  # the same runs, the same trials
    shown = again["beside"][str(copy / "ad_seed0" / "ad.zip")]
    assert shown["trained"] == "from scratch, recipe paper" and shown["trials"] == 2


def test_other_training_settings_in_the_same_folder_are_refused(paper) -> None:
    from policies.reproduce import reproduce

    out, _ = paper
    before = (out / "plan.json").read_text()
    with pytest.raises(InputError, match=r"these differ: steps"):
        reproduce(out, **{**TINY_PAPER, "steps": 512})
    with pytest.raises(InputError, match="hp_overrides; ad n_epochs: 1 then, 2 now"):
        reproduce(out, **{**TINY_PAPER, "hp_overrides": {**TINY_HP, "n_epochs": 2}})
    assert (out / "plan.json").read_text() == before


def test_a_recipe_redefined_between_two_calls_is_refused(paper, monkeypatch,
                                                         tmp_path: Path) -> None:
    """The plan holds each method's hyperparameters as the recipe gave them: a recipe whose
    definition changed (a new default, say) cannot mix its runs with the old ones."""
    import dataclasses

    from policies import train
    from policies.reproduce import reproduce

    out = tmp_path / "copy"
    shutil.copytree(paper[0], out)
    plan = json.loads((out / "plan.json").read_text())
    assert plan["hyperparameters"]["ad"]["n_epochs"] == TINY_HP["n_epochs"]
    del plan["hyperparameters"]  # a plan of older code: checked on the rest, then recorded
    del plan["config"]["contact_friction"]  # a task field added since: its default holds
    (out / "plan.json").write_text(json.dumps(plan))
    reproduce(out, **TINY_PAPER)
    plan = json.loads((out / "plan.json").read_text())
    assert "hyperparameters" in plan
    for method in plan["hyperparameters"]:  # a hyperparameter added since: its default holds
        del plan["hyperparameters"][method]["train_hold"]
    (out / "plan.json").write_text(json.dumps(plan))
    reproduce(out, **TINY_PAPER)
    old = train.RECIPES["paper"]
    monkeypatch.setitem(train.RECIPES, "paper", lambda m: dataclasses.replace(old(m), gamma=0.5))
    with pytest.raises(InputError, match=r"ad gamma: 0\.99 then, 0\.5 now"):
        reproduce(out, **TINY_PAPER)
    # a method none of whose runs has begun takes the recipe as it is now
    monkeypatch.setitem(train.RECIPES, "paper", lambda m: dataclasses.replace(
        old(m), gamma=0.5) if m == "e2e" else old(m))
    for run in out.glob("e2e_seed*"):
        shutil.rmtree(run)
    reproduce(out, **TINY_PAPER)
    assert json.loads((out / "plan.json").read_text())["hyperparameters"]["e2e"]["gamma"] == 0.5


@pytest.mark.parametrize(("args", "said"), [
    (["--seeds", "ts=x"], "--seeds ts='x': expected METHOD=N"),
    (["--seeds", "2", "--seeds", "ts=3"], "--seeds '2': expected NAME=VALUE"),
    (["--steps", "many"], "--steps 'many': expected a whole number N or METHOD=N"),
    (["--seeds", "dqn=2"], "--seeds: protocol 'paper' trains ts, ad, e2e, not dqn"),
    (["--keep", "0"], "must all be >= 1"),
    (["--recipe", "mine"], "unknown recipe 'mine'"),
    (["--beside", "nobody"], "nobody"),
])
def test_bad_options_are_one_line_errors_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], said: str) -> None:
    out = tmp_path / "rep"
    assert main(["reproduce", "--protocol", "paper", *args, "--out", str(out)]) == 2
    assert said in capsys.readouterr().err
    assert not out.exists()


def test_status_says_where_each_run_stands_without_training(paper, tmp_path: Path,
                                                            capsys) -> None:
    from policies.reproduce import progress

    out = tmp_path / "copy"
    shutil.copytree(paper[0], out)
    report = progress(out)
    assert {m: r["done"] for m, r in report["methods"].items()} == TINY_PAPER["seeds"]
    assert report["table"] == str(out / "table.json")
    # a run stopped after a checkpoint, one never begun
    (out / "ts_seed1" / "ts.zip").unlink()
    card_path(out / "ts_seed1" / "ts.zip").unlink()
    shutil.rmtree(out / "ts_seed2")
    runs = progress(out)["methods"]["ts"]["runs"]
    assert [r["state"] for r in runs] == ["done", "partial", "not started"]
    assert 0 < runs[1]["steps"] <= TINY_PAPER["steps"]["ts"] and runs[1]["cpu_s"] > 0
    assert progress(out)["methods"]["ts"]["cpu_s_left"] > 0
    stamp = sorted(p.stat().st_mtime_ns for p in out.rglob("*"))
    assert main(["reproduce", "--out", str(out), "--status"]) == 0
    said = capsys.readouterr().out
    assert "ts: 1 of 3 runs done" in said and "seed  1: partial" in said
    assert sorted(p.stat().st_mtime_ns for p in out.rglob("*")) == stamp  # nothing written
    assert main(["reproduce", "--out", str(tmp_path / "none"), "--status"]) == 2
    assert "no protocol has started there" in capsys.readouterr().err
