"""Every message and request body the server accepts, as pydantic models.

The play page's websocket (``/ws/play/{session}``) carries JSON text messages, one object each,
with a ``"type"``:

| type | fields | meaning |
|---|---|---|
| ``hello`` | ``aspect`` (view width / height) | the page is up; sent on connect and resize |
| ``key`` | ``key`` (up/down/left/right), ``down`` (bool), ``t`` | a game key went down or up |
| ``pointer`` | ``x``, ``y`` (m, world frame, or both null), ``t`` | the pointer moved (or left) |
| ``gamepad`` | ``x``, ``y`` (stick, −1..1, world x/y positive), ``t`` | the stick moved |
| ``release`` | ``t`` | everything let go (the page lost focus) |
| ``start`` | | start the trial, or go on after feedback |
| ``ping`` | ``t`` | answered with ``pong`` carrying the same ``t`` (and an ``id``, see below) |
| ``echo`` | ``id`` | a pong's ``id`` sent straight back: the server times the round trip |

Keys, the stick and the pointer are in the world's directions (+y up the field): a page that
shows the field turned (a portrait view, ``server.scene.fit``) turns its keys and stick to the
directions it shows. The server's first message, ``input``, gives the page its game keys (key
code → direction) and the bounds of the pointer and the stick (``herding.inputs.page_schema``:
declared once, there). The server tells the page where its camera looks (``view``: height, fov,
centre, up, and the colours' words of ``server.scene.COLOURS``). In a block with ``predict``
the view also carries ``predict`` (what the page needs to move and draw its own herder: dt,
speed limit, radius, pointer lag, dead zone, colours), and every frame brings
``{"type": "frame", "k": frame, "own": [x, y]}``, the page's own herder's position, m
(``server.stage.Stage.send_frames``; docs/coplay.md, "Felt latency").

A play page pings once a second. The server's ``pong`` to a seat's ping carries, at most
``server.sockets.RTT_EVERY_S`` apart, a fresh random ``id``; the page echoes it at once, and
the server takes the round trip on its own clock (pong queued → echo arrived), so a page can
make its link look slower (by waiting) but never faster. During a trial each round trip is
recorded (``herding.record``).

``t`` is the page's clock when the event happened, ms (``performance.timeOrigin +
performance.now()``). An input message's ``to_event(arrival_s)`` makes its typed event
(``herding.inputs``, where the events' kinds, keys and bounds are declared), once, as it
arrives. The server answers a bad message with ``{"type": "error", "message": ...}`` and
carries on; see ``server.sockets`` for the size and
rate limits.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator

from herding.errors import InputError
from herding.inputs import (
    POINTER_BOUND_M,
    STICK_BOUND,
    Direction,
    GamepadEvent,
    KeyEvent,
    PointerEvent,
    ReleaseEvent,
)

__all__ = [
    "INPUT_MESSAGES",
    "ClientMessage",
    "JoinRequest",
    "SessionRequest",
    "parse_client_message",
]

_Finite = Annotated[float, Field(allow_inf_nan=False)]
_Stamp = Annotated[float, Field(allow_inf_nan=False, ge=0.0)]
_Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-POINTER_BOUND_M,
                                    le=POINTER_BOUND_M)]
_Stick = Annotated[float, Field(allow_inf_nan=False, ge=-STICK_BOUND, le=STICK_BOUND)]
_Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Hello(_Message):
    type: Literal["hello"]
    aspect: Annotated[float, Field(allow_inf_nan=False, gt=0.05, lt=20.0)]


class Key(_Message):
    type: Literal["key"]
    key: Direction
    down: bool
    t: _Stamp

    def to_event(self, arrival_s: float) -> KeyEvent:
        """The input event, received at ``arrival_s`` (``time.perf_counter()``, s)."""
        return KeyEvent(self.key, self.down, t_page=self.t, arrival_s=arrival_s)


class Pointer(_Message):
    type: Literal["pointer"]
    x: _Coordinate | None
    y: _Coordinate | None
    t: _Stamp

    @model_validator(mode="after")
    def _both_or_neither(self) -> Pointer:
        if (self.x is None) != (self.y is None):
            raise InputError("pointer x and y must both be numbers or both null")
        return self

    def to_event(self, arrival_s: float) -> PointerEvent:
        """The input event, received at ``arrival_s`` (``time.perf_counter()``, s)."""
        return PointerEvent(self.x, self.y, t_page=self.t, arrival_s=arrival_s)


class Gamepad(_Message):
    type: Literal["gamepad"]
    x: _Stick
    y: _Stick
    t: _Stamp

    def to_event(self, arrival_s: float) -> GamepadEvent:
        """The input event, received at ``arrival_s`` (``time.perf_counter()``, s)."""
        return GamepadEvent(self.x, self.y, t_page=self.t, arrival_s=arrival_s)


class Release(_Message):
    type: Literal["release"]
    t: _Stamp

    def to_event(self, arrival_s: float) -> ReleaseEvent:
        """The input event, received at ``arrival_s`` (``time.perf_counter()``, s)."""
        return ReleaseEvent(t_page=self.t, arrival_s=arrival_s)


class Start(_Message):
    type: Literal["start"]


class Ping(_Message):
    type: Literal["ping"]
    t: _Finite


class Echo(_Message):
    type: Literal["echo"]
    id: Annotated[str, Field(pattern=r"^[0-9a-f]{16}$")]


INPUT_MESSAGES = (Key, Pointer, Gamepad, Release)
"""The messages that are input events (each has ``to_event``)."""

ClientMessage = Annotated[
    Hello | Key | Pointer | Gamepad | Release | Start | Ping | Echo,
    Field(discriminator="type")
]
_ADAPTER: TypeAdapter[ClientMessage] = TypeAdapter(ClientMessage)


def parse_client_message(text: str) -> (Hello | Key | Pointer | Gamepad | Release | Start
                                        | Ping | Echo):
    """One validated message from its JSON text; pydantic.ValidationError if it is not one."""
    return _ADAPTER.validate_json(text)


class SessionRequest(BaseModel):
    """``POST /api/sessions``: a participant starts a run, with a protocol or a partner."""

    model_config = ConfigDict(extra="forbid")

    participant: _Name
    protocol: _Name | None = None
    """A protocol the server was started with (by its name)."""
    partner: str | None = Field(default=None, max_length=200)
    """Quick play with this partner instead of a protocol."""
    trials: int = Field(default=3, ge=1, le=100)
    """Quick play: trials to play."""
    preset: str = Field(default="paper", max_length=64)
    """Quick play: the task preset."""


class JoinRequest(BaseModel):
    """``POST /api/join``: a second person joins a session by its code."""

    model_config = ConfigDict(extra="forbid")

    code: Annotated[str, Field(pattern=r"^[A-Za-z0-9 -]{10,20}$")]
    """The session's code as its participant's page shows it (``server.joining``: ten
    symbols; case, spaces and dashes do not matter)."""
    participant: _Name
