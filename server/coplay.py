"""The server's state: how it was started, its live sessions, and the viser relay.

``CoPlay`` is created once per app (``app.state.coplay``; the ``coplay`` dependency hands it to
a route). It makes new sessions, finds them by id, and closes the ones nobody will come back
to when room is needed.
"""

from __future__ import annotations

import logging
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fastapi import HTTPException
from starlette.requests import HTTPConnection

from herding.config import PRESETS
from herding.drivers import Controller
from server.messages import SessionRequest
from server.protocol import Protocol, ProtocolError, check_pairings, quick_protocol
from server.relay import ViserRelay
from server.session import GRACE_S, Session, SessionSettings
from server.stage import Stage
from server.states import SessionState
from server.store import FolderLock, Participants, check_writable, recover_partials

__all__ = ["IDLE_S", "MAX_SESSIONS", "CoPlay", "ServerOptions", "coplay"]

log = logging.getLogger("herding.server")

MAX_SESSIONS = 64
"""Live sessions a server holds at once; a new participant beyond that gets 503."""
IDLE_S = 3600.0
"""A session nobody has been connected to for this long, s, is closed when room is needed."""


@dataclass
class ServerOptions:
    """How ``herding serve`` was started."""

    recordings: Path
    check_partner: Callable[[str], None]
    """Raises ValueError for a partner name the registry does not know."""
    make_partner: Callable[[str], Controller]
    partner: str = "ts"
    """Quick play's default partner."""
    trials: int = 3
    """Quick play's default trial count."""
    preset: str = "paper"
    protocols: list[Protocol] = field(default_factory=list)
    countdown_s: float = 3.0
    max_trials: int = 4
    """Trials that run at once (0: no limit); participants beyond it wait their turn."""
    grace_s: float = GRACE_S
    """How long a page that went away mid-trial has to come back before the trial stops, s."""
    partners: list[str] = field(default_factory=list)
    """Partner names offered on the start page."""
    token: str = field(default_factory=lambda: secrets.token_urlsafe(18))
    """The experimenter's token: the live sessions, the recordings, the protocols and the
    watch pages need it (``Authorization: Bearer TOKEN`` or ``?token=TOKEN``)."""


class CoPlay:
    """The server's state: its sessions, the viser relay, where recordings go."""

    def __init__(self, options: ServerOptions) -> None:
        self.options = options
        check_writable(options.recordings)
        self.folder_lock = FolderLock(options.recordings)  # one server per folder, from here
        for path, what in recover_partials(options.recordings):
            log.warning("%s: %s", path, what)
        self.participants = Participants(options.recordings)
        self.settings = SessionSettings(options.recordings, options.make_partner,
                                        options.countdown_s, options.max_trials,
                                        options.grace_s)
        self.sessions: dict[str, Stage] = {}
        self.relay = ViserRelay()
        self.viser = self.relay.server
        """The viser server (listening on 127.0.0.1 only)."""
        self.front: str | None = None
        """A session the start page hands straight to (``herding replay``), or None."""

    def close(self) -> None:
        """End every session (running trials are kept as aborted) and stop viser."""
        for s in list(self.sessions.values()):
            s.close()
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

    def _evict(self) -> None:
        """Close the sessions nobody will come back to: over, or unattended for
        ``IDLE_S``, with nobody connected (their recordings are all kept)."""
        now = time.time()
        for sid, s in list(self.sessions.items()):
            if not isinstance(s, Session) or any(x.send for x in s.seats) or s.watchers:
                continue
            if s.state == SessionState.DONE or now - s.last_activity > IDLE_S:
                self.sessions.pop(sid, None)
                s.close()

    def new_session(self, req: SessionRequest) -> Session:
        """A participant's new run: a protocol, or quick play with a partner (422 for a
        request that names what this server does not offer; 503 when it is full)."""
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
        number = self.participants.number(protocol.name, req.participant)
        return self.add_session(Session(protocol, req.participant, number, self.settings))

    def add_session(self, session: Session) -> Session:
        """Hold a new session (503 when the server is full)."""
        self._evict()
        if len(self.sessions) >= MAX_SESSIONS:
            raise HTTPException(503, f"the server is full ({MAX_SESSIONS} sessions); try "
                                "again when a session has ended")
        self.sessions[session.id] = session
        log.info("session %s: participant %s, protocol %s (participant #%d)",
                 session.id[:6], session.seats[0].participant, session.protocol.name,
                 session.participant_number)
        return session


def coplay(conn: HTTPConnection) -> CoPlay:
    """The app's state, for a route (a FastAPI dependency)."""
    return conn.app.state.coplay
