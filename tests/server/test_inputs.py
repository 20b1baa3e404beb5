"""One input-event schema (``herding.inputs``): the websocket's messages, the recording's check
and the page all take the events' keys and bounds from it."""

from __future__ import annotations

import re

import pytest
from pydantic import ValidationError

from herding.inputs import (
    DIRECTIONS,
    KEYS,
    POINTER_BOUND_M,
    STICK_BOUND,
    KeyEvent,
    PointerEvent,
    check_record,
    page_schema,
)
from server.app import create_app
from server.messages import parse_client_message
from server.run import serving
from tests.helpers import ROOT
from tests.serverkit import Player, options, start_session

PLAY_JS = ROOT / "web" / "play.js"


@pytest.mark.parametrize(("kind", "bound"), [("pointer", POINTER_BOUND_M),
                                             ("gamepad", STICK_BOUND)])
def test_the_socket_and_the_recording_take_the_same_bounds(kind, bound):
    def message(x: float) -> str:
        return f'{{"type": "{kind}", "x": {x}, "y": 0.0, "t": 1.0}}'

    def line(x: float) -> dict:
        return {"kind": kind, "x": x, "y": 0.0, "k": 0, "herder": 0}

    parse_client_message(message(bound))
    check_record(line(bound))
    with pytest.raises(ValidationError):
        parse_client_message(message(bound * 1.01))
    with pytest.raises(ValueError, match="'x' must be"):
        check_record(line(bound * 1.01))


def test_every_key_direction_is_an_event_and_a_recorded_line():
    assert set(KEYS.values()) == set(DIRECTIONS)
    for d in DIRECTIONS:
        event = parse_client_message(f'{{"type": "key", "key": "{d}", "down": true, "t": 1}}')
        assert event.to_event(0.0) == KeyEvent(d, True, t_page=1.0, arrival_s=0.0)
        check_record(KeyEvent(d, False).to_record(3, 1))
    with pytest.raises(ValueError, match="up, down, left or right"):
        check_record({"kind": "key", "key": "north", "down": True, "k": 0, "herder": 0})
    check_record(PointerEvent(None, None).to_record(0, 0))


def test_the_page_is_given_its_keys_and_bounds_and_keeps_no_copy(tmp_path):
    with serving(create_app(options(tmp_path, []))) as base:
        player = Player(base, start_session(base))
        first = player.wait(lambda m: True)
        player.close()
    assert first == {"type": "input", **page_schema()}
    page = PLAY_JS.read_text(encoding="utf-8")
    for code in KEYS:
        assert f"{code}:" not in page and f'"{code}"' not in page, code
    assert not re.search(r"Math\.max\(-(10|1), Math\.min\((10|1),", page)  # no bounds of its own
