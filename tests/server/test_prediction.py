"""Prediction (issue 21): a block's ``predict`` draws the participant's own herder in the page
from their own held input between the server's frames, reconciled to each frame.

Without a browser: the protocol field is validated (a boolean, default false), a predicting
block's page is told so in its ``view`` and gets its herder's position each frame, its tab's
scene leaves that herder out, and each recording's meta says whether the trial predicted. In
headless Chromium (as tests/web/test_browser.py runs it) over a delaying link (tests/
test_connection.py's ``DelayingProxy``): a held key moves the drawn herder before any frame
that moved it came back, and once let go the drawing ends where the server has the herder.
"""

from __future__ import annotations

import re
from unittest.mock import MagicMock

import numpy as np
import pytest

from herding.config import preset
from herding.record import read_trial
from server.app import create_app
from server.protocol import ProtocolError, load_protocol
from server.run import serving
from server.scene import FieldView
from server.store import list_recordings
from tests.server.test_connection import DelayingProxy, port_of
from tests.serverkit import (
    WAIT_S,
    Player,
    check_partner,
    options,
    protocol,
    start_session,
    wait_until,
)

PREDICTING = protocol("still", 1, 3600.0, predict=True)
"""A one-trial protocol whose block predicts; its trial outlasts any test (each ends it)."""


def test_predict_is_a_block_boolean_off_by_default(tmp_path):
    path = tmp_path / "p.toml"
    body = 'name = "p"\n[[block]]\nname = "a"\npartner = "still"\ntrials = 1\n'
    path.write_text(body, encoding="utf-8")
    assert load_protocol(path, check_partner).blocks[0].predict is False
    path.write_text(body + "predict = true\n", encoding="utf-8")
    assert load_protocol(path, check_partner).blocks[0].predict is True
    for bad in ('"yes"', "1"):
        path.write_text(body + f"predict = {bad}\n", encoding="utf-8")
        said = "block 'a'.predict: Input should be a valid boolean"
        with pytest.raises(ProtocolError, match=re.escape(said)):
            load_protocol(path, check_partner)


def frame_from(player: Player, k: int) -> dict:
    """The first ``frame`` message of frame ``k`` or later."""
    return player.wait(lambda m: m.get("type") == "frame" and m["k"] >= k)


def play_a_while(base: str, app, name: str, predicts: bool) -> None:
    """Start a run of protocol ``name``, hold right for a moment, check the frames, end it."""
    session = start_session(base, participant=f"P-{name}", protocol=name)
    player = Player(base, session)
    live = app.state.coplay.sessions[session["id"]]
    assert live.predicted(0) is predicts and live.predicted(None) is False
    player.state("ready")
    player.send({"type": "start"})
    player.state("running")
    player.key("right", True)
    wait_until(lambda: "right" in live.seats[0].human.input.keys, "the key held")
    held = live.status()["frame"] + 1
    if predicts:  # frames come each tick; the herder moves right at 1 m/s per axis
        first = frame_from(player, held)
        later = frame_from(player, first["k"] + 10)
        step = (later["own"][0] - first["own"][0]) / (later["k"] - first["k"])
        assert step == pytest.approx(0.02, abs=1e-9)
        assert later["own"][1] == first["own"][1]
    else:
        player.wait(lambda m: m.get("type") == "status" and m.get("frame", 0) >= held + 10)
        assert not any(m.get("type") == "frame" for m in player.messages)
    live.close()
    player.close()


def test_a_predicting_block_sends_its_frames_and_its_recordings_say_so(tmp_path):
    plain = protocol("still", 1, 3600.0, name="plain")
    app = create_app(options(tmp_path, [PREDICTING, plain]))
    with serving(app) as base:
        for name, predicts in (("short", True), ("plain", False)):
            play_a_while(base, app, name, predicts)
    rows = {r["participant"]: r for r in list_recordings(tmp_path / "recordings")}
    for name, predicts in (("short", True), ("plain", False)):
        (path,) = (tmp_path / "recordings" / f"P-{name}").glob("*.jsonl.gz")
        assert read_trial(path).meta["predict"] is predicts
        assert rows[f"P-{name}"]["predict"] is predicts  # the experimenter's table shows it


def test_a_predicting_tab_leaves_its_own_herder_out_of_the_scene():
    config = preset("paper")
    for hidden in (False, True):
        client = MagicMock()
        FieldView(client, config, (0,), hidden=hidden)
        kw = client.scene.add_batched_meshes_simple.call_args.kwargs
        radii = kw["batched_scales"][:, 0]  # the ring, herder 0 (the own), herder 1, targets
        assert bool(radii[0] == 0 and radii[1] == 0) is hidden
        assert radii[2] == config.herder_diameter / 2 and np.all(radii[3:] > 0)


# ---------------------------------------------------------------- in the browser

try:
    from tests.web.test_browser import browser  # noqa: F401  (a fixture of the test below)
    HAS_BROWSER = True
except pytest.skip.Exception:
    HAS_BROWSER = False

ROUND_TRIP_S = 0.6
"""The delayed link's round trip, s (300 ms each way: a margin over a loaded page's
animation frames)."""


@pytest.mark.skipif(not HAS_BROWSER, reason="no /usr/bin/chromium or playwright")
def test_the_own_herder_moves_before_the_frame_comes_back_and_ends_where_the_server_has_it(
        browser, tmp_path):
    app = create_app(options(tmp_path, [PREDICTING], countdown_s=0.5))
    with serving(app) as base, DelayingProxy(port_of(base), ROUND_TRIP_S / 2) as proxy:
        session = start_session(base, participant="P01", protocol="short")
        page = browser.new_page(viewport={"width": 900, "height": 520})
        page.goto(proxy.base + session["play_url"] + "&fixedDpr=0.25")
        page.wait_for_function("window.herding && window.herding.status && window.herding"
                               ".status.state === 'ready' && window.herding.view && window"
                               ".herding.view.predict && window.herding.own.drawn && "
                               "window.herding.pongs >= 1", timeout=WAIT_S * 1e3)
        told = page.evaluate("window.herding.view.predict")
        assert told["max_speed"] == 1.0 and told["dt"] == 0.02 and told["ring"] > 1
        assert told["rgb"] == {"you": [0, 114, 178], "ring": [0, 0, 0]}
        page.keyboard.press("Space")
        live = app.state.coplay.sessions[session["id"]]
        wait_until(lambda: live.state == "running", "the trial's start")
        page.wait_for_function("window.herding.status.state === 'running'",
                               timeout=WAIT_S * 1e3)
        start = page.evaluate("window.herding.own.server")
        # Held right: in the same animation frame in which the drawing first moves, the
        # frames that came back still have the herder where it was (they left the server
        # after the key arrived: half a round trip after the press, at the earliest).
        page.evaluate("""() => {
          const own = window.herding.own, x0 = own.drawn[0];
          window.herding.seenAhead = null;
          (function look() {
            if (own.drawn[0] > x0 + 0.004) window.herding.seenAhead = {drawn: own.drawn[0],
              server: own.server[0]};
            else requestAnimationFrame(look);
          })();
        }""")
        page.keyboard.down("KeyD")
        page.wait_for_function("window.herding.seenAhead !== null", timeout=WAIT_S * 1e3)
        ahead = page.evaluate("window.herding.seenAhead")
        assert ahead["server"] == pytest.approx(start[0], abs=1e-9), ahead
        wait_until(lambda: "right" in live.seats[0].human.input.keys, "the key at the server")
        pressed = live.status()["frame"]
        wait_until(lambda: live.status()["frame"] >= pressed + 15, "0.3 s of the key held")
        page.keyboard.up("KeyD")
        wait_until(lambda: not live.seats[0].human.input.keys, "the release at the server")
        # at rest, the drawing converges on the server's position (and the server's frames
        # reach the page): within 1 mm
        server_x = float(live._world.herder_pos[0][0][0])
        assert server_x > start[0] + 0.2
        page.wait_for_function(
            f"Math.abs(window.herding.own.server[0] - {server_x}) < 1e-9 && "
            f"Math.abs(window.herding.own.drawn[0] - {server_x}) < 1e-3 && "
            f"Math.abs(window.herding.own.drawn[1] - {start[1]}) < 1e-3", timeout=WAIT_S * 1e3)
        box = page.evaluate("(() => { const r = document.getElementById('herding-own')"
                            ".getBoundingClientRect(); return [r.left + r.width / 2, "
                            "r.top + r.height / 2, r.width]; })()")
        assert box[2] > 0 and page.evaluate("!document.getElementById('herding-own').hidden")
        live.close()
        page.close()


@pytest.mark.skipif(not HAS_BROWSER, reason="no /usr/bin/chromium or playwright")
def test_on_a_turned_phone_the_own_herder_is_drawn_where_it_is_and_follows_a_finger(
        browser, tmp_path):
    from tests.web.test_devices import PHONE, project

    app = create_app(options(tmp_path, [PREDICTING], countdown_s=0.5))
    context = browser.new_context(**PHONE)
    page = context.new_page()
    with serving(app) as base, DelayingProxy(port_of(base), ROUND_TRIP_S / 2) as proxy:
        session = start_session(base, participant="P02", protocol="short")
        page.goto(proxy.base + session["play_url"] + "&fixedDpr=0.25")
        page.wait_for_function("window.herding && window.herding.status && window.herding"
                               ".status.state === 'ready' && window.herding.view && window"
                               ".herding.view.turned && window.herding.own.drawn && "
                               "window.herding.pongs >= 1 && !document.getElementById("
                               "'herding-own').hidden", timeout=WAIT_S * 1e3)
        view = page.evaluate("window.herding.view")
        canvas = page.evaluate("(() => { const r = document.querySelector('canvas')"
                               ".getBoundingClientRect(); return {left: r.left, top: r.top, "
                               "width: r.width, height: r.height}; })()")
        start = page.evaluate("window.herding.own.server")
        drawn = page.evaluate("(() => { const r = document.getElementById('herding-own')"
                              ".getBoundingClientRect(); return [r.left + r.width / 2, "
                              "r.top + r.height / 2]; })()")
        x, y = project(view, canvas, start)
        # the herder shown where the server has it, on the field turned a quarter turn
        assert drawn == pytest.approx([canvas["left"] + x, canvas["top"] + y], abs=1.0)
        page.tap("#herding-start")
        live = app.state.coplay.sessions[session["id"]]
        wait_until(lambda: live.state == "running", "the trial's start")
        page.wait_for_function("window.herding.status.state === 'running'",
                               timeout=WAIT_S * 1e3)
        # a finger held 0.3 m up the field's +x (up the turned view): the drawing heads there
        # before any frame that moved it came back
        target = (start[0] + 0.3, start[1])
        page.evaluate("""() => {
          const own = window.herding.own, x0 = own.drawn[0];
          window.herding.seenAhead = null;
          (function look() {
            if (own.drawn[0] > x0 + 0.004) window.herding.seenAhead = {drawn: own.drawn,
              server: own.server};
            else requestAnimationFrame(look);
          })();
        }""")
        tx, ty = project(view, canvas, target)
        page.mouse.move(canvas["left"] + tx, canvas["top"] + ty)
        page.mouse.down()
        page.wait_for_function("window.herding.seenAhead !== null", timeout=WAIT_S * 1e3)
        ahead = page.evaluate("window.herding.seenAhead")
        assert ahead["server"] == pytest.approx(start, abs=1e-9), ahead
        assert abs(ahead["drawn"][1] - start[1]) < 0.003  # along +x only: the turn followed
        # held there, the server's herder and the drawing come to rest on the finger
        page.wait_for_function(
            f"Math.abs(window.herding.own.server[0] - {target[0]}) < 2e-3 && "
            f"Math.abs(window.herding.own.drawn[0] - window.herding.own.server[0]) < 1e-3 && "
            f"Math.abs(window.herding.own.drawn[1] - window.herding.own.server[1]) < 1e-3",
            timeout=WAIT_S * 1e3)
        page.mouse.up()
        live.close()
    context.close()
