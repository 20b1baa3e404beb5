"""Issue 11's findings 1–12, each as a participant or the experimenter met it, over HTTP and
the play websocket (the browser's side is in ``tests/test_study_browser.py``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest
from websockets.exceptions import ConnectionClosed

from herding.config import preset
from herding.record import read_trial
from policies import registry
from server.app import create_app
from server.protocol import ProtocolError, check_pairings, load_protocol, quick_protocol
from server.run import serving
from server.scene import BOTTOM_BAND, CAMERA_FOV, MARGIN, TOP_BAND, camera_centre_y, camera_height
from server.store import list_recordings, recordings_csv
from tests.serverkit import (
    HUMAN_PROTOCOL,
    PROTOCOL,
    TOKEN,
    Player,
    check_partner,
    options,
    request,
    server,
    start_session,
)
from tests.test_visits import Browser

HTML = {"Accept": "text/html,application/xhtml+xml"}


def recordings(opts):
    return sorted(opts.recordings.rglob("*.jsonl.gz"))


def wait_for(pred, timeout: float = 20) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "the server did not get there"
        time.sleep(0.02)


def test_1_the_last_trials_outcome_is_shown(tmp_path):
    with server(options(tmp_path, [PROTOCOL.format(partner="dpmp", trials=1, length=0.5)])) \
            as base:
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        shown = p.wait(lambda m: m.get("state") in ("feedback", "done"))
        assert shown["state"] == "feedback" and shown["last"]
        assert shown["outcome"]["ended"] == "time limit"
        p.send({"type": "start"})
        assert p.state("done")["outcome"]["ended"] == "time limit"
        p.close()


def test_2_the_display_numbers_the_trial_whose_outcome_it_shows(tmp_path):
    with server(options(tmp_path, [PROTOCOL.format(partner="dpmp", trials=2, length=0.5)])) \
            as base:
        p = Player(base, start_session(base, protocol="short"))
        p.send({"type": "start"})
        shown = p.state("feedback")
        assert (shown["trial"], shown["of"], shown["last"]) == (1, 2, False)
        p.send({"type": "start"})
        assert p.state("running")["trial"] == 2
        p.close()


def test_3_a_second_tab_takes_the_seat_over_and_the_trial_goes_on(tmp_path):
    with server(options(tmp_path, [PROTOCOL.format(partner="dpmp", trials=1, length=3.0)],
                        grace_s=0.5)) as base:
        s = start_session(base, protocol="short")
        first = Player(base, s)
        first.send({"type": "start"})
        first.state("running")
        second = Player(base, s)
        told = first.wait(lambda m: m.get("type") == "ended")
        assert told["code"] == 4409 and "another tab" in told["message"]
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                first.ws.recv(timeout=10)
        assert closed.value.rcvd.code == 4409
        assert second.state("running")["state"] == "running"  # the new tab gets the status
        second.key("right", True)  # and steers
        time.sleep(1.0)  # past the grace period: the old tab's leaving stopped nothing
        second.key("right", False)
        assert second.finish()["outcome"]["ended"] == "time limit"
        second.close()
    (path,) = recordings(options(tmp_path, []))
    trial = read_trial(path)
    assert trial.outcome["ended"] == "time limit"
    assert [e["key"] for e in trial.inputs if e["kind"] == "key"] == ["right", "right"]


def _short_ts_protocol(tmp_path, preset_name: str):
    path = tmp_path / f"ts-{preset_name}.toml"
    path.write_text(f'name = "ts7"\n[[block]]\nname = "seven"\npartner = "ts"\n'
                    f'preset = "{preset_name}"\ntrials = 1\n', encoding="utf-8")
    return path


def test_4_a_partner_that_cannot_play_a_task_stops_the_server_at_start(tmp_path):
    path = _short_ts_protocol(tmp_path, "pnas-exp1")
    with pytest.raises(ProtocolError) as err:
        check_pairings(load_protocol(path, check_partner), registry.make)
    assert str(path) in str(err.value) and "block 'seven'" in str(err.value)
    assert "7 targets" in str(err.value)
    check_pairings(load_protocol(_short_ts_protocol(tmp_path, "paper"), check_partner),
                   registry.make)  # the same agent on its own task passes
    out = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--port", "0",
                          "--protocol", str(path), "--recordings", str(tmp_path / "rec")],
                         capture_output=True, text=True, timeout=120)  # it exits at once
    assert out.returncode != 0 and "block 'seven'" in out.stderr and "Open" not in out.stdout
    with pytest.raises(ProtocolError, match="7 targets"):
        check_pairings(quick_protocol("ts", 1, "pnas-exp1", 0, check_partner), registry.make)


def test_4_quick_play_refuses_the_pairing_before_a_trial(tmp_path):
    with server(options(tmp_path, [], partners=["ts", "dpmp"])) as base:
        status, err = request(base, "/api/sessions", {"participant": "P1", "partner": "ts",
                                                      "preset": "pnas-exp1"}, token=TOKEN)
        assert status == 422 and "7 targets" in err["detail"]


@pytest.mark.parametrize("size", [(1024, 768), (1280, 720), (1280, 800), (1920, 1080),
                                  (900, 520)])
@pytest.mark.parametrize("task", ["paper", "lab-2020", "pnas-exp1"])
def test_6_and_7_the_field_shows_whole_between_the_display_and_the_panel(size, task):
    """The camera's view of the field, in fractions of the view: the walls inside it, above
    the panel's band and below the display's."""
    config = preset(task)
    aspect = size[0] / size[1]
    height = camera_height(config, aspect)
    half_h = height * math.tan(CAMERA_FOV / 2)  # half the visible height, m
    centre = camera_centre_y(height)
    top = 0.5 - (config.field_height / 2 - centre) / (2 * half_h)  # from the view's top
    bottom = 0.5 + (config.field_height / 2 + centre) / (2 * half_h)
    width = config.field_width / (2 * half_h * aspect)  # of the view's width
    assert top >= TOP_BAND - 1e-9 and bottom <= 1 - BOTTOM_BAND + 1e-9
    assert width <= 1 / MARGIN + 1e-9


def test_7_the_watch_page_marks_the_people_and_fits_its_view(tmp_path):
    opts = options(tmp_path, [PROTOCOL.format(partner="dpmp", trials=1, length=1.0),
                              HUMAN_PROTOCOL])
    app = create_app(opts)
    with serving(app) as base:
        agent = start_session(base, protocol="short")
        pair = start_session(base, protocol="pair")
        sessions = app.state.coplay.sessions
        assert sessions[agent["id"]].marked_herders(None) == (0,)
        assert sessions[pair["id"]].marked_herders(None) == (0, 1)
        assert sessions[agent["id"]].marked_herders(0) == (0,)
        from websockets.sync.client import connect

        url = base.replace("http://", "ws://") + f"/ws/watch/{agent['id']}?token={TOKEN}"
        with connect(url) as watch:
            watch.send(json.dumps({"type": "hello", "aspect": 1.6}))
            watch.send(json.dumps({"type": "ping", "t": 1}))
            while json.loads(watch.recv(timeout=10)).get("type") != "pong":
                pass
        assert sessions[agent["id"]].viewer_aspect == pytest.approx(1.6)


def test_8_a_reload_mid_trial_rejoins_the_running_trial(tmp_path):
    opts = options(tmp_path, [PROTOCOL.format(partner="dpmp", trials=1, length=2.5)])
    with server(opts) as base:
        s = start_session(base, protocol="short")
        p = Player(base, s)
        p.send({"type": "start"})
        p.state("running")
        p.close()  # a reload: the page goes, and comes back a moment later
        time.sleep(0.3)
        back = Player(base, s)
        status = back.state("running")
        assert status["trial"] == 1 and status["frame"] > 0
        assert back.finish()["outcome"]["ended"] == "time limit"
        back.close()
    (path,) = recordings(opts)
    assert read_trial(path).outcome["ended"] == "time limit"  # not aborted, one recording


def test_8_a_partner_who_leaves_mid_trial_is_said_to_have_left(tmp_path):
    opts = options(tmp_path, [HUMAN_PROTOCOL.replace("1.0", "20.0")], grace_s=30.0)
    with server(opts) as base:
        s = start_session(base, protocol="pair")
        first = Player(base, s, seat=0)
        _, joined = request(base, "/api/join", {"code": s["code"], "participant": "P2"})
        second = Player(base, joined, seat=1)
        first.send({"type": "start"})
        second.send({"type": "start"})
        first.state("running")
        second.close()
        away = first.wait(lambda m: m.get("type") == "status" and m.get("away") == [1])
        assert away["state"] == "running"
        second = Player(base, joined, seat=1)  # back in time
        first.wait(lambda m: m.get("type") == "status" and m.get("away") == [])
        first.close()
        second.close()


def test_9_a_refused_page_is_a_page_in_plain_words(tmp_path):
    with server(options(tmp_path, [PROTOCOL.format(partner="dpmp", trials=1, length=1.0)])) \
            as base:
        s = start_session(base, protocol="short")
        for path, status, words in [
                ("/play/no-such-session?seat=0&key=x", 404, "This link is not valid"),
                (f"/play/{s['id']}?seat=0&key=wrong", 403, "This link is not complete"),
                ("/experimenter", 401, "This page is for the experimenter"),
                ("/study/nope?participant=P1", 404, "This link is not valid"),
                ("/study/short", 400, "lacks your participant id")]:
            got, body = request(base, path, headers=HTML)
            text = body.decode()
            assert got == status and words in text, (path, text)
            shown = text.split("<main")[1]
            for raw in ("detail", "{", "Traceback", s["id"], "/play", "/study"):
                assert raw not in shown, (path, raw)
        status, body = request(base, "/api/sessions/nope", token=TOKEN)
        assert status == 404 and "detail" in body  # the REST API still answers JSON


def _study(tmp_path, **extra: str) -> str:
    (tmp_path / "consent.md").write_text("# Consent\n\nDo you agree?\n", encoding="utf-8")
    (tmp_path / "page1.md").write_text("# How to play\n\n![the field](pic.svg)\n",
                                       encoding="utf-8")
    (tmp_path / "pic.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg"/>',
                                      encoding="utf-8")
    (tmp_path / "debrief.html").write_text("<h1>Debrief</h1><p>Thanks.</p>", encoding="utf-8")
    fields = {"consent": '"consent.md"', "instructions": '["page1.md"]',
              "debrief": '"debrief.html"', "completion_code": '"CODE123"',
              "redirect": '"https://example.org/done?cc=CODE123"', **extra}
    head = "".join(f"{k} = {v}\n" for k, v in fields.items())
    return f'''name = "visit"
{head}
[[block]]
name = "practice"
partner = "dpmp"
practice = true
trials = 1
seed = 100
set = {{ trial_length_s = 0.4 }}

[[block]]
name = "main"
partner = "still"
trials = 2
seed = 200
set = {{ trial_length_s = 0.4 }}

  [[block.question]]
  id = "humanlike"
  text = "My partner felt human-like."
  kind = "likert"
  low = "Strongly disagree"
  high = "Strongly agree"

  [[block.question]]
  id = "comments"
  text = "Anything else?"
  kind = "text"
  required = false
'''


BROWSER = Browser()
"""The participants' browser (a visit is the browser's that consented: it keeps the cookie)."""


def visit(base: str, body: dict, action: str = "visit", pid: str = "PP1") -> dict:
    return BROWSER.step(base, action, pid, "visit", **body)


def play_block(base: str, view: dict) -> None:
    """Play a play step's trials through its play link (as the page would)."""
    assert view["kind"] == "play"
    sid = view["play_url"].split("/play/")[1].split("?")[0]
    key = view["play_url"].split("key=")[1].split("&")[0]
    p = Player(base, {"id": sid, "key": key})
    while True:
        p.send({"type": "start"})
        shown = p.state("feedback")
        if shown["last"]:
            break
    p.send({"type": "start"})
    assert p.state("done")["after"].startswith("/study/visit?participant=")
    p.close()


def test_a_whole_visit_over_the_api_with_answers_and_the_export(tmp_path):
    import io
    import zipfile

    opts = options(tmp_path, [_study(tmp_path)], partners=["dpmp", "still"])
    with server(opts) as base:
        view = visit(base, {"platform": {"STUDY_ID": "S1", "SESSION_ID": "X1", "junk": "j"}})
        assert view["kind"] == "consent" and "<h1>Consent</h1>" in view["html"]
        view = visit(base, {"accept": True}, "consent")
        assert view["kind"] == "page" and 'src="/study/visit/files/pic.svg"' in view["html"]
        assert request(base, "/study/visit/files/pic.svg")[0] == 200
        assert request(base, "/study/visit/files/visit.toml")[0] == 404
        view = visit(base, {"step": view["step"]}, "next")
        play_block(base, view)
        view = visit(base, {})
        play_block(base, view)
        view = visit(base, {})
        assert view["kind"] == "questions" and [q["id"] for q in view["questions"]] == [
            "humanlike", "comments"]
        status, err = BROWSER.post(base, "/api/study/visit/next", {
            "participant": "PP1", "step": view["step"], "answers": {"humanlike": 9}})
        assert status == 422 and "1 to 7" in err["detail"]
        view = visit(base, {"step": view["step"], "answers": {"humanlike": 6,
                                                              "comments": "quick"}}, "next")
        assert view["kind"] == "debrief"
        status, _ = BROWSER.post(base, "/api/study/visit/next", {"participant": "PP1",
                                                                  "step": view["step"] - 1})
        assert status == 422  # a step answered twice is refused
        view = visit(base, {"step": view["step"]}, "next")
        assert view["kind"] == "complete" and view["completion_code"] == "CODE123"
        assert view["redirect"] == "https://example.org/done?cc=CODE123"
        assert visit(base, {})["kind"] == "complete"  # the same link again: still complete

        record = json.loads((opts.recordings / "PP1" / "visit-visit.json").read_text())
        assert record["platform"] == {"STUDY_ID": "S1", "SESSION_ID": "X1"}
        assert record["answers"] == {"main": {"humanlike": 6, "comments": "quick"}}
        assert [t["seed"] for t in record["trials"]] == [100, 200, 201]
        assert record["completed_unix"]

        assert request(base, "/api/studies/visit/export.zip")[0] == 401
        status, data = request(base, "/api/studies/visit/export.zip", token=TOKEN)
        assert status == 200
        names = zipfile.ZipFile(io.BytesIO(data)).namelist()
        assert sum(n.startswith("recordings/PP1/") for n in names) == 3
        for name in ("recordings.csv", "answers.csv", "visits/PP1.json", "participants.json",
                     "protocol/protocol0.toml", "protocol/consent.md", "protocol/pic.svg"):
            assert name in names, names
        answers = zipfile.ZipFile(io.BytesIO(data)).read("answers.csv").decode()
        assert "PP1,visit,main,humanlike,6" in answers
        _, studies = request(base, "/api/studies", token=TOKEN)
        assert studies[0]["visits"][0]["trials_played"] == 3
        assert "PROLIFIC_PID={{%PROLIFIC_PID%}}" in studies[0]["prolific_link"]


def test_a_declined_consent_records_only_the_decline(tmp_path):
    opts = options(tmp_path, [_study(tmp_path)], partners=["dpmp", "still"])
    with server(opts) as base:
        visit(base, {"platform": {"STUDY_ID": "S1"}}, pid="PP2")
        view = visit(base, {"accept": False}, "consent", pid="PP2")
        assert view["kind"] == "declined"
        assert visit(base, {}, pid="PP2")["kind"] == "declined"
        status, _ = BROWSER.post(base, "/api/study/visit/consent", {"participant": "PP2",
                                                                     "accept": True})
        assert status == 409
    record = json.loads((opts.recordings / "PP2" / "visit-visit.json").read_text())
    assert {k: v for k, v in record.items() if v not in (None, [], {}, 0)} == {
        "study": "visit", "participant": "PP2", "consent": "declined", "declined": 1,
        "created_unix": record["created_unix"], "owner": record["owner"]}
    assert not (opts.recordings / "participants.json").exists()
    assert not list(opts.recordings.rglob("*.jsonl.gz"))


def test_10_after_a_crash_the_same_link_resumes_and_no_seed_is_played_twice(tmp_path):
    import signal

    from tests.serverkit import serve_in_subprocess

    study = tmp_path / "study.toml"
    study.write_text(_study(tmp_path).replace("trial_length_s = 0.4 }\n\n  [[",
                                              "trial_length_s = 30.0 }\n\n  [["),
                     encoding="utf-8")
    rec = tmp_path / "rec"
    proc, base, _ = serve_in_subprocess(study, rec)
    try:
        visit(base, {})
        visit(base, {"accept": True}, "consent")
        view = visit(base, {"step": 1}, "next")
        play_block(base, view)  # the practice trial
        view = visit(base, {})
        sid = view["play_url"].split("/play/")[1].split("?")[0]
        key = view["play_url"].split("key=")[1].split("&")[0]
        p = Player(base, {"id": sid, "key": key})
        p.send({"type": "start"})
        p.state("running")
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        with pytest.raises(ConnectionClosed):
            while True:
                p.ws.recv(timeout=10)
    finally:
        proc.kill()
    proc, base, _ = serve_in_subprocess(study, rec)
    try:
        view = visit(base, {})  # the same link
        assert view["kind"] == "play"
        record = json.loads((rec / "PP1" / "visit-visit.json").read_text())
        assert [t["seed"] for t in record["trials"]] == [100, 200]
        sid = view["play_url"].split("/play/")[1].split("?")[0]
        key = view["play_url"].split("key=")[1].split("&")[0]
        p = Player(base, {"id": sid, "key": key})
        ready = p.state("ready")
        assert ready["trial"] == 3  # the next unplayed trial, not the one cut off
        p.close()
    finally:
        proc.kill()
        proc.wait(timeout=10)
    rows = list_recordings(rec)
    seeds = sorted(r["seed"] for r in rows)
    assert seeds == [100, 200] and len(set(seeds)) == len(seeds)
    assert {r["seed"]: r["status"] for r in rows} == {100: "complete", 200: "incomplete"}


def test_11_the_experimenter_sees_every_participant_abort_reasons_and_honest_statuses(tmp_path):
    opts = options(tmp_path, [HUMAN_PROTOCOL, PROTOCOL.format(partner="dpmp", trials=1,
                                                              length=20.0)], grace_s=0.2)
    with server(opts) as base:
        s = start_session(base, protocol="pair")
        first = Player(base, s, seat=0)
        _, joined = request(base, "/api/join", {"code": s["code"], "participant": "P2"})
        second = Player(base, joined, seat=1)
        first.send({"type": "start"})
        second.send({"type": "start"})
        first.finish()
        first.close()
        second.close()
        solo = Player(base, start_session(base, participant="P3", protocol="short"))
        solo.send({"type": "start"})
        solo.state("running")
        solo.close()  # gone for good
        wait_for(lambda: len(recordings(opts)) == 2)
        _, rows = request(base, "/api/recordings", token=TOKEN)
    by = {r["participant"]: r for r in rows}
    assert by["P1"]["participants"] == ["P1", "P2"] and by["P1"]["status"] == "complete"
    assert by["P3"]["status"] == "aborted" and by["P3"]["ended"] == "aborted"
    assert "lost the connection to seat 0 (P3)" in by["P3"]["abort_reason"]
    csv_text = recordings_csv(list_recordings(opts.recordings))
    assert "P1;P2" in csv_text and "lost the connection" in csv_text


def test_12_participants_see_none_of_the_experimenters_choices(tmp_path):
    opts = options(tmp_path, [PROTOCOL.format(partner="dpmp", trials=1, length=1.0),
                              _study(tmp_path)], partners=["dpmp", "still", "human"])
    with server(opts) as base:
        for path in ("/api/options", "/api/protocols", "/api/studies", "/api/sessions",
                     "/docs", "/openapi.json"):
            status, body = request(base, path)
            text = body if isinstance(body, bytes) else json.dumps(body).encode()
            assert status in (401, 404) or b"dpmp" not in text, path
        status, page = request(base, "/")
        for word in (b"dpmp", b"still", b"paper", b"lab-2020", b"pnas", b"short"):
            assert word not in page, word  # the page's text and its script
        assert request(base, "/api/sessions", {"participant": "P1", "partner": "dpmp"})[0] \
            == 401
        status, icon = request(base, "/favicon.ico")
        assert status == 200 and icon.startswith(b"<svg")
        css = request(base, "/web/play.css")[1].decode()
        hud = css.split("#herding-hud {")[1].split("}")[0]
        assert "nowrap" not in hud and "max-width: 96vw" in hud  # the replay's line wraps


def test_an_interrupted_trial_is_played_again_when_the_protocol_says_repeat(tmp_path):
    text = _study(tmp_path, interrupted='"repeat"').replace(
        "trial_length_s = 0.4 }\n\n  [[", "trial_length_s = 20.0 }\n\n  [[")
    opts = options(tmp_path, [text], partners=["dpmp", "still"], grace_s=0.3)
    with server(opts) as base:
        visit(base, {})
        visit(base, {"accept": True}, "consent")
        play_block(base, visit(base, {"step": 1}, "next"))
        view = visit(base, {})
        sid = view["play_url"].split("/play/")[1].split("?")[0]
        key = view["play_url"].split("key=")[1].split("&")[0]
        p = Player(base, {"id": sid, "key": key})
        p.send({"type": "start"})
        p.state("running")
        p.close()  # away for longer than the grace period
        wait_for(lambda: len(recordings(opts)) == 2)
        back = Player(base, {"id": sid, "key": key})
        told = back.state("feedback")
        assert "trial 2 was stopped" in told["notice"] and "played again" in told["notice"]
        back.send({"type": "start"})
        assert back.state("running")["trial"] == 2  # the same trial, again
        back.close()
    record = json.loads((opts.recordings / "PP1" / "visit-visit.json").read_text())
    assert [(t["seed"], t["again"]) for t in record["trials"]] == [
        (100, False), (200, True), (200, False)]
