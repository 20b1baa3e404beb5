"""Every message and request body the server accepts, as pydantic models.

The play page's websocket (``/ws/play/{session}``) carries JSON text messages, one object each,
with a ``"type"``:

| type | fields | meaning |
|---|---|---|
| ``hello`` | ``aspect`` (view width / height) | the page is up; sent on connect and resize |
| ``key`` | ``key`` (up/down/left/right), ``down`` (bool), ``t`` | a game key went down or up |
| ``pointer`` | ``x``, ``y`` (m, world frame, or both null), ``t`` | the pointer moved (or left) |
| ``gamepad`` | ``x``, ``y`` (stick, −1..1, right/up positive), ``t`` | the stick moved |
| ``release`` | ``t`` | everything let go (the page lost focus) |
| ``start`` | | start the trial, or go on after feedback |
| ``ping`` | ``t`` | answered with ``pong`` carrying the same ``t`` |

``t`` is the page's clock when the event happened, ms (``performance.timeOrigin +
performance.now()``). The server answers a bad message with ``{"type": "error", "message":
...}`` and carries on; see ``server.app`` for the size and rate limits.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

__all__ = [
    "ClientMessage",
    "JoinRequest",
    "SessionRequest",
    "parse_client_message",
]

_Finite = Annotated[float, Field(allow_inf_nan=False)]
_Stamp = Annotated[float, Field(allow_inf_nan=False, ge=0.0)]
_Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-10.0, le=10.0)]
_Stick = Annotated[float, Field(allow_inf_nan=False, ge=-1.0, le=1.0)]
_Name = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Hello(_Message):
    type: Literal["hello"]
    aspect: Annotated[float, Field(allow_inf_nan=False, gt=0.05, lt=20.0)]


class Key(_Message):
    type: Literal["key"]
    key: Literal["up", "down", "left", "right"]
    down: bool
    t: _Stamp


class Pointer(_Message):
    type: Literal["pointer"]
    x: _Coordinate | None
    y: _Coordinate | None
    t: _Stamp


class Gamepad(_Message):
    type: Literal["gamepad"]
    x: _Stick
    y: _Stick
    t: _Stamp


class Release(_Message):
    type: Literal["release"]
    t: _Stamp


class Start(_Message):
    type: Literal["start"]


class Ping(_Message):
    type: Literal["ping"]
    t: _Finite


ClientMessage = Annotated[
    Hello | Key | Pointer | Gamepad | Release | Start | Ping, Field(discriminator="type")
]
_ADAPTER: TypeAdapter[ClientMessage] = TypeAdapter(ClientMessage)


def parse_client_message(text: str) -> Hello | Key | Pointer | Gamepad | Release | Start | Ping:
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

    code: Annotated[str, Field(pattern=r"^[A-Fa-f0-9]{6}$")]
    participant: _Name
