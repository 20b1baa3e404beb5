"""A session's state machine: the documented table is the code's, and a session follows it."""

from __future__ import annotations

import threading

import pytest

import server.states
from policies import registry
from server.protocol import quick_protocol
from server.session import Session, SessionSettings
from server.states import TRANSITIONS, SessionState

S = SessionState


def documented() -> dict[SessionState, frozenset[SessionState]]:
    """The table of ``server.states``' docstring, parsed."""
    out: dict[SessionState, set[SessionState]] = {state: set() for state in SessionState}
    for line in (server.states.__doc__ or "").splitlines():
        words = line.split()
        if line.startswith("    ") and len(words) > 2 and words[0] != "from":
            out[SessionState(words[0])].add(SessionState(words[1]))
    return {state: frozenset(nexts) for state, nexts in out.items()}


def test_the_docstring_table_is_the_code():
    assert documented() == TRANSITIONS
    assert S.QUEUED in TRANSITIONS[S.COUNTDOWN] and TRANSITIONS[S.DONE] == frozenset()


class Page:
    """A person's page: the statuses it was sent."""

    def __init__(self) -> None:
        self.states: list[str] = []
        self.changed = threading.Condition()

    def send(self, msg: dict) -> None:
        with self.changed:
            self.states.append(msg["state"])
            self.changed.notify_all()

    def reaches(self, state: str, timeout: float = 20) -> None:
        with self.changed:
            assert self.changed.wait_for(lambda: state in self.states, timeout), self.states


@pytest.fixture
def session(tmp_path):
    protocol = quick_protocol("still", 2, "paper", 5, registry.make,
                              changes={"trial_length_s": 0.1})
    s = Session(protocol, "P1", 0, SessionSettings(tmp_path, registry.make, countdown_s=0.0))
    yield s
    s.close()


def test_a_session_walks_through_its_states(session):
    page = Page()
    assert session.state == S.WAITING
    session.connect(0, page.send)
    assert session.state == S.READY
    session.disconnect(0)
    assert session.state == S.WAITING
    session.connect(0, page.send)
    session.press_start(0)
    page.reaches("feedback")  # countdown, running, feedback
    assert page.states.index("countdown") < page.states.index("running") \
        < page.states.index("feedback")
    assert session.last_outcome["ended"] == "time limit"
    session.press_start(0)  # the second and last trial
    assert session.state in (S.COUNTDOWN, S.RUNNING, S.FEEDBACK)
    with page.changed:  # the last trial's outcome is shown too (finding 1)
        assert page.changed.wait_for(lambda: page.states.count("feedback") >= 2, 20)
    assert session.state == S.FEEDBACK and "done" not in page.states
    assert session.status()["trial"] == 2 and session.status()["last"]
    session.press_start(0)
    page.reaches("done")
    assert session.trial_index == 2 and len(session.recordings) == 2
    session.press_start(0)  # nothing is left: done stays done
    assert session.state == S.DONE


def test_a_change_the_table_lacks_is_refused(session):
    with pytest.raises(RuntimeError, match="no transition waiting → running"):
        session._go(S.RUNNING)
    session._go(S.READY)
    with pytest.raises(RuntimeError, match="ready → feedback"):
        session._go(S.FEEDBACK)
    assert session.state == S.READY


def test_a_status_says_the_state_as_a_string(session):
    assert session.status()["state"] == "waiting"
    assert session.describe()["state"] == "waiting"
    assert not session._thread.is_alive()  # it starts only when a person connects
