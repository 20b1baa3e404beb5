"""``herding crossplay`` and the tested differences in ``herding eval``, at a tiny size."""

from __future__ import annotations

import json

import numpy as np

from herding.config import preset
from policies.evaluate import evaluate_pair
from server.cli import main

SHORT = ["--set", "trial_length_s=4", "--set", "success_hold_s=1"]


def test_crossplay_runs_every_agent_with_every_partner_on_the_same_seeds(tmp_path, capsys):
    code = main(["crossplay", "--agents", "dpmp,still", "--partners", "dpmp-coc,dpmp",
                 "--trials", "3", "--seed", "40", *SHORT, "--out", str(tmp_path)])
    assert code == 0
    data = json.loads((tmp_path / "crossplay.json").read_text())
    assert (tmp_path / "crossplay.png").stat().st_size > 0
    assert [(c["agent"], c["partner"]) for c in data["cells"]] == [
        ("dpmp", "dpmp-coc"), ("dpmp", "dpmp"), ("still", "dpmp-coc"), ("still", "dpmp")]
    assert data["seeds"] == [40, 41, 42]
    cfg = preset("paper", trial_length_s=4, success_hold_s=1)
    alone = evaluate_pair(("still", "dpmp"), cfg, [40, 41, 42])
    cell = data["cells"][3]
    assert cell["success_rate"] == alone.success_rate
    assert cell["containment_fraction"] == float(np.mean(alone.containment_fraction))
    assert set(cell["osc_fraction_by_window"]) == {"2", "4", "8"} and len(cell["ci95"]) == 2
    assert {t["partner"] for t in data["tests"]} == {"dpmp-coc", "dpmp"}
    assert all("p_fisher" in t["success"] for t in data["tests"])
    assert "still" in capsys.readouterr().out


def test_crossplay_refuses_unknown_and_repeated_names(tmp_path, capsys):
    assert main(["crossplay", "--agents", "dpmp,nobody", "--partners", "dpmp",
                 "--out", str(tmp_path)]) == 2
    assert main(["crossplay", "--agents", "dpmp", "--partners", "ts,ts",
                 "--out", str(tmp_path)]) == 2
    assert "named twice" in capsys.readouterr().err
    assert not (tmp_path / "crossplay.json").exists()


def test_eval_tests_each_pair_against_the_first(tmp_path, capsys):
    assert main(["eval", "--pair", "dpmp", "dpmp", "--pair", "still", "still", "--trials", "4",
                 *SHORT, "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "summary.json").read_text())
    (test,) = data["tests_against_first_pair"]
    assert test["a"] == "still + still" and test["b"] == "dpmp + dpmp"
    assert test["success"]["difference"] <= 0 and 0 <= test["success"]["p_fisher"] <= 1
    assert set(data["pairs"][0]["osc_fraction_by_window"]) == {"2", "4", "8"}
    assert "%OSC 2/4/8 s" in capsys.readouterr().out
