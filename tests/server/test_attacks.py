"""Issue 12, part 2: what a participant's link, a join code, a flood of sessions from many
addresses, a second tab or a full disk can do to the server.

Each test reproduces a finding of the attack on the server (2: sessions from many addresses;
4: join codes; 5: the viser relay; 6: sockets and tabs on one seat; 8: a full disk mid-trial;
10: the Host header in redirects, the API description, the token from header or query) and
checks that it is fixed. Servers listen on 127.0.0.1 only; the "many addresses" are distinct
127.0.0.x source addresses (Linux routes all of 127/8 on loopback), not forwarded headers.
"""

from __future__ import annotations

import errno
import hmac
import http.client
import json
import math
import socket
import time
from typing import Any

import msgspec
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from herding import record
from herding.record import RecordingWriter, read_partial_trial, read_trial
from server import coplay
from server.app import create_app
from server.relay import VISER_SUBPROTOCOL
from server.run import serving
from tests.serverkit import (
    HUMAN_PROTOCOL,
    TOKEN,
    Player,
    options,
    protocol,
    request,
    server,
    start_session,
)

# ------------------------------------------------------------------ helpers


def _port(base: str) -> int:
    return int(base.rsplit(":", 1)[1])


def _http(base: str, method: str, path: str, body: Any = None, source: str = "127.0.0.1",
          headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], Any]:
    """(status, headers, parsed JSON or bytes) of one request from the address ``source``;
    redirects are not followed. (The first session of a process may take seconds: the
    world's kernels are compiled or loaded at the first reset.)"""
    conn = http.client.HTTPConnection("127.0.0.1", _port(base), timeout=60,
                                      source_address=(source, 0))
    try:
        data = None if body is None else json.dumps(body).encode()
        conn.request(method, path, body=data,
                     headers={"Content-Type": "application/json", **(headers or {})})
        r = conn.getresponse()
        raw = r.read()
        head = {k.lower(): v for k, v in r.getheaders()}
    finally:
        conn.close()
    return r.status, head, json.loads(raw) if "json" in head.get("content-type", "") else raw


def _new(base: str, source: str, protocol: str = "short", participant: str = "P1"
         ) -> tuple[int, Any]:
    status, _, data = _http(base, "POST", "/api/sessions",  # as the experimenter starts one
                            {"participant": participant, "protocol": protocol}, source,
                            headers={"Authorization": f"Bearer {TOKEN}"})
    return status, data


def _socket(base: str, path: str, source: str = "127.0.0.1", **kw: Any) -> ClientConnection:
    """A websocket to ``path`` from the address ``source``."""
    sock = socket.create_connection(("127.0.0.1", _port(base)), timeout=10,
                                    source_address=(source, 0))
    return connect(base.replace("http://", "ws://") + path, sock=sock, max_size=None,
                   max_queue=None, **kw)


def _play(base: str, session: dict[str, Any], tab: str, seat: int = 0,
          source: str = "127.0.0.1", hello: bool = True) -> ClientConnection:
    """A page's play socket (``tab``: the page's id), which says hello unless told not to."""
    ws = _socket(base, f"/ws/play/{session['id']}?seat={seat}&key={session['key']}&tab={tab}",
                 source)
    if hello:
        ws.send(json.dumps({"type": "hello", "aspect": 1.8}))
    return ws


def _until(ws: ClientConnection, pred, timeout: float = 20) -> dict[str, Any]:
    """The first message on ``ws`` for which pred holds."""
    deadline = time.monotonic() + timeout
    while True:
        msg = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
        if pred(msg):
            return msg


def _closed_with(ws: ClientConnection, timeout: float = 10) -> int | None:
    """The close code the server closes ``ws`` with (reading what comes before it)."""
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            ws.recv(timeout=max(0.01, deadline - time.monotonic()))
    except ConnectionClosed as err:
        return err.rcvd.code if err.rcvd else None
    except TimeoutError:
        pass
    return None


def _camera() -> bytes:
    """A camera state in viser 1.1's wire format (what viser's client sends first)."""
    return msgspec.msgpack.encode({
        "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [0.0, 0.0, 7.7], "fov": 0.14, "near": 0.01, "far": 100.0,
        "image_height": 520, "image_width": 900, "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 1.0, 0.0]})


def _wait(pred, timeout: float = 10, what: str = "it") -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"{what} did not happen within {timeout} s"
        time.sleep(0.02)


# ------------------------------------------------------------------ 2: sessions


def test_one_address_holds_few_sessions_not_yet_started(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 0.5)])
    with server(opts) as base:
        made = [_new(base, "127.0.0.1") for _ in range(coplay.UNSTARTED_PER_CLIENT)]
        assert [s for s, _ in made] == [201] * coplay.UNSTARTED_PER_CLIENT
        status, err = _new(base, "127.0.0.1")
        assert status == 429 and "have not started yet" in err["detail"]
        assert _new(base, "127.0.0.2")[0] == 201  # another address is not held up
        p = Player(base, made[0][1])  # one of them starts: its place frees
        p.send({"type": "start"})
        p.finish()
        p.close()
        assert _new(base, "127.0.0.1")[0] == 201


def test_sessions_from_many_addresses_lock_nobody_out_longer_than_their_expiry(tmp_path,
                                                                                monkeypatch):
    """A flood of sessions from many addresses fills the server, half of them held open by
    their pages: a real participant gets 503 until they expire, then a place."""
    monkeypatch.setattr(coplay, "MAX_SESSIONS", 6)
    monkeypatch.setattr(coplay, "UNJOINED_S", 2.0)
    monkeypatch.setattr(coplay, "UNSTARTED_S", 6.0)
    opts = options(tmp_path, [protocol("dpmp", 1, 0.5)])
    with server(opts) as base:
        t0 = time.monotonic()
        flood = [(f"127.0.0.{10 + i}", _new(base, f"127.0.0.{10 + i}")) for i in range(6)]
        made = time.monotonic()
        assert all(status == 201 for _, (status, _) in flood)
        held = [_play(base, data, f"flood-page-{i:02d}", source=addr)
                for i, (addr, (_, data)) in enumerate(flood[:3])]  # pages kept open
        for ws in held:
            _until(ws, lambda m: m.get("state") == "ready")
        assert _new(base, "127.0.0.1")[0] == 503
        _wait(lambda: time.monotonic() > made + coplay.UNJOINED_S + 0.2)
        # the sessions nobody opened have expired; their place is free
        status, real = _new(base, "127.0.0.1", participant="REAL")
        assert status == 201 and time.monotonic() - t0 < coplay.UNSTARTED_S
        p = Player(base, real)  # the real participant's page opens
        assert request(base, f"/play/{flood[5][1][1]['id']}?seat=0&key="
                             f"{flood[5][1][1]['key']}")[0] == 404  # its link opens nothing
        more = []
        for i in range(2):  # the flood takes the other free places, and holds them open
            status, data = _new(base, f"127.0.0.{30 + i}")
            assert status == 201
            more.append(_play(base, data, f"flood-page-{30 + i}", source=f"127.0.0.{30 + i}"))
        assert _new(base, "127.0.0.1")[0] == 503
        _wait(lambda: time.monotonic() > made + coplay.UNSTARTED_S + 0.1, timeout=20)
        # the held ones did not start within UNSTARTED_S: they make room, even held open
        assert _new(base, "127.0.0.1", participant="REAL2")[0] == 201
        ended = [_until(ws, lambda m: m.get("type") == "ended") for ws in held]
        assert all(m["code"] == 4410 and "expired" in m["message"] for m in ended)
        assert all(_closed_with(ws) == 4410 for ws in held)
        for ws in more:
            ws.close()
        p.send({"type": "start"})  # and the real participant plays
        assert p.finish()["outcome"]["ended"] == "time limit"
        p.close()


def test_the_session_cap_counts_live_sessions_only(tmp_path, monkeypatch):
    """A session that is done no longer counts, even while its page stays open."""
    monkeypatch.setattr(coplay, "MAX_SESSIONS", 2)
    opts = options(tmp_path, [protocol("dpmp", 1, 0.5)])
    with server(opts) as base:
        done = Player(base, start_session(base, protocol="short"))
        done.send({"type": "start"})
        done.finish()  # and its page stays open
        assert _new(base, "127.0.0.2")[0] == 201
        assert _new(base, "127.0.0.3")[0] == 201
        assert _new(base, "127.0.0.4")[0] == 503  # two live sessions: full
        done.close()


def test_the_per_address_limiter_forgets_quiet_addresses(monkeypatch):
    from server import ratelimit

    monkeypatch.setattr(ratelimit, "MAX_CLIENTS", 8, raising=False)
    buckets = ratelimit.ClientBuckets()
    for i in range(8):
        assert buckets.allow(f"10.0.0.{i}")
    for b in buckets.buckets.values():  # a minute later: all of them quiet
        b.last -= 60.0
    assert buckets.allow("10.0.1.1") and buckets.allow("10.0.1.2")
    assert set(buckets.buckets) == {"10.0.1.1", "10.0.1.2"}


# ------------------------------------------------------------------ 4: join codes


def test_a_join_code_is_long_and_works_once_and_the_seat_stays_its_claimants(tmp_path):
    from server import joining

    opts = options(tmp_path, [HUMAN_PROTOCOL])
    with server(opts) as base:
        s = start_session(base, protocol="pair")
        raw = s["code"].replace("-", "")
        assert len(raw) == joining.TAG_CHARS + joining.SECRET_CHARS == 10
        assert joining.SECRET_CHARS * math.log2(len(joining.ALPHABET)) >= 40
        assert set(raw) <= set(joining.ALPHABET)
        first = Player(base, s)
        status, joined = request(base, "/api/join", {"code": s["code"].lower().replace(
            "-", " "), "participant": "P2"})
        assert status == 200

        def refused() -> None:  # neither another person nor the claimant's id gets the seat
            for who in ("P3", "P2"):
                status, body = request(base, "/api/join", {"code": s["code"],
                                                           "participant": who})
                assert status == 409 and "key" not in body and joined["key"] not in str(body)

        refused()  # while seat 1 is not connected
        second = Player(base, joined, seat=1)
        first.state("ready")
        refused()  # while it is connected
        second.close()
        first.state("waiting")
        refused()  # after it left
        again = Player(base, joined, seat=1)  # its own link still opens it
        assert again.state("ready")["seat"] == 1
        for p in (first, again):
            p.send({"type": "start"})
        first.finish()
        for p in (first, again):
            p.close()
        (path,) = list(opts.recordings.rglob("*.jsonl.gz"))
        assert read_trial(path).meta["participants"] == ["P1", "P2"]


def test_wrong_codes_from_many_addresses_spend_one_budget_and_replace_the_code(tmp_path):
    from server import joining

    opts = options(tmp_path, [HUMAN_PROTOCOL])
    with server(opts) as base:
        s = start_session(base, protocol="pair")
        page = Player(base, s)
        assert page.state("waiting")["code"] == s["code"]
        wrong = [c for c in joining.ALPHABET if c != s["code"][2]][:joining.JOIN_FAILURES]
        for i, c in enumerate(wrong):  # each guess from its own address, aimed at s
            guess = s["code"][:2] + c + s["code"][3:]
            status, _, _ = _http(base, "POST", "/api/join", {"code": guess, "participant": "X"},
                                 source=f"127.0.0.{40 + i}")
            assert status == 404
        new = page.wait(lambda m: m.get("type") == "status" and m.get("code") != s["code"])
        assert joining.normalise(new["code"]) == new["code"]
        assert request(base, "/api/join", {"code": s["code"], "participant": "P2"})[0] == 404
        status, joined = request(base, "/api/join", {"code": new["code"], "participant": "P2"})
        assert status == 200 and joined["id"] == s["id"]
        page.close()


def test_join_codes_are_compared_in_constant_time(tmp_path, monkeypatch):
    compared = []
    real = hmac.compare_digest

    def spy(a, b):
        compared.append((a, b))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", spy)
    opts = options(tmp_path, [HUMAN_PROTOCOL])
    with server(opts) as base:
        s = start_session(base, protocol="pair")
        assert request(base, "/api/join", {"code": s["code"], "participant": "P2"})[0] == 200
    assert any(s["code"].encode() in pair for pair in compared)


# ------------------------------------------------------------------ 5: the viser relay


def test_the_viser_relay_passes_the_camera_and_never_a_share_request(tmp_path):
    import viser._messages as vm

    opts = options(tmp_path, [protocol("dpmp", 1, 5.0)])
    app = create_app(opts)
    state = app.state.coplay
    reached: list[str] = []
    for kind in (vm.ShareUrlRequest, vm.ShareUrlDisconnect):
        state.viser._websock_server.register_handler(
            kind, lambda _cid, msg: reached.append(type(msg).__name__))
    state.viser.request_share_url = lambda *a, **k: reached.append("tunnel") or None
    with serving(app) as base:
        s = start_session(base, protocol="short")
        session = state.sessions[s["id"]]
        with connect(base.replace("http://", "ws://") + f"/viser/{s['id']}/0?key={s['key']}"
                     "&tab=page-one", subprotocols=[VISER_SUBPROTOCOL], max_size=None) as ws:
            ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
            ws.send(msgspec.msgpack.encode({"type": "ShareUrlDisconnect"}))
            ws.send(_camera())  # after them: once viser has it, it has read them
            _wait(lambda: len(state.viser.get_clients()) == 1, what="the tab being reported")
            time.sleep(0.5)  # the share handlers run in viser's thread pool
            assert reached == []
            # nor does anything else not on the list, which would break viser's connection
            for bad in (msgspec.msgpack.encode({"type": "NoSuchMessage"}), b"\x00\xff",
                        b"\x80" * 10_000, "text"):
                ws.send(bad)
            ws.send(_camera())
            _wait(lambda: session.viser_dropped == 6, what="six messages dropped")
            time.sleep(0.5)
            assert ws.ping().wait(5)  # the tab is still relayed, and viser still has it
            assert len(state.viser.get_clients()) == 1
        assert reached == []


# ------------------------------------------------------------------ 6: one page per seat


def test_a_newer_page_takes_the_seat_over_and_the_trial_goes_on(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 3.0)])
    with server(opts) as base:
        s = start_session(base, protocol="short")
        old = _play(base, s, "page-old-1")
        _until(old, lambda m: m.get("state") == "ready")
        old.send(json.dumps({"type": "start"}))
        _until(old, lambda m: m.get("state") == "running")
        new = _play(base, s, "page-new-2")
        ended = _until(old, lambda m: m.get("type") == "ended")
        assert ended["code"] == 4409 and "another tab" in ended["message"]
        assert _closed_with(old) == 4409
        assert _until(new, lambda m: m.get("type") == "status")["state"] == "running"
        new.send(json.dumps({"type": "key", "key": "up", "down": True, "t": 1.0}))
        assert _until(new, lambda m: m.get("state") == "feedback")["outcome"]["ended"] == \
            "time limit"  # not aborted: the seat was never left empty
        back = _play(base, s, "page-old-1", hello=False)  # the replaced page stays out
        assert _until(back, lambda m: m.get("type") == "ended")["code"] == 4409
        assert _closed_with(back) == 4409
        new.close()
        (path,) = list(opts.recordings.rglob("*.jsonl.gz"))
        trial = read_trial(path)
        assert trial.outcome["ended"] == "time limit"
        assert [e["key"] for e in trial.inputs if e["kind"] == "key"] == ["up"]


def test_every_socket_on_a_seat_draws_on_one_allowance(tmp_path, monkeypatch):
    from server import ratelimit, sockets

    monkeypatch.setattr(ratelimit, "RATE_LIMIT", 5.0)
    monkeypatch.setattr(sockets, "RATE_LIMIT", 5.0)
    opts = options(tmp_path, [protocol("dpmp", 1, 1.0)])
    with server(opts) as base:
        s = start_session(base, protocol="short")
        first = _play(base, s, "page-one-1")  # hello, then a flood
        for i in range(10):
            first.send(json.dumps({"type": "ping", "t": i}))
        _until(first, lambda m: m.get("type") == "error" and "too many" in m["message"])
        second = _play(base, s, "page-one-1")  # the same page again, a fresh socket
        for i in range(4):
            second.send(json.dumps({"type": "ping", "t": 100 + i}))
        pongs = []
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            try:
                msg = json.loads(second.recv(timeout=max(0.01, deadline - time.monotonic())))
            except (TimeoutError, ConnectionClosed):
                break
            if msg.get("type") == "pong":
                pongs.append(msg["t"])
        # a fresh allowance would take the hello and all 4 pings; the seat's has ~nothing
        assert len(pongs) <= 2, pongs
        second.close()
        first.close()


def test_a_seat_has_one_viser_tab(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 5.0)])
    app = create_app(opts)
    with serving(app) as base:
        s = start_session(base, protocol="short")
        path = f"/viser/{s['id']}/0?key={s['key']}"
        tabs = []
        for i in range(8):
            ws = _socket(base, f"{path}&tab=page-{i:04d}", subprotocols=[VISER_SUBPROTOCOL])
            ws.send(_camera())
            tabs.append(ws)
        assert [_closed_with(ws, 5) for ws in tabs[:-1]] == [4409] * 7
        assert isinstance(tabs[-1].recv(timeout=10), bytes)  # the newest one draws
        with pytest.raises(InvalidStatus):  # a replaced page does not come back
            _socket(base, f"{path}&tab=page-0000", subprotocols=[VISER_SUBPROTOCOL])
        _wait(lambda: len(app.state.coplay.viser.get_clients()) == 1, what="one tab left")
        seat = app.state.coplay.sessions[s["id"]].seats[0]
        play = _play(base, s, "page-0007")  # the same page's play socket
        _until(play, lambda m: m.get("type") == "status")
        assert set(seat.links) == {"play", "viser"}
        play.close()
        tabs[-1].close()
        _wait(lambda: not seat.links, what="the closed page leaving its seat")


# ------------------------------------------------------------------ 8: a full disk


class _FullDisk:
    """A recording's file whose disk fills when ``full`` is set: every write, flush and
    close then fails with ENOSPC, as a real full disk makes them."""

    full = False

    def __init__(self, real: Any) -> None:
        self.real = real

    def _check(self) -> None:
        if _FullDisk.full:
            raise OSError(errno.ENOSPC, "No space left on device")

    def write(self, data: bytes) -> int:
        self._check()
        return self.real.write(data)

    def flush(self) -> None:
        self._check()
        self.real.flush()

    def close(self) -> None:
        self.real.close()  # a buffered file closes its descriptor even when its flush fails
        self._check()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.real, name)


@pytest.fixture
def full_disk(monkeypatch):
    """Recordings opened from now on fill the disk when ``_FullDisk.full`` is set."""
    real_open = open

    def fake_open(path, mode="r", *args, **kw):
        f = real_open(path, mode, *args, **kw)
        return _FullDisk(f) if mode == "xb" else f

    monkeypatch.setattr(record, "open", fake_open, raising=False)
    monkeypatch.setattr(_FullDisk, "full", False)
    return _FullDisk


def test_abandoning_a_recording_on_a_full_disk_never_raises(tmp_path, paper, full_disk):
    writer = RecordingWriter(tmp_path / "t.jsonl.gz", paper, 1, [{"name": "a"}] * 2, {},
                             flush_every=5)
    for k in range(12):
        writer.append(k * 0.02, np.zeros((2, 2)), np.zeros((paper.n_targets, 2)))
    full_disk.full = True
    with pytest.raises(OSError):
        writer.close({"success": False, "completion_time_s": None})
    writer.abandon()  # no second ENOSPC
    writer.abandon()
    assert read_partial_trial(writer.partial_path).frames == 10  # up to the last flush


def test_a_full_disk_at_a_trials_end_keeps_and_shows_its_outcome(tmp_path, monkeypatch,
                                                                 full_disk):
    close = RecordingWriter.close

    def filling(self, outcome):
        full_disk.full = True  # the end line does not fit
        return close(self, outcome)

    monkeypatch.setattr(RecordingWriter, "close", filling)
    opts = options(tmp_path, [protocol("dpmp", 2, 1.0)])
    with server(opts) as base:
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        shown = p.state("feedback")
        assert shown["outcome"]["ended"] == "time limit" and shown["outcome"]["success"] is False
        assert "could not be written" in shown["outcome"]["error"]
        assert "No space left" in shown["outcome"]["error"]
        full_disk.full = False  # space is freed: the next trial is trial 2, not trial 1 again
        monkeypatch.setattr(RecordingWriter, "close", close)
        p.send({"type": "start"})
        status = p.state("running")
        assert (status["trial"], status["of"]) == (2, 2)
        p.finish()
        p.close()
    assert not list(opts.recordings.rglob("*.partial"))
    first, second = sorted(opts.recordings.rglob("*.jsonl.gz"))  # the first recovered at once
    assert "-t001-" in first.name and read_trial(second).seed == 12
    final = first
    trial = read_trial(final)
    assert trial.outcome["ended"] == "incomplete"
    assert "could not be written" in trial.outcome["abort_reason"]
    assert trial.outcome["live_outcome"]["ended"] == "time limit"
    assert trial.outcome["live_outcome"]["frames"] == 51 and 45 < trial.frames <= 51


def test_a_full_disk_mid_trial_ends_it_as_played_and_the_next_start_recovers_it(
        tmp_path, monkeypatch, full_disk):
    from server import trial as live

    append = RecordingWriter.append

    def filling(self, *args, **kw):
        if self.frames == 20:
            full_disk.full = True
        return append(self, *args, **kw)

    def no_room(*args, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(RecordingWriter, "append", filling)
    monkeypatch.setattr(live, "recover_partial", no_room)  # and no room to recover it now
    opts = options(tmp_path, [protocol("dpmp", 2, 5.0)])
    with server(opts) as base:
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        shown = p.state("feedback")
        assert shown["outcome"]["ended"] == "aborted"
        assert "could not be written" in shown["outcome"]["error"]
        assert shown["trial"] == 1 and not shown["last"]  # it counts as played: 2 is next
        p.close()
    (partial,) = list(opts.recordings.rglob("*.partial"))
    monkeypatch.undo()
    app = create_app(options(tmp_path, []))  # the next start recovers it
    app.state.coplay.close()
    (final,) = list(opts.recordings.rglob("*.jsonl.gz"))
    assert final.name == partial.name.removesuffix(".partial")
    assert read_trial(final).outcome["ended"] == "incomplete"
    assert 15 <= read_trial(final).frames <= 20


# ------------------------------------------------------------------ 10: lesser ones


def test_redirects_carrying_a_key_or_token_name_no_host(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 1.0)])
    with server(opts) as base:
        s = start_session(base, protocol="short")
        for path in (s["play_url"], f"/watch/{s['id']}?token={TOKEN}"):
            status, head, _ = _http(base, "GET", path, headers={"Host": "evil.example"})
            assert status == 307, path
            assert "evil" not in head["location"] and head["location"].startswith("/")
            assert "websocket=%2Fviser%2F" in head["location"]
            assert _http(base, "GET", head["location"])[0] == 200


def test_the_api_description_needs_the_token(tmp_path):
    opts = options(tmp_path, [])
    with server(opts) as base:
        for path in ("/openapi.json", "/docs", "/redoc"):
            assert request(base, path)[0] == 401, path
            assert request(base, path, token="wrong")[0] == 401, path
            assert request(base, path, token=TOKEN)[0] == 200, path
            sep = "&" if "?" in path else "?"
            assert request(base, f"{path}{sep}token={TOKEN}")[0] == 200, path
        _, schema = request(base, "/openapi.json", token=TOKEN)
        assert "/api/sessions" in schema["paths"]
        _, page = request(base, "/docs", token=TOKEN)
        assert f"/openapi.json?token={TOKEN}".encode() in page


def test_a_valid_token_is_enough_from_the_header_or_the_query(tmp_path):
    opts = options(tmp_path, [])
    with server(opts) as base:
        wrong = {"Authorization": "Bearer wrong"}
        assert request(base, f"/api/sessions?token={TOKEN}", headers=wrong)[0] == 200
        assert request(base, "/api/sessions?token=wrong", token=TOKEN)[0] == 200
        assert request(base, "/api/sessions?token=wrong", headers=wrong)[0] == 401
