"""A co-play session's states and the changes between them.

Every change of a session's state (``server.session.Session``) goes through ``TRANSITIONS``,
which is this table (``tests/server/test_session_states.py`` checks that the two agree):

    from       to         when
    waiting    ready      everyone is connected and a trial is left
    waiting    done       everyone is connected and no trial is left
    ready      countdown  everyone pressed start (and the trial can be recorded)
    ready      waiting    a person left
    countdown  queued     the server runs its most trials at once: wait for a place
    countdown  running    the countdown is over and everyone is still there
    countdown  waiting    a person left
    countdown  ready      the trial could not start (a partner, the disk)
    queued     countdown  a place came free
    queued     waiting    a person left
    queued     ready      the trial could not start
    running    feedback   the trial ended, failed or was stopped: its outcome is shown
    running    ready      the server failed between ticks and the trial's end
    feedback   ready      a person pressed start, everyone is there, and a trial is left
    feedback   waiting    a person pressed start, a trial is left, and someone is away
    feedback   done       a person pressed start, and no trial is left
"""

from __future__ import annotations

import enum

__all__ = ["PLAYING", "TRANSITIONS", "SessionState"]


class SessionState(enum.StrEnum):
    """Where a session is in its run (see the module docstring for the transitions)."""

    WAITING = "waiting"
    """For its people to connect."""
    READY = "ready"
    """For everyone to press start."""
    COUNTDOWN = "countdown"
    """The start layout is shown; the trial runs next."""
    QUEUED = "queued"
    """For a place among the server's running trials."""
    RUNNING = "running"
    """A trial runs."""
    FEEDBACK = "feedback"
    """The outcome of the trial just played is shown (the last trial's too)."""
    DONE = "done"
    """Every trial is played."""


S = SessionState
TRANSITIONS: dict[SessionState, frozenset[SessionState]] = {
    S.WAITING: frozenset({S.READY, S.DONE}),
    S.READY: frozenset({S.COUNTDOWN, S.WAITING}),
    S.COUNTDOWN: frozenset({S.QUEUED, S.RUNNING, S.WAITING, S.READY}),
    S.QUEUED: frozenset({S.COUNTDOWN, S.WAITING, S.READY}),
    S.RUNNING: frozenset({S.FEEDBACK, S.READY}),
    S.FEEDBACK: frozenset({S.READY, S.DONE, S.WAITING}),
    S.DONE: frozenset(),
}
"""The changes a session's state may make (the module docstring's table)."""
PLAYING = (S.COUNTDOWN, S.RUNNING)
"""States in which the world is on screen and the trial is about to run or running."""

