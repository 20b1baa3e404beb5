"""The recordings folder: listing (complete and cut-off trials), CSV, safe names, participants."""

from __future__ import annotations

import numpy as np
import pytest

from herding.record import RecordingWriter
from server.store import (
    CSV_COLUMNS,
    Participants,
    list_recordings,
    recording_path,
    recordings_csv,
)


class _Crash(Exception):
    pass


def write(folder, name, paper, close=True):
    """A two-frame live recording; close=False leaves it as a crash would (no end line)."""
    folder.mkdir(parents=True, exist_ok=True)
    drivers = [{"name": "human"}, {"name": "ts", "sha256": "ab"}]
    meta = {"participant": "P1", "session": "s", "protocol": "p",
            "position": {"trial": 0, "of": 2, "block": "b", "practice": False}}
    try:
        with RecordingWriter(folder / name, paper, 5, drivers, meta) as w:
            for k in range(2):
                w.append(0.02 * k, np.zeros((2, 2)), np.zeros((4, 2)),
                         command=np.zeros((2, 2)), tick=(0.02 * k, 0.02 * k + 0.001))
            if not close:
                raise _Crash
            w.close({"success": False, "completion_time_s": None, "ended": "time limit"})
    except _Crash:
        pass
    return folder / name


def test_listing_shows_complete_and_cut_off_trials(tmp_path, paper):
    write(tmp_path / "P1", "a.jsonl.gz", paper)
    write(tmp_path / "P1", "b.jsonl.gz", paper, close=False)
    rows = list_recordings(tmp_path)
    by = {r["path"]: r for r in rows}
    assert by["P1/a.jsonl.gz"]["status"] == "complete"
    assert by["P1/a.jsonl.gz"]["frames"] == 2 and by["P1/a.jsonl.gz"]["ended"] == "time limit"
    assert by["P1/a.jsonl.gz"]["partner_sha256"] == "ab" and by["P1/a.jsonl.gz"]["trial"] == 1
    assert by["P1/b.jsonl.gz.partial"]["status"] == "incomplete"
    assert by["P1/b.jsonl.gz.partial"]["participant"] == "P1"
    text = recordings_csv(rows)
    assert text.splitlines()[0] == ",".join(CSV_COLUMNS) and len(text.splitlines()) == 3


def test_names_cannot_leave_the_folder(tmp_path, paper):
    write(tmp_path / "P1", "a.jsonl.gz", paper)
    (tmp_path.parent / "outside.jsonl.gz").write_bytes(b"x")
    assert recording_path(tmp_path, "P1/a.jsonl.gz").name == "a.jsonl.gz"
    for bad in ("../outside.jsonl.gz", "/etc/passwd", "P1/../../outside.jsonl.gz",
                "participants.json", "P1/a.jsonl.gz\x00"):
        with pytest.raises(ValueError):
            recording_path(tmp_path, bad)
    with pytest.raises(FileNotFoundError):
        recording_path(tmp_path, "P1/none.jsonl.gz")


def test_participants_are_numbered_per_protocol_and_kept(tmp_path):
    reg = Participants(tmp_path)
    assert [reg.number("p", x) for x in ("A", "B", "A")] == [0, 1, 0]
    assert reg.number("q", "B") == 0
    assert Participants(tmp_path).number("p", "C") == 2  # persisted
    (tmp_path / "participants.json").write_text("[1, 2]")
    with pytest.raises(OSError, match="participant register"):
        reg.number("p", "D")


def test_another_live_workers_trial_is_listed_as_recording_not_incomplete(tmp_path, paper):
    """Issue 21, item 6: with two workers, each listed the other's live trial (a partial
    file it is not writing) as "incomplete"; a partial of a worker that holds the folder is
    "recording" on every worker, and "incomplete" once that worker is gone."""
    from server.api import api_recordings
    from server.app import create_app
    from server.store import FolderLock
    from tests.serverkit import options

    rec = tmp_path / "recordings"
    other = FolderLock(rec, "b")  # worker b, alive, writing a trial
    (rec / "P1").mkdir()
    writer = RecordingWriter(rec / "P1" / "t.jsonl.gz", paper, 5, [{"name": "human"}] * 2,
                             {"participant": "P1", "session": "b.secret01", "position": {}},
                             flush_every=1)
    writer.append(0.0, np.zeros((2, 2)), np.zeros((4, 2)), command=np.zeros((2, 2)),
                  tick=(0.0, 0.0))
    app = create_app(options(tmp_path, [], worker="a"))
    try:
        (row,) = api_recordings(app.state.coplay)
        assert row.status == "recording" and row.path.endswith(".partial")
        other.release()  # worker b died: its partial is a cut-off trial (b recovers it)
        (row,) = api_recordings(app.state.coplay)
        assert row.status == "incomplete"
    finally:
        writer.abandon()
        app.state.coplay.close()
