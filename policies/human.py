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

The most recent event's device is the one that steers. The events themselves (their kinds,
fields, bounds and recorded lines) are declared once in ``herding.inputs``.

``HumanController`` is the live driver (events pushed from the network thread, applied by the
tick); ``InputReplayController`` drives a herder from a recording's events, frame by frame, with
the same code, so a headless replay reproduces the live trial bit for bit.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.inputs import (
    Device,
    Direction,
    GamepadEvent,
    HeldState,
    InputEvent,
    KeyEvent,
    PointerEvent,
    ReleaseEvent,
    from_record,
)
from herding.world import WorldState

__all__ = [
    "GAMEPAD_DEAD_ZONE",
    "POINTER_LAG_S",
    "HumanController",
    "InputReplayController",
    "InputState",
]

POINTER_LAG_S = 0.05
"""Pointer steering's time constant, s: the command is (pointer − herder) / this. [inferred]
Short enough that the herder keeps up with a hand, long enough not to overshoot in one frame."""
GAMEPAD_DEAD_ZONE = 0.15
"""Stick deflections below this (per axis, of 1) count as zero. [inferred] a common default."""

_KEY_AXES = {"up": (1, 1.0), "down": (1, -1.0), "left": (0, -1.0), "right": (0, 1.0)}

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
            raise InputError(f"not an input event: {event!r}")

    def snapshot(self) -> HeldState:
        """The whole state as one event."""
        return HeldState(tuple(sorted(self.keys)), self.pointer, self.stick, self.device)

    def command(self, herder_pos: np.ndarray, config: TaskConfig) -> np.ndarray:
        """Commanded velocity (2,), m/s, world frame, for a herder at ``herder_pos`` (2,), m."""
        x, y = np.asarray(herder_pos, np.float64).tolist()
        return np.array(self.velocity(x, y, config.herder_max_speed))

    def velocity(self, x: float, y: float, v: float) -> tuple[float, float]:
        """``command`` in Python floats for a herder at (x, y), m, with the speed cap ``v``,
        m/s per axis (a tick acts for one world at a time, where a numpy call on two values
        costs more than the sum): the same IEEE operations, so the same bits."""
        v = float(v)  # a task may give the cap as an int: the command is float64 all the same
        cx = cy = 0.0
        if self.device == "keyboard":
            for key in self.keys:
                axis, sign = _KEY_AXES[key]
                if axis:
                    cy += sign * v
                else:
                    cx += sign * v
        elif self.device == "pointer" and self.pointer is not None:
            cx = (self.pointer[0] - x) / POINTER_LAG_S
            cy = (self.pointer[1] - y) / POINTER_LAG_S
        elif self.device == "gamepad":
            sx, sy = self.stick
            cx = 0.0 if abs(sx) < GAMEPAD_DEAD_ZONE else sx * v
            cy = 0.0 if abs(sy) < GAMEPAD_DEAD_ZONE else sy * v
        return _clip(cx, v), _clip(cy, v)


def _clip(c: float, v: float) -> float:
    """``c`` within [−v, v], as ``np.clip`` does it (nan stays nan, −0.0 stays −0.0)."""
    return -v if c < -v else v if c > v else c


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
        v = config.herder_max_speed
        return np.array([self.input.velocity(x, y, v)
                         for x, y in state.herder_pos[:, herder].tolist()], np.float64)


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
            raise InputError(f"an input replay drives one world, not {state.batch}")
        self.input = InputState()

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """Apply the events of this frame, then command as the live herder did."""
        for event in self._by_frame.get(int(state.frame[0]), ()):
            self.input.apply(event)
        return super().act(state, config, herder)
