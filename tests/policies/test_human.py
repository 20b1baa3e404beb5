"""Human input: events → held state → command, live and replayed."""

from __future__ import annotations

import numpy as np
import pytest

from herding.inputs import (
    GamepadEvent,
    HeldState,
    KeyEvent,
    PointerEvent,
    ReleaseEvent,
    from_record,
)
from herding.rollout import run
from herding.world import reset
from policies.human import (
    GAMEPAD_DEAD_ZONE,
    POINTER_LAG_S,
    HumanController,
    InputReplayController,
    InputState,
)


def key(k: str, down: bool) -> KeyEvent:
    return KeyEvent(k, down)


def test_held_keys_drive_each_axis_at_the_limit_and_release_stops(paper):
    s = InputState()
    here = np.zeros(2)
    s.apply(key("up", True))
    assert s.command(here, paper).tolist() == [0.0, 1.0]
    s.apply(key("left", True))
    assert s.command(here, paper).tolist() == [-1.0, 1.0]  # diagonal: both axes at 1 m/s
    s.apply(key("down", True))  # up and down cancel
    assert s.command(here, paper).tolist() == [-1.0, 0.0]
    for k in ("up", "left", "down"):
        s.apply(key(k, False))
    assert s.command(here, paper).tolist() == [0.0, 0.0]


def test_pointer_pulls_the_herder_towards_it_within_the_limit(paper):
    s = InputState()
    s.apply(PointerEvent(0.01, -0.5))
    cmd = s.command(np.zeros(2), paper)
    assert cmd[0] == pytest.approx(0.01 / POINTER_LAG_S)
    assert cmd[1] == -1.0  # clipped to the per-axis limit
    s.apply(PointerEvent(None, None))
    assert s.command(np.zeros(2), paper).tolist() == [0.0, 0.0]


def test_gamepad_dead_zone_and_scale(paper):
    s = InputState()
    s.apply(GamepadEvent(GAMEPAD_DEAD_ZONE / 2, 0.5))
    assert s.command(np.zeros(2), paper).tolist() == [0.0, 0.5]


def test_latest_device_steers_and_release_clears_everything(paper):
    s = InputState()
    s.apply(key("right", True))
    s.apply(GamepadEvent(0.0, -1.0))
    assert s.command(np.zeros(2), paper).tolist() == [0.0, -1.0]
    s.apply(ReleaseEvent())
    assert s.keys == set() and s.pointer is None and s.stick == (0.0, 0.0)


def test_snapshot_restores_the_same_state(paper):
    s = InputState()
    s.apply(key("up", True))
    s.apply(PointerEvent(0.2, 0.1))
    t = InputState()
    t.apply(s.snapshot())
    assert t == s
    assert s.snapshot() == HeldState(("up",), (0.2, 0.1), (0.0, 0.0), "pointer")
    u = InputState()
    u.apply(from_record(s.snapshot().to_record(0, 1)))
    assert u == s


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="not an input event"):
        InputState().apply({"kind": "key", "key": "up", "down": True})
    with pytest.raises(ValueError, match="unknown input event kind"):
        from_record({"kind": "teleport", "k": 0, "herder": 0})


def test_drain_applies_in_order_and_returns_the_events_unchanged(paper):
    h = HumanController()
    pushed = [KeyEvent("up", True, t_page=1.0, arrival_s=5.0), key("up", False),
              key("right", True)]
    for e in pushed:
        h.push(e)
    events = h.drain()
    assert events == pushed and all(a is b for a, b in zip(events, pushed, strict=True))
    state = reset(paper, [0])
    assert h.act(state, paper, 0).tolist() == [[1.0, 0.0]]
    assert h.drain() == []


def test_an_event_is_made_once_from_its_message_and_recorded_as_it_came():
    from server.messages import parse_client_message

    msg = parse_client_message('{"type": "key", "key": "left", "down": true, "t": 1234.5}')
    event = msg.to_event(10.25)
    assert event == KeyEvent("left", True, t_page=1234.5, arrival_s=10.25)
    with pytest.raises(AttributeError):
        event.down = False  # frozen: nobody changes it on its way
    line = event.to_record(7, 1, origin_s=10.0)
    assert line == {"kind": "key", "key": "left", "down": True, "t_page": 1234.5, "k": 7,
                    "herder": 1, "arrive_s": 0.25}
    assert list(line) == ["kind", "key", "down", "t_page", "k", "herder", "arrive_s"]
    assert from_record(line) == KeyEvent("left", True, t_page=1234.5)
    pointer = parse_client_message('{"type": "pointer", "x": null, "y": null, "t": 1}')
    assert pointer.to_event(2.0).to_record(3, 0, 1.5) == {
        "kind": "pointer", "x": None, "y": None, "t_page": 1, "k": 3, "herder": 0,
        "arrive_s": 0.5}
    pad = parse_client_message('{"type": "gamepad", "x": 0.5, "y": -1, "t": 2}').to_event(1.0)
    assert pad == GamepadEvent(0.5, -1, t_page=2, arrival_s=1.0)
    gone = parse_client_message('{"type": "release", "t": 3}').to_event(1.0)
    assert gone.to_record(0, 0) == {"kind": "release", "t_page": 3, "k": 0, "herder": 0}
    # the server's own release (the person left) has no page stamp
    assert ReleaseEvent(arrival_s=4.0).to_record(2, 0, 3.0) == {
        "kind": "release", "k": 2, "herder": 0, "arrive_s": 1.0}


def test_replaying_recorded_events_gives_the_live_paths(paper):
    """Events applied by a live controller at given frames, and the same events replayed,
    drive the herder along the same path, bit for bit."""
    script = {0: [key("up", True)], 20: [key("right", True)], 35: [key("up", False)],
              60: [PointerEvent(-0.3, 0.0)]}
    live = HumanController()
    recorded: list[dict] = []

    class Scripted(HumanController):
        def act(self, state, config, herder):
            for e in script.get(int(state.frame[0]), []):
                live.push(e)
            for e in live.drain():
                recorded.append(e.to_record(int(state.frame[0]), herder))
            return HumanController.act(live, state, config, herder)

    cfg = paper.replace(trial_length_s=2.0)
    a = run(cfg, [3], [Scripted(), HumanController()])
    b = run(cfg, [3], [InputReplayController(recorded), HumanController()])
    assert np.array_equal(a.herder_pos, b.herder_pos)
    assert np.array_equal(a.target_pos, b.target_pos)
    assert a.herder_pos[-1, 0, 0, 0] < 0  # it went towards the pointer on the left


def test_input_replay_drives_one_world_only(paper):
    with pytest.raises(ValueError, match="one world"):
        InputReplayController([]).reset(reset(paper, [0, 1]), paper, 0)


def _numpy_command(s: InputState, herder_pos: np.ndarray, v: float) -> np.ndarray:
    """The command as numpy computed it before it was written in Python floats."""
    cmd = np.zeros(2)
    if s.device == "keyboard":
        for key in s.keys:
            axis, sign = {"up": (1, 1.0), "down": (1, -1.0), "left": (0, -1.0),
                          "right": (0, 1.0)}[key]
            cmd[axis] += sign * v
    elif s.device == "pointer" and s.pointer is not None:
        cmd = (np.asarray(s.pointer) - herder_pos) / POINTER_LAG_S
    elif s.device == "gamepad":
        stick = np.asarray(s.stick)
        cmd = np.where(np.abs(stick) < GAMEPAD_DEAD_ZONE, 0.0, stick) * v
    return np.clip(cmd, -v, v)


def test_the_command_in_python_floats_has_numpys_bits(paper):
    rng = np.random.default_rng(5)
    odd = [0.0, -0.0, 1e-300, -1e300, float("nan"), float("inf"), 0.05, -0.15, 0.15]
    for k in range(3000):
        s = InputState()
        pick = k % 4
        values = [odd[i] if i < len(odd) else float(rng.normal(0, 0.5))
                  for i in rng.integers(0, len(odd) + 3, 4)]
        if pick == 0:
            s.device = "keyboard"
            s.keys = set(rng.choice(["up", "down", "left", "right"], int(rng.integers(0, 5))))
        elif pick == 1:
            s.device, s.pointer = "pointer", (values[0], values[1])
        elif pick == 2:
            s.device, s.stick = "gamepad", (values[0], values[1])
        else:
            s.device, s.pointer = "pointer", None
        here = np.array(values[2:4])
        with np.errstate(all="ignore"):
            want = _numpy_command(s, here, paper.herder_max_speed)
        got = s.command(here, paper)
        assert got.dtype == np.float64 and got.tobytes() == want.tobytes(), (s, here, got, want)
