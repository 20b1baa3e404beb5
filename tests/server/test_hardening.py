"""Issue 12, part 1: what one anonymous client can cost the server, recovery a crash cannot
break, and one server per recordings folder.

Each test reproduces a finding of the attack on the server (request bodies, idle and slow
connections, the file-descriptor limit, log floods, a kill during recovery, two servers on one
folder, the listing cache) and checks that it is fixed. Servers listen on 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import os
import resource
import socket
import subprocess
import sys
import threading
import time
import urllib.request

import numpy as np
import pytest

from herding.record import RecordingWriter, read_partial_trial, read_trial
from herding.salvage import salvage_partial
from server import limits, store
from server.app import create_app
from server.run import serving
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

# ------------------------------------------------------------------ helpers


def _address(base: str) -> tuple[str, int]:
    host, port = base.removeprefix("http://").rsplit(":", 1)
    return host, int(port)


def _status_line(sock: socket.socket, timeout: float = 10.0) -> bytes:
    """The first line the server answers on ``sock`` (b"" if it closed without one)."""
    sock.settimeout(timeout)
    data = b""
    while b"\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk:
            break
        data += chunk
    return data.split(b"\r\n", 1)[0]


def _closed_by_server(sock: socket.socket, within_s: float) -> bool:
    """Whether the server closes ``sock`` within ``within_s`` (whatever it says first)."""
    sock.settimeout(within_s)
    deadline = time.monotonic() + within_s
    try:
        while time.monotonic() < deadline:
            if not sock.recv(4096):
                return True
    except (ConnectionResetError, BrokenPipeError):
        return True
    except TimeoutError:
        return False
    return False


def _recording(path, frames: int, paper) -> bytes:
    """The bytes of a finished live recording of ``frames`` frames, flushed every 5 frames
    as the server writes them (with an input event every 7 frames)."""
    rng = np.random.default_rng(frames)
    drivers = [{"name": "human"}, {"name": "ts"}]
    with RecordingWriter(path, paper, 3, drivers, {"participant": "P1"}, flush_every=5) as w:
        for k in range(frames):
            w.append(0.02 * k, rng.normal(size=(2, 2)), rng.normal(size=(4, 2)),
                     command=rng.normal(size=(2, 2)), tick=(0.02 * k, 0.02 * k + 1e-4))
            if k % 7 == 0:
                w.add_input({"k": k, "kind": "key", "key": "up", "down": True, "t_page": 1.0,
                             "arrive_s": 0.02 * k, "herder": 0})
        w.close({"success": True, "completion_time_s": 1.0, "ended": "success"})
    data = path.read_bytes()
    path.unlink()
    return data


def _cut_off(folder, paper, frames: int = 300, cut: int = 300) -> tuple:
    """A recording a crash cut off ``cut`` bytes before its end, as
    ``P1/trial.jsonl.gz.partial`` in ``folder``: (its path, its final name)."""
    (folder / "P1").mkdir(parents=True, exist_ok=True)
    final = folder / "P1" / "trial.jsonl.gz"
    data = _recording(final, frames, paper)
    partial = final.with_name(final.name + ".partial")
    partial.write_bytes(data[:-cut])
    return partial, final


# ------------------------------------------------------------------ 1: request bodies


def test_a_huge_body_is_refused_before_it_is_read(tmp_path):
    """Finding 1: a 150 MB body announced by Content-Length gets 413 before a byte of it is
    sent; one streamed (chunked) gets 413 once past the limit; a normal one still works."""
    with server(options(tmp_path, [])) as base:
        with socket.create_connection(_address(base)) as s:
            s.sendall(b"POST /api/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: "
                      b"application/json\r\nContent-Length: 150000000\r\n\r\n")
            assert _status_line(s).startswith(b"HTTP/1.1 413")
        with socket.create_connection(_address(base)) as s:
            s.sendall(b"POST /api/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: "
                      b"application/json\r\nTransfer-Encoding: chunked\r\n\r\n")
            for _ in range(5):  # 80 KiB, past the 64 KiB limit, and no last chunk
                s.sendall(b"4000\r\n" + b" " * 0x4000 + b"\r\n")
            assert _status_line(s).startswith(b"HTTP/1.1 413")
        status, data = request(base, "/api/sessions", {"participant": "P1"}, token=TOKEN)
        assert status == 201 and data["key"]


def test_the_body_limit_middleware_refuses_slow_and_streamed_bodies():
    """Finding 1, the middleware alone: a body over the limit while streaming gets 413 and the
    app sees only a disconnect; a body that stops arriving gets 408."""

    async def app(scope, receive, send):
        while (await receive()).get("more_body"):
            pass
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    async def run(chunks, hang: bool) -> list[dict]:
        sent: list[dict] = []
        queue = list(chunks)

        async def receive():
            if queue:
                return {"type": "http.request", "body": queue.pop(0), "more_body": True}
            if hang:
                await asyncio.sleep(3600)
            return {"type": "http.request", "body": b"", "more_body": False}

        async def send(message):
            sent.append(message)

        scope = {"type": "http", "headers": [(b"transfer-encoding", b"chunked")]}
        await limits.BodyLimit(app, max_bytes=1000, timeout_s=0.2)(scope, receive, send)
        return sent

    ok = asyncio.run(run([b"x" * 600], hang=False))
    assert ok[0]["status"] == 200
    big = asyncio.run(run([b"x" * 600, b"x" * 600, b"x" * 600], hang=False))
    assert big[0]["status"] == 413 and len(big) == 2  # the app's own 200 is dropped
    slow = asyncio.run(run([b"x" * 10], hang=True))
    assert slow[0]["status"] == 408


# ------------------------------------------------------------------ 3: connections


def test_idle_and_slow_header_connections_are_closed_and_the_start_page_answers(tmp_path):
    """Finding 3: connections that send nothing, or trickle their headers, are closed by the
    server after the request timeout; meanwhile the start page answers, and headers over
    16 KiB are refused."""
    with serving(create_app(options(tmp_path, [])), request_timeout_s=1.0) as base:
        idle = [socket.create_connection(_address(base)) for _ in range(20)]
        slow = [socket.create_connection(_address(base)) for _ in range(10)]
        stop = threading.Event()

        def trickle() -> None:
            for s in slow:
                s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")
            while not stop.wait(0.2):
                for s in slow:
                    try:
                        s.sendall(b"X")  # one header byte at a time, never the end
                    except OSError:
                        pass

        sender = threading.Thread(target=trickle, daemon=True)
        sender.start()
        try:
            with urllib.request.urlopen(base + "/", timeout=10) as r:
                assert r.status == 200
            with socket.create_connection(_address(base)) as big:  # headers over 16 KiB
                big.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 20000)
                assert _status_line(big).startswith(b"HTTP/1.1 400")
            assert all(_closed_by_server(s, 6.0) for s in idle + slow)
        finally:
            stop.set()
            sender.join(5)
            for s in idle + slow:
                s.close()


def test_connections_beyond_the_cap_are_refused_at_once(tmp_path):
    """Finding 3: beyond the connection cap a new connection is answered 503 and closed as it
    comes (it never holds a file descriptor); once the idle ones time out, service is back."""
    with serving(create_app(options(tmp_path, [])), max_connections=40,
                 request_timeout_s=1.5) as base:
        held = [socket.create_connection(_address(base)) for _ in range(40)]
        time.sleep(0.2)
        extra = [socket.create_connection(_address(base)) for _ in range(10)]
        try:
            assert [_status_line(s, 5.0)[:12] for s in extra] == [b"HTTP/1.1 503"] * 10
            assert all(_closed_by_server(s, 6.0) for s in held)
            with urllib.request.urlopen(base + "/", timeout=10) as r:
                assert r.status == 200
        finally:
            for s in held + extra:
                s.close()


def test_the_connection_cap_fits_under_the_file_descriptor_limit(monkeypatch, caplog):
    """Finding 3: the soft limit is raised towards the hard one; a low hard limit lowers the
    cap (with a warning) or, too low, refuses to start with what to do."""
    limit = {"now": (1024, 20000)}
    monkeypatch.setattr(limits.resource, "getrlimit", lambda which: limit["now"])
    monkeypatch.setattr(limits.resource, "setrlimit",
                        lambda which, value: limit.update(now=value))
    assert limits.connection_cap(512) == 512
    assert limit["now"] == (128 + 512 * 3, 20000)
    limit["now"] = (256, 256)
    with caplog.at_level(logging.WARNING, "herding.server"):
        assert limits.connection_cap(512) == (256 - 128) // 3
    assert "ulimit -n" in caplog.text
    limit["now"] = (100, 100)
    with pytest.raises(OSError, match=r"file-descriptor limit.*ulimit -n"):
        limits.connection_cap(512)


def test_under_a_low_file_limit_a_connection_flood_neither_stops_service_nor_floods_the_log(
        tmp_path):
    """Finding 3 as found: `herding serve` under ulimit -n 256 with 300 idle connections.
    Before, all service stopped and the log grew by thousands of accept() errors a second;
    now the connections beyond the cap are refused, the log says so a few times, and the
    start page answers again once the held ones time out."""
    proto = tmp_path / "short.toml"
    proto.write_text(protocol("dpmp", 1, 1.0))

    def low_limit() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (256, 256))

    proc, base, lines = serve_in_subprocess(proto, tmp_path / "rec", preexec_fn=low_limit)
    flood: list[socket.socket] = []
    try:
        for _ in range(300):
            try:
                flood.append(socket.create_connection(_address(base), timeout=2))
            except OSError:
                pass  # the backlog was full for a moment
        answered = False
        deadline = time.monotonic() + limits.REQUEST_TIMEOUT_S + 15
        while not answered and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(base + "/", timeout=5) as r:
                    answered = r.status == 200
            except OSError:
                time.sleep(0.5)
        assert answered
        log = "".join(lines)
        assert "out of system resource" not in log and "Too many open files" not in log
        assert log.count("connection refused") <= 2 * limits.LOG_REPEATS, log[-2000:]
    finally:
        for s in flood:
            s.close()
        proc.terminate()
        proc.wait(20)


def test_repeated_log_lines_are_suppressed_and_counted():
    """Finding 3: the same message is logged at most LOG_REPEATS times per window; the next
    one after the window says how many were suppressed."""
    records: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record.getMessage())

    handler = Keep()
    handler.addFilter(limits.RepeatFilter(repeats=5, window_s=0.3))
    logger = logging.getLogger("test.hardening.repeats")
    logger.addHandler(handler)
    logger.propagate = False
    try:
        for i in range(1000):
            logger.warning("bad input from %s", i)
        logger.warning("another message")
        time.sleep(0.35)
        logger.warning("bad input from %s", "later")
    finally:
        logger.removeHandler(handler)
    assert records[:5] == [f"bad input from {i}" for i in range(5)]
    assert records[5] == "another message"
    assert records[6] == "bad input from later [995 similar messages suppressed]"
    assert len(records) == 7


# ------------------------------------------------------------------ 7: recovery


def test_the_fast_recovery_keeps_what_the_reader_reads(tmp_path, paper):
    """Finding 7: the recovered file holds the partial's frames and inputs as
    read_partial_trial reads them (less at most the 4 frames after the last flush), in a
    small file and in one of several MB (read in pieces)."""
    for frames, cut in ((2000, 300), (2000, 3000), (2000, 20000), (8000, 5000)):
        partial, final = _cut_off(tmp_path / f"c{frames}-{cut}", paper, frames, cut)
        assert partial.stat().st_size > (1 << 20 if frames == 8000 else 0)
        salvaged = salvage_partial(partial, final)
        got, want = read_trial(final), read_partial_trial(partial)
        assert salvaged == got.frames and want.frames - 4 <= got.frames <= want.frames
        assert got.outcome["ended"] == "incomplete" and not got.outcome["success"]
        assert np.array_equal(got.target_pos, want.target_pos[:got.frames])
        assert np.array_equal(got.tick_s, want.tick_s[:got.frames])
        assert got.inputs == [e for e in want.inputs if e["k"] < got.frames]
        assert got.meta == want.meta and got.config == want.config


class _Killed(BaseException):
    """The process dying at this point (nothing catches it)."""


@pytest.mark.parametrize("step", [0, 1, 2])
def test_a_kill_during_recovery_leaves_what_the_next_start_recovers(tmp_path, paper,
                                                                    monkeypatch, step):
    """Finding 7: recovery killed while it writes the recovered file (step 0) or right after
    its rename number ``step``; the next start leaves the trial published, the original kept
    as .crashed and nothing else, and a third start does nothing."""
    rec = tmp_path / "rec"
    _, final = _cut_off(rec, paper)
    real_replace, real_salvage, calls = os.replace, store.salvage_partial, []

    def replace_then_die(src, dst):
        real_replace(src, dst)
        calls.append(dst)
        if len(calls) == step:
            raise _Killed

    def die_writing(source, dest, note=None):
        dest.write_bytes(source.read_bytes()[:1000])
        raise _Killed

    if step:
        monkeypatch.setattr(store.os, "replace", replace_then_die)
    else:
        monkeypatch.setattr(store, "salvage_partial", die_writing)
    with pytest.raises(_Killed):
        store.recover_partials(rec)
    monkeypatch.setattr(store.os, "replace", real_replace)
    monkeypatch.setattr(store, "salvage_partial", real_salvage)
    again = store.recover_partials(rec)
    assert [path for path, _ in again] == ([] if step == 2 else [final])
    assert all("not recovered" not in what for _, what in again), again
    trial = read_trial(final)
    assert trial.outcome["ended"] == "incomplete" and trial.frames > 200
    assert sorted(p.name for p in final.parent.iterdir()) == [
        "trial.jsonl.gz", "trial.jsonl.gz.crashed"]
    assert store.recover_partials(rec) == []


def test_a_crashed_file_left_alone_by_an_earlier_kill_is_recovered(tmp_path, paper):
    """Finding 7 as found: a server killed in recovery used to leave only ``.crashed``, which
    no later start retried."""
    rec = tmp_path / "rec"
    partial, final = _cut_off(rec, paper)
    partial.rename(final.with_name(final.name + ".crashed"))
    (what,) = store.recover_partials(rec)
    assert what[0] == final and "recovered" in what[1]
    assert read_trial(final).outcome["ended"] == "incomplete"
    assert [r["status"] for r in store.list_recordings(rec)] == ["incomplete"]


# ------------------------------------------------------------------ 9: one server a folder


def test_a_second_server_on_the_same_folder_refuses_to_start(tmp_path):
    """Finding 9: while a server records a trial, a second one on its folder refuses to start,
    naming the folder and the first one's pid, and touches nothing; `herding serve` says the
    same and exits with status 2."""
    proto = tmp_path / "long.toml"
    proto.write_text(protocol("dpmp", 1, 30.0))
    rec = tmp_path / "rec"
    proc, base, _ = serve_in_subprocess(proto, rec)
    try:
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        p.state("running")
        (partial,) = rec.rglob("*.jsonl.gz.partial")
        with pytest.raises(OSError, match=rf"pid {proc.pid}\).*{rec.name}"):
            create_app(dataclasses.replace(options(tmp_path, []), recordings=rec))
        second = subprocess.run(
            [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--partner", "dpmp",
             "--recordings", str(rec), "--token", TOKEN],
            capture_output=True, text=True, timeout=120)
        assert second.returncode == 2
        assert f"another server (pid {proc.pid}) is using the recordings folder {rec}" in \
            second.stderr
        assert partial.exists() and not partial.with_name(
            partial.name.removesuffix(".partial")).exists()
        status, rows = request(base, "/api/recordings", token=TOKEN)
        assert status == 200 and [r["status"] for r in rows] == ["recording"]
        p.close()
    finally:
        proc.terminate()
        proc.wait(20)


# ------------------------------------------------------------------ 10: the listing cache


def test_the_listing_cache_holds_one_entry_per_file(tmp_path, paper):
    """Finding 10: listing a file being written, again and again, does not grow the cache;
    files gone since are dropped from it."""
    rec = tmp_path / "rec"
    (rec / "P1").mkdir(parents=True)
    writer = RecordingWriter(rec / "P1" / "t.jsonl.gz", paper, 1, [{"name": "human"},
                             {"name": "ts"}], {"participant": "P1"})
    for k in range(40):
        writer.append(0.02 * k, np.zeros((2, 2)), np.zeros((4, 2)))
        assert len(store.list_recordings(rec)) == 1
    mine = [key for key in store._ENDS if key.startswith(str(rec))]
    assert len(mine) == 1
    writer.close({"success": False, "completion_time_s": None})
    assert [r["status"] for r in store.list_recordings(rec)] == ["complete"]
    assert [key for key in store._ENDS if key.startswith(str(rec))] == [
        str(rec / "P1" / "t.jsonl.gz")]
