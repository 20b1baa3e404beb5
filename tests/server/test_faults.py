"""Faults: the server killed mid-trial, a full disk, an unwritable recordings folder."""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from collections import namedtuple

import pytest

from herding.record import read_trial
from server import store
from server.app import create_app
from tests.serverkit import (
    TOKEN,
    Player,
    options,
    protocol,
    request,
    serve_in_subprocess,
    server,
    start_session,
)

TWO_BLOCKS = """
name = "two"
[[block]]
name = "short"
partner = "dpmp"
trials = 1
seed = 1
set = { trial_length_s = 1.0 }
[[block]]
name = "long"
partner = "dpmp"
trials = 1
seed = 2
set = { trial_length_s = 60.0 }
"""


def start_server(tmp_path, recordings):
    """`herding serve` with the two-block protocol in a subprocess: (process, URL, lines)."""
    proto = tmp_path / "two.toml"
    proto.write_text(TWO_BLOCKS)
    return serve_in_subprocess(proto, recordings)


def test_sigkill_mid_trial_loses_nothing_finished_and_recovers_the_rest(tmp_path):
    rec = tmp_path / "recordings"
    proc, base, _ = start_server(tmp_path, rec)
    try:
        s = start_session(base, protocol="two")
        p = Player(base, s)
        p.send({"type": "start"})
        p.state("feedback")                 # trial 1 finished
        p.send({"type": "start"})
        p.state("running")                  # trial 2 runs ...
        p.key("up", True)
        time.sleep(1.5)
    finally:
        os.kill(proc.pid, signal.SIGKILL)   # ... and the server dies
        proc.wait(10)
    (finished,) = rec.rglob("*-t001-*.jsonl.gz")
    (partial,) = rec.rglob("*-t002-*.jsonl.gz.partial")
    assert read_trial(finished).outcome["ended"] == "time limit"
    before = finished.read_bytes()

    proc, base, lines = start_server(tmp_path, rec)   # the restart recovers the cut-off trial
    try:
        assert any("recovered" in line for line in lines), lines
        assert finished.read_bytes() == before      # the finished one is untouched
        recovered = partial.with_name(partial.name.removesuffix(".partial"))
        trial = read_trial(recovered)
        assert trial.outcome["ended"] == "incomplete" and not trial.outcome["success"]
        # the held key is kept (a worker that outlives its front by a moment may also record
        # the key let go as the connection dropped)
        assert 50 <= trial.frames <= 200 and any(i.get("key") == "up" for i in trial.inputs)
        assert partial.with_name(recovered.name + ".crashed").exists()
        assert not list(rec.rglob("*.partial"))
        status, rows = request(base, "/api/recordings", token=TOKEN)
        assert status == 200 and {r["ended"] for r in rows} == {"time limit", "incomplete"}
    finally:
        proc.terminate()
        proc.wait(20)


def test_a_full_disk_refuses_the_trial_and_says_why(tmp_path, monkeypatch):
    opts = options(tmp_path, [protocol("dpmp", 1, 1.0)])
    with server(opts) as base:
        Usage = namedtuple("Usage", "total used free")
        monkeypatch.setattr(store.shutil, "disk_usage", lambda p: Usage(10**9, 10**9, 10**6))
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        refused = p.wait(lambda m: m.get("type") == "status" and m.get("notice"))
        assert refused["state"] == "ready" and "MB free" in refused["notice"]
        assert not list(opts.recordings.rglob("*.jsonl.gz*"))
        monkeypatch.undo()                  # space again: the same trial starts
        p.send({"type": "start"})
        assert p.finish()["outcome"]["ended"] == "time limit"
        p.close()


def test_an_unwritable_folder_refuses_the_trial(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 1.0)])
    with server(opts) as base:
        (opts.recordings / "P1").write_text("a file where the participant's folder goes")
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        refused = p.wait(lambda m: m.get("type") == "status" and m.get("notice"))
        assert "cannot record" in refused["notice"] and refused["state"] == "ready"
        p.close()


def test_the_server_will_not_start_without_a_usable_recordings_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError, match="cannot record"):
        create_app(dataclasses.replace(options(tmp_path, []), recordings=blocker / "rec"))
