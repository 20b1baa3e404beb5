"""A participant's visit end to end in headless Chromium (Debian's ``chromium``, driven by
playwright): the whole visit, a declined consent, the last trial's outcome, a reload and a
second tab mid-trial (and a second browser, told the visit is not its own), a server killed
and restarted, and viser's panel and camera out of the
participant's reach, at 1280×720 and 1920×1080. With ``HERDING_SCREENS=1`` every page is
also saved as a screenshot under ``runs/screens/`` (not committed), to look at; a screenshot of
a page drawing WebGL in software can take over 30 s on a loaded machine, so the suite takes
none by default.

Skipped where no Chromium is installed, except in CI (``CI=true``), where it must run. The
pages draw WebGL in software here: the tests wait on the server's state and the pages' own,
never on fixed sleeps, and the trials are short.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from herding.record import read_trial
from server.app import create_app
from server.run import serving
from server.scene import camera_centre_y
from server.store import list_recordings
from tests.serverkit import TOKEN, options, wait_until
from tests.web.test_browser import CHROMIUM, FLAGS

if not CHROMIUM.exists() or not __import__("importlib").util.find_spec("playwright"):
    if os.environ.get("CI") == "true":
        raise RuntimeError("CI needs Debian's chromium and the playwright package "
                           "(.ci/run installs both)")
    pytest.skip("no /usr/bin/chromium or playwright here", allow_module_level=True)

from playwright.sync_api import Page, sync_playwright

from tests.helpers import ROOT

SCREENS = ROOT / "runs" / "screens"
SHOTS = os.environ.get("HERDING_SCREENS") == "1"
"""Whether the pages are saved as screenshots (``HERDING_SCREENS=1``)."""
SIZES = [(1280, 720), (1920, 1080)]
DONE_URL = "https://example.org/complete?cc=HERD42"


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield b
        b.close()


def shot(page: Page, name: str) -> None:
    """Save the page as runs/screens/NAME-WxH.png, when ``HERDING_SCREENS=1``."""
    if not SHOTS:
        return
    SCREENS.mkdir(parents=True, exist_ok=True)
    size = page.viewport_size
    page.screenshot(path=str(SCREENS / f"{name}-{size['width']}x{size['height']}.png"))


def study_files(folder: Path, blocks: str, **fields: str) -> str:
    """A study protocol in ``folder`` with its consent, instruction and debrief pages."""
    (folder / "consent.md").write_text("# Taking part\n\nWe record your moves in a game. "
                                       "Do you agree to take part?\n", encoding="utf-8")
    (folder / "one.md").write_text("# The game\n\n![The field](field.svg)\n\nYou move the "
                                   "blue herder with the black ring.\n", encoding="utf-8")
    (folder / "two.md").write_text("# Controls\n\nW A S D or the arrow keys; Space starts.\n",
                                   encoding="utf-8")
    (folder / "field.svg").write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" width="120" height="60"><rect width="120" '
        'height="60" fill="#eeeee8"/><circle cx="60" cy="30" r="12" fill="none" '
        'stroke="#009e73"/></svg>', encoding="utf-8")
    (folder / "debrief.md").write_text("# Thank you\n\nYour partners were computer programs.\n",
                                       encoding="utf-8")
    head = {"name": '"web-study"', **fields}
    return "".join(f"{k} = {v}\n" for k, v in head.items()) + blocks


VISIT = {"consent": '"consent.md"', "instructions": '["one.md", "two.md"]',
         "debrief": '"debrief.md"', "completion_code": '"HERD42"',
         "redirect": f'"{DONE_URL}"'}
THREE_BLOCKS = """
[[block]]
name = "practice"
partner = "still"
practice = true
trials = 1
seed = 100
set = { trial_length_s = 2.0 }

[[block]]
name = "first"
partner = "dpmp"
trials = 1
seed = 200
set = { trial_length_s = 2.0 }

[[block]]
name = "second"
partner = "still"
trials = 1
seed = 300
set = { trial_length_s = 2.0 }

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
"""


def one_block(length: float, trials: int = 1) -> str:
    return f"""
[[block]]
name = "main"
partner = "dpmp"
trials = {trials}
seed = 400
set = {{ trial_length_s = {length} }}
"""


def study_app(tmp_path: Path, text: str, **kw):
    return create_app(options(tmp_path, [text], partners=["dpmp", "still"], countdown_s=0.3,
                              **kw))


def link(base: str, pid: str) -> str:
    """The participant's study link, as Prolific fills it in (a quarter resolution: software
    WebGL is slow)."""
    return (f"{base}/study/web-study?PROLIFIC_PID={pid}&STUDY_ID=S1&SESSION_ID=X1"
            "&fixedDpr=0.25")


def wait_state(page: Page, state: str, timeout_s: float = 60) -> dict:
    page.wait_for_function(f"window.herding && window.herding.status && "
                           f"window.herding.status.state === '{state}'", timeout=timeout_s * 1e3)
    return page.evaluate("window.herding.status")


def session_of(app, state: str | None = None, timeout_s: float = 60):
    """The server's one live session (in ``state``, if given)."""
    deadline = time.monotonic() + timeout_s
    while True:
        live = [s for s in app.state.coplay.sessions.values()
                if state is None or s.state == state]
        if live:
            return live[-1]
        assert time.monotonic() < deadline, f"no session reached {state}"
        time.sleep(0.02)


def field_clear(page: Page) -> None:
    """The display and the panel leave the field (walls included) uncovered."""
    page.wait_for_function("window.herding.view && window.herding.view.height > 0",
                           timeout=60e3)
    boxes = page.evaluate("""() => {
      const v = window.herding.view, c = document.querySelector('canvas').getBoundingClientRect();
      const half = v.height * Math.tan(v.fov / 2), px = c.height / (2 * half);
      const cx = c.left + c.width / 2, cy = c.top + c.height / 2;
      const field = {left: cx - v.field[0] / 2 * px, right: cx + v.field[0] / 2 * px,
                     top: cy - (v.field[1] / 2 - v.centre_y) * px,
                     bottom: cy + (v.field[1] / 2 + v.centre_y) * px};
      const box = (id) => { const e = document.getElementById(id);
        if (!e || e.hidden) return null; const r = e.getBoundingClientRect();
        return {left: r.left, right: r.right, top: r.top, bottom: r.bottom}; };
      return {field, c: {w: c.width, h: c.height}, hud: box('herding-hud'),
              panel: box('herding-panel')};
    }""")
    f = boxes["field"]
    assert f["left"] >= 0 and f["right"] <= boxes["c"]["w"] and f["top"] >= 0, boxes
    assert f["bottom"] <= boxes["c"]["h"], boxes
    for name in ("hud", "panel"):
        b = boxes[name]
        if b is not None:
            assert b["bottom"] <= f["top"] or b["top"] >= f["bottom"], (name, boxes)


def play_through(page: Page, name: str) -> str:
    """On a play page: every trial of its block, to the study link again; returns the last
    trial's outcome as the panel said it."""
    page.wait_for_url("**/play/**", timeout=60e3)
    while True:
        status = wait_state(page, "ready")
        field_clear(page)
        shot(page, f"{name}-ready")
        page.keyboard.press("Space")
        page.wait_for_function("window.herding.status.state === 'feedback'", timeout=60e3)
        said = page.inner_text("#herding-panel")
        if page.evaluate("window.herding.status.last"):
            break
        assert status["trial"] < page.evaluate("window.herding.status.of")
    field_clear(page)
    shot(page, f"{name}-outcome")
    page.keyboard.press("Space")
    page.wait_for_url("**/study/**", timeout=60e3)
    return said


def test_a_whole_visit_from_consent_to_the_completion_code(browser, tmp_path):
    """At 1280×720 (the pages at 1920×1080: ``test_every_other_page_a_person_can_meet``)."""
    size = SIZES[0]
    app = study_app(tmp_path, study_files(tmp_path, THREE_BLOCKS, **VISIT))
    with serving(app) as base:
        page = browser.new_page(viewport={"width": size[0], "height": size[1]})
        page.route("https://example.org/**", lambda route: route.fulfill(
            body="<p>Back at the study site</p>", content_type="text/html"))
        page.goto(link(base, "PRO1"))
        page.wait_for_selector("text=Do you agree to take part?")
        shot(page, "consent")
        page.click("text=I agree to take part")
        page.wait_for_selector("text=Instructions, page 1 of 2")
        page.wait_for_function("document.querySelector('#content img').naturalWidth === 120")
        shot(page, "instructions")
        page.click("text=Next")
        page.wait_for_selector("text=Instructions, page 2 of 2")
        page.click("text=Next")
        for block in ("practice", "first", "second"):
            said = play_through(page, f"play-{block}")
            assert "Time is up" in said or "Well done" in said  # the last trial's outcome
        page.wait_for_selector("text=A few questions")
        shot(page, "questions")
        page.click("button:has-text('Send my answers')")  # the Likert item is required
        assert page.evaluate("document.querySelector('input[name=humanlike]').validity"
                             ".valueMissing")
        page.check("input[name=humanlike][value='5']")
        page.fill("textarea[name=comments]", "It kept still.")
        page.click("button:has-text('Send my answers')")
        page.wait_for_selector("text=Your partners were computer programs.")
        shot(page, "debrief")
        page.click("text=Finish")
        page.wait_for_selector("#completion-code")
        assert page.inner_text("#completion-code") == "HERD42"
        shot(page, "complete")
        page.wait_for_url(DONE_URL, timeout=30e3)
        page.close()
    record = json.loads((tmp_path / "recordings" / "PRO1" / "visit-web-study.json").read_text())
    assert record["answers"] == {"second": {"humanlike": 5, "comments": "It kept still."}}
    assert record["platform"] == {"STUDY_ID": "S1", "SESSION_ID": "X1"}
    assert [t["seed"] for t in record["trials"]] == [100, 200, 300]
    assert [r["status"] for r in list_recordings(tmp_path / "recordings")] == ["complete"] * 3


def test_a_declined_consent_ends_politely(browser, tmp_path):
    app = study_app(tmp_path, study_files(tmp_path, THREE_BLOCKS, **VISIT))
    with serving(app) as base:
        for size in SIZES:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(link(base, f"NO{size[0]}"))
            page.click("text=I do not agree")
            page.wait_for_selector("text=You chose not to take part")
            assert "return this study on Prolific" in page.inner_text("#content")  # issue 21
            shot(page, "declined")
            page.close()
    assert not list((tmp_path / "recordings").rglob("*.jsonl.gz"))


def test_every_other_page_a_person_can_meet(browser, tmp_path):
    """The start page (a participant's; the experimenter's quick play, which starts a game),
    a link that is not valid, the experimenter's page and the watch page, at both sizes."""
    app = study_app(tmp_path, study_files(tmp_path, one_block(30.0)))
    with serving(app) as base:
        for size in SIZES:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(base + "/")
            assert page.is_hidden("#start") and page.is_visible("#join")
            shot(page, "start")
            page.goto(base + f"/?token={TOKEN}")
            page.wait_for_selector("#start:not([hidden])")
            assert "dpmp" in page.inner_text("#partner")
            shot(page, "quick-play")
            page.fill("#participant", f"Q{size[0]}")  # the README's two steps: an id, Start
            page.click("#go")
            page.wait_for_url("**/play/**", timeout=60e3)
            assert wait_state(page, "ready")["of"] == 3
            field_clear(page)
            page.goto(base + "/play/nothing?seat=0&key=x")
            assert "This link is not valid" in page.inner_text("h1")
            shot(page, "link-not-valid")
            page.goto(link(base, f"W{size[0]}"))  # each page is a browser of its own
            page.wait_for_url("**/play/**", timeout=60e3)
            wait_state(page, "ready")
            watch = browser.new_page(viewport={"width": size[0], "height": size[1]})
            sid = page.url.split("/play/")[1].split("?")[0]
            watch.goto(base + f"/watch/{sid}?token={TOKEN}&fixedDpr=0.25")
            watch.wait_for_function("window.herding && window.herding.status", timeout=60e3)
            session = app.state.coplay.sessions[sid]
            aspect = size[0] / size[1]
            wait_until(lambda s=session, a=aspect: abs(s.viewer_aspect - a) <= 0.05,
                       "the watch page's aspect reaching the server")
            assert "orange: the agent (dpmp)" in watch.inner_text("#herding-hud")
            watch.wait_for_function("document.querySelector('canvas') !== null")
            if SHOTS:
                watch.wait_for_timeout(1500)  # for the picture only: viser fades its scene in
                shot(watch, "watch")
            page.goto(base + f"/experimenter?token={TOKEN}")
            page.wait_for_selector("#studies tbody tr")
            page.wait_for_selector("#visits tbody tr")  # each visit: step, trials of planned
            assert ": play" in page.inner_text("#visits tbody")
            assert page.inner_text("#studies tbody").count(base + "/study/") == 2
            shot(page, "experimenter")
            watch.close()
            page.close()


def test_a_reload_mid_trial_rejoins_the_running_trial(browser, tmp_path):
    # A trial and a grace period far longer than a reload on a loaded machine; the test ends
    # the trial itself once the reloaded page is back in it.
    app = study_app(tmp_path, study_files(tmp_path, one_block(3600.0)), grace_s=600.0)
    with serving(app) as base:
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.goto(link(base, "R1"))
        page.wait_for_url("**/play/**", timeout=60e3)
        wait_state(page, "ready")
        page.keyboard.press("Space")
        session = session_of(app, "running")
        frames_before = session.status().get("frame", 0)
        page.reload()
        status = wait_state(page, "running")
        assert status["trial"] == 1 and status["frame"] > frames_before
        assert session.state == "running" and session.recordings == []  # the same trial
        session.close()  # ends the trial (kept, aborted: "the server shut down")
        page.close()
    (path,) = sorted((tmp_path / "recordings").rglob("*.jsonl.gz"))
    trial = read_trial(path)
    assert trial.outcome["abort_reason"] == "the server shut down"
    assert trial.frames > frames_before and session.recordings == [str(path)]


def test_a_second_tab_takes_over_and_the_first_says_so(browser, tmp_path):
    # A trial and a grace period far longer than the test on a loaded machine (a 10 s trial
    # once ended before the key press arrived; a 2 s grace can pass between the second tab's
    # scene stream taking the seat and its play socket arriving): the test ends the trial.
    app = study_app(tmp_path, study_files(tmp_path, one_block(3600.0)), grace_s=600.0)
    with serving(app) as base:
        tabs = browser.new_context(viewport={"width": 1280, "height": 720})  # one browser
        first = tabs.new_page()
        first.goto(link(base, "T1"))
        first.wait_for_url("**/play/**", timeout=60e3)
        wait_state(first, "ready")
        first.keyboard.press("Space")
        session = session_of(app, "running")
        second = tabs.new_page()  # the same study link, in another tab
        second.goto(link(base, "T1"))
        second.wait_for_url("**/play/**", timeout=60e3, wait_until="commit")
        wait_state(second, "running")
        first.wait_for_selector("text=opened in another tab", timeout=30e3)
        # its scene socket (viser's, in a worker) stops asking to reconnect (issue 21)
        first.wait_for_function("window.herding.sceneStopped", timeout=30e3)
        assert first.evaluate("window.herding.sceneWorkers") >= 1
        shot(first, "taken-over")
        elsewhere = browser.new_page(viewport={"width": 1280, "height": 720})
        elsewhere.goto(link(base, "T1"))  # another browser: the visit is not its
        elsewhere.wait_for_selector("text=contact the experimenter", timeout=60e3)
        assert "cannot go on in this browser" in elsewhere.inner_text("h1")
        assert "/play/" not in elsewhere.url
        shot(elsewhere, "open-elsewhere")
        elsewhere.close()
        first.close()  # closing the old tab stops nothing
        second.keyboard.down("KeyD")
        wait_until(lambda: "right" in session.seats[0].human.input.keys, "the key press")
        second.keyboard.up("KeyD")
        assert session.state == "running" and session.recordings == []  # the same trial
        session.close()  # ends the trial (kept, aborted: "the server shut down")
        tabs.close()
    (path,) = sorted((tmp_path / "recordings").rglob("*.jsonl.gz"))
    trial = read_trial(path)
    assert trial.outcome["abort_reason"] == "the server shut down"
    assert session.recordings == [str(path)]
    assert any(e["kind"] == "key" and e["key"] == "right" for e in trial.inputs)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(protocol: Path, recordings: Path, port: int) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--partner", "dpmp",
         "--protocol", str(protocol), "--recordings", str(recordings), "--countdown", "0.3",
         "--token", TOKEN], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        if line.startswith("Open "):
            return proc
    raise AssertionError("the server did not start")


def test_a_server_killed_mid_trial_resumes_at_the_next_unplayed_trial(browser, tmp_path):
    protocol = tmp_path / "study.toml"
    protocol.write_text(study_files(tmp_path, one_block(30.0, trials=3)), encoding="utf-8")
    rec, port = tmp_path / "rec", _free_port()
    base = f"http://127.0.0.1:{port}"
    proc = _serve(protocol, rec, port)
    try:
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.goto(link(base, "K1"))
        page.wait_for_url("**/play/**", timeout=60e3)
        first_url = page.url
        wait_state(page, "ready")
        page.keyboard.press("Space")
        wait_state(page, "running")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        page.wait_for_selector("text=Reconnecting automatically", timeout=30e3)
        shot(page, "connection-lost")
        proc = _serve(protocol, rec, port)
        # the page reconnects, finds its session gone, and goes back to the study link,
        # which opens the next unplayed trial
        page.wait_for_function(f"location.href !== {json.dumps(first_url)} && "
                               "location.pathname.startsWith('/play/')", timeout=60e3)
        status = wait_state(page, "ready")
        assert (status["trial"], status["of"]) == (2, 3)
        assert "trial 1 was lost" in page.inner_text("#herding-panel")  # said (issue 21)
        page.close()
    finally:
        proc.kill()
        proc.wait(timeout=10)
    record = json.loads((rec / "K1" / "visit-web-study.json").read_text())
    assert [t["seed"] for t in record["trials"]] == [400]
    rows = list_recordings(rec)
    assert [(r["seed"], r["status"]) for r in rows] == [(400, "incomplete")]


def test_the_viser_panel_is_absent_and_the_camera_fixed_whatever_is_pressed(browser, tmp_path):
    app = study_app(tmp_path, study_files(tmp_path, one_block(6.0)))
    with serving(app) as base:
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.goto(link(base, "V1"))
        page.wait_for_url("**/play/**", timeout=60e3)
        wait_state(page, "ready")
        page.wait_for_function("document.querySelector('canvas') !== null", timeout=60e3)
        page.wait_for_function("window.herding.view && window.herding.view.height > 0",
                               timeout=60e3)
        before: dict[int, np.ndarray] = {}

        def aimed() -> bool:  # every tab has reported the camera the server aimed: kept
            cams = {cid: np.array(c.camera.position)
                    for cid, c in app.state.coplay.viser.get_clients().items()}
            if cams and all(abs(p[0]) < 1e-6 and abs(p[1] - camera_centre_y(p[2])) < 1e-6
                            for p in cams.values()):
                before.update(cams)  # the cameras as they were when all were aimed
                return True
            return False

        wait_until(aimed, "the tab reporting the aimed camera")
        visible = page.evaluate("""() => [...document.querySelectorAll(
            '.mantine-Paper-root, .mantine-Notifications-root, button, input, a')]
            .filter((e) => e.id !== 'herding-start' && e.offsetParent !== null).length""")
        assert visible == 0  # nothing of viser's to press: no panel, no button, no link
        page.keyboard.press("Space")
        session_of(app, "running")
        for key in ("KeyQ", "KeyE", "KeyR", "KeyF", "KeyW", "ArrowLeft", "PageUp", "PageDown",
                    "Shift+KeyW", "Control+KeyA", "Tab", "Escape", "Home", "Digit1"):
            page.keyboard.press(key)
        box = page.locator("canvas").first.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx, cy)
        page.mouse.wheel(0, 600)
        for button in ("left", "right", "middle"):
            page.mouse.down(button=button)
            page.mouse.move(cx + 200, cy + 120, steps=5)
            page.mouse.up(button=button)
        page.mouse.dblclick(cx, cy)
        page.mouse.click(box["x"] + box["width"] - 20, box["y"] + box["height"] - 20)
        page.wait_for_function("window.herding.status.state === 'feedback'", timeout=60e3)
        after = {cid: np.array(c.camera.position)
                 for cid, c in app.state.coplay.viser.get_clients().items()}
        assert before.keys() == after.keys()
        for cid, pos in after.items():
            assert np.allclose(pos, before[cid], atol=1e-6), "the camera moved"
        page.close()
