"""The co-play server over its real sockets: sessions, input, recordings, replay, bad input."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from herding.record import read_trial
from policies import registry
from server import cli
from server.ratelimit import RATE_LIMIT
from server.relay import VISER_SUBPROTOCOL
from server.replay import compare_frames, rerun
from server.sockets import MAX_MESSAGE_BYTES
from tests.serverkit import (
    HUMAN_PROTOCOL,
    TOKEN,
    Player,
    options,
    protocol,
    request,
    response_headers,
    server,
    start_session,
)


@pytest.fixture
def short(tmp_path):
    """A server whose 'short' protocol is one 1.5 s trial with a DPMP partner."""
    opts = options(tmp_path, [protocol("dpmp", 1, 1.5)])
    with server(opts) as base:
        yield base, opts


def recordings(opts):
    return sorted(opts.recordings.rglob("*.jsonl.gz"))


def play_one_trial(base, opts):
    """Play the 'short' protocol's one trial to its end; (its recording's path, the trial)."""
    p = Player(base, start_session(base, protocol="short"))
    p.send({"type": "start"})
    p.finish()
    p.close()
    (path,) = recordings(opts)
    return path, read_trial(path)


def test_start_page_options_and_session_errors(short):
    base, _ = short
    status, page = request(base, "/")
    assert status == 200 and b"Join a partner" in page
    status, opts = request(base, "/api/options", token=TOKEN)
    assert status == 200 and opts["protocols"][0]["name"] == "short"
    assert request(base, "/api/sessions", {"participant": "a b"}, token=TOKEN)[0] == 422
    status, err = request(base, "/api/sessions", {"participant": "P1", "partner": "robot"},
                          token=TOKEN)
    assert status == 422 and "robot" in err["detail"]
    # not even the experimenter makes the server load a file of their choosing
    status, err = request(base, "/api/sessions", {"participant": "P1",
                                                  "partner": "/tmp/evil.zip"}, token=TOKEN)
    assert status == 422 and "not offered" in err["detail"]
    status, err = request(base, "/api/sessions", {"participant": "P1", "protocol": "nope"},
                          token=TOKEN)
    assert status == 404 and "short" in err["detail"]
    assert request(base, "/play/not-a-session")[0] == 404


def test_a_keyboard_trial_is_recorded_and_replays_bit_for_bit(short, tmp_path):
    base, opts = short
    s = start_session(base, protocol="short")
    p = Player(base, s)
    p.state("ready")
    p.key("right", True)  # held before the start: the herder moves from the first frame
    p.send({"type": "start"})
    p.state("running")
    time.sleep(0.4)
    p.key("up", True)
    time.sleep(0.3)
    p.key("right", False)
    p.key("up", False)
    done = p.finish()
    assert done["outcome"]["ended"] in ("time limit", "success")
    p.close()

    (path,) = recordings(opts)
    trial = read_trial(path)
    assert trial.frames == 76 and trial.outcome["ended"] == "time limit"
    assert trial.drivers[0]["name"] == "human" and trial.drivers[1]["name"] == "dpmp"
    assert trial.meta["participant"] == "P1" and trial.meta["position"]["trial"] == 0
    assert trial.inputs[0] == {"kind": "state", "keys": ["right"], "pointer": None,
                               "stick": [0.0, 0.0], "device": "keyboard", "k": 0, "herder": 0}
    keys = [(e["key"], e["down"]) for e in trial.inputs if e["kind"] == "key"]
    assert keys == [("up", True), ("right", False), ("up", False)]
    for e in trial.inputs[1:]:
        assert e["arrive_s"] <= trial.tick_s[e["k"] + 1, 1]  # applied by a tick after arrival
        assert e["t_page"] > 0
    # the herder went right at 1 m/s, then also up, then stopped
    h = trial.herder_pos[:, 0]
    assert h[1, 0] - h[0, 0] == pytest.approx(0.02)
    assert h[-1, 0] > 0.3 and h[-1, 1] > -0.25 + 0.1
    assert np.all(h[-5:] == h[-1])
    assert np.all(trial.commands[1:, 0] == np.clip(trial.commands[1:, 0], -1, 1))
    # tick timing: scheduled every 0.02 s from 0
    assert np.allclose(trial.tick_s[1:, 0], np.arange(75) * 0.02)
    assert np.all(trial.tick_s[1:, 1] >= trial.tick_s[1:, 0])

    again = rerun(trial, registry.make_described)
    assert compare_frames(trial, again)["identical"]
    assert cli.main(["replay", str(path), "--check"]) == 0
    assert cli.main(["replay", str(path), "--strict"]) == 0
    # the header says which platform made it: what can change an agent's last bits
    assert trial.meta["platform"]["numpy"] == np.__version__
    assert {"cpu", "cpu_flags", "numpy_simd", "blas", "kernel", "torch"} <= set(
        trial.meta["platform"])


def test_recordings_list_csv_download_and_no_escape(short):
    base, opts = short
    s = start_session(base, protocol="short")
    p = Player(base, s)
    p.send({"type": "start"})
    p.finish()
    p.close()
    status, rows = request(base, "/api/recordings", token=TOKEN)
    assert status == 200 and len(rows) == 1
    row = rows[0]
    assert row["status"] == "complete" and row["participant"] == "P1"
    assert row["partner"] == "dpmp" and row["seed"] == 11 and row["frames"] == 76
    status, text = request(base, f"/api/recordings?format=csv&token={TOKEN}")
    lines = text.decode().strip().splitlines()
    assert status == 200 and lines[0].startswith("path,status,participant") and len(lines) == 2
    status, body = request(base, "/api/recordings/" + row["path"], token=TOKEN)
    assert status == 200 and body == (opts.recordings / row["path"]).read_bytes()
    for bad in ("../participants.json", "..%2F..%2Fetc%2Fpasswd", "P1/../../x.jsonl.gz",
                "participants.json", "nothing.jsonl.gz"):
        assert request(base, "/api/recordings/" + bad, token=TOKEN)[0] in (400, 404), bad
    status, live = request(base, "/api/sessions", token=TOKEN)
    assert live[0]["state"] == "done" and live[0]["tick"]["ticks"] == 75


def test_bad_input_is_answered_and_never_stalls_a_session(short):
    base, opts = short
    quiet = Player(base, start_session(base, protocol="short"))
    noisy = Player(base, start_session(base, protocol="short"))
    quiet.send({"type": "start"})
    noisy.send({"type": "start"})
    noisy.state("running")
    bad = [
        {"type": "jump"},                                       # unknown kind
        {"type": "key", "key": "up", "down": "yes", "t": 1.0},  # wrong type
        {"type": "key", "key": "space", "down": True, "t": 1.0},
        '{"type": "pointer", "x": NaN, "y": 0, "t": 1}',        # NaN
        {"type": "pointer", "x": 1e9, "y": 0, "t": 1.0},        # out of range
        {"type": "pointer", "x": 0.1, "y": None, "t": 1.0},     # half a pointer
        {"type": "gamepad", "x": 0, "t": 1.0},                  # missing field
        "not json",
        "[1, 2]",
        b"\x00\x01binary",
        json.dumps({"type": "ping", "t": 1, "pad": "x" * MAX_MESSAGE_BYTES}),  # oversized
    ]
    for msg in bad:
        noisy.send(msg)
    errors = [noisy.wait(lambda m: m["type"] == "error")["message"] for _ in bad]
    for word in ("jump", "down", "key", "finite", "less than or equal", "both",
                 "required", "JSON", "binary", "refused"):
        assert any(word in e for e in errors), (word, errors)
    for _ in range(int(RATE_LIMIT) * 3):  # a flood
        noisy.send({"type": "ping", "t": 1})
    noisy.wait(lambda m: m["type"] == "error" and "too many" in m["message"])
    for p in (quiet, noisy):
        p.finish()
        p.close()
    for path in recordings(opts):  # both trials ran every frame, to their end
        trial = read_trial(path)
        assert trial.frames == 76 and trial.outcome["ended"] == "time limit"
        assert np.array_equal(trial.time_s, np.arange(76) * 0.02)
        # how late a tick runs depends on the machine's load: it must be flagged, not silent
        late = trial.tick_s[1:, 1] - trial.tick_s[1:, 0]
        assert trial.outcome["fell_behind"] == bool(late.max() > 0.02
                                                    or trial.outcome["schedule_lost_s"] > 0)


def test_a_tab_closed_mid_trial_keeps_its_frames_and_the_participant_goes_on(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 2, 30.0)],
                   grace_s=1.0)
    with server(opts) as base:
        s = start_session(base, protocol="short")
        p = Player(base, s)
        p.send({"type": "start"})
        p.state("running")
        time.sleep(0.5)
        p.close()
        deadline = time.monotonic() + 10
        while not list(opts.recordings.rglob("*.jsonl.gz")) and time.monotonic() < deadline:
            time.sleep(0.05)
        (path,) = recordings(opts)
        trial = read_trial(path)
        assert trial.outcome["ended"] == "aborted"
        assert "lost the connection to seat 0 (P1) for more than 1 s" \
            in trial.outcome["abort_reason"]
        assert 60 < trial.frames < 400  # it ran on through the grace period, then stopped
        back = Player(base, s)  # the same link again: told, in plain words, then goes on
        told = back.state("feedback")
        assert told["trial"] == 1 and "trial 1 was stopped" in told["notice"]
        assert "goes on with the next trial" in told["notice"]
        back.send({"type": "start"})  # goes on, and starts the next trial
        status = back.state("running")
        assert status["trial"] == 2 and status["of"] == 2 and status["notice"] is None
        back.close()


def test_two_people_play_together_by_code(tmp_path):
    opts = options(tmp_path, [HUMAN_PROTOCOL])
    with server(opts) as base:
        s = start_session(base, protocol="pair")
        assert s["code"]
        first = Player(base, s, seat=0)
        assert first.state("waiting")["code"] == s["code"]
        assert request(base, "/api/join", {"code": "22222-22222", "participant": "P2"})[0] == 404
        status, joined = request(base, "/api/join", {"code": s["code"].lower(),
                                                     "participant": "P2"})
        assert status == 200 and joined["id"] == s["id"]
        second = Player(base, joined, seat=1)
        first.state("ready")
        first.send({"type": "start"})
        first.wait(lambda m: m.get("type") == "status" and m.get("ready") == [0])
        first.key("right", True)
        second.key("left", True)
        second.send({"type": "start"})
        first.finish()
        for p in (first, second):
            p.close()
        (path,) = recordings(opts)
        trial = read_trial(path)
        assert [d["name"] for d in trial.drivers] == ["human", "human"]
        assert trial.meta["participants"] == ["P1", "P2"]
        moved = trial.herder_pos[-1] - trial.herder_pos[0]
        assert moved[0, 0] == pytest.approx(0.885)   # right at 1 m/s, to the wall
        assert moved[1, 0] == pytest.approx(-0.885)  # the other one left
        assert compare_frames(trial, rerun(trial, registry.make_described))["identical"]


def test_the_viser_proxy_streams_only_for_known_sessions(short):
    base, _ = short
    s = start_session(base, protocol="short")
    url = base.replace("http://", "ws://")
    with connect(f"{url}/viser/{s['id']}/0?key={s['key']}",
                 subprotocols=[VISER_SUBPROTOCOL]) as ws:
        assert ws.subprotocol == VISER_SUBPROTOCOL
        first = ws.recv(timeout=10)
        assert isinstance(first, bytes) and len(first) > 0
    with pytest.raises(InvalidStatus):
        connect(f"{url}/viser/nope/0", subprotocols=[VISER_SUBPROTOCOL])


def test_a_watch_page_gets_the_status_and_its_input_is_ignored(short):
    base, _ = short
    s = start_session(base, protocol="short")
    url = base.replace("http://", "ws://")
    with connect(f"{url}/ws/watch/{s['id']}?token={TOKEN}") as watch:
        first = json.loads(watch.recv(timeout=10))
        assert first["type"] == "status" and first["seat"] is None
        p = Player(base, s)
        p.state("ready")
        watch.send(json.dumps({"type": "start"}))  # a watcher cannot start the trial...
        watch.send(json.dumps({"type": "key", "key": "up", "down": True, "t": 1.0}))
        watch.send(json.dumps({"type": "ping", "t": 7}))  # answered once the above were read
        while json.loads(watch.recv(timeout=10)).get("type") != "pong":
            pass
        _, (live,) = request(base, "/api/sessions", token=TOKEN)
        assert live["state"] == "ready" and live["connected"] == [0]
        assert [m["state"] for m in p.messages if m.get("type") == "status"][-1] == "ready"
        p.send({"type": "start"})  # ...the participant can
        seen = set()
        while "feedback" not in seen:
            seen.add(json.loads(watch.recv(timeout=10)).get("state"))
        assert "running" in seen
        p.close()
    assert request(base, "/watch/nope", token=TOKEN)[0] == 404


def test_replay_plays_a_recording_in_the_page(short):
    from server.replay import ReplaySession

    base, opts = short
    path, trial = play_one_trial(base, opts)
    # a second server that shows the recording, as `herding replay FILE` does
    from server.app import create_app
    from server.run import serving

    app = create_app(options(opts.recordings.parent / "r2", []))
    session = ReplaySession(trial, path.name)
    app.state.coplay.sessions[session.id] = session
    app.state.coplay.front = session.id
    with serving(app) as base2:
        status, _ = request(base2, "/")
        assert status == 200  # the start page hands over to the replay
        viewer = Player(base2, {"id": session.id, "key": session.seats[0].key})
        first = viewer.state("ready")
        assert first["replay"] == path.name and first["frames"] == 76
        viewer.send({"type": "start"})
        end = viewer.state("feedback")
        assert end["frame"] == 75 and end["inside"] == int(
            (np.hypot(*trial.target_pos[-1].T) <= 0.096 + 0.0125).sum())
        viewer.close()
    session.close()


def test_serve_refuses_bad_protocols_and_partners(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[block]]\nname = "a"\npartner = "robot"\ntrials = 1\n')
    assert cli.main(["serve", "--protocol", str(bad), "--recordings", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "robot" in err
    assert cli.main(["serve", "--partner", "robot", "--recordings", str(tmp_path)]) == 2
    assert "robot" in capsys.readouterr().err
    assert cli.main(["replay", str(tmp_path / "none.jsonl.gz")]) == 2


class _Exploding:
    """A partner that fails at frame 10."""

    name = "exploding"

    def reset(self, state, config, herder, mask=None):
        pass

    def act(self, state, config, herder):
        if state.frame[0] >= 10:
            raise RuntimeError("the partner broke")
        return np.zeros((state.batch, 2))


def test_a_failing_partner_ends_the_trial_as_aborted_and_keeps_its_frames(tmp_path):
    opts = options(tmp_path, [protocol("still", 2, 5.0)])
    opts.make_partner = lambda name: _Exploding() if name == "still" else registry.make(name)
    with server(opts) as base:
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        status = p.state("feedback")
        assert "the partner broke" in status["outcome"]["error"]
        (path,) = recordings(opts)
        trial = read_trial(path)
        assert trial.outcome["ended"] == "aborted" and trial.frames == 11
        assert "RuntimeError" in trial.outcome["abort_reason"]
        p.close()


def test_experimenter_endpoints_need_the_token_and_no_cors(short):
    base, _ = short
    s = start_session(base, protocol="short")
    staff = {"/experimenter": 200, "/api/sessions": 200, f"/api/sessions/{s['id']}": 200,
             "/api/options": 200, "/api/studies": 200,
             "/api/recordings": 200, "/api/recordings?format=csv": 200, "/api/protocols": 200,
             f"/watch/{s['id']}": 200,  # after its redirect to itself with viser's address
             "/api/recordings/P1/x.jsonl.gz": 404}  # the token opens it; there is no such file
    for path, with_token in staff.items():
        assert request(base, path)[0] == 401, path
        assert request(base, path, token="wrong")[0] == 401, path
        assert request(base, path, token=TOKEN)[0] == with_token, path
    _, protocols = request(base, "/api/protocols", token=TOKEN)
    assert protocols[0]["blocks"][0]["seeds"] == [11]
    url = base.replace("http://", "ws://")
    for path in (f"/ws/watch/{s['id']}", f"/viser/{s['id']}/view"):
        with pytest.raises(Exception) as err:  # refused before or at the handshake
            with connect(url + path, subprotocols=[VISER_SUBPROTOCOL]) as ws:
                ws.recv(timeout=5)
        assert "4401" in str(err.value) or "403" in str(err.value), err.value
    # participants' routes stay open, and no page of another origin may read anything
    assert request(base, "/")[0] == 200
    for path in ("/api/options", "/api/sessions", "/"):
        headers = response_headers(base, path, {"Origin": "http://evil.example"})
        assert not any(h.lower().startswith("access-control") for h in headers), headers


def test_a_dropped_network_ends_the_trial_within_seconds(tmp_path):
    """A page that vanishes without closing its socket (no FIN, no pong) is noticed by the
    websocket keep-alive; after the grace period its trial is kept, marked aborted."""
    import socket

    from server.run import PING_INTERVAL_S, PING_TIMEOUT_S

    opts = options(tmp_path, [protocol("dpmp", 2, 30.0)],
                   grace_s=1.0)
    with server(opts) as base:
        s = start_session(base, protocol="short")
        host, port = base.removeprefix("http://").split(":")
        raw = socket.create_connection((host, int(port)))
        raw.sendall((f"GET /ws/play/{s['id']}?seat=0&key={s['key']} HTTP/1.1\r\n"
                     f"Host: {host}\r\n"
                     "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                     "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                     "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        assert b"101" in raw.recv(4096).split(b"\r\n")[0]
        # a masked text frame: {"type":"start"}; then silence, as if the network went away
        payload = b'{"type":"start"}'
        mask = b"\x01\x02\x03\x04"
        raw.sendall(bytes([0x81, 0x80 | len(payload)]) + mask
                    + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
        t0 = time.monotonic()
        deadline = t0 + PING_INTERVAL_S + PING_TIMEOUT_S + 11
        while not recordings(opts) and time.monotonic() < deadline:
            time.sleep(0.1)
        took = time.monotonic() - t0
        (path,) = recordings(opts)
        trial = read_trial(path)
        assert trial.outcome["ended"] == "aborted" and "lost the connection" in trial.outcome[
            "abort_reason"]
        assert took < PING_INTERVAL_S + PING_TIMEOUT_S + 1.0 + 3
        raw.close()
        back = Player(base, s)
        assert back.state("feedback")["trial"] == 1
        back.close()


def test_participants_beyond_the_trial_limit_wait_their_turn(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 1.0)],
                   max_trials=1)
    with server(opts) as base:
        first = Player(base, start_session(base, protocol="short"))
        second = Player(base, start_session(base, protocol="short"))
        first.send({"type": "start"})
        first.state("running")
        second.send({"type": "start"})
        queued = second.state("queued")
        assert "1 trials at once" in queued["notice"]
        first.finish()
        assert second.finish()["outcome"]["ended"] == "time limit"
        for p in (first, second):
            p.close()
        assert len(recordings(opts)) == 2


def test_a_rerun_refuses_a_different_model_than_the_recorded_one(short):
    from dataclasses import replace

    base, opts = short
    _, trial = play_one_trial(base, opts)
    forged = replace(trial, drivers=[trial.drivers[0],
                                     {"name": "ts", "path": "ts", "sha256": "0" * 64}])
    with pytest.raises(ValueError, match="would not be the same agent"):
        rerun(forged, registry.make_described)


def test_the_trial_being_recorded_is_listed_as_recording(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 3.0)])
    with server(opts) as base:
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        p.state("running")
        _, rows = request(base, "/api/recordings", token=TOKEN)
        assert [r["status"] for r in rows] == ["recording"]
        p.finish()
        _, rows = request(base, "/api/recordings", token=TOKEN)
        assert [r["status"] for r in rows] == ["complete"]
        p.close()


def test_session_and_join_requests_are_paced_per_client(short):
    from server.ratelimit import POSTS_PER_MINUTE

    base, _ = short
    statuses = [request(base, "/api/join", {"code": "ABCDE-FGHJK", "participant": "P9"})[0]
                for _ in range(POSTS_PER_MINUTE + 1)]
    assert statuses[:POSTS_PER_MINUTE] == [404] * POSTS_PER_MINUTE
    status, err = request(base, "/api/sessions", {"participant": "P9", "protocol": "short"},
                          token=TOKEN)
    assert statuses[-1] == 429 and status == 429 and "a minute" in err["detail"]


def test_leaving_during_the_countdown_records_nothing_and_keeps_the_trial(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 2, 1.0)],
                   countdown_s=1.0)
    with server(opts) as base:
        s = start_session(base, protocol="short")
        p = Player(base, s)
        p.send({"type": "start"})
        p.state("countdown")
        p.close()
        # back to waiting: the trial thread can no longer start this trial (it checks the
        # state under the session's lock before it records anything)
        deadline = time.monotonic() + 10
        while request(base, "/api/sessions", token=TOKEN)[1][0]["state"] != "waiting":
            assert time.monotonic() < deadline, "the session did not go back to waiting"
            time.sleep(0.02)
        assert not list(opts.recordings.rglob("*.jsonl.gz*"))
        back = Player(base, s)
        status = back.state("ready")
        assert status["trial"] == 1  # the same trial, still to be played
        back.send({"type": "start"})
        assert back.state("feedback")["outcome"]["ended"] == "time limit"
        back.close()
        (path,) = recordings(opts)
        assert read_trial(path).seed == 11


def test_a_seat_opens_only_with_its_own_key(tmp_path):
    """The session id alone opens nothing: the person who joins by code gets seat 1's key and
    cannot take seat 0."""
    opts = options(tmp_path, [HUMAN_PROTOCOL])
    with server(opts) as base:
        s = start_session(base, protocol="pair")
        _, joined = request(base, "/api/join", {"code": s["code"], "participant": "P2"})
        url = base.replace("http://", "ws://")
        assert request(base, f"/play/{s['id']}?seat=0")[0] == 403
        assert request(base, f"/play/{s['id']}?seat=0&key={joined['key']}")[0] == 403
        assert request(base, s["play_url"])[0] == 200
        for path in (f"/ws/play/{s['id']}?seat=0", f"/ws/play/{s['id']}?seat=0&key=x",
                     f"/ws/play/{s['id']}?seat=0&key={joined['key']}",
                     f"/viser/{s['id']}/0?key={joined['key']}"):
            with pytest.raises(Exception) as err:
                with connect(url + path, subprotocols=[VISER_SUBPROTOCOL]) as ws:
                    ws.recv(timeout=5)
            assert "4403" in str(err.value) or "403" in str(err.value), (path, err.value)
        p = Player(base, joined, seat=1)  # its own seat opens
        assert p.state("waiting")["seat"] == 1
        p.close()
