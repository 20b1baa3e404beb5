"""Pairs of people (issue 21, "Both people's visit"): a study's human–human block pairs two
participants who each came through their own study link, each with their own consent, pages,
questionnaire, visit record and completion code (``server.pairs``).

In-process: the waiting room's timeout (``pair_timeout = "skip"`` and ``"end"``), and hostile
or odd asks: a visit that never started or did not consent, another browser, a malformed ask,
a third arrival, a reload while waiting, a waiter whose tab was closed. In Chromium: two people
from their own study links to their own completion codes, through one shared trial.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed

from herding.record import read_trial
from server.app import create_app
from server.coplay import UNJOINED_S
from server.pairs import STALE_S
from server.run import serving
from server.stage import EXPIRED
from tests.server.test_visits import Browser, on_disk, play_link
from tests.serverkit import TOKEN, Player, options, request, start_session, wait_until

PAIR_STUDY = '''name = "s"
consent = "consent.md"
instructions = ["page.md"]
debrief = "debrief.md"
completion_code = "per-participant"
pair_wait_s = {wait}
pair_timeout = "{timeout}"

[[block]]
name = "together"
partner = "human"
trials = 1
seed = 700
set = {{ trial_length_s = {length} }}

  [[block.question]]
  id = "partner"
  text = "My partner played well."
  kind = "likert"
{after}'''
AGENT_BLOCK = '''
[[block]]
name = "agent"
partner = "still"
trials = 1
seed = 800
set = { trial_length_s = 0.3 }
'''


def pair_study(folder: Path, wait: float = 300, timeout: str = "skip", length: float = 1.0,
               after: str = "") -> str:
    """A study whose first block is played by two people (its pages beside it in
    ``folder``), then ``after`` (more blocks)."""
    for name, text in (("consent.md", "# Taking part\n\nDo you agree to take part?\n"),
                       ("page.md", "# How\n\nYou play with another participant.\n"),
                       ("debrief.md", "# Thanks\n\nYour partner was another participant.\n")):
        (folder / name).write_text(text, encoding="utf-8")
    return PAIR_STUDY.format(wait=wait, timeout=timeout, length=length, after=after)


def app_of(tmp_path: Path, text: str):
    return create_app(options(tmp_path, [text], partners=["dpmp", "still", "human"]))


def to_the_pair(base: str, browser: Browser, pid: str) -> dict[str, Any]:
    """Consent and the instruction page: the view of the human–human block (waiting)."""
    browser.step(base, "visit", pid)
    view = browser.step(base, "consent", pid, accept=True)
    view = browser.step(base, "next", pid, step=view["step"])
    assert view["kind"] == "pair" and view["poll_s"] == 0, view
    return view


@pytest.mark.parametrize(("timeout", "then"), [("skip", "play"), ("end", "debrief")])
def test_a_wait_that_runs_out_says_so_and_the_visit_goes_on_as_the_protocol_says(
        tmp_path, timeout, then):
    app = app_of(tmp_path, pair_study(tmp_path, wait=1, timeout=timeout, after=AGENT_BLOCK))
    with serving(app) as base:
        alone = Browser()
        to_the_pair(base, alone, "P1")
        answers: list[dict[str, Any]] = []

        def ran_out() -> bool:  # the server's answer says so: no clock raced here
            answers.append(alone.step(base, "pair", "P1"))
            return answers[-1]["kind"] != "pair"

        wait_until(ran_out, "the wait running out")
        view = answers[-1]
        assert view["kind"] == then and "No other participant" in view["notice"]
        assert ("skipped" in view["notice"]) == (timeout == "skip")
        assert all(a["wait_s"] <= 1 for a in answers[:-1])
        record = on_disk(tmp_path, "P1")
        (entry,) = record["pairs"]
        assert entry["block"] == "together" and entry["partner"] is None
        assert entry["unpaired_unix"] >= entry["waiting_unix"]
        assert record["trials"] == [] and record["answers"] == {}
        again = alone.step(base, "visit", "P1")  # a reload: the disk says where it went on
        assert again["kind"] == then and again["step"] == view["step"]
        status, _ = alone.post(base, "/api/study/s/pair", {"participant": "P1"})
        assert status == 409  # no longer at the block: nothing to wait for
        if timeout == "end":
            view = alone.step(base, "next", "P1", step=view["step"])
            assert view["kind"] == "complete" and view["completion_code"]
            assert on_disk(tmp_path, "P1")["completed_unix"] is not None


def test_hostile_and_odd_asks_for_a_partner(tmp_path):
    app = app_of(tmp_path, pair_study(tmp_path, length=3600.0))
    studies = app.state.studies
    with serving(app) as base:
        # each from an address of its own (one address starts at most 4 visits in 10 min)
        a, b, c, d, stranger = (Browser(f"10.0.0.{i}") for i in range(1, 6))
        # a visit that never started, then one at its consent: nothing to wait for
        status, _ = stranger.post(base, "/api/study/s/pair", {"participant": "NOBODY"})
        assert status == 404
        stranger.step(base, "visit", "NOCONSENT")
        status, said = stranger.post(base, "/api/study/s/pair", {"participant": "NOCONSENT"})
        assert status == 409 and "not played with a partner" in said["detail"]
        for body in ({"participant": "A1", "extra": 1}, {"participant": "../A1"}, {}):
            status, _ = stranger.post(base, "/api/study/s/pair", body)
            assert status == 422, body
        first = to_the_pair(base, a, "A1")
        waiting = a.step(base, "pair", "A1")
        assert waiting["kind"] == "pair" and waiting["wait_s"] <= first["wait_s"]
        since = on_disk(tmp_path, "A1")["pairs"][0]["waiting_unix"]
        # another browser with A1's link is refused, and never takes A1's place
        status, said = stranger.post(base, "/api/study/s/pair", {"participant": "A1"})
        assert status == 403 and "another browser" in said["detail"]
        # a reload while waiting: the same wait, still alone (never paired with itself)
        assert a.step(base, "visit", "A1")["kind"] == "pair"
        assert a.step(base, "pair", "A1")["kind"] == "pair"
        (entry,) = on_disk(tmp_path, "A1")["pairs"]
        assert entry["waiting_unix"] == since and entry["partner"] is None
        # the second arrival is paired with the first: seat 1, its own link back
        to_the_pair(base, b, "B1")
        joined = b.step(base, "pair", "B1")
        assert joined["kind"] == "play" and "seat=1" in joined["play_url"]
        assert "back=%2Fstudy%2Fs%3Fparticipant%3DB1" in joined["play_url"]
        # both records name the partner and the shared session before either page hears
        sid = play_link(joined)["id"]
        rec_a, rec_b = on_disk(tmp_path, "A1")["pairs"][0], on_disk(tmp_path, "B1")["pairs"][0]
        assert (rec_a["partner"], rec_a["seat"], rec_a["session"]) == ("B1", 0, sid)
        assert (rec_b["partner"], rec_b["seat"], rec_b["session"]) == ("A1", 1, sid)
        mine = a.step(base, "pair", "A1")
        assert mine["kind"] == "play" and "seat=0" in mine["play_url"]
        assert play_link(mine)["id"] == sid
        assert a.step(base, "visit", "A1")["play_url"] == mine["play_url"]  # a reload
        session = app.state.coplay.sessions[sid]
        assert [s.participant for s in session.seats] == ["A1", "B1"]
        assert session.status()["code"] is None  # nobody joins a pair by code
        # a third arrival waits on its own: the pair is full
        to_the_pair(base, c, "C1")
        assert c.step(base, "pair", "C1")["kind"] == "pair"
        assert [s.participant for s in session.seats] == ["A1", "B1"]
        # B1's page opens B1's seat only in B1's browser
        status, _ = stranger.get(base + joined["play_url"])
        assert status == 403
        status, _ = b.get(base + joined["play_url"])
        assert status == 200
        # a waiter whose tab was closed (no ask for STALE_S) is not paired: D1 waits
        studies.room.waiting[("s", "together")].seen -= STALE_S + 1
        to_the_pair(base, d, "D1")
        assert d.step(base, "pair", "D1")["kind"] == "pair"
        assert studies.room.waiting[("s", "together")].participant == "D1"
        session.close()


def test_a_partner_who_never_opens_the_game_sends_the_other_back_to_wait(tmp_path):
    app = app_of(tmp_path, pair_study(tmp_path, length=3600.0))
    coplay = app.state.coplay
    with serving(app) as base:
        a, b = Browser("10.0.1.1"), Browser("10.0.1.2")
        to_the_pair(base, a, "A2")
        a.step(base, "pair", "A2")
        to_the_pair(base, b, "B2")
        sid = play_link(b.step(base, "pair", "B2"))["id"]
        player = Player(base, play_link(a.step(base, "pair", "A2")))
        player.state("waiting")  # A2 is in the game; B2 never opens it
        session = coplay.sessions[sid]
        session.last_activity -= UNJOINED_S + 1  # as if B2 had stayed away that long
        coplay.sweep()
        assert sid not in coplay.sessions
        with pytest.raises(ConnectionClosed):
            player.wait(lambda m: False)
        assert player.ws.close_code == EXPIRED  # A2's page goes back to A2's study link
        assert a.step(base, "visit", "A2")["kind"] == "pair"  # ... and waits again
        assert a.step(base, "pair", "A2")["kind"] == "pair"
        first, again = on_disk(tmp_path, "A2")["pairs"]
        assert first["session"] == sid and again["partner"] is None
        view = b.step(base, "pair", "B2")  # B2 comes back: the two are paired anew
        assert view["kind"] == "play" and play_link(view)["id"] != sid
        coplay.sessions[play_link(view)["id"]].close()
        player.close()


def test_quick_play_with_a_person_as_the_default_partner(tmp_path):
    """``herding serve --partner human``: quick play's session waits for a second person,
    who joins with the code its page shows."""
    opts = options(tmp_path, [], partner="human")
    with serving(create_app(opts)) as base:
        session = start_session(base)  # no partner named: the server's default
        assert session["code"]
        status, joined = request(base, "/api/join", {"code": session["code"],
                                                     "participant": "P2"})
        assert status == 200 and "seat=1" in joined["play_url"]
        status, offered = request(base, "/api/options", token=TOKEN)
        assert offered["default_partner"] == "human" and "human" in offered["partners"]


@pytest.fixture(scope="module")
def chromium():
    from tests.web.test_browser import CHROMIUM, FLAGS

    if not CHROMIUM.exists() or not __import__("importlib").util.find_spec("playwright"):
        if os.environ.get("CI") == "true":
            raise RuntimeError("CI needs Debian's chromium and the playwright package")
        pytest.skip("no /usr/bin/chromium or playwright here")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield b
        b.close()


def test_two_people_each_from_their_own_study_link_to_their_own_code(chromium, tmp_path):
    # One 1 s trial: it ends by the simulation's own time limit (its frames), and the test
    # waits on each page's state, never on a clock.
    app = app_of(tmp_path, pair_study(tmp_path))
    with serving(app) as base:
        start = chromium.new_page()  # quick play offers a person as the partner too
        start.goto(f"{base}/?token={TOKEN}")
        start.wait_for_selector("#start:not([hidden])")
        assert "human (a second person joins by code)" in start.inner_text("#partner")
        start.close()
        pages = {}
        for pid in ("PA", "PB"):  # two browsers, each with its own study link
            page = chromium.new_context(viewport={"width": 900, "height": 520}).new_page()
            page.goto(f"{base}/study/s?PROLIFIC_PID={pid}&STUDY_ID=S1&SESSION_ID={pid}X"
                      "&fixedDpr=0.25")
            page.click("text=I agree to take part")
            page.wait_for_selector("text=You play with another participant.")
            page.click("text=Next")
            if pid == "PA":  # alone yet: told to wait
                page.wait_for_selector("text=Waiting for your partner")
            pages[pid] = page
        for page in pages.values():
            page.wait_for_url("**/play/**", timeout=60e3)
            page.wait_for_function("window.herding && window.herding.status && "
                                   "window.herding.status.state === 'ready'", timeout=60e3)
        assert "seat=0" in pages["PA"].url and "seat=1" in pages["PB"].url
        for page in pages.values():
            page.keyboard.press("Space")
        pages["PA"].wait_for_function("window.herding.status.state === 'feedback' && "
                                      "window.herding.status.last", timeout=60e3)
        pages["PA"].keyboard.press("Space")  # either person goes on: both pages go back
        codes = {}
        for pid, page in pages.items():
            page.wait_for_selector("text=My partner played well.", timeout=60e3)
            assert f"participant={pid}" in page.url
            page.check("input[name=partner][value='6']")
            page.click("button:has-text('Send my answers')")
            page.click("text=Finish")
            page.wait_for_selector("#completion-code")
            codes[pid] = page.inner_text("#completion-code")
        for page in pages.values():
            page.context.close()
    assert codes["PA"] != codes["PB"]
    (recording,) = sorted((tmp_path / "recordings").rglob("*.jsonl.gz"))
    sessions = set()
    for pid, partner, seat in (("PA", "PB", 0), ("PB", "PA", 1)):
        record = on_disk(tmp_path, pid)
        assert record["consent"] == "accepted" and record["completion_code"] == codes[pid]
        assert record["platform"] == {"STUDY_ID": "S1", "SESSION_ID": f"{pid}X"}
        assert record["answers"] == {"together": {"partner": 6}}
        (entry,) = record["pairs"]
        assert (entry["partner"], entry["seat"]) == (partner, seat)
        (trial,) = record["trials"]
        assert trial["seed"] == 700 and trial["session"] == entry["session"]
        sessions.add(entry["session"])
    (sid,) = sessions
    meta = read_trial(recording).meta
    assert meta["session"] == sid and meta["participants"] == ["PA", "PB"]
