"""The load benchmark (benchmarks/load.py) at a tiny size: one session of 2 s, here and on
"another" checkout (this one, run the way --against runs one), each recorded whole."""

from __future__ import annotations

import json
import sys

import pytest

from tests.helpers import ROOT, load_benchmark


def test_one_session_here_and_against_a_checkout_is_read_from_its_recording(
        monkeypatch, capsys, tmp_path):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))  # its scripted clients
    load = load_benchmark("load")
    out = tmp_path / "rows.json"
    monkeypatch.setattr(sys, "argv", [
        "load.py", "--sessions", "1", "--workers", "1", "--seconds", "2", "--partner", "dpmp",
        "--against", str(ROOT), "--json", str(out)])
    assert load.main() == 0
    rows = json.loads(out.read_text())
    assert [r["code"] for r in rows] == [str(ROOT.resolve()), "this"]
    assert [r["clock"] for r in rows] == ["default", "worker"]
    for r in rows:
        assert r["recordings"] == 1 and r["skipped_frames"] == 0 and not r["wait_ran_out"]
        assert r["server_cpu_per_session_tick_us"] > 0 and r["yardstick_ms"] > 0
        assert 0 <= r["machine_steal_percent"] <= 100
        split = r["worker_cpu_per_session_tick_us"]  # the clock's thread is found by its name
        assert split["ticks"] > 0 and split["network"] >= 0 and split["other"] >= 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[1].split()[0] == "other" and printed[2].split()[0] == "this"


def test_a_folder_that_is_not_a_checkout_is_refused(monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    load = load_benchmark("load")
    monkeypatch.setattr(sys, "argv", ["load.py", "--against", str(tmp_path)])
    with pytest.raises(SystemExit):
        load.main()
