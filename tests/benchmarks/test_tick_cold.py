"""The hot and cold tick benchmark (benchmarks/tick_cold.py) at a tiny size."""

from __future__ import annotations

import sys
import threading

import pytest

from tests.helpers import load_benchmark


def test_it_prints_the_three_ways_and_leaves_no_thread(monkeypatch, capsys):
    tick_cold = load_benchmark("tick_cold")
    before, interval = threading.active_count(), sys.getswitchinterval()
    monkeypatch.setattr(sys, "argv", ["tick_cold.py", "--partner", "dpmp", "--ticks", "5",
                                      "--busy", "2"])
    assert tick_cold.main() == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "dpmp: thread CPU per tick, 5 ticks each"
    assert [line.split("  ")[1].strip() for line in lines[1:]] == [
        "back to back", "paced, 1 ms between ticks", "paced, beside 2 busy threads"]
    assert all(float(line.split()[-2]) > 0 for line in lines[1:])
    assert threading.active_count() == before
    assert sys.getswitchinterval() == interval  # left as it was


def test_bad_counts_are_refused(monkeypatch):
    tick_cold = load_benchmark("tick_cold")
    monkeypatch.setattr(sys, "argv", ["tick_cold.py", "--ticks", "0"])
    with pytest.raises(SystemExit):
        tick_cold.main()
