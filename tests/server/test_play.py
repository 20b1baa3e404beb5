"""A play session as its participants and the experimenter meet it, over HTTP and the play
websocket (the page's side is in ``tests/web/test_study_browser.py``): the last trial's outcome
shown and numbered, a second tab and a reload rejoining the trial, a partner who leaves said to
have left, a pairing that cannot be played refused before any trial, the field whole between
the display and the panel, the watch page, and refused pages in plain words."""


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
from tests.serverkit import (
    HUMAN_PROTOCOL,
    TOKEN,
    Player,
    check_partner,
    human_protocol,
    options,
    protocol,
    request,
    server,
    start_session,
)

HTML = {"Accept": "text/html,application/xhtml+xml"}


def recordings(opts):
    return sorted(opts.recordings.rglob("*.jsonl.gz"))


def test_the_last_trials_outcome_is_shown(serve, player):
    base = serve([protocol("dpmp", 1, 0.5)]).base
    p = player(base, start_session(base, protocol="short"))
    p.send({"type": "start"})
    shown = p.wait(lambda m: m.get("state") in ("feedback", "done"))
    assert shown["state"] == "feedback" and shown["last"]
    assert shown["outcome"]["ended"] == "time limit"
    p.send({"type": "start"})
    assert p.state("done")["outcome"]["ended"] == "time limit"


def test_the_display_numbers_the_trial_whose_outcome_it_shows(serve, player):
    base = serve([protocol("dpmp", 2, 0.5)]).base
    p = player(base, start_session(base, protocol="short"))
    p.send({"type": "start"})
    shown = p.state("feedback")
    assert (shown["trial"], shown["of"], shown["last"]) == (1, 2, False)
    p.send({"type": "start"})
    assert p.state("running")["trial"] == 2


def test_a_second_tab_takes_the_seat_over_and_the_trial_goes_on(tmp_path):
    with server(options(tmp_path, [protocol("dpmp", 1, 3.0)],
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


def test_a_partner_that_cannot_play_a_task_stops_the_server_at_start(tmp_path):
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


def test_quick_play_refuses_the_pairing_before_a_trial(tmp_path):
    with server(options(tmp_path, [], partners=["ts", "dpmp"])) as base:
        status, err = request(base, "/api/sessions", {"participant": "P1", "partner": "ts",
                                                      "preset": "pnas-exp1"}, token=TOKEN)
        assert status == 422 and "7 targets" in err["detail"]


@pytest.mark.parametrize("size", [(1024, 768), (1280, 720), (1280, 800), (1920, 1080),
                                  (900, 520)])
@pytest.mark.parametrize("task", ["paper", "lab-2020", "pnas-exp1"])
def test_the_field_shows_whole_between_the_display_and_the_panel(size, task):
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


def test_the_watch_page_marks_the_people_and_fits_its_view(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 1.0),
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


def test_a_reload_mid_trial_rejoins_the_running_trial(tmp_path):
    opts = options(tmp_path, [protocol("dpmp", 1, 2.5)])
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


def test_a_partner_who_leaves_mid_trial_is_said_to_have_left(serve, pair):
    base = serve([human_protocol(20.0)], grace_s=30.0).base
    two = pair(base)
    two.first.send({"type": "start"})
    two.second.send({"type": "start"})
    two.first.state("running")
    two.second.close()
    away = two.first.wait(lambda m: m.get("type") == "status" and m.get("away") == [1])
    assert away["state"] == "running"
    two.second = Player(base, two.joined, seat=1)  # back in time
    two.first.wait(lambda m: m.get("type") == "status" and m.get("away") == [])


def test_a_refused_page_is_a_page_in_plain_words(tmp_path):
    with server(options(tmp_path, [protocol("dpmp", 1, 1.0)])) \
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
