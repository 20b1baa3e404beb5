"""A person's input events, declared once: their kinds, fields and bounds, the page's keys, and
their line in a recording (written and checked).

The browser sends input *events* (a key went down or up, the pointer moved, the gamepad stick
moved); the server makes each one, once, from its validated websocket message
(``server.messages``, whose field bounds are these) into one of the frozen values below, which
``policies.human`` folds into what is held and the recording keeps as it came:

- ``KeyEvent(key, down)``: key is one of ``DIRECTIONS`` ("up" | "down" | "left" | "right");
- ``PointerEvent(x, y)``: m, world frame, each within ±``POINTER_BOUND_M``, or both None (let
  go);
- ``GamepadEvent(x, y)``: the stick, each within ±``STICK_BOUND``, right and up positive;
- ``ReleaseEvent()``: everything let go (the page lost focus, or the person left);
- ``HeldState(keys, pointer, stick, device)``: a whole held state, recorded at the start of a
  trial; ``device`` is one of ``DEVICES``.

Each but ``HeldState`` carries ``t_page`` (the page's clock when it happened, ms; None for the
server's own release) and ``arrival_s`` (``time.perf_counter()`` when the server got it, s).
``event.to_record(k, herder, origin_s)`` is the recording's input line (``herding.record``):
the event's fields, then ``k`` (the frame whose tick applied it), ``herder`` and ``arrive_s``
(its arrival on the trial's clock, s); ``from_record`` reads one back and ``check_record``
checks one (every read of a recording does).

``KEYS`` maps the page's key codes (``KeyboardEvent.code``) to the directions; the server
gives the page these keys and bounds (``page_schema``) rather than the page keeping its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeAlias, get_args

from herding.errors import InputError

__all__ = [
    "DEVICES",
    "DIRECTIONS",
    "KEYS",
    "POINTER_BOUND_M",
    "STICK_BOUND",
    "Device",
    "Direction",
    "GamepadEvent",
    "HeldState",
    "InputEvent",
    "KeyEvent",
    "PointerEvent",
    "ReleaseEvent",
    "check_record",
    "from_record",
    "page_schema",
]

Direction = Literal["up", "down", "left", "right"]
"""A key direction, in world terms (up = +y, right = +x)."""
DIRECTIONS: tuple[Direction, ...] = get_args(Direction)
Device = Literal["keyboard", "pointer", "gamepad"]
"""What steers: the device of the most recent event."""
DEVICES: tuple[Device, ...] = get_args(Device)
POINTER_BOUND_M = 10.0
"""A pointer position's bound, m, each axis: far outside any field, so a page can always send
where it points, but a number the server can trust to be finite and small."""
STICK_BOUND = 1.0
"""A gamepad stick's deflection's bound, each axis (the Gamepad API's range)."""
KEYS: dict[str, Direction] = {
    "KeyW": "up", "ArrowUp": "up", "KeyS": "down", "ArrowDown": "down",
    "KeyA": "left", "ArrowLeft": "left", "KeyD": "right", "ArrowRight": "right",
}
"""The page's game keys (``KeyboardEvent.code``, the key's place, whatever the layout): W A S
D and the arrow keys."""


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
    """The event of a recording's input line (checked by ``check_record`` on reading);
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
    raise InputError(f"unknown input event kind {kind!r}")


def _number(value: Any, bound: float = math.inf) -> bool:
    """A JSON number (not a bool), finite and within ±bound."""
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and abs(value) <= bound)


def _pair(value: Any, bound: float) -> bool:
    """A JSON [x, y] of numbers within ±bound."""
    return isinstance(value, list) and len(value) == 2 and all(_number(v, bound) for v in value)


def _either(words: tuple[str, ...]) -> str:
    """'a, b or c'."""
    return ", ".join(words[:-1]) + " or " + words[-1]


_Check: TypeAlias = tuple[str, Callable[[Any], bool]]
_FIELDS: dict[str, dict[str, _Check]] = {
    "key": {"key": (_either(DIRECTIONS), lambda v: v in DIRECTIONS),
            "down": ("true or false", lambda v: isinstance(v, bool))},
    "pointer": {axis: (f"a number within ±{POINTER_BOUND_M:g} m or null",
                       lambda v: v is None or _number(v, POINTER_BOUND_M)) for axis in "xy"},
    "gamepad": {axis: (f"a number in −{STICK_BOUND:g}..{STICK_BOUND:g}",
                       lambda v: _number(v, STICK_BOUND)) for axis in "xy"},
    "release": {},
    "state": {"keys": ("a list of directions",
                       lambda v: isinstance(v, list) and all(x in DIRECTIONS for x in v)),
              "pointer": (f"[x, y] within ±{POINTER_BOUND_M:g} m or null",
                          lambda v: v is None or _pair(v, POINTER_BOUND_M)),
              "stick": (f"[x, y] in −{STICK_BOUND:g}..{STICK_BOUND:g}",
                        lambda v: _pair(v, STICK_BOUND)),
              "device": (_either(DEVICES), lambda v: v in DEVICES)},
}
"""Each kind's own fields in a recording's input line: (what it must be, its check)."""
_STAMPS: dict[str, _Check] = {
    "t_page": ("a finite time >= 0 ms", lambda v: _number(v) and v >= 0),
    "arrive_s": ("a finite time in s", _number),
}
"""Optional on every kind but "state": the page's clock and the arrival on the trial's."""


def check_record(line: Any) -> None:
    """Raise ValueError unless ``line`` is a recording's input line of a known kind, with
    exactly its kind's fields, "k", "herder" and the optional stamps, each of its type."""
    if not (isinstance(line, dict) and line.get("kind") in _FIELDS):
        raise InputError(f"input event {line!r}: 'kind' must be one of {', '.join(_FIELDS)}")
    own = _FIELDS[line["kind"]]
    stamps = {} if line["kind"] == "state" else _STAMPS
    missing = [k for k in (*own, "k", "herder") if k not in line]
    unknown = [k for k in line if k not in own and k not in stamps
               and k not in ("kind", "k", "herder")]
    if missing or unknown:
        raise InputError(f"input event {line!r}: " + "; ".join(
            ([f"lacks {', '.join(missing)}"] if missing else [])
            + ([f"unknown field(s) {', '.join(unknown)}"] if unknown else [])))
    for name, (what, ok) in {**own, **stamps}.items():
        if name in line and not ok(line[name]):
            raise InputError(f"input event {line!r}: {name!r} must be {what}")
    if line["herder"] not in (0, 1) or isinstance(line["herder"], bool):
        raise InputError(f"input event {line!r}: 'herder' must be 0 or 1")
    if line["kind"] == "pointer" and (line["x"] is None) != (line["y"] is None):
        raise InputError(f"input event {line!r}: pointer x and y must both be numbers or "
                         "both null")


def page_schema() -> dict[str, Any]:
    """What the play page needs to send valid events: its game keys (code → direction) and
    the bounds of the pointer (m) and the stick."""
    return {"keys": dict(KEYS), "pointer_bound_m": POINTER_BOUND_M, "stick_bound": STICK_BOUND}
