"""Devices and colours (issue 21): a phone on a study that admits no phone is told so before
the consent, in plain words, and nothing is recorded as consented; where phones are admitted,
the play page fits a 390×844 touch screen (every status field readable, touch wording, the
field turned to fill the screen, taps steering where they land, the questionnaire's scale in
one row); and the colours drawn on the canvas are the ones ``server.scene.COLOURS`` declares
(and the shipped instructions name). In headless Chromium (Debian's ``chromium``, driven by
playwright, as tests/web/test_browser.py does it), with playwright's phone emulation; one browser
and one server for the file. With ``HERDING_SCREENS=1`` the phone's play page is also saved
under ``runs/screens/``.

Skipped where no Chromium is installed (tests/web/test_browser.py's ``browser``), except in CI
(``CI=true``), where it must run.
"""

from __future__ import annotations

import io
import json
import os
import re
from typing import TYPE_CHECKING

import numpy as np
import pytest

from herding.config import preset
from server.app import create_app
from server.protocol import ProtocolError, load_protocol
from server.run import serving
from server.scene import BOTTOM_BAND, COLOURS, PORTRAIT_BANDS, TOP_BAND, fit
from server.visit import visit_path
from tests.helpers import ROOT
from tests.serverkit import check_partner, options, protocol, start_session, wait_until
from tests.web import test_browser  # skips this file where there is no Chromium

if TYPE_CHECKING:
    from playwright.sync_api import Page

PHONE = {"viewport": {"width": 390, "height": 844}, "has_touch": True, "is_mobile": True,
         "device_scale_factor": 1}
"""A phone as playwright emulates one: the tester's 390×844 touch screen."""
TOLERANCE = 12
"""How far, per channel of 0–255, a sampled colour may be from the declared one."""
SCREENS = ROOT / "runs" / "screens"
SHOTS = os.environ.get("HERDING_SCREENS") == "1"


def study(name: str, devices: str) -> str:
    """A one-block study protocol with a consent page, admitting ``devices`` (TOML list)."""
    return (f'name = "{name}"\nconsent = "consent.md"\ndevices = {devices}\n'
            '[[block]]\nname = "b"\npartner = "still"\ntrials = 1\nseed = 3\n'
            'set = { trial_length_s = 3600.0 }\n')


# ---------------------------------------------------------------- without a browser

def test_a_protocol_names_the_devices_it_admits_and_a_bad_name_is_refused(tmp_path):
    path = tmp_path / "p.toml"
    body = '[[block]]\nname = "a"\npartner = "still"\ntrials = 1\n'
    path.write_text('name = "p"\n' + body, encoding="utf-8")
    assert load_protocol(path, check_partner).devices == ("desktop",)
    path.write_text('name = "p"\ndevices = ["phone", "desktop"]\n' + body, encoding="utf-8")
    assert load_protocol(path, check_partner).devices == ("phone", "desktop")
    for bad, said in [('["desktop", "mobile"]', "'desktop', 'tablet' or 'phone' (got 'mobile')"),
                      ("[]", "at least 1 item"), ('"phone"', "valid list"),
                      ('["phone", "phone"]', "each device at most once")]:
        path.write_text(f'name = "p"\ndevices = {bad}\n' + body, encoding="utf-8")
        with pytest.raises(ProtocolError, match=re.escape(said)) as err:
            load_protocol(path, check_partner)
        assert str(err.value).startswith(f"{path}: devices")


def test_a_portrait_view_turns_the_field_and_shows_it_larger():
    config = preset("paper")
    for aspect in (390 / 844, 0.75):
        turned, unturned = fit(config, aspect), fit(config, 1 / aspect)
        assert turned.turned and turned.up == (-1.0, 0.0) and not unturned.turned
        # metres per view height: the turned field needs less (it is drawn larger)
        half = np.tan(np.radians(8) / 2)
        scale_turned = 1 / (2 * turned.height * half)
        top, bottom = PORTRAIT_BANDS
        room = (1 - top - bottom) / config.field_width  # of the view's height, per metre
        assert scale_turned * config.field_width <= (1 - top - bottom) + 1e-9
        assert scale_turned >= min(room, aspect / config.field_height) / 1.08 - 1e-9
    wide = fit(config, 16 / 9)
    assert wide.up == (0.0, 1.0) and wide.centre[0] == 0 and wide.centre[1] < 0
    assert TOP_BAND + BOTTOM_BAND > sum(PORTRAIT_BANDS)


def test_the_shipped_instructions_name_the_colours_the_scene_draws():
    folder = ROOT / "server" / "protocols"
    text = (folder / "instructions-1.md").read_text(encoding="utf-8")
    for role in ("you", "partner", "ring", "target", "region"):
        assert COLOURS[role].word in text, role
    assert not re.search(r"(?<!dark )grey|yellow|cyan", text)
    web = ROOT / "web"
    for page in [folder / "instructions-1.md", *web.glob("*.html"), web / "play.js"]:
        said = page.read_text(encoding="utf-8").lower()
        said = re.sub(r"<svg.*?</svg>|#[0-9a-f]{3,6}\b", "", said, flags=re.S)  # no pictures
        for word in re.findall(r"\b(?:dark )?(?:grey|gray|yellow|cyan|orange|blue|green|red|"
                               r"purple|pink|white|black)\b", said):
            assert word in {c.word for c in COLOURS.values()}, (page.name, word)
    picture = (folder / "field.svg").read_text(encoding="utf-8")
    declared = {"#{:02x}{:02x}{:02x}".format(*c.rgb) for c in COLOURS.values()}
    assert set(re.findall(r'(?:fill|stroke)="(#[0-9a-f]{6})"', picture)) <= declared


# ---------------------------------------------------------------- in the browser

@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """One server: a desktop-only study, a study that admits phones, and a play protocol."""
    folder = tmp_path_factory.mktemp("devices")
    (folder / "consent.md").write_text("# Taking part\n\nDo you agree?\n", encoding="utf-8")
    texts = [study("desk", '["desktop"]'), study("pocket", '["desktop", "phone"]'),
             protocol("still", 1, 3600.0)]
    opts = options(folder, [])
    for i, text in enumerate(texts):
        path = folder / f"study{i}.toml"
        path.write_text(text, encoding="utf-8")
        opts.protocols.append(load_protocol(path, check_partner))
    app = create_app(opts)
    with serving(app) as base:
        yield base, opts, app


browser = test_browser.browser
"""The file's one browser (a fixture)."""


@pytest.fixture()
def phone(browser):
    context = browser.new_context(**PHONE)
    yield context.new_page()
    context.close()


def view_kind(page: Page, kind: str) -> dict:
    page.wait_for_function(f"window.visit.view && window.visit.view.kind === '{kind}'",
                           timeout=60e3)
    return page.evaluate("window.visit.view")


def test_a_phone_is_told_before_the_consent_that_the_study_needs_a_computer(phone, live):
    base, opts, _ = live
    phone.goto(base + "/study/desk?participant=PH1")
    view_kind(phone, "device")
    said = phone.inner_text("#visit")
    assert "This study does not run on this device" in said
    assert "cannot be done on a phone" in said and "a computer (a desktop or a laptop)" in said
    assert "Nothing has been recorded" in said
    assert phone.locator("#actions button").count() == 0  # no consent to give
    # the server refuses a consent from a phone all the same, and records none
    status = phone.evaluate("""async () => (await fetch('/api/study/desk/consent', {
        method: 'POST', headers: {'Content-Type': 'application/json'},
        body: JSON.stringify({participant: 'PH1', accept: true, device: 'phone'})})).status""")
    assert status == 409
    record = json.loads(visit_path(opts.recordings, "desk", "PH1").read_text())
    assert record["consent"] is None and record["owner"] is None and record["step"] == 0
    # a study that admits phones shows its consent, and keeps the device with it
    phone.goto(base + "/study/pocket?participant=PH2")
    view_kind(phone, "consent")
    phone.get_by_text("I agree to take part").click()
    wait_until(lambda: json.loads(visit_path(opts.recordings, "pocket", "PH2").read_text())
               .get("consent") == "accepted", "the consent written")
    record = json.loads(visit_path(opts.recordings, "pocket", "PH2").read_text())
    assert record["device"] == "phone"


def project(view: dict, canvas: dict, xy) -> tuple[float, float]:
    """A world point, m, as a pixel of the canvas (its own top-left origin)."""
    half = view["height"] * np.tan(view["fov"] / 2)
    px = canvas["height"] / (2 * half)
    up = np.array(view["up"])
    right = np.array([up[1], -up[0]])
    d = np.asarray(xy, dtype=float) - np.array(view["centre"])
    return canvas["width"] / 2 + d @ right * px, canvas["height"] / 2 - d @ up * px


def open_play(page: Page, live, participant: str) -> tuple:
    """Start a session of the play protocol, open its page at one pixel per CSS pixel, and
    wait for its scene: (the server's session, the page's view, the canvas's box)."""
    base, _, app = live
    session = start_session(base, participant=participant, protocol="short")
    page.goto(base + session["play_url"] + "&fixedDpr=1")
    page.wait_for_function("window.herding && window.herding.status && window.herding.status"
                           ".state === 'ready' && window.herding.view && window.herding.view"
                           ".height > 0 && document.querySelector('canvas')", timeout=60e3)
    canvas = page.evaluate("(() => { const r = document.querySelector('canvas')"
                           ".getBoundingClientRect(); return {left: r.left, top: r.top, "
                           "width: r.width, height: r.height}; })()")
    return (app.state.coplay.sessions[session["id"]], page.evaluate("window.herding.view"),
            canvas)


def test_a_phone_plays_on_a_layout_that_fits_in_the_declared_colours(phone, live):
    live_session, view, canvas = open_play(phone, live, "PH3")
    assert view["turned"] and phone.evaluate("window.herding.touch")
    panel = phone.inner_text("#herding-panel")
    assert "touching the field" in panel and "W A S D" not in panel and "Space" not in panel
    config = live_session.config
    corners = [project(view, canvas, (sx * config.field_width / 2, sy * config.field_height / 2))
               for sx in (-1, 1) for sy in (-1, 1)]
    xs, ys = [c[0] for c in corners], [c[1] for c in corners]
    top, bottom = PORTRAIT_BANDS
    assert min(xs) >= 0 and max(xs) <= canvas["width"]
    assert min(ys) >= top * canvas["height"] - 1 and max(ys) <= (1 - bottom) * canvas["height"] + 1
    long_side = max(ys) - min(ys)
    assert long_side >= 560, f"the field's long side is {long_side:.0f} px"  # was 362

    # the colours, where the server puts each disc (the ready state holds still)
    world = live_session._world
    marked = set(live_session.marked_herders(0))
    image = _drawn(phone, view, canvas, world.herder_pos[0][min(marked)])
    drawn: dict[str, list] = {}
    for i, xy in enumerate(world.herder_pos[0]):
        role = "you" if i in marked else "partner"
        drawn.setdefault(role, []).append(_at(image, view, canvas, xy))
    for xy in world.target_pos[0]:
        inside = np.hypot(xy[0] - config.region_x, xy[1] - config.region_y) < config.region_radius
        drawn.setdefault("target_inside" if inside else "target", []).append(
            _at(image, view, canvas, xy))
    ring = _nearest(image, project(view, canvas, (config.region_x + config.region_radius,
                                                  config.region_y)), COLOURS["region"].rgb)
    drawn["region"] = [ring]
    colours, counts = np.unique(image.reshape(-1, 3), axis=0, return_counts=True)
    drawn["field"] = [tuple(int(c) for c in colours[np.argmax(counts)])]
    print("sampled colours:", drawn)
    for role, samples in drawn.items():
        for got in samples:
            assert np.abs(np.array(got, int) - COLOURS[role].rgb).max() <= TOLERANCE, \
                f"{role}: drew {tuple(got)}, declared {COLOURS[role].rgb}"

    # started with a tap; every status field shows whole, in the top band
    phone.tap("#herding-start")
    phone.wait_for_function("window.herding.status.state === 'running' && "
                            "document.querySelector('#herding-hud [data-field=held]')",
                            timeout=60e3)
    _status_fields_whole(phone, 390, 844, top)
    _shot(phone, "devices-phone-play")

    # a press on the turned field steers to the point under it
    target = (0.5, -0.2)
    x, y = project(view, canvas, target)
    phone.mouse.move(canvas["left"] + x, canvas["top"] + y)
    phone.mouse.down()
    pointer = live_session.seats[0].human.input

    def pressed() -> bool:
        return pointer.pointer is not None and np.hypot(pointer.pointer[0] - target[0],
                                                        pointer.pointer[1] - target[1]) < 0.01
    wait_until(pressed, "the pointer at the pressed point")
    phone.mouse.up()
    live_session.close()


def test_a_running_trials_frames_move_the_discs_where_the_server_has_them(browser, live):
    """A trial's frames reach the tab straight from the relay, not through viser's own
    messages (``server.viser_wire``): the person's herder, held against the right wall by the
    D key, is drawn there, and no longer where it started."""
    page = browser.new_page(viewport={"width": 900, "height": 520})
    live_session, view, canvas = open_play(page, live, "FR1")
    try:
        start = live_session._world.herder_pos[0][0].copy()
        _drawn(page, view, canvas, start)  # drawn where it starts (the drawing's own positions)
        page.keyboard.press("Space")
        wait_until(lambda: live_session.state == "running", "the trial running")
        page.keyboard.down("KeyD")
        wall = live_session.config.field_width / 2 - live_session.config.herder_radius
        wait_until(lambda: live_session._world.herder_pos[0][0][0] >= wall - 1e-9,
                   "the herder at the right wall")
        at_wall = live_session._world.herder_pos[0][0].copy()
        image = _drawn(page, view, canvas, at_wall)
        drawn = _at(image, view, canvas, at_wall)
        assert np.abs(np.array(drawn, int) - COLOURS["you"].rgb).max() <= TOLERANCE, drawn
        left = _at(image, view, canvas, start)
        assert np.abs(np.array(left, int) - COLOURS["you"].rgb).max() > TOLERANCE, left
    finally:  # the module's server goes on to the next test: end this 3600-s trial
        live_session.close()
        page.close()


def test_a_phone_held_sideways_shows_every_status_field_whole(browser, live):
    base, _, app = live
    context = browser.new_context(**{**PHONE, "viewport": {"width": 844, "height": 390}})
    page = context.new_page()
    session = start_session(base, participant="PH5", protocol="short")
    page.goto(base + session["play_url"] + "&fixedDpr=0.25")
    page.wait_for_function("window.herding && window.herding.status && window.herding.status"
                           ".state === 'ready' && window.herding.view", timeout=60e3)
    assert not page.evaluate("window.herding.view.turned")
    page.tap("#herding-start")
    page.wait_for_function("window.herding.status.state === 'running' && "
                           "document.querySelector('#herding-hud [data-field=held]')",
                           timeout=60e3)
    _status_fields_whole(page, 844, 390, TOP_BAND)
    _shot(page, "devices-phone-sideways-play")
    app.state.coplay.sessions[session["id"]].close()
    context.close()


def _status_fields_whole(page: Page, width: int, height: int, band: float) -> None:
    """Every field of the status bar shows whole: inside the bar, the bar not clipped, inside
    the view and above the field (within the top ``band`` of the view's height)."""
    boxes = page.evaluate("""() => {
      const hud = document.getElementById('herding-hud'), box = (e) => {
        const r = e.getBoundingClientRect();
        return {left: r.left, right: r.right, top: r.top, bottom: r.bottom}; };
      return {hud: box(hud), clipped: hud.scrollHeight > hud.clientHeight + 1 ||
                hud.scrollWidth > hud.clientWidth + 1,
              fields: Object.fromEntries([...hud.querySelectorAll('span')].map(
                (s) => [s.dataset.field, box(s)]))}; }""")
    assert set(boxes["fields"]) == {"trial", "time", "inside", "held", "connection"}
    assert not boxes["clipped"], boxes
    hud = boxes["hud"]
    assert hud["left"] >= 0 and hud["right"] <= width and hud["top"] >= 0
    assert hud["bottom"] <= band * height + 1, hud  # above the field
    for name, b in boxes["fields"].items():
        assert b["left"] >= hud["left"] - 0.5 and b["right"] <= hud["right"] + 0.5, name
        assert b["top"] >= hud["top"] - 0.5 and b["bottom"] <= hud["bottom"] + 0.5, name


def test_the_questionnaire_scale_stays_in_one_row_on_a_phone(phone, live):
    base = live[0]
    questions = {"kind": "questions", "step": 2, "steps": 4, "questions": [
        {"id": "humanlike", "text": "My partner felt human-like.", "kind": "likert",
         "points": 7, "low": "Strongly disagree", "high": "Strongly agree", "required": True}]}
    phone.route("**/api/study/pocket/visit", lambda route: route.fulfill(
        status=200, content_type="application/json", body=json.dumps(questions)))
    phone.goto(base + "/study/pocket?participant=PH4")
    view_kind(phone, "questions")
    tops = phone.evaluate("[...document.querySelectorAll('.likert label')].map((l) => {"
                          "const r = l.getBoundingClientRect(); return [r.top, r.right]; })")
    assert len(tops) == 7
    assert max(t for t, _ in tops) - min(t for t, _ in tops) < 1, tops
    assert max(r for _, r in tops) <= 390
    labels = phone.evaluate("[...document.querySelectorAll('.likert span')].map((s) => "
                            "s.getBoundingClientRect().bottom)")
    assert max(labels) <= min(t for t, _ in tops) + 1  # the words above the points


def _drawn(page: Page, view: dict, canvas: dict, xy) -> np.ndarray:
    """The canvas, (H, W, 3) uint8 at one pixel per CSS pixel, once the scene is drawn (the
    world point ``xy``, a disc, no longer shows the background): viser's client draws a
    moment after it connects."""
    from PIL import Image

    image = np.zeros((0, 0, 3), np.uint8)

    def disc_shown() -> bool:
        nonlocal image
        png = page.locator("canvas").first.screenshot()
        image = np.array(Image.open(io.BytesIO(png)).convert("RGB"))
        return _at(image, view, canvas, xy) != COLOURS["field"].rgb

    wait_until(disc_shown, "the scene drawn")
    return image


def _at(image: np.ndarray, view: dict, canvas: dict, xy) -> tuple[int, ...]:
    """The colour at a world point: the median of the 3×3 pixels there."""
    x, y = project(view, canvas, xy)
    i, j = round(float(y)), round(float(x))
    patch = image[i - 1:i + 2, j - 1:j + 2].reshape(-1, 3)
    return tuple(int(c) for c in np.median(patch, 0))


def _nearest(image: np.ndarray, at: tuple[float, float], rgb) -> tuple[int, ...]:
    """Of the 7×7 pixels around ``at``, the one nearest ``rgb`` (a line a pixel or two wide,
    its edges blended with the field)."""
    i, j = round(float(at[1])), round(float(at[0]))
    patch = image[i - 3:i + 4, j - 3:j + 4].reshape(-1, 3).astype(int)
    return tuple(int(c) for c in patch[np.argmin(np.abs(patch - rgb).max(1))])


def _shot(page: Page, name: str) -> None:
    """Save the page as runs/screens/NAME.png, when ``HERDING_SCREENS=1``."""
    if SHOTS:
        SCREENS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SCREENS / f"{name}.png"))
