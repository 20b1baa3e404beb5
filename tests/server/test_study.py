"""A study as its participants and the experimenter meet it over HTTP and the play
websocket: a whole visit with its answers and export, a declined consent, the same link after
a crash, the experimenter's list of every participant with honest statuses, none of the
experimenter's choices shown to participants, and an interrupted trial played again."""


from __future__ import annotations

import json
import time

import pytest
from websockets.exceptions import ConnectionClosed

from server.store import list_recordings, recordings_csv
from tests.server.test_visits import Browser
from tests.serverkit import (
    HUMAN_PROTOCOL,
    TOKEN,
    Player,
    join_pair,
    options,
    protocol,
    request,
    server,
    start_session,
    wait_until,
)

HTML = {"Accept": "text/html,application/xhtml+xml"}


def recordings(opts):
    return sorted(opts.recordings.rglob("*.jsonl.gz"))


def _study(tmp_path, length_s: float = 0.4, **extra: str) -> str:
    """A study's protocol text (its files written into ``tmp_path``): a practice block of one
    0.4-s trial, then a main block of two trials of ``length_s`` s and its questions;
    ``extra``: more top-level fields (TOML values)."""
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
set = {{ trial_length_s = {float(length_s)!r} }}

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


def test_after_a_crash_the_same_link_resumes_and_no_seed_is_played_twice(tmp_path):
    import signal

    from tests.serverkit import serve_in_subprocess

    study = tmp_path / "study.toml"
    study.write_text(_study(tmp_path, length_s=30.0), encoding="utf-8")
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


def test_the_experimenter_sees_every_participant_abort_reasons_and_honest_statuses(tmp_path):
    opts = options(tmp_path, [HUMAN_PROTOCOL, protocol("dpmp", 1, 20.0)], grace_s=0.2)
    with server(opts) as base:
        two = join_pair(base)
        two.first.send({"type": "start"})
        two.second.send({"type": "start"})
        two.first.finish()
        two.close()
        solo = Player(base, start_session(base, participant="P3", protocol="short"))
        solo.send({"type": "start"})
        solo.state("running")
        solo.close()  # gone for good
        wait_until(lambda: len(recordings(opts)) == 2, "both recordings")
        _, rows = request(base, "/api/recordings", token=TOKEN)
    by = {r["participant"]: r for r in rows}
    assert by["P1"]["participants"] == ["P1", "P2"] and by["P1"]["status"] == "complete"
    assert by["P3"]["status"] == "aborted" and by["P3"]["ended"] == "aborted"
    assert "lost the connection to seat 0 (P3)" in by["P3"]["abort_reason"]
    csv_text = recordings_csv(list_recordings(opts.recordings))
    assert "P1;P2" in csv_text and "lost the connection" in csv_text


def test_participants_see_none_of_the_experimenters_choices(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 1.0),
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
    text = _study(tmp_path, length_s=20.0, interrupted='"repeat"')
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
        wait_until(lambda: len(recordings(opts)) == 2, "both recordings")
        back = Player(base, {"id": sid, "key": key})
        told = back.state("feedback")
        assert "trial 2 was stopped" in told["notice"] and "played again" in told["notice"]
        back.send({"type": "start"})
        assert back.state("running")["trial"] == 2  # the same trial, again
        back.close()
    record = json.loads((opts.recordings / "PP1" / "visit-visit.json").read_text())
    assert [(t["seed"], t["again"]) for t in record["trials"]] == [
        (100, False), (200, True), (200, False)]
