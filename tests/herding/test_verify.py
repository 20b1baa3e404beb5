"""The replay contract on a recording someone changed: the world check finds a moved frame,
the decision check names the driver and the frame of a changed command; ``herding replay
--check`` says so and exits 1; a recording without commands is checked closed loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from herding.config import preset
from herding.record import Trial, read_trial, trial_from_rollout, write_trial
from herding.rollout import run
from herding.verify import TOLERANCE, world_from_commands
from policies import registry
from server import cli
from server.replay import verify
from tests.helpers import DATA

AD = DATA / "v19-human-ad.jsonl.gz"


def _with_commands(trial: Trial, commands: np.ndarray) -> Trial:
    """The trial with other commands and the frames those commands give (so its world
    still checks out)."""
    changed = dataclasses.replace(trial, commands=commands)
    _, states = world_from_commands(changed)
    return dataclasses.replace(
        changed, herder_pos=np.stack([s.herder_pos[0] for s in states]),
        target_pos=np.stack([s.target_pos[0] for s in states]),
        herder_vel=np.stack([s.herder_vel[0] for s in states]),
        target_vel=np.stack([s.target_vel[0] for s in states]))


def _unclipped(trial: Trial, after: int) -> tuple[int, int]:
    """(frame, axis) of the agent's first command from frame ``after`` on that the world does
    not clip (a change to it changes the herder's path)."""
    c = np.abs(trial.commands[after:, 1])
    k, axis = np.argwhere(c < 0.5 * trial.config.herder_max_speed)[0]
    return after + int(k), int(axis)


def test_a_moved_frame_fails_the_world_check_at_that_frame():
    trial = read_trial(AD)
    pos = trial.target_pos.copy()
    pos[120, 2, 0] += 1e-12
    world, _ = world_from_commands(dataclasses.replace(trial, target_pos=pos))
    assert not world.identical and world.first_difference == 120
    assert world.max_difference_m == pytest.approx(1e-12, rel=1e-3)


def test_a_changed_agent_command_is_named_with_its_frame(tmp_path):
    trial = read_trial(AD)
    commands = trial.commands.copy()
    k, axis = _unclipped(trial, 150)
    commands[k, 1, axis] += 0.01  # the agent's command of tick k − 1
    forged = _with_commands(trial, commands)
    result = verify(forged, registry.make_described)
    assert result["world"]["identical"] and not result["passes"]
    person, agent = result["decisions"]
    assert person["passes"] and person["max_difference"] == 0.0
    assert not agent["passes"] and agent["driver"] == "ad" and agent["first_over"] == k - 1
    assert agent["max_difference"] >= 0.01 - 1e-12
    path = tmp_path / "forged.jsonl.gz"
    write_trial(path, forged)
    assert cli.main(["replay", str(path), "--check"]) == 1


def test_a_difference_within_the_tolerance_passes_and_one_beyond_it_does_not():
    trial = read_trial(AD)
    span = 2.0 * trial.config.herder_max_speed
    k, axis = _unclipped(trial, 60)
    for fraction, passes in ((0.5 * TOLERANCE, True), (2.0 * TOLERANCE, False)):
        commands = trial.commands.copy()
        commands[k, 1, axis] += fraction * span  # tick k − 1's command, one axis
        agent = verify(_with_commands(trial, commands), registry.make_described)["decisions"][1]
        assert (agent["first_over"] == k - 1) is not passes, (fraction, agent)
        assert agent["max_difference"] >= fraction * span * (1 - 1e-9)


def test_the_check_prints_what_it_found(capsys):
    assert cli.main(["replay", str(AD), "--check"]) == 0
    out = capsys.readouterr().out
    assert "bit for bit" in out and "herder 1 (ad) re-decides every command" in out


def test_a_recording_without_commands_is_checked_closed_loop(tmp_path, capsys):
    config = preset("paper", trial_length_s=1.0)
    out = run(config, [5], [registry.make("dpmp"), registry.make("dpmp")])
    trial = trial_from_rollout(out, 0, [{"name": "dpmp"}, {"name": "dpmp"}])
    assert trial.commands is None
    path = tmp_path / "sim.jsonl.gz"
    write_trial(path, trial)
    assert cli.main(["replay", str(path), "--check"]) == 0
    captured = capsys.readouterr()
    assert "holds no commands" in captured.err and "closed-loop re-run gives the same" in \
        captured.out
    with pytest.raises(ValueError, match="no commands"):
        world_from_commands(trial)
