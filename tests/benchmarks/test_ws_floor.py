"""The network-floor benchmark (benchmarks/ws_floor.py) at a tiny size: both servers answer
the client's rounds exactly, and each round's CPU is read from the server's process."""

from __future__ import annotations

import sys

import pytest

from tests.helpers import load_benchmark


def test_both_servers_answer_every_round_and_a_row_is_printed(monkeypatch, capsys):
    floor = load_benchmark("ws_floor")
    monkeypatch.setattr(sys, "argv", ["ws_floor.py", "--rounds", "100", "--repeat", "1"])
    assert floor.main() == 0
    header, row = capsys.readouterr().out.splitlines()[:2]
    assert header.split()[:3] == ["repeat", "stack", "µs"]
    repeat, stack, bare, _ = row.split()
    assert repeat == "1" and float(stack) >= 0 and float(bare) >= 0


def test_sizes_out_of_range_are_refused(monkeypatch):
    floor = load_benchmark("ws_floor")
    monkeypatch.setattr(sys, "argv", ["ws_floor.py", "--rounds", "5"])
    with pytest.raises(SystemExit):
        floor.main()
