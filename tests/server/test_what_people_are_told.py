"""What the experimenter and the participants are told, in-process: the experimenter's
counts and each visit's details, the study links on the host the experimenter used,
abandoned sessions closed within the idle limit, a watch page told its session ended, a trial
a crash cut off said to be lost, one sentence for a trial stopped after the grace period, a
participant id that is not valid, the countdown's seconds and how close a timed-out trial
got."""

from __future__ import annotations

import json
import time

from websockets.sync.client import connect

from server.app import create_app
from server.coplay import IDLE_S
from server.run import serving
from server.session import Session
from server.stage import WATCH_ENDED
from server.visit import TrialEntry
from tests.server.test_visits import Browser, on_disk, play_link, study
from tests.serverkit import TOKEN, Player, options, protocol, request, start_session, wait_until


def test_the_experimenter_counts_consent_by_its_answer_and_sees_each_visit(tmp_path):
    opts = options(tmp_path, [study(tmp_path, trials=2)], partners=["dpmp", "still"])
    b = Browser()
    with serving(create_app(opts)) as base:
        b.step(base, "visit", "YES")
        b.step(base, "consent", "YES", accept=True, device="desktop")
        b.step(base, "visit", "NO")
        b.step(base, "consent", "NO", accept=False)
        b.step(base, "visit", "LATER")  # opened the link, never answered
        status, (info,) = request(base, "/api/studies", token=TOKEN,
                                  headers={"Host": "lab.example.org:8123"})
        assert status == 200
        assert info["consent"] == {"agreed": 1, "declined": 1, "unanswered": 1}
        assert info["completed"] == 0
        assert info["link"] == "http://lab.example.org:8123/study/s?participant=ID"
        assert info["prolific_link"].startswith("http://lab.example.org:8123/study/s?PROLIFIC")
        yes = next(v for v in info["visits"] if v["participant"] == "YES")
        assert yes["device"] == "desktop" and yes["trials_planned"] == 2
        assert yes["trials_played"] == 0 and yes["step_kind"] == "page" and yes["steps"] > 2
        assert yes["partner"] is None and abs(yes["last_unix"] - time.time()) < 600
        status, (info,) = request(base, "/api/studies", token=TOKEN,
                                  headers={"Host": "evil.org/x\tY"})  # not a host: not used
        assert info["link"] == base + "/study/s?participant=ID"


def test_a_participant_id_that_is_not_valid_is_told_which_characters_are_allowed(tmp_path):
    opts = options(tmp_path, [study(tmp_path)], partners=["dpmp", "still"])
    with serving(create_app(opts)) as base:
        status, page = request(base, "/study/s?participant=a%20b")
        assert status == 400 and b"not valid" in page and b"lacks" not in page
        assert b"letter" in page and b"digit" in page and b"no spaces" in page
        status, page = request(base, "/study/s")
        assert status == 400 and b"lacks your participant id" in page


def test_an_abandoned_session_closes_within_the_idle_limit_and_a_watcher_is_told(tmp_path):
    opts = options(tmp_path, [protocol("still", 2, 0.3)],
                   partners=["dpmp", "still"])
    app = create_app(opts)
    coplay = app.state.coplay
    with serving(app) as base:
        made = start_session(base, protocol="short")
        p = Player(base, made)
        p.send({"type": "start"})
        assert not p.state("feedback")["last"]
        watch = connect(base.replace("http://", "ws://") + f"/ws/watch/{made['id']}?token="
                        + TOKEN)
        p.close()  # abandoned between trials; only the experimenter's watch page is left
        session = coplay.sessions[made["id"]]
        wait_until(lambda: not any(x.send for x in session.seats), "the page left")
        assert isinstance(session, Session) and session.watchers
        _, listed = request(base, f"/api/sessions/{made['id']}", token=TOKEN)
        assert listed["idle_s"] is not None  # the page shows nobody is in it
        later = time.time() + IDLE_S + 1
        assert coplay._expired(session, later, need_room=False) == "over"  # room or not
        with coplay._lock:
            dropped = [(coplay.sessions.pop(session.id), "over")]
        coplay._close(dropped)
        while (msg := json.loads(watch.recv(timeout=30)))["type"] != "ended":
            pass
        assert msg["message"] == WATCH_ENDED and msg["code"] == 4410
        watch.close()


def test_a_trial_a_crash_cut_off_is_said_to_be_lost(tmp_path):
    opts = options(tmp_path, [study(tmp_path, trials=3, length=3600.0)],
                   partners=["dpmp", "still"])
    app = create_app(opts)
    coplay = app.state.coplay
    b = Browser()
    with serving(app) as base:
        b.step(base, "visit", "P1")
        view = b.step(base, "consent", "P1", accept=True)
        view = b.step(base, "next", "P1", step=view["step"])
        first = coplay.sessions[play_link(view)["id"]]
        with coplay._lock:  # as if the server had been killed while trial 1 ran
            dropped = [(coplay.sessions.pop(first.id), "over")]
        coplay._close(dropped)
        app.state.studies.sessions.clear()
        path = tmp_path / "recordings" / "P1" / "visit-s.json"
        record = on_disk(tmp_path, "P1")
        record["trials"] = [TrialEntry(index=0, seed=300, block="main",
                                       started_unix=time.time()).model_dump()]
        path.write_text(json.dumps(record), encoding="utf-8")
        view = b.step(base, "visit", "P1")
        p = Player(base, play_link(view))
        told = p.state("ready")
        assert told["trial"] == 2
        assert "trial 1 was lost" in told["notice"] and "go on with trial 2" in told["notice"]
        p.close()


def test_the_last_trial_stopped_after_the_grace_period_is_one_sentence(tmp_path):
    opts = options(tmp_path, [protocol("still", 1, 3600.0)],
                   partners=["dpmp", "still"], grace_s=0.3)
    app = create_app(opts)
    with serving(app) as base:
        made = start_session(base, protocol="short")
        p = Player(base, made)
        p.send({"type": "start"})
        p.state("running")
        p.close()
        session = app.state.coplay.sessions[made["id"]]
        wait_until(lambda: session.state.value == "feedback", "the trial stopped")
        back = Player(base, made)
        told = back.state("feedback")
        assert told["notice"] == ("The connection was lost for more than 0.3 s, so trial 1 "
                                  "(the last one) was stopped.")
        back.close()


def test_the_countdown_says_its_seconds_and_a_time_out_how_close_it_got(tmp_path):
    opts = options(tmp_path, [protocol("still", 1, 0.3)],
                   partners=["dpmp", "still"], countdown_s=2.0)
    with serving(create_app(opts)) as base:
        made = start_session(base, protocol="short")
        p = Player(base, made)
        p.send({"type": "start"})
        assert p.state("countdown")["countdown_s"] == 2
        assert p.wait(lambda m: m.get("countdown_s") == 1)["state"] == "countdown"
        outcome = p.state("feedback")["outcome"]
        assert outcome["success"] is False and outcome["ended"] == "time limit"
        assert 0 <= outcome["inside"] <= outcome["targets"] and outcome["targets"] > 0
        p.close()
