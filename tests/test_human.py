"""Human input: events → held state → command, live and replayed."""

from __future__ import annotations

import numpy as np
import pytest

from herding.rollout import run
from herding.world import reset
from policies.human import (
    GAMEPAD_DEAD_ZONE,
    POINTER_LAG_S,
    HumanController,
    InputReplayController,
    InputState,
)


def key(k: str, down: bool) -> dict:
    return {"kind": "key", "key": k, "down": down}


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
    s.apply({"kind": "pointer", "x": 0.01, "y": -0.5})
    cmd = s.command(np.zeros(2), paper)
    assert cmd[0] == pytest.approx(0.01 / POINTER_LAG_S)
    assert cmd[1] == -1.0  # clipped to the per-axis limit
    s.apply({"kind": "pointer", "x": None, "y": None})
    assert s.command(np.zeros(2), paper).tolist() == [0.0, 0.0]


def test_gamepad_dead_zone_and_scale(paper):
    s = InputState()
    s.apply({"kind": "gamepad", "x": GAMEPAD_DEAD_ZONE / 2, "y": 0.5})
    assert s.command(np.zeros(2), paper).tolist() == [0.0, 0.5]


def test_latest_device_steers_and_release_clears_everything(paper):
    s = InputState()
    s.apply(key("right", True))
    s.apply({"kind": "gamepad", "x": 0.0, "y": -1.0})
    assert s.command(np.zeros(2), paper).tolist() == [0.0, -1.0]
    s.apply({"kind": "release"})
    assert s.keys == set() and s.pointer is None and s.stick == (0.0, 0.0)


def test_snapshot_restores_the_same_state(paper):
    s = InputState()
    s.apply(key("up", True))
    s.apply({"kind": "pointer", "x": 0.2, "y": 0.1})
    t = InputState()
    t.apply(s.snapshot())
    assert t == s


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="unknown input event kind"):
        InputState().apply({"kind": "teleport"})


def test_drain_applies_in_order_and_stamps_the_frame(paper):
    h = HumanController()
    h.push(key("up", True))
    h.push(key("up", False))
    h.push(key("right", True))
    events = h.drain(7)
    assert [e["k"] for e in events] == [7, 7, 7]
    assert all("arrival" in e for e in events)
    state = reset(paper, [0])
    assert h.act(state, paper, 0).tolist() == [[1.0, 0.0]]
    assert h.drain(8) == []


def test_replaying_recorded_events_gives_the_live_paths(paper):
    """Events applied by a live controller at given frames, and the same events replayed,
    drive the herder along the same path, bit for bit."""
    script = {0: [key("up", True)], 20: [key("right", True)], 35: [key("up", False)],
              60: [{"kind": "pointer", "x": -0.3, "y": 0.0}]}
    live = HumanController()
    recorded: list[dict] = []

    class Scripted(HumanController):
        def act(self, state, config, herder):
            for e in script.get(int(state.frame[0]), []):
                live.push(dict(e))
            for e in live.drain(int(state.frame[0])):
                e.pop("arrival")
                recorded.append(e)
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
