"""End to end in headless Chromium (Debian's ``chromium``, driven by playwright): a person
plays with an agent, and two people play together.

Skipped where no Chromium is installed, except in CI (``CI=true``), where it must run.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from herding.record import read_trial
from server.app import create_app
from server.run import serving
from server.scene import camera_centre_y
from tests.serverkit import (
    WAIT_S,
    human_protocol,
    options,
    protocol,
    start_session,
    wait_until,
)

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--no-first-run", "--disable-component-update",
         "--disable-sync"]
VIEWPORT = {"width": 900, "height": 520}

if not CHROMIUM.exists() or not __import__("importlib").util.find_spec("playwright"):
    if os.environ.get("CI") == "true":
        raise RuntimeError("CI needs Debian's chromium and the playwright package "
                           "(.ci/run installs both)")
    pytest.skip("no /usr/bin/chromium or playwright here", allow_module_level=True)

from playwright.sync_api import Page, sync_playwright  # noqa: E402


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield b
        b.close()


def start(page: Page, base: str, participant: str, protocol: str) -> None:
    """Start a run of the protocol as the experimenter does and open its play page."""
    session = start_session(base, participant=participant, protocol=protocol)
    page.goto(base + session["play_url"] + "&fixedDpr=0.25")  # software WebGL is slow
    page.wait_for_url("**/play/**")


def go_on_at_the_end(page: Page) -> None:
    """The last trial's outcome is shown; Space goes on to the end page."""
    page.wait_for_function("window.herding.status && window.herding.status.last && "
                           "window.herding.status.state === 'feedback'", timeout=60e3)
    page.keyboard.press("Space")


def wait_state(page: Page, state: str, timeout_s: float = 30) -> None:
    page.wait_for_function(f"window.herding && window.herding.status && "
                           f"window.herding.status.state === '{state}'", timeout=timeout_s * 1e3)


def wait_running(app, timeout_s: float = 30) -> None:
    """Until the server's (only) session runs its trial: the pages learn it later, since
    software WebGL keeps their event loops busy."""
    (session,) = app.state.coplay.sessions.values()
    deadline = time.monotonic() + timeout_s
    while session.state != "running":
        assert time.monotonic() < deadline, f"the trial did not start ({session.state})"
        time.sleep(0.01)


def hold(page: Page, app, key: str, direction: str, frames: int) -> None:
    """Press ``key`` until the server has held ``direction`` for ``frames`` frames of the
    trial, then let it go and wait for the release to reach the server (never a sleep: a
    loaded machine's page can bunch a press and its release)."""
    (session,) = app.state.coplay.sessions.values()

    def keys() -> set[str]:
        return session.seats[0].human.input.keys

    page.keyboard.down(key)
    wait_until(lambda: direction in keys(), f"{direction} held at the server")
    pressed = session.status()["frame"]
    wait_until(lambda: session.status().get("frame", 0) >= pressed + frames,
               f"{frames} frames with {direction} held")
    page.keyboard.up(key)
    wait_until(lambda: direction not in keys(), f"{direction} let go at the server")


def cameras(app) -> dict[int, np.ndarray]:
    return {cid: np.array(c.camera.position) for cid, c in
            app.state.coplay.viser.get_clients().items()}


def test_a_person_plays_with_an_agent_and_the_trial_is_recorded(browser, tmp_path):
    opts = options(tmp_path, [protocol("ts", 1, 8.0)],
                   countdown_s=0.5)
    app = create_app(opts)
    with serving(app) as base:
        page = browser.new_page(viewport=VIEWPORT)
        start(page, base, "P01", "short")
        wait_state(page, "ready")
        page.wait_for_function("window.herding.view && window.herding.view.height > 0",
                               timeout=30e3)
        page.wait_for_function("document.querySelector('canvas') !== null", timeout=30e3)
        assert "Start" in page.inner_text("#herding-panel")
        time.sleep(1.0)  # the tab reports its camera
        before = cameras(app)
        assert len(before) == 1
        (cam,) = before.values()
        # straight down, the field's centre midway between the display and the panel
        assert cam[0] == pytest.approx(0, abs=1e-6) and cam[2] > 1
        assert cam[1] == pytest.approx(camera_centre_y(cam[2]), abs=1e-6) and cam[1] < 0

        page.keyboard.press("Space")
        wait_running(app)
        hold(page, app, "KeyD", "right", 30)
        hold(page, app, "ArrowUp", "up", 20)
        for k in ("KeyQ", "KeyE", "KeyW", "ArrowLeft"):  # keys viser's camera would take
            page.keyboard.press(k)
        box = page.locator("canvas").first.bounding_box()
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.wheel(0, 400)       # zoom, if it were let through
        assert "Time left" in page.inner_text("#herding-hud")
        go_on_at_the_end(page)
        page.wait_for_url("**/end", timeout=30e3)
        assert "Thank you" in page.inner_text("body")
        for cid, pos in cameras(app).items():
            assert np.allclose(pos, before[cid], atol=1e-6), "the camera moved"
        page.close()

    (path,) = sorted(opts.recordings.rglob("*.jsonl.gz"))
    trial = read_trial(path)
    assert trial.frames == 401 and trial.outcome["ended"] in ("time limit", "success")
    assert trial.drivers[1]["name"] == "ts" and trial.drivers[1]["sha256"]
    keys = [(e["key"], e["down"]) for e in trial.inputs if e["kind"] == "key"]
    assert keys[:4] == [("right", True), ("right", False), ("up", True), ("up", False)]
    events = [e for e in trial.inputs if e["kind"] == "key"]
    right = events[1]["k"] - events[0]["k"]
    up = events[3]["k"] - events[2]["k"]
    h = trial.herder_pos[:, 0]
    start_k = events[0]["k"]
    # the herder went right at 1 m/s while D was held (up to the wall), then up while the
    # arrow was held
    wall = 0.9 - 0.015
    x0, y0 = h[start_k, 0], h[events[2]["k"], 1]
    assert h[events[1]["k"] + 1, 0] == pytest.approx(min(x0 + 0.02 * right, wall), abs=1e-9)
    assert h[events[3]["k"] + 1, 1] == pytest.approx(min(y0 + 0.02 * up, 0.5 - 0.015),
                                                     abs=1e-9)
    assert right >= 20 and up >= 10
    assert np.all(h[events[3]["k"] + 1:events[4]["k"] + 1 if len(events) > 4 else None, 1]
                  == h[events[3]["k"] + 1, 1])  # it stopped when the key was released


def test_two_people_play_together_in_two_pages(browser, tmp_path):
    # Two pages drawing WebGL in software share 2 cores and react slowly, the more so on a
    # loaded machine (a 12 s trial once ended before the key releases arrived): the trial is
    # far longer than the test, which waits on each key reaching the server and then ends it.
    opts = options(tmp_path, [human_protocol(3600.0)], countdown_s=0.5)
    app = create_app(opts)
    with serving(app) as base:
        first = browser.new_page(viewport=VIEWPORT)
        start(first, base, "P01", "pair")
        wait_state(first, "waiting")
        code = first.evaluate("window.herding.status.code")
        said = first.inner_text("#herding-panel")
        assert code and code in said and f"{base}/ and join" in said  # the address to type

        second = browser.new_page(viewport=VIEWPORT)
        second.goto(base + "/?fixedDpr=0.25")
        second.fill("#join-participant", "P02")
        second.fill("#code", code)
        second.click("#join-go")
        second.wait_for_url("**/play/**seat=1**")
        for page in (first, second):
            wait_state(page, "ready")
        first.keyboard.press("Space")
        first.wait_for_function("window.herding.status.ready.includes(0)")
        second.keyboard.press("Space")
        wait_running(app, timeout_s=WAIT_S)
        (session,) = app.state.coplay.sessions.values()
        held = [lambda h=h: session.seats[h].human.input.keys for h in (0, 1)]
        first.keyboard.down("KeyS")     # herder 0 (bottom) goes down to its wall...
        second.keyboard.down("KeyW")    # ...and herder 1 (top) up to its own
        wait_until(lambda: "down" in held[0]() and "up" in held[1](), "both key presses")
        pressed = session.status()["frame"]
        wait_until(lambda: session.status()["frame"] > pressed + 30, "0.6 s more of the trial")
        first.keyboard.up("KeyS")
        second.keyboard.up("KeyW")
        wait_until(lambda: not held[0]() and not held[1](), "both key releases")
        session.close()  # ends the trial (kept, aborted: "the server shut down")
        for page in (first, second):
            page.close()

    (path,) = sorted(opts.recordings.rglob("*.jsonl.gz"))
    trial = read_trial(path)
    assert [d["name"] for d in trial.drivers] == ["human", "human"]
    assert trial.meta["participants"] == ["P01", "P02"]
    by_herder = {h: [(e["key"], e["down"]) for e in trial.inputs
                     if e["kind"] == "key" and e["herder"] == h] for h in (0, 1)}
    assert by_herder == {0: [("down", True), ("down", False)], 1: [("up", True), ("up", False)]}
    moved = trial.herder_pos[-1] - trial.herder_pos[0]
    assert moved[0, 1] < -0.2 and moved[1, 1] > 0.2  # (each to its wall: 0.235 m)
    assert moved[0, 0] == 0.0 and moved[1, 0] == 0.0


def test_the_tab_draws_the_trial_as_it_goes(browser, tmp_path):
    """The frames the server writes straight into the tab's websocket (``server.viser_wire``:
    a stored zstd document and the discs' arrays) are read by viser's own client in the
    browser: the field's picture changes while the trial runs (with every page element over
    the canvas hidden, only the discs can change it)."""
    from io import BytesIO

    from PIL import Image

    opts = options(tmp_path, [protocol("dpmp", 1, 8.0)], countdown_s=0.5)
    app = create_app(opts)
    with serving(app) as base:
        page = browser.new_page(viewport=VIEWPORT)
        start(page, base, "P01", "short")
        wait_state(page, "ready")
        page.wait_for_function("document.querySelector('canvas') !== null", timeout=30e3)
        page.add_style_tag(content="body * { visibility: hidden !important; } "
                           "canvas { visibility: visible !important; }")
        canvas = page.locator("canvas").first

        def picture() -> np.ndarray:
            shot = Image.open(BytesIO(canvas.screenshot(animations="disabled")))
            return np.asarray(shot.convert("RGB"), dtype=np.int16)

        # until the drawing has settled (the scene arrives in several messages): two pictures
        # in a row alike, with nothing moving before the trial starts
        still = [picture(), picture()]
        for _ in range(60):
            if np.array_equal(*still):
                break
            still = [still[1], picture()]
        assert np.array_equal(*still), "the picture never settled with nothing moving"
        page.keyboard.press("Space")
        wait_running(app)
        hold(page, app, "KeyD", "right", 25)
        moved = picture()
        page.close()
    changed = np.abs(moved - still[0]).max(-1) > 40
    assert changed.sum() > 20, "the discs did not move on the page"
