"""A study's visits as participants, a crash, a full disk and an attacker meet them (issue 20,
findings 1, 3, 6 and 9): every step on disk before it is answered, and resumed by a fresh
server; a full disk refused in plain words with nothing moved ahead; a visit bound to the
browser that consented, released by the experimenter; new visits and their sessions within
the per-address limits, idle study sessions released; the completion code only after every
trial, too many interrupted trials ending the visit, and per-participant codes.

Servers run in-process (``server.run.serving``); a ``Browser`` is a cookie jar, as a browser
is one."""

from __future__ import annotations

import errno
import http.cookiejar
import json
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

import server.visit
from server.app import create_app
from server.coplay import UNJOINED_S
from server.run import serving
from server.session import Session
from tests.serverkit import (
    TOKEN,
    Player,
    options,
    protocol,
    request,
    start_session,
    wait_until,
)

STUDY = '''name = "s"
consent = "consent.md"
instructions = ["page.md"]
debrief = "debrief.md"
completion_code = {code}
{extra}
[[block]]
name = "main"
partner = "still"
trials = {trials}
seed = 300
set = {{ trial_length_s = {length} }}

  [[block.question]]
  id = "humanlike"
  text = "My partner felt human-like."
  kind = "likert"

  [[block.question]]
  id = "comments"
  text = "Anything else?"
  kind = "text"
  required = false
'''


def study(tmp_path: Path, trials: int = 1, length: float = 0.3, code: str = "CODE1",
          extra: str = "") -> str:
    """A study's protocol text (its pages beside it in ``tmp_path``): consent, one instruction
    page, one block of ``trials`` trials of ``length`` s with a questionnaire, a debrief."""
    for name, text in (("consent.md", "# Consent\n"), ("page.md", "# How\n"),
                       ("debrief.md", "# Thanks\n")):
        (tmp_path / name).write_text(text, encoding="utf-8")
    return STUDY.format(code=json.dumps(code), extra=extra, trials=trials, length=length)


class Browser:
    """A browser: its own cookie jar, sent with every request to any server on 127.0.0.1 (a
    cookie names no port), and the address it claims (``X-Forwarded-For``, which the server
    trusts from 127.0.0.1, as it does from the front)."""

    def __init__(self, address: str | None = None) -> None:
        self.jar = http.cookiejar.CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(self.jar))
        self.address = address

    def get(self, url: str) -> tuple[int, bytes]:
        """(status, body) of a GET of ``url`` (redirects followed)."""
        return self._open(urllib.request.Request(url, headers=self._headers()))[:2]

    def post(self, base: str, path: str, body: dict[str, Any]) -> tuple[int, Any]:
        """(status, parsed JSON) of a POST of ``body`` to ``base + path``."""
        req = urllib.request.Request(base + path, data=json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json",
                                              **self._headers()})
        status, raw = self._open(req)
        return status, json.loads(raw)

    def step(self, base: str, action: str, pid: str, study: str = "s", **body: Any) -> dict:
        """A visit step that must succeed: its view."""
        status, view = self.post(base, f"/api/study/{study}/{action}",
                                 {"participant": pid, **body})
        assert status == 200, (status, view)
        return view

    def _headers(self) -> dict[str, str]:
        return {"X-Forwarded-For": self.address} if self.address else {}

    def _open(self, req: urllib.request.Request) -> tuple[int, bytes]:
        try:
            with self.opener.open(req, timeout=60) as r:  # a first trial compiles kernels
                return r.status, r.read()
        except urllib.error.HTTPError as err:
            return err.code, err.read()


def on_disk(tmp_path: Path, pid: str, name: str = "s") -> dict[str, Any]:
    """The participant's visit record as the disk has it."""
    return json.loads((tmp_path / "recordings" / pid / f"visit-{name}.json").read_text())


def play_link(view: dict[str, Any]) -> dict[str, str]:
    """The session id and seat key of a play step's link."""
    assert view["kind"] == "play", view
    url = view["play_url"]
    return {"id": url.split("/play/")[1].split("?")[0], "key": url.split("key=")[1].split("&")[0]}


def play_block(base: str, view: dict[str, Any]) -> None:
    """Play every trial of a play step's block to its end (short trials)."""
    p = Player(base, play_link(view))
    while True:
        p.send({"type": "start"})
        if p.state("feedback")["last"]:
            break
    p.send({"type": "start"})
    p.state("done")
    p.close()


def to_questions(base: str, browser: Browser, pid: str) -> dict[str, Any]:
    """Consent, the instruction page and the block played: the questionnaire's view."""
    browser.step(base, "visit", pid)
    view = browser.step(base, "consent", pid, accept=True)
    play_block(base, browser.step(base, "next", pid, step=view["step"]))
    view = browser.step(base, "visit", pid)
    assert view["kind"] == "questions", view
    return view


def test_every_step_is_on_disk_before_it_is_answered_and_a_fresh_server_resumes(tmp_path):
    opts = options(tmp_path, [study(tmp_path)], partners=["dpmp", "still"])
    b = Browser()
    with serving(create_app(opts)) as base:
        view = b.step(base, "visit", "P1", platform={"STUDY_ID": "S1", "SESSION_ID": "X1"})
        assert view["kind"] == "consent" and on_disk(tmp_path, "P1")["step"] == 0
        view = b.step(base, "consent", "P1", accept=True)
        record = on_disk(tmp_path, "P1")  # before it plays anything
        assert view["kind"] == "page" and record["consent"] == "accepted"
        assert record["step"] == view["step"] == 1 and record["number"] == 0
        view = b.step(base, "next", "P1", step=1)
        assert view["kind"] == "play" and on_disk(tmp_path, "P1")["step"] == 2
        play_block(base, view)
        view = b.step(base, "visit", "P1")
        assert view["kind"] == "questions" and on_disk(tmp_path, "P1")["step"] == 3
        view = b.step(base, "next", "P1", step=3, answers={"humanlike": 5, "comments": "ok"})
        record = on_disk(tmp_path, "P1")
        assert view["kind"] == "debrief" and record["step"] == 4
        assert record["answers"] == {"main": {"humanlike": 5, "comments": "ok"}}
    with serving(create_app(opts)) as base:  # a fresh server on the same folder
        view = b.step(base, "visit", "P1")
        assert view["kind"] == "debrief" and view["step"] == 4  # not asked again
        view = b.step(base, "next", "P1", step=4)
        assert view["kind"] == "complete" and view["completion_code"] == "CODE1"
        record = on_disk(tmp_path, "P1")
        assert record["completed_unix"] and record["platform"] == {"STUDY_ID": "S1",
                                                                   "SESSION_ID": "X1"}
        assert [t["seed"] for t in record["trials"]] == [300]


def test_a_full_disk_at_any_step_is_refused_in_plain_words_and_nothing_moves_ahead(
        tmp_path, monkeypatch):
    opts = options(tmp_path, [study(tmp_path)], partners=["dpmp", "still"])
    real = server.visit.atomic_write

    def full(*args: Any, **kw: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    b = Browser()
    with serving(create_app(opts)) as base:
        b.step(base, "visit", "P1")
        monkeypatch.setattr(server.visit, "atomic_write", full)
        status, said = b.post(base, "/api/study/s/consent", {"participant": "P1",
                                                             "accept": True})
        assert status == 507 and "could not be saved" in said["detail"]
        monkeypatch.setattr(server.visit, "atomic_write", real)
        assert b.step(base, "visit", "P1")["kind"] == "consent"  # what the disk says
        assert on_disk(tmp_path, "P1")["consent"] is None
        view = b.step(base, "consent", "P1", accept=True)
        monkeypatch.setattr(server.visit, "atomic_write", full)
        status, said = b.post(base, "/api/study/s/next", {"participant": "P1", "step": 1})
        assert status == 507 and "tell the experimenter" in said["detail"]
        monkeypatch.setattr(server.visit, "atomic_write", real)
        assert b.step(base, "visit", "P1")["kind"] == "page"
        play_block(base, b.step(base, "next", "P1", step=1))
        b.step(base, "visit", "P1")
        monkeypatch.setattr(server.visit, "atomic_write", full)
        status, _ = b.post(base, "/api/study/s/next", {"participant": "P1", "step": 3,
                                                        "answers": {"humanlike": 2}})
        assert status == 507
        monkeypatch.setattr(server.visit, "atomic_write", real)
        assert on_disk(tmp_path, "P1")["answers"] == {}
        view = b.step(base, "next", "P1", step=3, answers={"humanlike": 2})
        assert view["kind"] == "debrief"
        monkeypatch.setattr(server.visit, "atomic_write", full)
        status, said = b.post(base, "/api/study/s/next", {"participant": "P1", "step": 4})
        assert status == 507 and "completion" not in json.dumps(said)  # "Finish": no 500
        status, said = b.post(base, "/api/study/s/visit", {"participant": "P1"})
        assert status == 200 and said["kind"] == "debrief" and not said["completion_code"]
        monkeypatch.setattr(server.visit, "atomic_write", real)
        assert on_disk(tmp_path, "P1")["completed_unix"] is None
        page = b.get(base + "/study/s?participant=P1")[1].decode()
        assert "r.status === 507" in page  # the visit page shows what it was told
    with serving(create_app(opts)) as base:  # after a restart, too, the disk's step
        assert b.step(base, "visit", "P1")["kind"] == "debrief"


def test_a_visit_is_its_browsers_and_the_experimenter_releases_it(tmp_path):
    opts = options(tmp_path, [study(tmp_path, length=3600.0)], partners=["dpmp", "still"])
    owner, other = Browser(), Browser()
    with serving(create_app(opts)) as base:
        assert base.startswith("http://127.0.0.1")
        owner.step(base, "visit", "P1")
        view = owner.step(base, "consent", "P1", accept=True)
        view = owner.step(base, "next", "P1", step=view["step"])
        seat = play_link(view)
        p = Player(base, seat)
        p.send({"type": "start"})
        p.state("running")  # the owner plays; another browser knows only the id
        for action, body in (("visit", {}), ("next", {"step": 2}), ("consent", {"accept": False})):
            status, said = other.post(base, f"/api/study/s/{action}", {"participant": "P1",
                                                                       **body})
            assert status == 403 and "contact the experimenter" in said["detail"], action
            assert "play_url" not in said and "completion_code" not in said
        status, page = other.get(base + view["play_url"])  # even with the seat's key
        assert status == 403 and b"open in another browser" in page
        assert owner.get(base + view["play_url"])[0] == 200
        assert on_disk(tmp_path, "P1")["consent"] == "accepted"  # the decline was refused

        assert request(base, "/api/studies/s/visits/P1/release", {})[0] == 401
        status, summary = request(base, "/api/studies/s/visits/P1/release", {}, token=TOKEN)
        assert status == 200 and summary["bound"] is False
        moved = other.step(base, "visit", "P1")  # the participant's new browser
        assert moved["kind"] == "play" and play_link(moved) == seat  # where it stands
        assert owner.post(base, "/api/study/s/visit", {"participant": "P1"})[0] == 403
        p.close()
        s = request(base, "/experimenter?token=" + TOKEN)[1].decode()
        assert "/release" in s and "Release" in s

        # declining for an id that never arrived locks nobody out: the decline was its own
        squatter, real = Browser(), Browser()
        squatter.step(base, "visit", "P2")
        assert squatter.step(base, "consent", "P2", accept=False)["kind"] == "declined"
        assert squatter.step(base, "visit", "P2")["kind"] == "declined"
        assert real.step(base, "visit", "P2")["kind"] == "consent"
        squatter.step(base, "consent", "P2", accept=False)  # again, while the owner reads
        assert real.step(base, "consent", "P2", accept=True)["kind"] == "page"
        assert squatter.post(base, "/api/study/s/visit", {"participant": "P2"})[0] == 403
        assert on_disk(tmp_path, "P2")["declined"] == 2
        # the Prolific link is a page, and keeps its parameters for the visit
        assert real.get(base + "/study/s?PROLIFIC_PID=P3&STUDY_ID=S9&SESSION_ID=X9")[0] == 200


def test_new_visits_count_against_their_address_and_idle_study_sessions_are_released(
        tmp_path):
    run = protocol("still", 2, 0.3)  # the experimenter's run
    opts = options(tmp_path, [study(tmp_path, trials=2), run], partners=["dpmp", "still"],
                   unstarted_per_client=3)
    app = create_app(opts)
    coplay = app.state.coplay
    flood = Browser("203.0.113.7")
    with serving(app) as base:
        for i in range(3):
            flood.step(base, "visit", f"X{i}")
        status, said = flood.post(base, "/api/study/s/visit", {"participant": "X9"})
        assert status == 429 and "new visits" in said["detail"]
        assert flood.step(base, "visit", "X0")["kind"] == "consent"  # its own still open
        real = Browser("198.51.100.2")  # another address is not held up
        assert real.step(base, "visit", "R1")["kind"] == "consent"

        view = real.step(base, "consent", "R1", accept=True)
        view = real.step(base, "next", "R1", step=view["step"])
        session = coplay.sessions[play_link(view)["id"]]
        assert isinstance(session, Session)
        assert coplay.creators[session.id] == "198.51.100.2"  # its address, not its id
        p = Player(base, play_link(view))
        p.send({"type": "start"})
        assert not p.state("feedback")["last"]
        p.close()  # gone between trials
        wait_until(lambda: not any(x.send for x in session.seats), "the page left")
        made = start_session(base, protocol="short")
        run_page = Player(base, made)
        run_page.send({"type": "start"})
        assert not run_page.state("feedback")["last"]
        run_page.close()
        wait_until(lambda: not any(x.send for x in coplay.sessions[made["id"]].seats),
                   "the run's page left")
        later = time.time() + UNJOINED_S + 1
        assert coplay._expired(session, later, need_room=False) == "over"
        assert coplay._expired(coplay.sessions[made["id"]], later, need_room=False) is None
        coplay.sweep()  # nothing expires before its time
        assert session.id in coplay.sessions
        with coplay._lock:
            dropped = [(coplay.sessions.pop(session.id), "over")]
        coplay._close(dropped)
        view = real.step(base, "visit", "R1")  # the link makes a new one, where it stood
        assert play_link(view)["id"] != session.id
        again = Player(base, play_link(view))
        assert again.state("ready")["trial"] == 2
        again.close()


def test_the_code_comes_only_after_every_trial_and_too_many_interrupted_end_the_visit(
        tmp_path):
    text = study(tmp_path, trials=4, length=3600.0, extra='interrupted = "skip"\n')
    opts = options(tmp_path, [text], partners=["dpmp", "still"], grace_s=0.2)
    b = Browser()
    with serving(create_app(opts)) as base:
        b.step(base, "visit", "P1")
        view = b.step(base, "consent", "P1", accept=True)
        view = b.step(base, "next", "P1", step=view["step"])
        seat = play_link(view)
        for n in (1, 2, 3):  # start a trial and leave: no input, stopped after the grace
            p = Player(base, seat)
            p.send({"type": "start"})
            p.state("running")
            p.close()
            wait_until(lambda n=n: sum(t["ended"] is not None for t in
                                       on_disk(tmp_path, "P1")["trials"]) == n,
                       f"interrupted trial {n} ended")
        record = on_disk(tmp_path, "P1")
        assert [t["interrupted"] for t in record["trials"]] == [True, True, True]
        view = b.step(base, "visit", "P1")
        assert view["kind"] == "stopped" and "3 trials were stopped" in view["message"]
        assert view["completion_code"] is None and record["completed_unix"] is None
        assert record["stopped"]
        status, page = b.get(base + f"/play/{seat['id']}?seat=0&key={seat['key']}")
        assert status == 200 and b"Herding study" in page  # back to the visit page


def test_per_participant_completion_codes_are_their_own_and_kept(tmp_path):
    opts = options(tmp_path, [study(tmp_path, code="per-participant")],
                   partners=["dpmp", "still"])
    codes = []
    with serving(create_app(opts)) as base:
        for pid in ("P1", "P2"):
            b = Browser()
            view = to_questions(base, b, pid)
            view = b.step(base, "next", pid, step=view["step"], answers={"humanlike": 4})
            view = b.step(base, "next", pid, step=view["step"])
            assert view["kind"] == "complete"
            assert view["completion_code"] == on_disk(tmp_path, pid)["completion_code"]
            assert b.step(base, "visit", pid)["completion_code"] == view["completion_code"]
            codes.append(view["completion_code"])
    assert codes[0] != codes[1] and all(len(c) == 10 for c in codes)


def test_max_interrupted_is_read_and_checked(tmp_path):
    from server.protocol import MAX_INTERRUPTED, ProtocolError, load_protocol
    from tests.serverkit import check_partner

    path = tmp_path / "p.toml"
    path.write_text(study(tmp_path), encoding="utf-8")
    assert load_protocol(path, check_partner).visit.max_interrupted == MAX_INTERRUPTED == 2
    path.write_text(study(tmp_path, extra="max_interrupted = 0"), encoding="utf-8")
    assert load_protocol(path, check_partner).visit.max_interrupted == 0
    path.write_text(study(tmp_path, extra="max_interrupted = -1"), encoding="utf-8")
    with pytest.raises(ProtocolError, match="max_interrupted"):
        load_protocol(path, check_partner)
