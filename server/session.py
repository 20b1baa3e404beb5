"""One co-play session: its people, its protocol run, and its 50 Hz loop.

A session belongs to one participant (and, for human–human blocks, a second person who joined
by the session's code). It walks through the participant's trial plan:

    waiting ──(everyone connected)──▶ ready ──(everyone pressed start)──▶ countdown
      ▲                                 ▲                                     │
      │ a person left                   │ next trial                          ▼
      └──────────── running ◀───────────┼────────────────────────────── running
                       │                │
                       └──▶ feedback ───┘ ──(no trials left)──▶ done

The loop runs in the session's own thread. A trial advances in fixed 0.02 s steps on the
monotonic clock: tick k is scheduled at t0 + k·dt; a late tick runs as soon as it can and the
next ones follow at once until the loop is back on schedule, so no frame is ever dropped and the
clock never drifts. Within each tick: the human inputs that arrived since the last tick are
applied (``policies.human``), both controllers give their command (an agent decides inside the
tick at its own rate), the world steps, the frame is appended to the recording, and every tab
of the session gets the new positions (one viser atomic batch, flushed).
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.drivers import Controller
from herding.measures import inside
from herding.record import RecordingWriter
from herding.rollout import TrialRunner
from herding.world import WorldState, reset
from policies.human import HumanController, ReleaseEvent
from server.protocol import Protocol, TrialPlan
from server.scene import CAMERA_FOV, FieldView, camera_height
from server.store import check_writable

__all__ = [
    "FLUSH_EVERY", "MAX_BEHIND_S", "PLAYING", "SPIN_S", "Seat", "Session", "SessionSettings",
    "Stage", "TickStats", "sleep_until",
]

log = logging.getLogger("herding.server")

PLAYING = ("countdown", "running")
"""States in which the world is on screen and the trial is about to run or running."""
_STATUS_EVERY = 5
"""Send the heads-up display's status every this many ticks (10 Hz at 50 Hz)."""
SPIN_S = 0.002
"""The last stretch before a tick's deadline is waited out by polling the clock, s. On these
virtual machines ``time.sleep`` alone wakes up to 3 ms late (p99 3.2 ms for 20 ms sleeps, a
halted virtual CPU is slow to wake); polling the last 2 ms brings the p99 to 0.01 ms, at the
cost of 2 ms of one core per 20 ms tick (measured by ``benchmarks/coplay.py``)."""


@dataclass
class SessionSettings:
    """What every session of a server shares."""

    recordings: Path
    """Folder the recordings are written to (one sub-folder per participant)."""
    make_partner: Callable[[str], Controller]
    """Builds an agent partner by name (``policies.registry.make``)."""
    countdown_s: float = 3.0
    """Seconds the start layout is shown before a trial runs."""
    max_trials: int = 0
    """Trials that may run at once on this server (0: no limit). A participant beyond it
    waits, told so, until a trial ends (the README's load table shows what one process
    keeps up with)."""
    slots: threading.BoundedSemaphore | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if self.max_trials < 0:
            raise ValueError(f"max_trials must be >= 0, got {self.max_trials}")
        if self.max_trials:
            self.slots = threading.BoundedSemaphore(self.max_trials)


class TickStats:
    """Lateness of the recent ticks (actual − scheduled start), for the experimenter view."""

    def __init__(self, keep: int = 1000) -> None:
        self.recent: deque[float] = deque(maxlen=keep)
        self.ticks = 0
        self.behind = 0
        """Ticks that started more than one period late (caught up, never dropped)."""

    def add(self, lateness_s: float, dt: float) -> None:
        self.recent.append(lateness_s)
        self.ticks += 1
        if lateness_s > dt:
            self.behind += 1

    def summary(self) -> dict[str, Any]:
        """Ticks run, ticks behind, and the recent lateness p50 / p99 / max in ms."""
        lat = np.array(self.recent) * 1e3
        out: dict[str, Any] = {"ticks": self.ticks, "behind": self.behind}
        for name, q in (("p50_ms", 50), ("p99_ms", 99), ("max_ms", 100)):
            out[name] = round(float(np.percentile(lat, q)), 3) if lat.size else None
        return out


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


MAX_BEHIND_S = 0.2
"""A tick this late, s, does not start a catch-up: the trial's schedule moves on from now
(no frame is dropped; the trial runs that much longer in real time, and its recording says
how much in ``schedule_lost_s``). Catching up a long backlog on an overloaded server only
makes every session later."""
FLUSH_EVERY = 5
"""A live recording is flushed to its file every this many frames (0.1 s): a crash loses at
most that much."""
_running = 0
_running_lock = threading.Lock()


def _spin_s() -> float:
    """How long a running trial polls the clock before its deadline now, s: ``SPIN_S`` while
    it is the only one. With several, polling holds the interpreter lock that the others need
    (measured: 4 sessions' p99 lateness 7.7 ms with polling, 3.0 ms without), and the other
    sessions keep the processor from idling anyway."""
    return SPIN_S if _running <= 1 else 0.0


def _count_running(change: int) -> None:
    global _running
    with _running_lock:
        _running += change


def sleep_until(deadline: float, spin_s: float = SPIN_S) -> None:
    """Wait until ``time.perf_counter()`` reaches ``deadline``: sleep, then poll the clock for
    the last ``spin_s`` seconds."""
    remaining = deadline - time.perf_counter()
    if remaining > spin_s:
        time.sleep(remaining - spin_s)
    while time.perf_counter() < deadline:
        pass


class Stage(ABC):
    """What every live thing the pages show has: an id, seats, tabs drawn by viser, and tick
    statistics. ``Session`` (co-play) and ``server.replay.ReplaySession`` build on it."""

    two_people = False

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

    @property
    @abstractmethod
    def config(self) -> TaskConfig:
        """The task now on screen."""

    def colour_seat(self, seat: int | None) -> int | None:
        """Which herder a tab of ``seat`` draws in the person's own colour."""
        return seat

    def people_seats(self) -> list[int]:
        """The seats people sit in: seat 0, and seat 1 when a block is human–human."""
        return [0, 1] if self.two_people else [0]

    def set_aspect(self, seat: int, aspect: float) -> None:
        """The seat's page reports its view's width/height: re-aim its tabs' cameras."""
        self.seats[seat].aspect = aspect
        with self._lock:
            for _, view_seat, view in self._views.values():
                if view is not None and view_seat == seat:
                    self._send_view(seat, view.aim_camera(aspect))

    def _send_view(self, seat: int, height: float) -> None:
        """Tell the seat's page where its camera is, so it can map the pointer to the field."""
        send = self.seats[seat].send
        if send is not None:
            send({"type": "view", "fov": CAMERA_FOV, "height": height,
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
        aspect = self.seats[seat].aspect if seat is not None else 16 / 9
        try:
            view = FieldView(client, self.config, self.colour_seat(seat), aspect)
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


class Session(Stage):
    """A participant's run through a protocol, with its loop thread."""

    def __init__(self, protocol: Protocol, participant: str, participant_number: int,
                 settings: SessionSettings) -> None:
        super().__init__()
        self.code = secrets.token_hex(3).upper()
        """Short code by which a second person joins (human–human blocks)."""
        self.protocol = protocol
        self.participant_number = participant_number
        self.settings = settings
        self.plan = protocol.plan(participant_number)
        self.seats[0].participant = participant
        self.two_people = protocol.needs_second_person
        self.state = "waiting"
        self.trial_index = 0
        self.created = time.time()
        self.last_outcome: dict[str, Any] | None = None
        self.last_activity = time.time()
        """When a person last connected or left, s since the epoch (for closing idle ones)."""
        self.notice: str | None = None
        """A problem the participant must hear of (e.g. a trial that cannot be recorded)."""
        self._world = reset(self.config, [self.plan[0].seed])
        self._partners: dict[str, Controller] = {}
        self._abort: str | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"session-{self.id[:6]}",
                                        daemon=True)
        """Started when the first person connects: a session nobody opens costs no thread."""

    # ------------------------------------------------------------------ people
    @property
    def config(self) -> TaskConfig:
        """The task of the current trial (the last one's once the run is over)."""
        return self.plan[min(self.trial_index, len(self.plan) - 1)].block.config

    def connect(self, seat: int, send: Callable[[dict[str, Any]], None],
                participant: str | None = None) -> None:
        """A person's page connected to ``seat``."""
        with self._lock:
            if not self._thread.is_alive() and not self._stop.is_set():
                self._thread.start()
            self.last_activity = time.time()
            s = self.seats[seat]
            s.send = send
            if participant:
                s.participant = participant
            s.ready = False
            if self.state == "waiting" and all(self.seats[i].send for i in self.people_seats()):
                self.state = "ready" if self.trial_index < len(self.plan) else "done"
        self._wake.set()
        self.broadcast_status()

    def disconnect(self, seat: int) -> None:
        """A person's page went away; a running trial is aborted and kept."""
        with self._lock:
            self.last_activity = time.time()
            s = self.seats[seat]
            s.send = None
            s.ready = False
            s.human.push(ReleaseEvent(arrival_s=time.perf_counter()))
            if self.state == "running":
                self._abort = f"seat {seat} ({s.participant}) disconnected"
            elif self.state in ("ready", "feedback", "queued", "countdown"):
                self.state = "waiting"  # a trial not yet started stays to be played
                self.notice = None
        self._wake.set()
        self.broadcast_status()

    def press_start(self, seat: int) -> None:
        """A person asked to go on (start the trial, or continue after feedback)."""
        with self._lock:
            if self.state == "feedback":
                self.state = "ready" if self.trial_index < len(self.plan) else "done"
                for s in self.seats:
                    s.ready = False
            if self.state == "ready":
                self.seats[seat].ready = True
                if all(self.seats[i].ready for i in self.people_seats()):
                    try:  # refuse a trial that could not be saved, and say why
                        check_writable(self._folder())
                        self.notice = None
                        self._abort = None
                        self.state = "countdown"
                    except OSError as err:
                        log.error("session %s: trial refused: %s", self.id[:6], err)
                        self.notice = f"The trial cannot start: {err}. Tell the experimenter."
                        for s in self.seats:
                            s.ready = False
        self._wake.set()
        self.broadcast_status()

    # ------------------------------------------------------------------ status
    def status(self) -> dict[str, Any]:
        """The state the pages and the experimenter see."""
        with self._lock:
            plan = self.plan[self.trial_index] if self.trial_index < len(self.plan) else None
            world = self._world
            out: dict[str, Any] = {
                "type": "status",
                "state": self.state,
                "trial": self.trial_index + 1 if plan else len(self.plan),
                "of": len(self.plan),
                "block": plan.block.name if plan else None,
                "practice": plan.block.practice if plan else False,
                "partner": plan.block.partner if plan else None,
                "waiting_for": [i for i in self.people_seats() if self.seats[i].send is None],
                "ready": [i for i in self.people_seats() if self.seats[i].ready],
                "code": self.code if self.two_people else None,
                "outcome": self.last_outcome,
                "notice": self.notice,
            }
            if plan is not None and world is not None and self.state in PLAYING:
                cfg = plan.block.config
                frame = int(world.frame[0])
                out["time_left_s"] = round(max(0.0, cfg.trial_length_s - frame * cfg.dt), 2)
                out["hold_s"] = round(int(world.hold[0]) * cfg.dt, 2)
                out["hold_goal_s"] = cfg.success_hold_s
                out["inside"] = int(inside(world.target_pos[0], cfg).sum())
                out["targets"] = cfg.n_targets
                out["frame"] = frame
        return out

    def describe(self) -> dict[str, Any]:
        """For the experimenter's list of live sessions."""
        st = self.status()
        return {
            "id": self.id,
            "code": self.code,
            "participants": [s.participant for s in self.seats if s.participant],
            "connected": [s.index for s in self.seats if s.send is not None],
            "protocol": self.protocol.name,
            "state": st["state"],
            "trial": st["trial"],
            "of": st["of"],
            "block": st["block"],
            "partner": st["partner"],
            "created": self.created,
            "tick": self.stats.summary(),
            "viser_bytes_out": self.bytes_out,
            "recordings": list(self.recordings),
        }

    # ------------------------------------------------------------------ the loop
    def close(self) -> None:
        """Stop the loop (a running trial is aborted and kept); waits for the thread."""
        with self._lock:
            if self.state == "running":
                self._abort = "the server shut down"
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                go = self.state == "countdown"
                if go:
                    plan = self.plan[self.trial_index]
            if not go:
                for seat in self.seats:  # input between trials only sets the held state
                    seat.human.drain()
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            try:
                self._run_trial(plan)
            except Exception as err:  # it could not start (a partner, the disk): try again
                log.exception("session %s: trial %d could not start", self.id[:6],
                              plan.index + 1)
                with self._lock:
                    self.state = "ready"
                    self.notice = f"The trial could not start: {err}. Tell the experimenter."
                    for s in self.seats:
                        s.ready = False
                self.broadcast_status()

    def _partner(self, name: str) -> Controller:
        """The agent partner ``name``, loaded once per session."""
        if name not in self._partners:
            self._partners[name] = self.settings.make_partner(name)
        return self._partners[name]

    def colour_seat(self, seat: int | None) -> int | None:
        """The herder person ``seat`` drives in the current block (drawn in their colour)."""
        if seat is None:
            return None
        own = self.plan[min(self.trial_index, len(self.plan) - 1)].block.seat
        return own if seat == 0 else 1 - own

    def _controllers(self, plan: TrialPlan) -> tuple[list[Controller], list[dict[str, Any]]]:
        """Both herders' drivers and their descriptions for the recording. The participant
        (person 0) drives herder ``block.seat``; the other herder is the agent partner, or
        person 1 in a human–human block."""
        block = plan.block
        drivers: list[Controller] = []
        described: list[dict[str, Any]] = []
        for h in range(2):
            person = 0 if h == block.seat else 1 if block.partner == "human" else None
            if person is not None:
                drivers.append(self.seats[person].human)
                described.append({"name": "human", "participant": self.seats[person].participant,
                                  "person": person})
            else:
                partner = self._partner(block.partner)
                drivers.append(partner)
                describe = getattr(partner, "describe", None)
                described.append(describe() if describe else {"name": block.partner})
        return drivers, described

    def _folder(self) -> Path:
        """The participant's recordings folder."""
        return self.settings.recordings / (self.seats[0].participant or "anonymous")

    def _recording_path(self, plan: TrialPlan) -> Path:
        folder = self._folder()
        folder.mkdir(parents=True, exist_ok=True)
        partner = Path(plan.block.partner).stem.replace(".", "-")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        return folder / (f"{stamp}-{self.id[:8]}-t{plan.index + 1:03d}-{plan.block.name}-"
                         f"{partner}.jsonl.gz")

    def _run_trial(self, plan: TrialPlan) -> None:
        """Set up the trial's world, drivers and recording metadata; wait for a place; play."""
        drivers, described = self._controllers(plan)
        runner = TrialRunner(plan.block.config, drivers, seeds=[plan.seed])
        path = self._recording_path(plan)
        meta = {
            "source": "herding serve",
            "session": self.id,
            "participant": self.seats[0].participant,
            "participants": [d["participant"] for d in described if d["name"] == "human"],
            "participant_number": self.participant_number,
            "protocol": self.protocol.name,
            "protocol_source": self.protocol.source,
            "position": plan.describe(),
            "partner": plan.block.partner,
            "created_unix": time.time(),
        }
        if not self._take_slot():
            return
        try:
            self._play_trial(plan, runner, described, path, meta)
        finally:
            if self.settings.slots is not None:
                self.settings.slots.release()

    def _take_slot(self) -> bool:
        """Wait (state "queued") for a place among the server's running trials; False if
        the participant left or the server stops meanwhile."""
        slots = self.settings.slots
        if slots is None or slots.acquire(blocking=False):
            return True
        with self._lock:
            self.state = "queued"
            self.notice = (f"Waiting for a free place: this server runs "
                           f"{self.settings.max_trials} trials at once.")
        self.broadcast_status()
        while not self._stop.is_set():
            if slots.acquire(timeout=0.2):
                with self._lock:
                    if self.state == "queued":
                        self.state, self.notice = "countdown", None
                        return True
                slots.release()
                return False
            if self.state != "queued":
                with self._lock:
                    self.notice = None
                return False
        return False

    def _play_trial(self, plan: TrialPlan, runner: TrialRunner,
                    described: list[dict[str, Any]], path: Path, meta: dict[str, Any]) -> None:
        """The countdown, the ticks, and the recording's end."""
        config = plan.block.config
        dt = config.dt
        world = runner.state
        drivers = runner.controllers
        humans = [h for h, c in enumerate(drivers) if isinstance(c, HumanController)]
        with self._lock:
            self._world = world
        self._redraw()
        self.broadcast_status()
        deadline = time.monotonic() + self.settings.countdown_s
        while time.monotonic() < deadline and self.state == "countdown":
            if self._stop.is_set():
                return
            time.sleep(0.01)

        writer = None
        with self._lock:  # from here on, every input is an event of the recording
            missing = [i for i in self.people_seats() if self.seats[i].send is None]
            if self.state != "countdown" or missing or self._stop.is_set():
                if self.state == "countdown":  # someone left at the last moment
                    self.state = "waiting"
                return  # nothing was recorded; the same trial is played next
            writer = RecordingWriter(path, config, plan.seed, described, meta,
                                     flush_every=FLUSH_EVERY)
            self.writing = writer.partial_path
            writer.append(0.0, world.herder_pos[0], world.target_pos[0], world.herder_vel[0],
                          world.target_vel[0], np.zeros((2, 2)), (0.0, 0.0))
            for h in humans:
                drivers[h].drain()  # inputs from before the start only set the held state
                writer.add_input(drivers[h].input.snapshot().to_record(0, h))
            self._abort = None
            self.state = "running"
        self.broadcast_status()
        lateness: list[float] = []
        t0 = origin = time.perf_counter()
        lost = 0.0
        k = 0
        failed = False
        _count_running(+1)
        try:
            while not runner.done and self._abort is None and not self._stop.is_set():
                scheduled = t0 + k * dt
                sleep_until(scheduled, _spin_s())
                actual = time.perf_counter()
                if actual - scheduled > MAX_BEHIND_S:  # give up the backlog, not frames
                    lost += actual - scheduled
                    t0 += actual - scheduled
                    log.warning("session %s: %.0f ms behind; the trial's clock moves on from "
                                "now", self.id[:6], (actual - scheduled) * 1e3)
                for h in humans:
                    for event in drivers[h].drain():
                        writer.add_input(event.to_record(k, h, origin))
                world, cmd = runner.tick()
                k += 1
                writer.append(k * dt, world.herder_pos[0], world.target_pos[0],
                              world.herder_vel[0], world.target_vel[0], cmd[0],
                              (scheduled - origin, actual - origin))
                with self._lock:
                    self._world = world
                self._show(world)
                late = actual - scheduled
                lateness.append(late)
                self.stats.add(late, dt)
                if k % _STATUS_EVERY == 0:
                    self.broadcast_status()
        except Exception as err:  # keep every frame so far; the trial ends as aborted
            log.exception("session %s: trial %d failed", self.id[:6], plan.index + 1)
            failed = True
            self._abort = f"server error: {type(err).__name__}: {err}"
        finally:
            _count_running(-1)

        if self._abort is None and not runner.done:  # stopped between ticks
            self._abort = "the server shut down"
        lat = np.array(lateness) * 1e3 if lateness else np.zeros(1)
        outcome: dict[str, Any] = {
            **runner.outcome(self._abort).to_dict(),
            "tick_lateness_ms": {"p50": float(np.percentile(lat, 50)),
                                 "p99": float(np.percentile(lat, 99)),
                                 "max": float(lat.max())},
            "ticks_behind": int(np.sum(lat > dt * 1e3)),
        }
        outcome["schedule_lost_s"] = lost
        outcome["fell_behind"] = outcome["ticks_behind"] > 0 or lost > 0
        if outcome["fell_behind"]:
            log.warning("session %s: trial %d fell behind: %d tick(s) more than %d ms late, "
                        "max %.1f ms (caught up; no frame lost)", self.id[:6], plan.index + 1,
                        outcome["ticks_behind"], round(dt * 1e3), lat.max())
        try:
            writer.close(outcome)
        except OSError as err:  # e.g. the disk filled: the partial file stays for recovery
            log.exception("session %s: trial %d could not be finalised", self.id[:6],
                          plan.index + 1)
            writer.abandon()
            failed = True
            self._abort = outcome["abort_reason"] = f"the recording could not be closed: {err}"
        finally:
            self.writing = None
        with self._lock:
            self.recordings.append(str(path))
            self.last_outcome = {k: outcome[k] for k in ("success", "completion_time_s", "ended")}
            self.trial_index += 1
            if failed:
                self.last_outcome["error"] = self._abort
                self.state = "feedback" if self.trial_index < len(self.plan) else "done"
            elif self._abort:
                self.state = ("waiting" if any(self.seats[i].send is None
                                               for i in self.people_seats()) else "ready")
                if self.trial_index >= len(self.plan):
                    self.state = "done"
            else:
                self.state = "feedback" if self.trial_index < len(self.plan) else "done"
            for s in self.seats:
                s.ready = False
        log.info("session %s: trial %d/%d %s (%s)", self.id[:6], plan.index + 1,
                 len(self.plan), outcome["ended"], path.name)
        self.broadcast_status()
