"""A server with several workers: ``herding serve --workers N`` (``server.front``,
``server.workers``): one port, each session on one worker, the experimenter's view of all,
one recordings folder, a dead worker started again with its trials recovered."""

from __future__ import annotations

import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from herding.record import read_trial
from server.front import BadRequest, parse_head, route
from server.serve_config import CONFIG_ENV, ServeConfig
from tests.helpers import DATA
from tests.serverkit import (
    HUMAN_PROTOCOL,
    TOKEN,
    Player,
    protocol,
    request,
    serve_in_subprocess,
    start_session,
)


def test_request_heads_are_parsed_and_routed_by_the_session_id():
    def head(line: str, *headers: str) -> bytes:
        return ("\r\n".join([line, *headers]) + "\r\n\r\n").encode()

    cases = {
        "GET /play/w2.AbC-_9?seat=0&key=k HTTP/1.1": ("worker", "w2"),
        "GET /ws/play/h10.x HTTP/1.1": ("worker", "h10"),
        "GET /viser/w1.abc/0?key=k HTTP/1.1": ("worker", "w1"),
        "GET /api/sessions/w3.abc HTTP/1.1": ("worker", "w3"),
        "POST /api/sessions HTTP/1.1": ("place", None),
        "GET /api/sessions HTTP/1.1": ("gather", None),
        "POST /api/join HTTP/1.1": ("join", None),
        "POST /api/study/s1/next HTTP/1.1": ("visit", None),
        "GET /study/s1?participant=P HTTP/1.1": ("study", None),
        "GET /study/s1/files/a.png HTTP/1.1": ("any", None),
        "GET /play/nodot HTTP/1.1": ("any", None),  # a server alone's id: no worker named
        "GET / HTTP/1.0": ("any", None),
    }
    for line, where in cases.items():
        assert route(parse_head(head(line, "Host: x"))) == where, line
    r = parse_head(head("GET /ws/play/w1.a HTTP/1.1", "Host: x",
                        "Connection: keep-alive, Upgrade", "Upgrade: WebSocket"))
    assert r.upgrade and r.header("UPGRADE") == "WebSocket"
    for bad in ("GET /x", "GET x HTTP/1.1", "G(T / HTTP/1.1", "GET / HTTP/2"):
        with pytest.raises(BadRequest):
            parse_head(head(bad))
    with pytest.raises(BadRequest, match="malformed header"):
        parse_head(head("GET / HTTP/1.1", "no colon here"))
    with pytest.raises(BadRequest) as err:  # a body whose length is not given is refused
        parse_head(head("POST /api/join HTTP/1.1", "Transfer-Encoding: chunked"))
    assert err.value.status == 411


def _workers_of(front: int) -> dict[str, int]:
    """The worker processes the front ``front`` started: pid by worker name (from the config
    in each one's environment, ``server.serve_config.CONFIG_ENV``)."""
    prefix = CONFIG_ENV.encode() + b"="
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            env = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        config = [v[len(prefix):] for v in env if v.startswith(prefix)]
        if int(stat[1]) == front and config:
            out[ServeConfig.from_json(config[0].decode()).worker_name] = int(entry.name)
    return out


def _protocols(tmp_path: Path) -> Path:
    """Two protocol files: "short" (one 1 s trial with dpmp) and "pair" (two people)."""
    (tmp_path / "short.toml").write_text(protocol("dpmp", 1, 1.0))
    (tmp_path / "pair.toml").write_text(HUMAN_PROTOCOL)
    return tmp_path / "short.toml"


@pytest.fixture(scope="module")
def front(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path, Any]]:
    tmp = tmp_path_factory.mktemp("front")
    proc, base, _ = serve_in_subprocess(
        _protocols(tmp), tmp / "recordings", "--workers", "2", "--protocol",
        str(tmp / "pair.toml"), "--unstarted-per-client", "3")
    try:
        yield base, tmp / "recordings", proc
    finally:
        proc.terminate()
        proc.wait(60)


def test_new_sessions_go_to_both_workers_and_the_experimenter_sees_all(front):
    base, _, _ = front
    made = [start_session(base, partner="dpmp", trials=1)["id"] for _ in range(2)]
    assert {sid.split(".")[0] for sid in made} == {"w1", "w2"}
    status, listed = request(base, "/api/sessions", token=TOKEN)
    assert status == 200 and set(made) <= {s["id"] for s in listed}
    for sid in made:
        assert request(base, f"/api/sessions/{sid}", token=TOKEN)[1]["id"] == sid
    assert request(base, "/api/sessions")[0] == 401  # the gathered list needs the token too


def test_a_participant_plays_through_the_front_and_the_recording_names_its_worker(front):
    base, recordings, _ = front
    session = start_session(base, protocol="short")
    worker = session["id"].split(".")[0]
    player = Player(base, session)
    try:
        player.state("ready")
        player.send({"type": "start"})
        player.finish(60)
    finally:
        player.close()
    made = list(recordings.rglob(f"*-{worker}.{session['id'].split('.')[1][:8]}-*.jsonl.gz"))
    assert len(made) == 1 and read_trial(made[0]).frames > 1


def test_a_join_code_finds_its_session_on_whichever_worker_holds_it(front):
    base, _, _ = front
    sessions = [start_session(base, protocol="pair", participant=f"A{i}") for i in range(2)]
    assert {s["id"].split(".")[0] for s in sessions} == {"w1", "w2"}
    for s in sessions:
        status, joined = request(base, "/api/join", {"code": s["code"], "participant": "B"})
        assert status == 200 and joined["id"] == s["id"], joined
    assert request(base, "/api/join", {"code": "22222-22222", "participant": "B"})[0] == 404


def test_a_client_cannot_pose_as_other_addresses_through_the_front(front):
    """Each worker holds at most 3 unstarted sessions per address (--unstarted-per-client): a
    client that sends a new X-Forwarded-For each time is still one address (127.0.0.2 here)."""
    base, _, _ = front
    port = int(base.rsplit(":", 1)[1])
    statuses = []
    for i in range(8):
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60,
                                          source_address=("127.0.0.2", 0))
        conn.request("POST", "/api/sessions",
                     json.dumps({"participant": f"S{i}", "partner": "dpmp"}),
                     {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json",
                      "X-Forwarded-For": f"10.0.0.{i}"})
        statuses.append(conn.getresponse().status)
        conn.close()
    assert statuses[:6] == [201] * 6 and 429 in statuses[6:], statuses


def test_a_second_server_on_the_folder_refuses_to_start(front, tmp_path):
    _, recordings, _ = front
    (tmp_path / "p.toml").write_text(protocol("dpmp", 1, 1.0))
    done = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--workers", "2",
         "--partner", "dpmp", "--recordings", str(recordings), "--token", TOKEN],
        capture_output=True, text=True, timeout=180)
    assert done.returncode == 2 and "another server" in done.stderr, done.stderr[-2000:]


def test_a_worker_that_dies_is_started_again_and_only_its_trial_is_cut_off(tmp_path):
    (tmp_path / "long.toml").write_text(
        protocol("dpmp", 1, 60.0, name="long"))
    proc, base, lines = serve_in_subprocess(tmp_path / "long.toml", tmp_path / "recordings",
                                            "--workers", "2")
    players = []
    try:
        sessions = [start_session(base, protocol="long", participant=f"P{i}") for i in range(2)]
        for s in sessions:
            players.append(Player(base, s))
            players[-1].state("ready")
            players[-1].send({"type": "start"})
            players[-1].state("running")
        time.sleep(1.0)  # some frames flushed
        pids = _workers_of(proc.pid)
        assert set(pids) == {"w1", "w2"}
        victim, survivor = sessions[0], sessions[1]
        os.kill(pids[victim["id"].split(".")[0]], signal.SIGKILL)
        # The other worker's trial goes on: its page still gets the running trial's status.
        players[1].wait(lambda m: m.get("type") == "status" and m.get("state") == "running")
        # The dead one is started again; it recovers the cut-off recording before it answers.
        deadline = time.monotonic() + 120
        short = victim["id"].split(".")[1][:8]
        recovered: list[Path] = []
        while time.monotonic() < deadline and not recovered:
            recovered = list((tmp_path / "recordings").rglob(f"*.{short}-*.jsonl.gz"))
            time.sleep(0.5)
        assert recovered, "".join(lines[-30:])
        assert read_trial(recovered[0]).outcome["ended"] == "incomplete"
        assert request(base, f"/api/sessions/{survivor['id']}", token=TOKEN)[0] == 200
        assert request(base, f"/api/sessions/{victim['id']}", token=TOKEN, timeout=120)[0] == 404
        again = _workers_of(proc.pid)
        name = victim["id"].split(".")[0]
        assert set(again) == {"w1", "w2"} and again[name] != pids[name]
        # a websocket for the worker started again goes over its new handoff channel
        fresh = start_session(base, protocol="long", participant="P9")
        assert fresh["id"].split(".")[0] == name  # the least loaded: the one started again
        players.append(Player(base, fresh))
        players[-1].state("ready")
    finally:
        for p in players:
            p.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
    for pid in again.values():  # the workers stopped with the front
        stat = Path(f"/proc/{pid}/stat")
        assert not stat.exists() or stat.read_text().rsplit(")", 1)[1].split()[0] == "Z"


def test_workers_share_a_folder_a_lone_server_and_a_namesake_do_not(tmp_path):
    from server.store import FolderLock

    w1 = FolderLock(tmp_path, "w1", owner=4242)
    w2 = FolderLock(tmp_path, "w2", owner=4242)
    try:
        with pytest.raises(OSError, match=r"another server \(pid 4242\)"):
            FolderLock(tmp_path)  # a lone server is told which server holds the folder
        with pytest.raises(OSError, match="another server"):
            FolderLock(tmp_path, "w1")
    finally:
        w1.release()
        w2.release()
    FolderLock(tmp_path).release()  # free again


def test_a_worker_recovers_only_its_own_cut_off_recordings(tmp_path):
    import gzip

    from server.store import recover_partials

    header = json.dumps({"type": "header", "config": {}, "seed": 1}) + "\n"
    for name in ("20261215-120000-w1.abcdefgh-t001-b-dpmp", "20261215-120000-w10.abcdefgh-t001-b"
                 "-dpmp", "20261215-120000-abcdefgh-t001-b-dpmp"):
        with gzip.open(tmp_path / f"{name}.jsonl.gz.partial", "wt") as f:
            f.write(header)
    # (these headers are too thin to recover: what matters is which files are tried)
    touched = {p.name for p, _ in recover_partials(tmp_path, "w1")}
    assert touched == {"20261215-120000-w1.abcdefgh-t001-b-dpmp.jsonl.gz.partial"}
    assert len(recover_partials(tmp_path)) == 3  # a lone server tries every one


def test_the_proxy_configuration_routes_each_host_and_refuses_what_nginx_would_misread(tmp_path):
    from server.proxyconf import nginx_server, nginx_standalone, parse_upstream

    hub = parse_upstream("http://10.0.0.1:8000", named=False)
    hosts = [parse_upstream("h1=http://10.0.0.2:8001"), parse_upstream("h2=http://[::1]:8002")]
    text = nginx_server(hub, hosts, "443", "study.example.org", Path("/c.pem"), Path("/k.pem"))
    assert "server 10.0.0.1:8000;" in text and "server [::1]:8002;" in text
    assert r"location ~ ^/(play|watch|ws/play|ws/watch|viser|api/sessions)/h2\. {" in text
    assert "proxy_set_header X-Forwarded-For $remote_addr;" in text
    assert "listen 443 ssl;" in text and "client_max_body_size 64k;" in text
    whole = nginx_standalone(text, tmp_path)
    assert f"pid {tmp_path.resolve()}/nginx.pid;" in whole and "daemon off;" in whole
    for bad in ("H1=http://a:1", "h1=https://a:1", "h1=http://a", "h1=http://a:1/x", "h1"):
        with pytest.raises(ValueError):
            parse_upstream(bad)
    with pytest.raises(ValueError, match="cannot go into"):
        nginx_server(hub, hosts, "443; evil", "x", Path("/c"), Path("/k"))
    with pytest.raises(ValueError, match="share a name"):
        nginx_server(hub, hosts + hosts[:1], "443", "x", Path("/c"), Path("/k"))


def test_bad_worker_options_are_clear_errors(tmp_path, capsys):
    from server import cli

    rec = ["--recordings", str(tmp_path)]
    assert cli.main(["serve", "--workers", "0", *rec]) == 2
    assert "--remote" in capsys.readouterr().err
    assert cli.main(["serve", "--remote", "h1=ftp://x:1", *rec]) == 2
    assert "NAME=http://HOST:PORT" in capsys.readouterr().err
    assert cli.main(["serve", "--workers", "-1", *rec]) == 2
    assert cli.main(["serve", "--worker-name", "Bad.Name", "--partner", "dpmp", *rec]) == 2
    assert "worker name" in capsys.readouterr().err


def test_workers_end_when_their_front_is_killed_even_with_nobody_reading_them(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--workers", "2",
         "--partner", "dpmp", "--recordings", str(tmp_path / "rec"), "--token", TOKEN],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        if line.startswith("Open "):
            break
    pids = _workers_of(proc.pid)
    assert set(pids) == {"w1", "w2"}
    proc.stdout.close()  # their output pipe is broken once the front has gone
    proc.kill()
    proc.wait(10)
    deadline = time.monotonic() + 20
    while any(Path(f"/proc/{pid}").exists() for pid in pids.values()):
        assert time.monotonic() < deadline, "a worker outlived its front"
        time.sleep(0.1)


def test_a_client_waiting_for_100_continue_is_told_to_send_its_body(front):
    base, _, _ = front
    body = json.dumps({"code": "22222-22222", "participant": "B"}).encode()
    with socket.create_connection(("127.0.0.1", int(base.rsplit(":", 1)[1])), timeout=30) as s:
        s.sendall(b"POST /api/join HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                  b"Expect: 100-continue\r\nContent-Length: %d\r\n\r\n" % len(body))
        assert s.recv(100).startswith(b"HTTP/1.1 100 Continue\r\n\r\n")
        s.sendall(body)
        answer = b""
        while chunk := s.recv(65536):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 404 ")  # no game has that code


def test_a_front_recovers_a_lone_servers_cut_off_recording_before_its_workers_start(tmp_path):
    rec = tmp_path / "rec" / "P1"
    rec.mkdir(parents=True)
    partial = rec / "20261215-000000-abcdefgh-t001-agent-ts.jsonl.gz.partial"
    shutil.copy(DATA / "legacy-human-ts.jsonl.gz", partial)
    (tmp_path / "p.toml").write_text(protocol("dpmp", 1, 1.0))
    proc, _, lines = serve_in_subprocess(tmp_path / "p.toml", tmp_path / "rec", "--workers", "2")
    try:
        recovered = partial.with_name(partial.name.removesuffix(".partial"))
        assert recovered.exists() and not partial.exists(), "".join(lines)
        assert read_trial(recovered).frames > 1
    finally:
        proc.terminate()
        proc.wait(60)
