"""What every live thing the pages show has in common: seats for its people, viser tabs that
draw its world, its status, and its tick statistics.

``Stage`` is the base of ``server.session.Session`` (co-play) and
``server.replay.ReplaySession`` (a recording played back); the sockets (``server.sockets``)
and the viser relay (``server.relay``) talk to a stage only through it.

One page per seat: each page (a browser tab) names itself with a random ``tab`` id in its
play socket's and its viser tab's URLs. A seat holds one play socket and one viser tab, both
of the page that came last (``Stage.take_seat``): a newer page takes over, and the older
one's connections are told so and closed (close code ``REPLACED``); a replaced page cannot
come back (reloading it makes it a new page, which takes over in turn). A trial goes on
through a takeover: the seat is never left empty. Every connection of a seat draws on the
seat's one message allowance (``Seat.allowance``), however often it reconnects.
"""

from __future__ import annotations

import logging
import re
import secrets
import threading
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from starlette.requests import HTTPConnection

from herding.config import TaskConfig
from herding.measures import inside_xy
from herding.world import WorldState
from policies.human import GAMEPAD_DEAD_ZONE, POINTER_LAG_S, HumanController
from server import ratelimit
from server.clock import TickStats
from server.ids import new_session_id
from server.ratelimit import TokenBucket
from server.scene import CAMERA_FOV, COLOURS, RING_SCALE, FieldView, View, colour_words, fit
from server.states import SessionState

__all__ = ["EXPIRED", "REPLACED", "REPLACED_TEXT", "RETIRED_TABS", "VISER_RATE", "WATCH_ENDED",
           "Seat", "SendFrame", "Stage", "page_tab"]

log = logging.getLogger("herding.server")

REPLACED = 4409
"""Close code of a connection whose seat a newer page took over."""
EXPIRED = 4410
"""Close code of a connection whose session was closed (it expired)."""
RETIRED_TABS = 16
"""Replaced pages a seat remembers (and keeps out)."""
VISER_RATE = 60.0
"""viser messages per second a seat's tab may send (bursts of as many); the page sends a
camera state when it opens and when its size changes."""
REPLACED_TEXT = ("This session was opened in another tab or window, which now plays it. "
                  "Reload this page to play here instead.")

WATCH_ENDED = ("This session has ended: its part of the run was played, or nobody was in it "
               "any more. A study's next part is a new session of the same participant: this "
               "page opens it as soon as it starts.")
"""What a watch page is told when the session it shows is closed."""

End = Callable[[int, str], None]
"""Closes one connection, with a close code and a sentence for its page (thread-safe)."""
SendFrame = Callable[[str, bytes], None]
"""Sends a viser tab a frame: the name of the node it moves, and the websocket message
(``server.scene.FieldView.frame``; thread-safe)."""


_TAB = re.compile(r"[A-Za-z0-9_-]{8,64}")



def page_tab(conn: HTTPConnection) -> str:
    """The page a connection comes from: its ``?tab=`` id, or a new one for a connection
    that names none (each such connection is a page of its own)."""
    tab = conn.query_params.get("tab", "")
    return tab if _TAB.fullmatch(tab) else "_" + secrets.token_urlsafe(12)


def _bucket(rate: float) -> TokenBucket:
    return TokenBucket(rate, rate)


@dataclass
class Seat:
    """One herder slot's person: their input, their connection and their tabs."""

    index: int
    participant: str | None = None
    human: HumanController = field(default_factory=HumanController)
    send: Callable[[dict[str, Any]], None] | None = None
    """Sends a message to the person's page (thread-safe), or None while disconnected."""
    ready: bool = False
    aspect: float = 16 / 9
    key: str = field(default_factory=lambda: secrets.token_urlsafe(12))
    """The seat's own key, in its person's links: the session id alone opens no seat (a
    person who joined by code learns the id, but only seat 1's key)."""
    allowance: TokenBucket = field(default_factory=lambda: _bucket(ratelimit.RATE_LIMIT))
    """Play-socket messages, for all the seat's sockets together."""
    replies: TokenBucket = field(default_factory=lambda: _bucket(ratelimit.ERROR_REPLIES))
    """Error replies to the seat's sockets, together."""
    viser_allowance: TokenBucket = field(default_factory=lambda: _bucket(VISER_RATE))
    """viser messages from the seat's tabs, together."""
    tab: str | None = None
    """The page that holds the seat now (its ``tab`` id)."""
    retired: deque[str] = field(default_factory=lambda: deque(maxlen=RETIRED_TABS))
    """Pages that were taken over; they stay out."""
    links: dict[str, End] = field(default_factory=dict)
    """The seat's connections, by kind ("play", "viser"): how to close each."""


@dataclass
class _Tab:
    """A viser tab showing a stage: its client, the seat it draws for (None: a viewer), how
    its frames reach it, and its drawing (None until drawn)."""

    client: Any
    seat: int | None
    send_frame: SendFrame
    view: FieldView | None = None


class Stage(ABC):
    """What every live thing the pages show has: an id, seats, tabs drawn by viser, and tick
    statistics. ``Session`` (co-play) and ``server.replay.ReplaySession`` build on it."""

    two_people = False
    state: SessionState
    """Where it is (a replay uses ready, running and feedback)."""

    def __init__(self, worker: str = "") -> None:
        """worker: the name of the worker holding it ("" for a server alone)."""
        self.id = new_session_id(worker)
        """Unguessable: it is the participant's key to the session."""
        self.seats = [Seat(0), Seat(1)]
        self.stats = TickStats()
        self.bytes_out = 0
        """Bytes sent to this session's viser tabs so far (counted by the proxy)."""
        self.viser_dropped = 0
        """Messages from this session's viser tabs the relay dropped (not on its list)."""
        self.recordings: list[str] = []
        self.writing: Path | None = None
        """The partial file of the trial being recorded now, if one is."""
        self.watchers: set[Callable[[dict[str, Any]], None]] = set()
        """Senders to the experimenter's watch pages (status only, no input)."""
        self.watch_ends: set[End] = set()
        """Closers of the watch pages' sockets (``end_links`` tells them the session ended)."""
        self._world: WorldState | None = None
        self._views: dict[int, _Tab] = {}
        """The viser tabs showing it, by viser client id."""
        self._lock = threading.RLock()
        self.viewer_aspect = 16 / 9
        """The experimenter's watch page's width/height (its tabs' cameras fit it)."""

    @property
    @abstractmethod
    def config(self) -> TaskConfig:
        """The task now on screen."""

    def marked_herders(self, seat: int | None) -> tuple[int, ...]:
        """The herders a tab of ``seat`` (None: a viewer) marks: the person's own."""
        return () if seat is None else (seat,)

    def predicted(self, seat: int | None) -> bool:
        """Whether the page of ``seat`` draws its own herder ahead of the frames itself
        (``web/play.js``): its tabs' scenes then leave that herder out, and each frame's
        position of it goes to the page (``{"type": "frame", "k", "own"}``)."""
        return False

    def people_seats(self) -> list[int]:
        """The seats people sit in: seat 0, and seat 1 when a block is human–human."""
        return [0, 1] if self.two_people else [0]

    def take_seat(self, seat: int, kind: str, tab: str, end: End) -> bool:
        """A connection of ``kind`` ("play" or "viser") from page ``tab`` takes ``seat``;
        ``end`` closes it. False for a page that was taken over (it stays out). Otherwise
        the seat's connections from any other page are closed (``REPLACED``), as is its
        earlier connection of this kind, and this one is the seat's."""
        with self._lock:
            s = self.seats[seat]
            if tab in s.retired:
                return False
            if s.tab != tab:
                if s.tab is not None:
                    s.retired.append(s.tab)
                    log.info("session %s seat %d: a newer page took over", self.id[:6], seat)
                s.tab = tab
                old = list(s.links.values())
                s.links.clear()
            else:
                old = [s.links.pop(kind)] if kind in s.links else []
            s.links[kind] = end
        for close in old:
            close(REPLACED, REPLACED_TEXT)
        return True

    def leave_seat(self, seat: int, kind: str, end: End) -> None:
        """A connection that took ``seat`` went away."""
        with self._lock:
            links = self.seats[seat].links
            if links.get(kind) == end:  # equal, not identical: a bound method is made anew
                del links[kind]

    def end_links(self, code: int, message: str) -> None:
        """Close every seat's connections, with ``code`` and ``message`` for the pages, and
        every watch page's, with ``WATCH_ENDED``."""
        with self._lock:
            ends = [e for s in self.seats for e in s.links.values()]
            for s in self.seats:
                s.links.clear()
            watching = list(self.watch_ends)
            self.watch_ends.clear()
        for close in ends:
            close(code, message)
        for close in watching:
            close(code, WATCH_ENDED)

    def set_aspect(self, seat: int | None, aspect: float) -> None:
        """The seat's page (None: a watch page) reports its view's width/height: re-aim its
        tabs' cameras."""
        if seat is None:
            self.viewer_aspect = aspect
        else:
            self.seats[seat].aspect = aspect
        with self._lock:
            for tab in self._views.values():
                if tab.view is not None and tab.seat == seat:
                    aimed = tab.view.aim_camera(aspect)
                    if seat is not None:
                        self._send_view(seat, aimed)

    def _send_view(self, seat: int, view: View) -> None:
        """Tell the seat's page where its camera is, so it can map the pointer to the field
        (and the keys to the directions shown), and the colours' words, for its texts."""
        send = self.seats[seat].send
        if send is not None:
            send({"type": "view", "fov": CAMERA_FOV, "height": view.height,
                  "centre": list(view.centre), "centre_y": view.centre[1],
                  "up": list(view.up), "turned": view.turned,
                  "field": [self.config.field_width, self.config.field_height],
                  "colours": colour_words(),
                  **({"predict": self._prediction()} if self.predicted(seat) else {})})

    def _prediction(self) -> dict[str, Any]:
        """What a predicting page needs to move its own herder as the server will
        (``policies.human.InputState.command``, ``herding.dynamics.step``) and to draw it."""
        cfg = self.config
        return {"dt": cfg.dt, "max_speed": cfg.herder_max_speed,
                "radius": cfg.herder_radius, "ring": RING_SCALE,
                "pointer_lag_s": POINTER_LAG_S, "dead_zone": GAMEPAD_DEAD_ZONE,
                "rgb": {role: list(COLOURS[role].rgb) for role in ("you", "ring")}}

    def attach_view(self, client: Any, seat: int | None, send_frame: SendFrame) -> None:
        """A viser tab (client) shows this session, drawn for ``seat`` (None: a viewer);
        ``send_frame`` takes its frames to it (``server.relay``)."""
        with self._lock:
            self._views[client.client_id] = _Tab(client, seat, send_frame)
            self._draw_scene(client.client_id)

    def detach_view(self, client_id: int) -> None:
        """A viser tab went away."""
        with self._lock:
            self._views.pop(client_id, None)

    def _redraw(self) -> None:
        """Rebuild every tab's scene (a new trial, maybe a new task)."""
        with self._lock:
            for cid in list(self._views):
                self._draw_scene(cid)

    def _draw_scene(self, client_id: int) -> None:
        tab = self._views[client_id]
        seat = tab.seat
        aspect = self.seats[seat].aspect if seat is not None else self.viewer_aspect
        try:
            tab.view = FieldView(tab.client, self.config, self.marked_herders(seat), aspect,
                                 hidden=self.predicted(seat), world=self._world)
        except Exception:  # the tab closed while its scene was being built
            log.exception("session %s: drawing a tab's scene failed", self.id[:6])
            return
        if seat is not None:
            self._send_view(seat, fit(self.config, aspect))
        self._show(self._world)

    def _show(self, world: WorldState | None) -> None:
        """Move every tab's discs to ``world``: one frame to each tab (``FieldView.frame``),
        and a predicting page its own herder's position (``send_frames``)."""
        if world is None:
            return
        ins = inside_xy(world.target_pos[0].tolist(), self.config)
        for tab in list(self._views.values()):
            view = tab.view
            if view is None:
                continue
            try:
                tab.send_frame(view.name,
                               view.frame(world.herder_pos[0], world.target_pos[0], ins))
            except Exception:  # a drawing of another task, not yet redrawn: its redraw follows
                log.debug("session %s: a tab's frame failed", self.id[:6], exc_info=True)
        self.send_frames(world, [i for i in range(len(self.seats)) if self.predicted(i)])

    def send_frames(self, world: WorldState, seats: list[int]) -> None:
        """Send the pages of ``seats`` their own herder's position in ``world``, m
        (``{"type": "frame", "k": frame, "own": [x, y]}``): a predicting page's, each frame."""
        for seat in seats:
            send = self.seats[seat].send
            if send is not None:
                own = world.herder_pos[0][self.marked_herders(seat)[0]]
                send({"type": "frame", "k": int(world.frame[0]),
                      "own": [float(own[0]), float(own[1])]})

    def broadcast_status(self, status: dict[str, Any] | None = None) -> None:
        """Send the status to every connected person and every watcher."""
        status = status or self.status()
        for s in self.seats:
            send = s.send
            if send is not None:
                send({**status, "seat": s.index})
        for watcher in list(self.watchers):
            watcher({**status, "seat": None})

    @abstractmethod
    def status(self) -> dict[str, Any]:
        """The state the pages see."""


    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """For the experimenter's list of live sessions (``server.api.SessionInfo``)."""

    @abstractmethod
    def connect(self, seat: int, send: Callable[[dict[str, Any]], None],
                participant: str | None = None) -> None:
        """A person's page connected to ``seat``; ``send`` reaches it (thread-safe)."""

    @abstractmethod
    def disconnect(self, seat: int) -> None:
        """A person's page went away."""

    @abstractmethod
    def press_start(self, seat: int) -> None:
        """A person asked to go on (Space, Enter or the gamepad's A)."""

    @abstractmethod
    def close(self) -> None:
        """Stop whatever runs (its thread ends)."""
