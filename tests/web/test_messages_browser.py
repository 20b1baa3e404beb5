"""The play page's texts (web/play.js) as a participant and the experimenter read them
(issue 21, item 7), in headless Chromium with no server: the page is served by the test
and its socket is a stand-in the test speaks through, so each status the server can send
is shown at once. The countdown says its seconds, a time-out how many targets were inside,
a trial stopped after the grace period is said once, and a watch page whose session ended
says so and opens the same participant's next session."""

from __future__ import annotations

import json
from typing import Any

from tests.helpers import ROOT
from tests.web.test_study_browser import browser  # noqa: F401  (the module's Chromium)

PLAY_JS = (ROOT / "web" / "play.js").read_text(encoding="utf-8")
HOST = "http://harness.test"
FAKE_SOCKET = """
window.sockets = [];
window.WebSocket = class {
  constructor(url) { this.url = url; this.readyState = 0; window.sockets.push(this);
    setTimeout(() => { this.readyState = 1; this.onopen && this.onopen(); }, 0); }
  send() {}
  close() {}
};
window.WebSocket.OPEN = 1;
"""
STATUS: dict[str, Any] = {
    "type": "status", "trial": 1, "of": 2, "practice": False, "partner": "still",
    "last": False, "after": "/end", "grace_s": 10, "away": [], "waiting_for": [], "ready": [],
    "code": None, "outcome": None, "notice": None}


def harness(browser, path: str, api: dict[str, Any] | None = None):  # noqa: F811
    """A page at ``HOST + path`` running play.js over the stand-in socket; ``api``: the
    JSON answers of the experimenter's routes it asks for."""
    page = browser.new_page()
    page.add_init_script(FAKE_SOCKET)

    def serve(route) -> None:
        url = route.request.url
        if url.endswith("/play.js"):
            route.fulfill(body=PLAY_JS, content_type="text/javascript; charset=utf-8")
        elif "/api/" in url:
            key = url.removeprefix(HOST).split("?")[0]
            route.fulfill(body=json.dumps((api or {}).get(key)), content_type="application/json")
        else:
            route.fulfill(body='<!doctype html><html><head><script src="/play.js"></script>'
                          '</head><body><canvas></canvas></body></html>',
                          content_type="text/html; charset=utf-8")

    page.route(f"{HOST}/**", serve)
    page.goto(HOST + path)
    page.wait_for_function("window.sockets.length > 0 && window.herding.connected")
    return page


def tell(page, msg: dict[str, Any]) -> str:
    """Send ``msg`` over the page's socket; the panel's text then."""
    page.evaluate("(m) => window.sockets.at(-1).onmessage({data: JSON.stringify(m)})", msg)
    return page.inner_text("#herding-panel")


def test_the_participant_s_texts_say_the_seconds_how_close_and_once_what_stopped(browser):  # noqa: F811
    page = harness(browser, "/play/abc?seat=0&key=k")
    tell(page, {"type": "view", "colours": {"you": "blue", "ring": "black", "region": "green",
                                            "partner": "orange"}})
    said = tell(page, {**STATUS, "state": "countdown", "countdown_s": 3})
    assert "3 s" in said
    said = tell(page, {**STATUS, "state": "feedback", "outcome": {
        "success": False, "ended": "time limit", "completion_time_s": None, "inside": 3,
        "targets": 4}})
    assert "3 of 4 targets were inside the green circle" in said
    notice = "The connection was lost for more than 10 s, so trial 2 (the last one) was stopped."
    said = tell(page, {**STATUS, "state": "feedback", "trial": 2, "last": True,
                       "notice": notice, "outcome": {"success": False, "ended": "aborted"}})
    assert said.count("stopped") == 1 and notice in said
    page.close()


def test_a_watch_page_says_its_session_ended_and_follows_the_participant(browser):  # noqa: F811
    api = {"/api/sessions/abc": {"participants": ["P1"]},
           "/api/sessions": [{"id": "abc", "state": "done", "participants": ["P1"]},
                             {"id": "other", "state": "ready", "participants": ["P2"]},
                             {"id": "next", "state": "waiting", "participants": ["P1"]}]}
    page = harness(browser, "/watch/abc?token=t", api)
    tell(page, {**STATUS, "state": "done", "seat": None})
    said = tell(page, {"type": "ended", "code": 4410, "message": "This session has ended."})
    assert "This session has ended." in said
    assert page.evaluate("window.herding.sceneStopped")
    page.wait_for_url(f"{HOST}/watch/next?token=t", timeout=30e3)
    page.close()
