"""Issue 20, what the server keeps: CSV cells a spreadsheet reads as text (finding 5), a
readable recovered file for every partial, closed or cut off (finding 7), and protocol runs
that resume after a restart (finding 9)."""

from __future__ import annotations

import csv
import gzip
import io
import shutil
import subprocess
from typing import Any

import numpy as np
import pytest

from herding.record import RecordingWriter, read_partial_trial, read_trial
from herding.salvage import salvage_partial
from server.export import FORMULA_STARTS
from server.session import RunRecord
from server.store import list_recordings, recordings_csv, recover_partials
from server.visit import VisitRecord, answers_csv
from tests.serverkit import TOKEN, Player, options, protocol, request, server, start_session

# ------------------------------------------------------------------ 5: CSV cells

HOSTILE = ['=HYPERLINK("https://evil.example/?"&A1,"click")', "+cmd|' /C calc'!A0",
           "@SUM(1+1)*cmd|' /C calc'!A0", "-2+3", "\t=1+1", "\r=1+1", "=1+1,=2+2"]
"""What the attack typed: a formula behind each of the characters a spreadsheet reads so."""


def _cells(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def test_csv_cells_a_spreadsheet_would_run_are_written_as_text():
    """Finding 5: answers, STUDY_ID and a participant id such as ``-2-3`` that start with
    ``=``, ``+``, ``-``, ``@``, a tab or a CR reach ``answers.csv`` with a ``'`` before them;
    plain text and numbers are unchanged; the visit record keeps the raw values."""
    record = VisitRecord(study="s1", participant="-2-3", consent="accepted",
                         platform={"STUDY_ID": "=1+1", "SESSION_ID": "@A1"},
                         answers={"b1": {f"q{i}": text for i, text in enumerate(HOSTILE)}
                                  | {"age": 31, "note": "fine - thanks", "low": -3}})
    rows = _cells(answers_csv([record]))
    got = {row["question"]: row["answer"] for row in rows}
    assert all(got[f"q{i}"] == "'" + text for i, text in enumerate(HOSTILE))
    assert got["age"] == "31" and got["note"] == "fine - thanks" and got["low"] == "-3"
    assert {(r["participant"], r["STUDY_ID"], r["SESSION_ID"]) for r in rows} == {
        ("'-2-3", "'=1+1", "'@A1")}
    for row in rows:
        for column, cell in row.items():
            assert column in ("answer", "completed_unix") or not cell.startswith(
                FORMULA_STARTS), (column, cell)
    raw = VisitRecord.model_validate_json(record.model_dump_json())
    assert raw.participant == "-2-3" and raw.answers["b1"]["q0"] == HOSTILE[0]
    assert raw.platform["STUDY_ID"] == "=1+1"


def test_the_recordings_table_is_neutralised_too(tmp_path, paper):
    """Finding 5: the recordings table names the participant (its path starts with the id's
    folder) and an abort reason: as text in the CSV, as they are in the JSON listing."""
    _recording(tmp_path / "-2-3" / "t.jsonl.gz", paper, frames=3, participant="-2-3",
               close=True)
    rows = list_recordings(tmp_path)
    assert rows[0]["participant"] == "-2-3" and rows[0]["path"] == "-2-3/t.jsonl.gz"
    (row,) = _cells(recordings_csv(rows))
    assert row["participant"] == "'-2-3" and row["participants"] == "'-2-3"
    assert row["path"] == "'-2-3/t.jsonl.gz" and row["frames"] == "3"


# ------------------------------------------------------------------ 7: recovery


def _recording(path, paper, frames: int = 300, participant: str = "P1",
               close: bool = False):
    """A live recording of ``frames`` frames flushed every 5 (as the server writes), with an
    input event every 7 frames; close=False leaves its partial as ``abandon()`` does (the
    gzip stream closed, no end line). Returns the file written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    herders, targets, commands = np.random.default_rng(frames).normal(size=(3, frames, 4, 2))
    w = RecordingWriter(path, paper, 3, [{"name": "human"}, {"name": "ts"}],
                        {"participant": participant, "participants": [participant]},
                        flush_every=5)
    for k, t in enumerate(0.02 * np.arange(frames)):
        w.append(t, herders[k, :2], targets[k], command=commands[k, 2:], tick=(t, t + 1e-4))
        if k % 7 == 0:  # a key pressed, recorded after its frame (flushed with the next)
            w.add_input({"k": k, "kind": "key", "key": "up", "down": True, "t_page": 1.0,
                         "arrive_s": t, "herder": 0})
    if close:
        return w.close({"success": True, "completion_time_s": 1.0, "ended": "success"})
    w.abandon()
    return w.partial_path


def _readable(path) -> None:
    """The file passes ``read_trial``, a full gzip decompression (CRC-32 and length checked)
    and, where the tool is installed, ``gzip -t``."""
    trial = read_trial(path)
    assert trial.outcome["ended"] == "incomplete" and not trial.outcome["success"]
    gzip.decompress(path.read_bytes())
    if shutil.which("gzip"):
        run = subprocess.run(["gzip", "-t", str(path)], capture_output=True, check=False)
        assert run.returncode == 0, run.stderr


@pytest.mark.parametrize("cut", [0, 1, 4, 8, 9, 12, 40, 300, 3000])
def test_every_partial_recovers_to_a_readable_file(tmp_path, paper, cut):
    """Finding 7: a partial whose gzip stream was closed without an end line (as
    ``abandon()`` leaves it; ``cut`` 0), that file cut off within its 8-byte trailer (1 to
    8) or mid-stream (9 and more): the fast recovery writes a file that ``read_trial`` and
    ``gzip -t`` accept, holding what ``read_partial_trial`` reads (less at most the frames
    of one flush, and the inputs that came after the last one kept). Before, a closed
    stream lost its trailer (cuts 0 to 8 failed)."""
    closed = _recording(tmp_path / "P1" / "a.jsonl.gz", paper)
    partial = tmp_path / "P1" / "b.jsonl.gz.partial"
    raw = closed.read_bytes()
    partial.write_bytes(raw[:len(raw) - cut])
    final = tmp_path / "P1" / "b.jsonl.gz"
    frames = salvage_partial(partial, final)
    _readable(final)
    got, want = read_trial(final), read_partial_trial(partial)
    assert got.frames == frames and want.frames - 5 <= frames <= want.frames
    if cut <= 8:  # the whole stream is good
        assert frames == 300
    assert np.array_equal(got.target_pos, want.target_pos[:frames])
    assert got.inputs == want.inputs[:len(got.inputs)]
    assert len(got.inputs) >= len([e for e in want.inputs if e["k"] < frames - 1])


def test_the_servers_recovery_publishes_an_abandoned_trial_readable(tmp_path, paper):
    """Finding 7 as the server meets it: a start after a trial was abandoned (its stream
    closed) and another cut off publishes both readable, each with all it holds."""
    _recording(tmp_path / "P1" / "a.jsonl.gz", paper, frames=200)
    cut = _recording(tmp_path / "P2" / "b.jsonl.gz", paper, frames=200)
    cut.write_bytes(cut.read_bytes()[:-500])
    done = dict(recover_partials(tmp_path))
    assert set(done) == {tmp_path / "P1" / "a.jsonl.gz", tmp_path / "P2" / "b.jsonl.gz"}
    assert done[tmp_path / "P1" / "a.jsonl.gz"] == "recovered 200 frames, marked incomplete"
    for path in done:
        _readable(path)


# ------------------------------------------------------------------ 9: protocol runs

RUN = protocol("dpmp", 2, 3600.0)
"""Two trials that never end by themselves (each is cut off by the server's restart)."""


def _run(base: str, **body: Any) -> tuple[int, dict[str, Any]]:
    return request(base, "/api/sessions", {"participant": "P1", "protocol": "short", **body},
                   token=TOKEN, timeout=60)


def _play_until_restart(base: str, session: dict[str, Any]) -> None:
    """Start the session's trial and leave it running (the server's stop cuts it off)."""
    player = Player(base, session)
    player.state("ready")
    player.send({"type": "start"})
    player.state("running")
    player.close()


def test_a_protocol_run_goes_on_after_a_restart(tmp_path):
    """Finding 9: a protocol run started with ``POST /api/sessions`` whose trial 1 a restart
    cut off goes on, with a fresh app on the same folder, at trial 2 (its seed, not trial 1's
    again); once every trial was played it starts afresh, and ``restart`` starts it afresh
    at once; the run's record keeps the earlier trials. Before, every start began at
    trial 1."""
    opts = options(tmp_path, [RUN])
    with server(opts) as base:
        first = start_session(base, protocol="short")
        assert (first["trial"], first["of"]) == (1, 2)
        _play_until_restart(base, first)
    with server(options(tmp_path, [RUN])) as base:
        status, second = _run(base)
        assert status == 201 and (second["trial"], second["of"]) == (2, 2), second
        _play_until_restart(base, second)
        assert request(base, f"/api/sessions/{second['id']}", token=TOKEN)[1]["trial"] == 2
    with server(options(tmp_path, [RUN])) as base:
        status, again = _run(base)  # every trial played: afresh
        assert status == 201 and again["trial"] == 1
        _play_until_restart(base, again)
    with server(options(tmp_path, [RUN])) as base:
        status, restarted = _run(base, restart=True)
        assert status == 201 and restarted["trial"] == 1
        _play_until_restart(base, restarted)
    rows = list_recordings(opts.recordings)
    assert [(r["trial"], r["seed"], r["status"]) for r in rows] == [
        (1, 11, "aborted"), (2, 12, "aborted"), (1, 11, "aborted"), (1, 11, "aborted")]
    record = RunRecord.model_validate_json(
        (opts.recordings / "P1" / "run-short.json").read_text(encoding="utf-8"))
    assert [t.seed for t in record.earlier] == [11, 12, 11]
    assert [t.seed for t in record.trials] == [11] and len(record.restarted_unix) == 2
