"""What every live thing the pages show has in common: seats for its people, viser tabs that
draw its world, its status, and its tick statistics.

``Stage`` is the base of ``server.session.Session`` (co-play) and
``server.replay.ReplaySession`` (a recording played back); the sockets (``server.sockets``)
and the viser relay (``server.relay``) talk to a stage only through it.
"""

from __future__ import annotations

import logging
import secrets
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from herding.config import TaskConfig
from herding.measures import inside
from herding.world import WorldState
from policies.human import HumanController
from server.clock import TickStats
from server.scene import CAMERA_FOV, FieldView, camera_centre_y, camera_height
from server.states import SessionState

__all__ = ["Seat", "Stage"]

log = logging.getLogger("herding.server")


@dataclass
class Seat:
    """One herder slot's person: their input, their connection and their tabs."""

    index: int
    participant: str | None = None
    human: HumanController = field(default_factory=HumanController)
    send: Callable[[dict[str, Any]], None] | None = None
    """Sends a message to the person's page (thread-safe), or None while disconnected."""
    kick: Callable[[], None] | None = None
    """Lets the connected page go when a newer one takes the seat over (thread-safe)."""
    ready: bool = False
    aspect: float = 16 / 9
    key: str = field(default_factory=lambda: secrets.token_urlsafe(12))
    """The seat's own key, in its person's links: the session id alone opens no seat (a
    person who joined by code learns the id, but only seat 1's key)."""


class Stage(ABC):
    """What every live thing the pages show has: an id, seats, tabs drawn by viser, and tick
    statistics. ``Session`` (co-play) and ``server.replay.ReplaySession`` build on it."""

    two_people = False
    state: SessionState
    """Where it is (a replay uses ready, running and feedback)."""

    def __init__(self) -> None:
        self.id = secrets.token_urlsafe(16)
        """Unguessable: it is the participant's key to the session."""
        self.seats = [Seat(0), Seat(1)]
        self.stats = TickStats()
        self.bytes_out = 0
        """Bytes sent to this session's viser tabs so far (counted by the proxy)."""
        self.recordings: list[str] = []
        self.writing: Path | None = None
        """The partial file of the trial being recorded now, if one is."""
        self.watchers: set[Callable[[dict[str, Any]], None]] = set()
        """Senders to the experimenter's watch pages (status only, no input)."""
        self._world: WorldState | None = None
        self._views: dict[int, tuple[Any, int | None, FieldView | None]] = {}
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

    def people_seats(self) -> list[int]:
        """The seats people sit in: seat 0, and seat 1 when a block is human–human."""
        return [0, 1] if self.two_people else [0]

    def set_aspect(self, seat: int | None, aspect: float) -> None:
        """The seat's page (None: a watch page) reports its view's width/height: re-aim its
        tabs' cameras."""
        if seat is None:
            self.viewer_aspect = aspect
        else:
            self.seats[seat].aspect = aspect
        with self._lock:
            for _, view_seat, view in self._views.values():
                if view is not None and view_seat == seat:
                    height = view.aim_camera(aspect)
                    if seat is not None:
                        self._send_view(seat, height)

    def _send_view(self, seat: int, height: float) -> None:
        """Tell the seat's page where its camera is, so it can map the pointer to the field."""
        send = self.seats[seat].send
        if send is not None:
            send({"type": "view", "fov": CAMERA_FOV, "height": height,
                  "centre_y": camera_centre_y(height),
                  "field": [self.config.field_width, self.config.field_height]})

    def attach_view(self, client: Any, seat: int | None) -> None:
        """A viser tab (client) shows this session, drawn for ``seat`` (None: a viewer)."""
        with self._lock:
            self._views[client.client_id] = (client, seat, None)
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
        client, seat, _ = self._views[client_id]
        aspect = self.seats[seat].aspect if seat is not None else self.viewer_aspect
        try:
            view = FieldView(client, self.config, self.marked_herders(seat), aspect)
        except Exception:  # the tab closed while its scene was being built
            log.exception("session %s: drawing a tab's scene failed", self.id[:6])
            return
        self._views[client_id] = (client, seat, view)
        if seat is not None:
            self._send_view(seat, camera_height(self.config, aspect))
        self._show(self._world)

    def _show(self, world: WorldState | None) -> None:
        """Move every tab's discs to ``world`` (one atomic, flushed batch per tab)."""
        if world is None:
            return
        ins = inside(world.target_pos[0], self.config)
        for client, _, view in list(self._views.values()):
            if view is None:
                continue
            try:
                with client.atomic():
                    view.update(world.herder_pos[0], world.target_pos[0], ins)
                client.flush()
            except Exception:  # a tab that closed mid-update; its detach follows
                log.debug("session %s: a tab update failed", self.id[:6], exc_info=True)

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
                participant: str | None = None,
                kick: Callable[[], None] | None = None) -> None:
        """A person's page connected to ``seat``; ``send`` reaches it and ``kick`` lets it go
        when a newer page takes the seat over (both thread-safe)."""

    @abstractmethod
    def disconnect(self, seat: int) -> None:
        """A person's page went away."""

    @abstractmethod
    def press_start(self, seat: int) -> None:
        """A person asked to go on (Space, Enter or the gamepad's A)."""

    @abstractmethod
    def close(self) -> None:
        """Stop whatever runs (its thread ends)."""
