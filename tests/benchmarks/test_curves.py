"""Learning curves side by side (benchmarks/curves.py), from hand-made run cards."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from policies.train import paper_hyperparameters
from tests.helpers import load_benchmark


@pytest.fixture(scope="module")
def curves():
    return load_benchmark("curves")


def _card(path: Path, steps: int, curve: list[tuple[int, float]], **changes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    hp = {**asdict(paper_hyperparameters("ts")), "torch_threads": 1, **changes}
    path.write_text(json.dumps({
        "method": "ts", "recipe": "paper", "seed": 3, "steps": steps, "cpu_time_s": 12.5,
        "hyperparameters": hp, "evaluations": [{"steps": s, "success_rate": r}
                                               for s, r in curve]}))


def test_a_stopped_run_is_read_from_its_newest_checkpoint(curves, tmp_path):
    run = tmp_path / "p45"
    _card(run / "checkpoints/ts_200_steps.card.json", 200, [(100, 0.0), (200, 0.1)])
    _card(run / "checkpoints/ts_1000_steps.card.json", 1000, [(100, 0.0), (1000, 0.25)],
          train_period=45, gamma=0.97)
    record = curves.run_record("p45", run)
    assert record["steps"] == 1000 and not record["finished"]
    assert record["curve"] == [[100, 0.0], [1000, 0.25]]
    # only what differs from the recipe, not the run's bookkeeping
    assert record["changes"] == {"train_period": 45, "gamma": 0.97}


def test_the_script_writes_the_curves_and_the_figure(curves, tmp_path, monkeypatch, capsys):
    _card(tmp_path / "a/ts.card.json", 300, [(100, 0.0), (300, 0.5)])
    out = tmp_path / "result"
    monkeypatch.setattr(sys, "argv", ["curves.py", f"paper={tmp_path / 'a'}", "--out", str(out)])
    assert curves.main() == 0
    data = json.loads(out.with_suffix(".json").read_text())
    assert [r["label"] for r in data["runs"]] == ["paper"] and data["runs"][0]["changes"] == {}
    assert out.with_suffix(".png").stat().st_size > 0
    assert "best  50.0%" in capsys.readouterr().out
    monkeypatch.setattr(sys, "argv", ["curves.py", f"x={tmp_path / 'none'}", "--out", str(out)])
    with pytest.raises(SystemExit, match="expected LABEL=RUN_FOLDER"):
        curves.main()
