"""Pairs of people: a study's human–human block pairs two participants who each came through
their own study link (their own consent, pages, questionnaires, visit record and code).

A visit at the play step of a block with ``partner = "human"`` waits for a partner: its page
asks ``POST /api/study/NAME/pair`` every ``POLL_S`` (``server.study``), and each ask puts the
participant in this worker's waiting room (``WaitingRoom``), one place per block of each
study. The first two participants waiting at the same block are paired: the one who waited
first takes seat 0 (they drive the block's ``seat`` herder), the other seat 1, in one new
session that plays the block's trials for both (``server.visit.PairVisits`` writes every
trial's start and end to both records). A waiter whose page has not asked for ``STALE_S``
(a closed tab) is never paired; a participant is never paired with themselves (a reload, a
second tab of theirs). The pairing is written to both visit records (``PairEntry``: the
partner, the session, the seat) before either page hears of it; then each page opens its
own seat with its own link, and comes back to its own study link after the block.

A wait is timed from its start as the visit record has it, written at the first ask (a
reload, a closed tab or a server restart does not start it again). Once the protocol's
``pair_wait_s`` has passed with no partner, the record says so (``unpaired_unix``) and the
visit goes on as ``pair_timeout`` says, in the same write: ``"skip"`` the block and its
questionnaire (the next block, or the debrief), or ``"end"`` the visit there (its debrief,
then its completion code: the participant gave their time). The page then tells the
participant, in plain words, that no partner came and what happens now (``NO_PARTNER``). A
pair whose session is gone (a server restart, a session closed while nobody was connected)
waits again, each person for whoever comes next.

Several workers (``server.front``): a visit is held by the worker its participant's id
hashes to (``server.owners``), and each worker has its own waiting room, so two participants
are paired only if one worker holds both visits; ``herding serve`` warns when it serves a
study with a human–human block on several workers (run such a study with ``--workers 1``).
"""

from __future__ import annotations

import time
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Protocol as Interface

from server.coplay import CoPlay
from server.protocol import Protocol
from server.session import Session
from server.visit import PairEntry, PairVisits, StudyVisit, study_link

__all__ = ["NO_PARTNER", "POLL_S", "STALE_S", "Lobby", "WaitingRoom", "open_wait", "pair"]

POLL_S = 2.0
"""How often a waiting page asks for its partner, s (``web/visit.html``)."""
STALE_S = 20.0
"""A waiter whose page has not asked for this long, s, is not paired (its tab was closed):
ten asks missed, which a page on a loaded machine never misses."""
NO_PARTNER = {
    "skip": "No other participant reached the part played with a partner within {minutes}, "
            "so that part is skipped. The study goes on without it.",
    "end": "No other participant reached the part played with a partner within {minutes}, "
           "so the study ends here. Thank you for waiting.",
}
"""What a participant whose wait ran out is told, by the protocol's ``pair_timeout``."""


@dataclass
class _Waiter:
    participant: str
    seen: float
    """When their page last asked, monotonic s."""


class WaitingRoom:
    """Who waits for a partner on this worker: at most one participant per (study, block)
    (a second one is paired with them at once). Used under the ``Studies`` session lock."""

    def __init__(self) -> None:
        self.waiting: dict[tuple[str, str], _Waiter] = {}

    def take(self, study: str, block: str, participant: str, now: float) -> str | None:
        """The other participant waiting at the block, taken out of the room, if one asked
        within ``STALE_S`` of ``now`` (monotonic s); else None, and ``participant`` waits
        there (their ask noted)."""
        key = (study, block)
        other = self.waiting.get(key)
        if other is not None and other.participant != participant \
                and now - other.seen <= STALE_S:
            del self.waiting[key]
            return other.participant
        self.waiting[key] = _Waiter(participant, now)
        return None

    def leave(self, study: str, block: str, participant: str) -> None:
        """``participant`` no longer waits at the block (paired, or their wait ran out)."""
        other = self.waiting.get((study, block))
        if other is not None and other.participant == participant:
            del self.waiting[(study, block)]


def open_wait(visit: StudyVisit) -> PairEntry | None:
    """The visit's wait for a partner at its current block, if one is under way (begun, not
    paired, not run out)."""
    block = visit.block_at(visit.step.item).block.name
    last = visit.record.pairs[-1] if visit.record.pairs else None  # a visit's steps go on
    if last is None or last.block != block or last.paired_unix is not None \
            or last.unpaired_unix is not None:
        return None
    return last


def _minutes(seconds: float) -> str:
    """A wait in plain words: "5 minutes", "1 minute", "30 seconds"."""
    if seconds >= 60:
        m = round(seconds / 60)
        return f"{m} minute{'s' * (m != 1)}"
    s = round(seconds)
    return f"{s} second{'s' * (s != 1)}"


class Lobby(Interface):
    """What pairing reads and changes of the studies (``server.study.Studies``): the waiting
    room, the lock under which sessions are made, the live sessions by (study, participant)
    and the server's state; a visit's live session, and a visit as the disk has it."""

    room: WaitingRoom
    making: AbstractContextManager[object]
    sessions: dict[tuple[str, str], Session]
    state: CoPlay

    def live(self, visit: StudyVisit) -> Session | None: ...

    def open(self, protocol: Protocol, participant: str) -> StudyVisit: ...


def pair(studies: Lobby, visit: StudyVisit, client: str) -> Session | float | str:
    """One ask of the visit (at the play step of a human–human block; its browser checked)
    for its partner: the pair's session once it has one; else the seconds left to wait; or,
    once the wait ran out, the sentence the participant is told (the visit has moved on, as
    ``pair_timeout`` says). Every change is written first (OSError if it cannot be)."""
    protocol = visit.protocol
    wait_s = protocol.visit.pair_wait_s
    block = visit.block_at(visit.step.item).block.name
    me = visit.record.participant
    room = studies.room
    with studies.making:
        live = studies.live(visit)
        if live is not None:
            room.leave(protocol.name, block, me)
            return live
        with visit.change() as record:
            entry = open_wait(visit)
            if entry is None:
                entry = PairEntry(block=block, waiting_unix=time.time())
                record.pairs.append(entry)
        waited = time.time() - entry.waiting_unix
        if waited >= wait_s:
            room.leave(protocol.name, block, me)
            _give_up(visit)
            return NO_PARTNER[protocol.visit.pair_timeout].format(minutes=_minutes(wait_s))
        other = room.take(protocol.name, block, me, time.monotonic())
        if other is None:
            return wait_s - waited
        first = studies.open(protocol, other)
        session = _paired(studies, first, visit, client)
        if session is None:  # they no longer wait (moved on, ran out, or a trial is left)
            room.take(protocol.name, block, me, time.monotonic())
            return wait_s - waited
        return session


def _give_up(visit: StudyVisit) -> None:
    """The visit's wait ran out: say so in its record, and move it on as the protocol's
    ``pair_timeout`` says (past the block and its questions, or to its debrief or its end),
    in one write."""
    with visit.change() as record:
        entry = open_wait(visit)
        if entry is None:  # another of its pages gave up first
            return
        entry.unpaired_unix = time.time()
        position = visit.step.item
        if visit.protocol.visit.pair_timeout == "skip":
            while visit.step.kind in ("play", "questions") and visit.step.item == position:
                record.step += 1
        else:
            record.step = next(i for i, s in enumerate(visit.steps)
                               if s.kind in ("debrief", "complete"))
        visit._settle()


def _paired(studies: Lobby, first: StudyVisit, second: StudyVisit,
            client: str) -> Session | None:
    """The session of ``first`` (who waited first: seat 0) and ``second`` (seat 1) at
    ``second``'s current block, both records written first; None if ``first`` no longer
    waits there, or the two have no trial of the block left in common. Made from the
    address ``client`` (``CoPlay.add_session``: 429, 503)."""
    block = second.block_at(second.step.item).block.name
    if first.record.stopped is not None or first.step.kind != "play" \
            or first.block_at(first.step.item).block.name != block \
            or open_wait(first) is None or studies.live(first) is not None:
        return None
    theirs = {p.trial_in_block for p in second.block_trials(second.step.item)}
    trials = [p for p in first.block_trials(first.step.item) if p.trial_in_block in theirs]
    if not trials:
        return None
    a, b = first.record, second.record
    session = studies.state.add_session(lambda: Session(
        first.protocol, a.participant, a.number or 0, studies.state.settings, plan=trials,
        hooks=PairVisits(first, second), after=study_link(a.study, a.participant),
        second=b.participant), client)
    now = time.time()  # a record that cannot be written: its session expires unopened
    for seat, (visit, partner) in enumerate(((first, b.participant), (second, a.participant))):
        with visit.change() as record:
            entry = record.pairs[-1]  # the open wait (``open_wait``), checked above
            entry.paired_unix, entry.partner = now, partner
            entry.session, entry.seat = session.id, seat
        visit.session, visit.seat = session, seat
    studies.sessions[(a.study, a.participant)] = session
    studies.sessions[(b.study, b.participant)] = session
    return session
