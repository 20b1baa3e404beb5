"""The network-floor benchmark (benchmarks/ws_floor.py) at a tiny size: both servers answer
every round of the client exactly (a wrong or missing answer fails the run), and so does the
stack on the old listening socket (``--nagle``)."""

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
    repeat, stack, bare, _, stack_ms, bare_ms = row.split()
    assert repeat == "1" and float(stack) >= 0 and float(bare) >= 0
    assert float(stack_ms) > 0 and float(bare_ms) > 0


def test_the_old_listening_socket_is_timed_too(monkeypatch, capsys):
    floor = load_benchmark("ws_floor")
    monkeypatch.setattr(floor, "NAGLE_ROUNDS", 20)
    monkeypatch.setattr(sys, "argv", ["ws_floor.py", "--rounds", "100", "--repeat", "1",
                                      "--nagle"])
    assert floor.main() == 0
    assert "Nagle's algorithm on" in capsys.readouterr().out


def test_sizes_out_of_range_are_refused(monkeypatch):
    floor = load_benchmark("ws_floor")
    monkeypatch.setattr(sys, "argv", ["ws_floor.py", "--rounds", "5"])
    with pytest.raises(SystemExit):
        floor.main()
