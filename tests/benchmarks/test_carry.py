"""A long job's resumable state carried to a committable folder (benchmarks/carry.py)."""

from __future__ import annotations

from pathlib import Path

from tests.helpers import load_benchmark


def _touch(path: Path, text: str = "x") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_a_carry_keeps_finals_and_the_newest_checkpoint_of_each_run_only(tmp_path):
    carry = load_benchmark("carry")
    src = tmp_path / "runs" / "job"
    _touch(src / "plan.json", "{}")
    _touch(src / ".lock")
    _touch(src / "ts_seed0" / "ts.zip", "final")  # a finished run
    _touch(src / "ts_seed0" / "ts.card.json")
    _touch(src / "ts_seed0" / "tb" / "ts_1" / "events.out")
    _touch(src / "ts_seed0" / "checkpoints" / "ts_100_steps.zip")  # finished: left behind
    ck = src / "e2e_seed1" / "checkpoints"  # an unfinished run: three checkpoints
    for n in (1000, 20000, 3000):
        for name in (f"e2e_{n}_steps.zip", f"e2e_{n}_steps.card.json",
                     f"e2e_vecnormalize_{n}_steps.pkl"):
            _touch(ck / name, str(n))
    dest = tmp_path / "carried"
    _touch(dest / "stale.txt")  # replaced, not merged

    files, size = carry.carry(src, dest)

    kept = sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file())
    assert kept == ["e2e_seed1/checkpoints/e2e_20000_steps.card.json",
                    "e2e_seed1/checkpoints/e2e_20000_steps.zip",
                    "e2e_seed1/checkpoints/e2e_vecnormalize_20000_steps.pkl",
                    "plan.json", "ts_seed0/ts.card.json", "ts_seed0/ts.zip"]
    assert files == 6 and size == sum(p.stat().st_size for p in dest.rglob("*") if p.is_file())
    assert (dest / "ts_seed0" / "ts.zip").read_text() == "final"
    # and back: the carried copy carries to an equal copy
    again = tmp_path / "back"
    assert carry.carry(dest, again) == (files, size)


def test_a_carry_refuses_a_destination_inside_its_source(tmp_path):
    carry = load_benchmark("carry")
    _touch(tmp_path / "job" / "plan.json")
    try:
        carry.carry(tmp_path / "job", tmp_path / "job" / "inner")
    except SystemExit as err:
        assert "outside" in str(err)
    else:
        raise AssertionError("a destination inside the source was accepted")
