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

The most recent event's device is the one that steers. An event is a dict (validated by the
server before it gets here):

- ``{"kind": "key", "key": "up" | "down" | "left" | "right", "down": bool}``
- ``{"kind": "pointer", "x": m, "y": m}`` (world frame) or ``{"kind": "pointer", "x": None,
  "y": None}`` (let go)
- ``{"kind": "gamepad", "x": -1..1, "y": -1..1}`` (stick right and up are positive)
- ``{"kind": "release"}``: everything let go (the page lost focus)
- ``{"kind": "state", ...}``: a whole ``InputState.snapshot()``, used to start a recording.

``HumanController`` is the live driver (events pushed from the network thread, applied by the
tick); ``InputReplayController`` drives a herder from a recording's events, frame by frame, with
the same code, so a headless replay reproduces the live trial bit for bit.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.world import WorldState

__all__ = [
    "DIRECTIONS",
    "GAMEPAD_DEAD_ZONE",
    "POINTER_LAG_S",
    "HumanController",
    "InputReplayController",
    "InputState",
]

DIRECTIONS = ("up", "down", "left", "right")
"""The four key directions, in world terms (up = +y, right = +x)."""
POINTER_LAG_S = 0.05
"""Pointer steering's time constant, s: the command is (pointer − herder) / this. [inferred]
Short enough that the herder keeps up with a hand, long enough not to overshoot in one frame."""
GAMEPAD_DEAD_ZONE = 0.15
"""Stick deflections below this (per axis, of 1) count as zero. [inferred] a common default."""

_KEY_AXES = {"up": (1, 1.0), "down": (1, -1.0), "left": (0, -1.0), "right": (0, 1.0)}


@dataclass
class InputState:
    """What one person holds right now: keys, pointer, stick, and which device steers."""

    keys: set[str] = field(default_factory=set)
    pointer: tuple[float, float] | None = None
    stick: tuple[float, float] = (0.0, 0.0)
    device: str = "keyboard"

    def apply(self, event: dict[str, Any]) -> None:
        """Fold one event into the state (see the module docstring for the kinds)."""
        kind = event["kind"]
        if kind == "key":
            if event["down"]:
                self.keys.add(event["key"])
            else:
                self.keys.discard(event["key"])
            self.device = "keyboard"
        elif kind == "pointer":
            x, y = event["x"], event["y"]
            self.pointer = None if x is None or y is None else (float(x), float(y))
            self.device = "pointer"
        elif kind == "gamepad":
            self.stick = (float(event["x"]), float(event["y"]))
            self.device = "gamepad"
        elif kind == "release":
            self.keys.clear()
            self.pointer = None
            self.stick = (0.0, 0.0)
        elif kind == "state":
            self.keys = set(event["keys"])
            self.pointer = None if event["pointer"] is None else tuple(event["pointer"])
            self.stick = tuple(event["stick"])
            self.device = event["device"]
        else:
            raise ValueError(f"unknown input event kind {kind!r}")

    def snapshot(self) -> dict[str, Any]:
        """The whole state as a 'state' event (JSON-native)."""
        return {
            "kind": "state",
            "keys": sorted(self.keys),
            "pointer": None if self.pointer is None else list(self.pointer),
            "stick": list(self.stick),
            "device": self.device,
        }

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

    The network thread calls ``push(event)``; the tick calls ``drain(frame)``, which
    applies every event pushed since, in arrival order, and returns them stamped with the frame
    that applied them (for the recording); then ``act`` turns the held state into a command.
    Works on a batch of one world (one live session).
    """

    name = "human"

    def __init__(self) -> None:
        self.input = InputState()
        self._pending: list[dict[str, Any]] = []
        self._lock = threading.Lock()

    def describe(self) -> dict[str, Any]:
        """For recordings."""
        return {"name": "human"}

    def push(self, event: dict[str, Any]) -> None:
        """Queue a validated event (thread-safe), stamped ``"arrival"`` with
        ``time.perf_counter()`` (s); it takes effect at the next ``drain``."""
        event["arrival"] = time.perf_counter()
        with self._lock:
            self._pending.append(event)

    def drain(self, frame: int) -> list[dict[str, Any]]:
        """Apply the queued events; return them, each with ``"k": frame`` added."""
        with self._lock:
            events, self._pending = self._pending, []
        for event in events:
            self.input.apply(event)
            event["k"] = frame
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

    def __init__(self, events: Iterable[dict[str, Any]]) -> None:
        super().__init__()
        self._by_frame: dict[int, list[dict[str, Any]]] = {}
        for event in events:
            self._by_frame.setdefault(int(event["k"]), []).append(event)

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
