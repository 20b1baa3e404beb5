"""A person driving a herder: input events → the held input state → a velocity command.

The browser sends input *events* (a key went down or up, the pointer moved, the gamepad stick
moved); ``InputState`` folds them into what is held right now, and ``InputState.command`` turns
that into the herder's commanded velocity, m/s, world frame, under the same 1 m/s-per-axis
limit as every other driver (the world clips it again).

- keyboard: W A S D or the arrow keys; each held direction drives its axis at the full speed
  limit, so two keys move diagonally; releasing every key stops the herder.
- pointer: while the page's pointer button is held on the field, the herder moves towards
  the pointer's position (a first-order follow with time constant ``POINTER_LAG_S``); letting
  go (a pointer event with no position) stops it.
- gamepad: the left stick's deflection (−1 .. 1 per axis, a dead zone removed) times the limit.

The most recent event's device is the one that steers. An event is a frozen, typed value,
made once by the server from the validated websocket message (``server.messages``) and carried
unchanged to the controller and to the recording:

- ``KeyEvent(key, down)``: key is "up" | "down" | "left" | "right";
- ``PointerEvent(x, y)``: m, world frame, or both None (let go);
- ``GamepadEvent(x, y)``: −1..1, stick right and up positive;
- ``ReleaseEvent()``: everything let go (the page lost focus, or the person left);
- ``HeldState(keys, pointer, stick, device)``: a whole held state (``InputState.snapshot()``),
  recorded at the start of a trial.

Each but ``HeldState`` carries ``t_page`` (the page's clock when it happened, ms; None for the
server's own release) and ``arrival_s`` (``time.perf_counter()`` when the server got it, s).
``event.to_record(k, herder, origin_s)`` is the recording's input line (``herding.record``):
the event's fields, then ``k`` (the frame whose tick applied it), ``herder`` and ``arrive_s``
(its arrival on the trial's clock, s); ``from_record`` reads one back.

``HumanController`` is the live driver (events pushed from the network thread, applied by the
tick); ``InputReplayController`` drives a herder from a recording's events, frame by frame, with
the same code, so a headless replay reproduces the live trial bit for bit.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeAlias

import numpy as np

from herding.config import TaskConfig
from herding.world import WorldState

__all__ = [
    "DIRECTIONS",
    "GAMEPAD_DEAD_ZONE",
    "POINTER_LAG_S",
    "GamepadEvent",
    "HeldState",
    "HumanController",
    "InputEvent",
    "InputReplayController",
    "InputState",
    "KeyEvent",
    "PointerEvent",
    "ReleaseEvent",
    "from_record",
]

DIRECTIONS = ("up", "down", "left", "right")
"""The four key directions, in world terms (up = +y, right = +x)."""
POINTER_LAG_S = 0.05
"""Pointer steering's time constant, s: the command is (pointer − herder) / this. [inferred]
Short enough that the herder keeps up with a hand, long enough not to overshoot in one frame."""
GAMEPAD_DEAD_ZONE = 0.15
"""Stick deflections below this (per axis, of 1) count as zero. [inferred] a common default."""

_KEY_AXES = {"up": (1, 1.0), "down": (1, -1.0), "left": (0, -1.0), "right": (0, 1.0)}

Direction = Literal["up", "down", "left", "right"]
Device = Literal["keyboard", "pointer", "gamepad"]


@dataclass(frozen=True)
class _PageEvent:
    """What every event from a page has: its stamps (see the module docstring)."""

    kind: ClassVar[str]
    t_page: float | None = field(default=None, kw_only=True)
    """The page's clock when it happened, ms; None for an event the server made itself."""
    arrival_s: float | None = field(default=None, kw_only=True)
    """``time.perf_counter()`` when the server received it, s; None for a replayed event."""

    def _fields(self) -> dict[str, Any]:
        """The kind's own fields, JSON-native, in the recording's order."""
        return {}

    def to_record(self, k: int, herder: int, origin_s: float | None = None) -> dict[str, Any]:
        """The recording's input line: kind, the fields, t_page, then ``k`` (the frame whose
        tick applied it), ``herder`` and ``arrive_s`` (arrival − ``origin_s``, s)."""
        out: dict[str, Any] = {"kind": self.kind, **self._fields()}
        if self.t_page is not None:
            out["t_page"] = self.t_page
        out["k"] = k
        out["herder"] = herder
        if self.arrival_s is not None and origin_s is not None:
            out["arrive_s"] = self.arrival_s - origin_s
        return out


@dataclass(frozen=True)
class KeyEvent(_PageEvent):
    """A game key went down or up."""

    kind: ClassVar[str] = "key"
    key: Direction
    down: bool

    def _fields(self) -> dict[str, Any]:
        return {"key": self.key, "down": self.down}


@dataclass(frozen=True)
class PointerEvent(_PageEvent):
    """The pointer moved on the field (x, y in m, world frame), or let go (both None)."""

    kind: ClassVar[str] = "pointer"
    x: float | None
    y: float | None

    def _fields(self) -> dict[str, Any]:
        return {"x": self.x, "y": self.y}


@dataclass(frozen=True)
class GamepadEvent(_PageEvent):
    """The left stick moved: x, y in −1..1, right and up positive."""

    kind: ClassVar[str] = "gamepad"
    x: float
    y: float

    def _fields(self) -> dict[str, Any]:
        return {"x": self.x, "y": self.y}


@dataclass(frozen=True)
class ReleaseEvent(_PageEvent):
    """Everything let go."""

    kind: ClassVar[str] = "release"


@dataclass(frozen=True)
class HeldState:
    """A whole held state: the held keys, the pointer (m) or None, the stick, the device."""

    kind: ClassVar[str] = "state"
    keys: tuple[Direction, ...]
    pointer: tuple[float, float] | None
    stick: tuple[float, float]
    device: Device

    def to_record(self, k: int, herder: int, origin_s: float | None = None) -> dict[str, Any]:
        """The recording's input line (no stamps: the state is not something that arrived)."""
        return {"kind": self.kind, "keys": list(self.keys),
                "pointer": None if self.pointer is None else list(self.pointer),
                "stick": list(self.stick), "device": self.device, "k": k, "herder": herder}


InputEvent: TypeAlias = KeyEvent | PointerEvent | GamepadEvent | ReleaseEvent | HeldState
"""One input event (see the module docstring)."""


def from_record(line: dict[str, Any]) -> InputEvent:
    """The event of a recording's input line (validated by ``herding.record`` on reading);
    ValueError for an unknown kind."""
    kind = line.get("kind")
    t_page = line.get("t_page")
    if kind == "key":
        return KeyEvent(line["key"], line["down"], t_page=t_page)
    if kind == "pointer":
        return PointerEvent(line["x"], line["y"], t_page=t_page)
    if kind == "gamepad":
        return GamepadEvent(line["x"], line["y"], t_page=t_page)
    if kind == "release":
        return ReleaseEvent(t_page=t_page)
    if kind == "state":
        pointer = line["pointer"]
        return HeldState(tuple(line["keys"]), None if pointer is None else tuple(pointer),
                         tuple(line["stick"]), line["device"])
    raise ValueError(f"unknown input event kind {kind!r}")


@dataclass
class InputState:
    """What one person holds right now: keys, pointer, stick, and which device steers."""

    keys: set[Direction] = field(default_factory=set)
    pointer: tuple[float, float] | None = None
    stick: tuple[float, float] = (0.0, 0.0)
    device: Device = "keyboard"

    def apply(self, event: InputEvent) -> None:
        """Fold one event into the state (see the module docstring for the kinds)."""
        if isinstance(event, KeyEvent):
            if event.down:
                self.keys.add(event.key)
            else:
                self.keys.discard(event.key)
            self.device = "keyboard"
        elif isinstance(event, PointerEvent):
            x, y = event.x, event.y
            self.pointer = None if x is None or y is None else (float(x), float(y))
            self.device = "pointer"
        elif isinstance(event, GamepadEvent):
            self.stick = (float(event.x), float(event.y))
            self.device = "gamepad"
        elif isinstance(event, ReleaseEvent):
            self.keys.clear()
            self.pointer = None
            self.stick = (0.0, 0.0)
        elif isinstance(event, HeldState):
            self.keys = set(event.keys)
            self.pointer = event.pointer
            self.stick = event.stick
            self.device = event.device
        else:
            raise ValueError(f"not an input event: {event!r}")

    def snapshot(self) -> HeldState:
        """The whole state as one event."""
        return HeldState(tuple(sorted(self.keys)), self.pointer, self.stick, self.device)

    def command(self, herder_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
        """Commanded velocity (2,), m/s, world frame, for a herder at ``herder_pos`` (2,), m."""
        v = config.herder_max_speed
        cmd = np.zeros(2)
        if self.device == "keyboard":
            for key in self.keys:
                axis, sign = _KEY_AXES[key]
                cmd[axis] += sign * v
        elif self.device == "pointer" and self.pointer is not None:
            cmd = (np.asarray(self.pointer) - herder_pos) / POINTER_LAG_S
        elif self.device == "gamepad":
            stick = np.asarray(self.stick)
            cmd = np.where(np.abs(stick) < GAMEPAD_DEAD_ZONE, 0.0, stick) * v
        return np.clip(cmd, -v, v)


class HumanController:
    """A person in a browser: the latest input, applied by the tick.

    The network thread calls ``push(event)``; the tick calls ``drain()``, which applies
    every event pushed since, in arrival order, and returns them (the tick records them with
    its frame); then ``act`` turns the held state into a command.
    Works on a batch of one world (one live session).
    """

    name = "human"

    def __init__(self) -> None:
        self.input = InputState()
        self._pending: list[InputEvent] = []
        self._lock = threading.Lock()

    def describe(self) -> dict[str, Any]:
        """For recordings."""
        return {"name": "human"}

    def push(self, event: InputEvent) -> None:
        """Queue an event (thread-safe); it takes effect at the next ``drain``."""
        with self._lock:
            self._pending.append(event)

    def drain(self) -> list[InputEvent]:
        """Apply the queued events, in arrival order; return them (for the recording)."""
        with self._lock:
            events, self._pending = self._pending, []
        for event in events:
            self.input.apply(event)
        return events

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """The held input carries over: a key held when a trial starts keeps moving the herder."""

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """The held input's command, (B, 2) m/s, the same for every world of the batch."""
        return np.stack([self.input.command(p, config) for p in state.herder_pos[:, herder]])


class InputReplayController(HumanController):
    """Replays a recording's input events: those stamped frame k are applied before frame k's
    command, exactly as the live tick applied them."""

    name = "human-replay"

    def __init__(self, lines: Iterable[dict[str, Any]]) -> None:
        """lines: the recording's input lines of this herder (``Trial.inputs``)."""
        super().__init__()
        self._by_frame: dict[int, list[InputEvent]] = {}
        for line in lines:
            self._by_frame.setdefault(int(line["k"]), []).append(from_record(line))

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """Start from nothing held; the recording's first event restores the held state."""
        if state.batch != 1:
            raise ValueError(f"an input replay drives one world, not {state.batch}")
        self.input = InputState()

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """Apply the events of this frame, then command as the live herder did."""
        for event in self._by_frame.get(int(state.frame[0]), ()):
            self.input.apply(event)
        return super().act(state, config, herder)
