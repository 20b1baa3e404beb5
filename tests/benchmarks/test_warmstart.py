"""The warm-start sweep's report, from the cards its runs leave (benchmarks/warmstart.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers import load_benchmark


@pytest.fixture(scope="module")
def warmstart():
    return load_benchmark("warmstart")


def _card(folder: Path, name: str, steps: int, curve: list[tuple[int, float, float]],
          checkpoint: bool) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    card = {"steps": steps, "hyperparameters": {"eval_trials": 20},
            "evaluations": [{"steps": s, "success_rate": r, "wall_s": w} for s, r, w in curve]}
    if checkpoint:
        card["checkpoint"] = True
    (folder / name).write_text(json.dumps(card))


def test_the_report_says_how_far_each_run_got_and_when_it_reached_95(warmstart, tmp_path):
    out = tmp_path / "runs"
    _card(out / "ts-warm-s0", "ts.card.json", 1000, [(0, 0.4, 1), (500, 0.95, 9), (1000, 1, 20)],
          checkpoint=False)
    _card(out / "ts-scratch-s0" / "checkpoints", "ts_200_steps.card.json", 200,
          [(0, 0.0, 1)], checkpoint=True)
    _card(out / "ts-scratch-s0" / "checkpoints", "ts_400_steps.card.json", 400,
          [(0, 0.0, 1), (400, 0.5, 6)], checkpoint=True)
    _card(out / "ts-warm-s1", "ts.card.json", 1000, [(0, 0.5, 1), (700, 0.97, 12)],
          checkpoint=False)
    data = warmstart.report(out, 2, None, scale=1000 / 10_000_000)
    runs = {(r["method"], r["start"], r["seed"]): r for r in data["runs"]}
    assert runs["ts", "warm", 0]["steps_to_95"] == 500 and runs["ts", "warm", 0]["complete"]
    assert runs["ts", "scratch", 0]["steps_reached"] == 400  # the newest checkpoint
    assert runs["ts", "scratch", 0]["steps_to_95"] is None
    assert runs["ad", "warm", 0]["steps_reached"] == 0
    assert data["partial"]
    warm = next(g for g in data["groups"] if g["method"] == "ts" and g["start"] == "warm")
    assert warm["reached_95"] == 2 and warm["steps_to_95"] == "600 ± 141"
    text = warmstart.format_report(data)
    assert "PARTIAL" in text and "not reached" in text
    assert warm["cpu_s_to_95"] == "—"  # these cards predate CPU accounting
    warmstart.plot(data, tmp_path / "w.png")
    assert (tmp_path / "w.png").stat().st_size > 0


def test_a_finished_run_is_not_trained_again(warmstart, tmp_path):
    _card(tmp_path / "ts-warm-s0", "ts.card.json", 1000, [(0, 1.0, 1)], checkpoint=False)
    assert warmstart.train_run(tmp_path, "ts", "warm", 0, 1000, []) == 0
    assert not (tmp_path / "ts-warm-s0" / "log.txt").exists()


def test_a_run_another_sweep_holds_is_left_to_it(warmstart, tmp_path):
    import fcntl

    folder = tmp_path / "ts-warm-s0"
    folder.mkdir()
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert warmstart.train_run(tmp_path, "ts", "warm", 0, 1000, []) == 0
    assert not (folder / "log.txt").exists()
