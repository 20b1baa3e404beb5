"""The server's state: how it was started, its live sessions, and the viser relay.

``CoPlay`` is created once per app (``app.state.coplay``; the ``coplay`` dependency hands it to
a route). It makes new sessions, finds them by id, lets a second person join by code
(``server.joining``), and closes the sessions that expired or that nobody will come back to.

What one client, or many, can hold (finding 2 of issue 12):
- at most ``MAX_SESSIONS`` live sessions (a session that is done does not count), then 503;
- at most ``ServerOptions.unstarted_per_client`` (``UNSTARTED_PER_CLIENT``) sessions whose
  first trial has not started per client address, then 429;
- a session whose first trial has not started, with nobody connected to it, expires
  ``UNJOINED_S`` after it was made or last left (its link then opens nothing);
- one whose first trial has not started ``UNSTARTED_S`` after it was made is closed, even
  with its page open, when a new participant needs its place (the page is told why).

So however many addresses make sessions, a burst of them locks a real participant out for
``UNSTARTED_S`` at most. Sessions that ran a trial are closed when nobody has been connected
for ``IDLE_S``, or once they are done and nobody is connected (an experimenter's watch page
does not count: it keeps no session alive, and is told when its session ends). A study's
sessions (made for its visits, ``server.study``) count against their participant's address
like any other, and one between trials (``BETWEEN_TRIALS``) that nobody has been connected to
for ``UNJOINED_S`` is closed, a session that ran trials too: its visit resumes from the disk;
a pair's (``server.pairs``) is closed so when one of its two people has been away that long
(``PARTNER_GONE``), and the other waits for a partner again.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import HTTPException
from starlette.requests import HTTPConnection

from herding.config import PRESETS
from herding.drivers import Controller
from server import joining
from server.clock import WorkerClock
from server.messages import SessionRequest
from server.protocol import Protocol, ProtocolError, check_pairings, quick_protocol
from server.relay import ViserRelay
from server.serve_config import DEFAULTS, ServeConfig, new_token
from server.session import Session, SessionSettings
from server.stage import EXPIRED, Stage
from server.states import SessionState
from server.store import FolderLock, Participants, check_writable, recover_partials
from server.visit import PairVisits, StudyVisit

__all__ = ["BETWEEN_TRIALS", "IDLE_S", "MAX_SESSIONS", "PARTNER_GONE", "SWEEP_S", "UNJOINED_S",
           "UNSTARTED_PER_CLIENT", "UNSTARTED_S", "CoPlay", "ServerOptions", "coplay"]

log = logging.getLogger("herding.server")

MAX_SESSIONS = 64
"""Live sessions (not done) a server holds at once; a new participant beyond that gets 503."""
IDLE_S = 900.0
"""A session that ran a trial and that nobody has been connected to for this long, s, is
closed (an experimenter's run or quick play left between trials; a study's goes sooner,
``BETWEEN_TRIALS``)."""
UNJOINED_S = 120.0
"""A session whose first trial has not started and that nobody is connected to expires this
long after it was made or last left, s."""
UNSTARTED_S = 600.0
"""A session whose first trial has not started this long after it was made, s, is closed
when a new participant needs its place, even with its page open."""
UNSTARTED_PER_CLIENT = DEFAULTS.unstarted_per_client
"""Sessions whose first trial has not started that one client address may hold at once, by
default (``herding serve --unstarted-per-client``, ``ServeConfig``, changes it); as many new
study visits may be made from one address in ``UNSTARTED_S`` (``server.study``)."""
BETWEEN_TRIALS = (SessionState.WAITING, SessionState.READY, SessionState.FEEDBACK)
"""A study's session in one of these states that nobody has been connected to for
``UNJOINED_S`` is closed (a visit's session that ran trials included): the visit is on disk,
and its study link resumes it with a new session."""
PARTNER_GONE = ("Your partner has not been in the game for a while. Going back to the study "
                "page, which finds you a partner again…")
"""Why a pair's session (``server.pairs``) is closed between trials when one of its people
has been away ``UNJOINED_S``: the other goes back to their study link and waits again."""
SWEEP_S = 5.0
"""How often expired sessions are looked for, s (also on every new session)."""


@dataclass
class ServerOptions:
    """How ``herding serve`` was started: its ``ServeConfig``'s values for one process (the
    defaults are its), with the partners and protocols loaded."""

    recordings: Path
    check_partner: Callable[[str], None]
    """Raises ValueError for a partner name the registry does not know."""
    make_partner: Callable[[str], Controller]
    partner: str = DEFAULTS.partner
    """Quick play's default partner."""
    trials: int = DEFAULTS.trials
    """Quick play's default trial count."""
    preset: str = DEFAULTS.preset
    protocols: list[Protocol] = field(default_factory=list)
    countdown_s: float = DEFAULTS.countdown_s
    max_trials: int = DEFAULTS.max_trials
    """Trials that run at once (0: no limit); participants beyond it wait their turn."""
    grace_s: float = DEFAULTS.grace_s
    """How long a page that went away mid-trial has to come back before the trial stops, s."""
    partners: list[str] = field(default_factory=list)
    """Partner names offered on the start page."""
    token: str = field(default_factory=new_token)
    """The experimenter's token: the live sessions, the recordings, the protocols and the
    watch pages need it (``Authorization: Bearer TOKEN`` or ``?token=TOKEN``)."""
    unstarted_per_client: int = DEFAULTS.unstarted_per_client
    """Sessions not yet started one client address may hold (raise it for a lab whose
    machines reach the server through one address)."""
    worker: str = ""
    """This server's name as one worker of several (``server.front``; it leads its session
    ids and names its lock and its recordings), "" for a server alone."""
    front_pid: int | None = None
    """The pid of the front that started this worker, if one did: the server a second one on
    the folder is told of."""
    clock: str = DEFAULTS.clock
    """What ticks the live trials (``CLOCKS``): "worker", one clock for every trial of the
    process, which steps them as one batch (``server.clock.WorkerClock``), or "trial", a
    clock per trial on its session's thread (measured side by side: docs/operations.md)."""

    def __post_init__(self) -> None:  # checked as the command line checks them (ConfigError)
        ServeConfig(partner=self.partner, trials=self.trials, preset=self.preset,
                    countdown_s=self.countdown_s, max_trials=self.max_trials,
                    grace_s=self.grace_s, unstarted_per_client=self.unstarted_per_client,
                    worker_name=self.worker or None, clock=self.clock)

    @classmethod
    def serving(cls, config: ServeConfig, check_partner: Callable[[str], None],
                make_partner: Callable[[str], Controller], partners: list[str],
                protocols: list[Protocol], front_pid: int | None = None) -> ServerOptions:
        """The options of a server (or one worker) started with ``config``, with the partner
        tools, the partners offered and the protocols loaded."""
        return cls(recordings=config.recordings, check_partner=check_partner,
                   make_partner=make_partner, partner=config.partner, trials=config.trials,
                   preset=config.preset, protocols=protocols, countdown_s=config.countdown_s,
                   max_trials=config.max_trials, grace_s=config.grace_s, partners=partners,
                   token=config.resolved_token(),
                   unstarted_per_client=config.unstarted_per_client,
                   worker=config.worker_name or "", front_pid=front_pid, clock=config.clock)


class CoPlay:
    """The server's state: its sessions, the viser relay, where recordings go."""

    def __init__(self, options: ServerOptions) -> None:
        self.options = options
        check_writable(options.recordings)
        # one server (or worker of a name) per folder from here; it recovers only its own
        self.folder_lock = FolderLock(options.recordings, options.worker, options.front_pid)
        for path, what in recover_partials(options.recordings, options.worker):
            log.warning("%s: %s", path, what)
        self.participants = Participants(options.recordings)
        self.settings = SessionSettings(
            recordings=options.recordings, make_partner=options.make_partner,
            countdown_s=options.countdown_s, max_trials=options.max_trials,
            grace_s=options.grace_s, worker=options.worker,
            clock=WorkerClock() if options.clock == "worker" else None)
        self.sessions: dict[str, Stage] = {}
        self.creators: dict[str, str] = {}
        """The client address each live session was made from, by session id."""
        self._join_failures: dict[str, int] = {}
        """Wrong join codes aimed at each session (``server.joining``), by session id."""
        self._lock = threading.Lock()
        """Guards the sessions, their creators and the join failures: routes run in a thread
        pool."""
        self.relay = ViserRelay()
        self.viser = self.relay.server
        """The viser server (listening on 127.0.0.1 only)."""
        self.front: str | None = None
        """A session the start page hands straight to (``herding replay``), or None."""

    def close(self) -> None:
        """End every session (running trials are kept as aborted) and stop viser."""
        for s in list(self.sessions.values()):
            s.close()
        if self.settings.clock is not None:
            self.settings.clock.close()
        self.relay.close()
        self.folder_lock.release()

    def protocol(self, name: str) -> Protocol:
        """The protocol ``name`` this server runs (404 if none)."""
        for p in self.options.protocols:
            if p.name == name:
                return p
        known = ", ".join(p.name for p in self.options.protocols) or "none"
        raise HTTPException(404, f"no protocol {name!r} on this server (known: {known})")

    def session(self, sid: str) -> Stage:
        """The live session ``sid`` (404 if none)."""
        try:
            return self.sessions[sid]
        except KeyError:
            raise HTTPException(404, "no such session (it may have ended with a restart)")\
                from None

    def _expired(self, s: Stage, now: float, need_room: bool) -> str | None:
        """Why session ``s`` is to be closed now (a sentence for its page), or None."""
        if not isinstance(s, Session):
            return None
        connected = any(x.send for x in s.seats)  # a person: a watch page holds nothing
        if isinstance(s.hooks, PairVisits) and s.state in BETWEEN_TRIALS \
                and not all(x.send for x in s.seats) and now - s.last_activity > UNJOINED_S:
            return PARTNER_GONE  # each visit is on disk: its link waits for a partner again
        if not _started(s):
            if not connected and now - s.last_activity > UNJOINED_S:
                return "nobody came"
            if need_room and now - s.created > UNSTARTED_S:
                return (f"This session expired: its first trial did not start within "
                        f"{UNSTARTED_S / 60:g} minutes. Start again from the start page.")
            return None
        if connected:
            return None
        if s.state == SessionState.DONE or now - s.last_activity > IDLE_S:
            return "over"
        if isinstance(s.hooks, (StudyVisit, PairVisits)) and s.state in BETWEEN_TRIALS \
                and now - s.last_activity > UNJOINED_S:
            return "over"  # a study's: its visit is on disk, and its link makes a new one
        return None

    def load(self) -> dict[str, int | str]:
        """How busy this server is, for a front placing new sessions (``server.front``): its
        worker name, live sessions and running trials."""
        with self._lock:
            stages = [s for s in self.sessions.values() if isinstance(s, Session)]
        live = sum(1 for s in stages if s.state != SessionState.DONE)
        running = sum(1 for s in stages if s.state == SessionState.RUNNING)
        return {"worker": self.options.worker, "live": live, "running": running}

    def _live(self) -> int:
        """Sessions that count against ``MAX_SESSIONS``: those not done."""
        return sum(1 for s in self.sessions.values()
                   if isinstance(s, Session) and s.state != SessionState.DONE)

    def _drop(self, need_room: bool) -> list[tuple[Stage, str]]:
        """Take the expired sessions out (under the lock); returns them with why."""
        now = time.time()
        out = []
        for sid, s in list(self.sessions.items()):
            why = self._expired(s, now, need_room)
            if why is not None:
                out.append((self.sessions.pop(sid), why))
                self.creators.pop(sid, None)
                self._join_failures.pop(sid, None)
        return out

    @staticmethod
    def _close(dropped: list[tuple[Stage, str]]) -> None:
        """Close sessions taken out, telling any page still open why (their recordings are
        all kept)."""
        for s, why in dropped:
            log.info("session %s closed: %s", s.id[:6], why)
            s.end_links(EXPIRED, why)
            s.close()

    def sweep(self) -> None:
        """Close the sessions that expired (run every ``SWEEP_S``)."""
        with self._lock:
            dropped = self._drop(need_room=False)
        self._close(dropped)

    def new_session(self, req: SessionRequest, client: str = "") -> Session:
        """A participant's new run, made from the address ``client``: a protocol, or quick
        play with a partner (422 for a request that names what this server does not offer;
        503 when it is full; 429 when ``client`` holds its most sessions not yet started)."""
        if req.protocol and req.partner:
            raise HTTPException(422, "give a protocol or a partner, not both")
        if req.protocol:
            protocol = self.protocol(req.protocol)
        else:
            partner = req.partner or self.options.partner
            offered = {*self.options.partners, self.options.partner}
            if partner not in offered:  # a participant never names a file to load
                raise HTTPException(422, f"partner {partner!r} is not offered here; choose "
                                    f"one of {', '.join(sorted(offered))}")
            if req.preset not in PRESETS:
                raise HTTPException(422, f"unknown preset {req.preset!r}; choose one of "
                                    f"{', '.join(sorted(PRESETS))}")
            try:
                protocol = quick_protocol(partner, req.trials, req.preset, int(time.time()),
                                          self.options.check_partner)
                check_pairings(protocol, self.options.make_partner)
            except ProtocolError as err:
                raise HTTPException(422, str(err).removeprefix("quick play: ")) from None
        return self.add_session(
            lambda: Session(protocol, req.participant,
                            self.participants.number(protocol.name, req.participant),
                            self.settings), client)

    def add_session(self, make: Callable[[], Session], client: str = "") -> Session:
        """Hold the new session ``make()`` builds for the address ``client`` (503 when the
        server is full; 429 when ``client`` holds its most sessions not yet started; nothing
        is built then)."""
        dropped: list[tuple[Stage, str]] = []
        try:
            with self._lock:
                dropped = self._drop(need_room=False)
                if self._live() >= MAX_SESSIONS:
                    dropped += self._drop(need_room=True)
                self._check_room(client)
                session = make()
                self.sessions[session.id] = session
                self.creators[session.id] = client
        finally:
            self._close(dropped)  # outside the lock: closing waits for their threads
        log.info("session %s: participant %s, protocol %s (participant #%d)",
                 session.id[:6], session.seats[0].participant, session.protocol.name,
                 session.participant_number)
        return session

    def _check_room(self, client: str) -> None:
        """503 when the server is full, 429 when ``client`` holds its most sessions not yet
        started (under the lock)."""
        if self._live() >= MAX_SESSIONS:
            raise HTTPException(503, f"the server is full ({MAX_SESSIONS} sessions); try "
                                "again when a session has ended")
        cap = self.options.unstarted_per_client
        mine = sum(1 for sid, s in self.sessions.items()
                   if self.creators.get(sid) == client and not _started(s))
        if mine >= cap:
            raise HTTPException(429, f"{mine} sessions made from your address have not "
                                f"started yet (at most {cap}): start one of them, or close "
                                f"their pages and try again in {UNJOINED_S / 60:g} minutes")

    def join(self, code: str, participant: str) -> Session:
        """Seat 1 of the human–human session whose code this is, for ``participant``: once.
        404 for a code no session has now (a wrong guess counts against the sessions its tag
        names, and ``joining.JOIN_FAILURES`` of them replace a session's code), 409 for a
        code already used (the seat stays its first claimant's, reached with their link)."""
        given = joining.normalise(code)
        rotated: list[Session] = []
        with self._lock:
            aimed = [s for s in self.sessions.values() if isinstance(s, Session)
                     and s.two_people and s.by_code and given is not None
                     and joining.tag(s.code) == joining.tag(given)]
            found = [s for s in aimed if joining.matches(s.code, given or "")]
            if found:
                session = found[0]
                seat = session.seats[1]
                if seat.participant is not None:
                    raise HTTPException(409, "this code has been used: the session has its "
                                        "second person, who goes on with their own link")
                seat.participant = participant
                self._join_failures.pop(session.id, None)
                log.info("session %s: %s joined by code", session.id[:6], participant)
                return session
            for s in aimed:
                if s.seats[1].participant is not None:
                    continue
                failures = self._join_failures.get(s.id, 0) + 1
                self._join_failures[s.id] = failures
                if failures >= joining.JOIN_FAILURES:
                    s.code = joining.new_code()
                    self._join_failures.pop(s.id, None)
                    rotated.append(s)
        for s in rotated:
            log.warning("session %s: %d wrong join codes; it has a new code", s.id[:6],
                        joining.JOIN_FAILURES)
            s.broadcast_status()  # the participant's page shows the new code
        shown = given or code.strip().upper()
        raise HTTPException(404, f"no session waiting for a partner with code {shown}")


def _started(s: Stage) -> bool:
    """Whether a session's first trial has started (a replay counts as started)."""
    if not isinstance(s, Session):
        return True
    return s.trial_index > 0 or s.state not in (SessionState.WAITING, SessionState.READY)


def coplay(conn: HTTPConnection) -> CoPlay:
    """The app's state, for a route (a FastAPI dependency)."""
    return conn.app.state.coplay
