"""The trial runner and the outcome classifier."""

from __future__ import annotations

import numpy as np
import pytest

from herding.config import preset
from herding.drivers import StillController
from herding.outcome import ENDINGS, Outcome, classify_outcome
from herding.rollout import TrialRunner, run
from policies.registry import make


class Logged(StillController):
    """Stands still and notes every call: (what, herder, frame)."""

    def __init__(self, log: list[tuple[str, int, int]]) -> None:
        self.log = log

    def reset(self, state, config, herder, mask=None):
        self.log.append(("reset", herder, int(state.frame[0])))

    def act(self, state, config, herder):
        self.log.append(("act", herder, int(state.frame[0])))
        return np.full((state.batch, 2), 0.5 if herder == 0 else -0.5)


def quick_success():
    """Targets spawned inside the ring and herders far away: success after a 0.5 s hold."""
    return preset("pnas-exp1", end_on_success=True, success_hold_s=0.5, random_scale=0.0,
                  herder_start_y=0.29)


def test_the_runner_gives_runs_frames_and_commands_bit_for_bit(paper):
    cfg = paper.replace(trial_length_s=3.0)
    seeds = [4, 9]
    whole = run(cfg, seeds, [make("dpmp"), make("dpmp-coc")])
    runner = TrialRunner(cfg, [make("dpmp"), make("dpmp-coc")], seeds=seeds)
    again = [make("dpmp"), make("dpmp-coc")]
    check = TrialRunner(cfg, again, seeds=seeds)
    k = 0
    while not runner.done:
        before = check.state
        state, cmd = runner.tick()
        k += 1
        assert np.array_equal(state.herder_pos, whole.herder_pos[k])
        assert np.array_equal(state.target_pos, whole.target_pos[k])
        expected = np.stack([c.act(before, cfg, h) for h, c in enumerate(again)], 1)
        assert np.array_equal(cmd, expected)
        check.state = state
    assert k == whole.herder_pos.shape[0] - 1 == cfg.trial_frames
    with pytest.raises(RuntimeError, match="ended"):
        runner.tick()


def test_controllers_are_reset_then_called_herder_0_first():
    log: list[tuple[str, int, int]] = []
    cfg = preset("paper", trial_length_s=0.06)
    runner = TrialRunner(cfg, [Logged(log), Logged(log)], seeds=[1])
    while not runner.done:
        runner.tick()
    assert log == [("reset", 0, 0), ("reset", 1, 0),
                   ("act", 0, 0), ("act", 1, 0), ("act", 0, 1), ("act", 1, 1),
                   ("act", 0, 2), ("act", 1, 2)]
    log.clear()
    assert runner.reset().frame.tolist() == [0] and not runner.done
    assert log == [("reset", 0, 0), ("reset", 1, 0)]


def test_the_runner_refuses_bad_set_ups(paper):
    still = [StillController(), StillController()]
    with pytest.raises(ValueError, match="one controller per herder"):
        TrialRunner(paper, still[:1], seeds=[1])
    with pytest.raises(ValueError, match="not both or neither"):
        TrialRunner(paper, still)
    state, _ = TrialRunner(paper, still, seeds=[1]).tick()
    with pytest.raises(ValueError, match="frame 0"):
        TrialRunner(paper, still, start=state)


def test_success_is_classified_with_its_completion_time():
    cfg = quick_success()
    runner = TrialRunner(cfg, [StillController(), StillController()], seeds=[1])
    while not runner.done:
        runner.tick()
    out = runner.outcome()
    assert out == Outcome(True, 25 * cfg.dt, "success", None)
    assert out.to_dict() == {"success": True, "completion_time_s": 25 * cfg.dt,
                             "ended": "success", "abort_reason": None}
    # an abort after success keeps the success and its time, and says why it stopped
    stopped = runner.outcome("seat 0 (P1) disconnected")
    assert (stopped.success, stopped.completion_time_s, stopped.ended, stopped.abort_reason) \
        == (True, 25 * cfg.dt, "aborted", "seat 0 (P1) disconnected")


def test_the_time_limit_and_an_abort_are_classified(paper):
    cfg = paper.replace(trial_length_s=0.5)
    runner = TrialRunner(cfg, [StillController(), StillController()], seeds=[3])
    runner.tick()
    with pytest.raises(ValueError, match="has not ended"):
        runner.outcome()
    assert runner.outcome("the partner broke") == Outcome(False, None, "aborted",
                                                          "the partner broke")
    while not runner.done:
        runner.tick()
    assert runner.outcome() == Outcome(False, None, "time limit")
    assert classify_outcome(runner.state, cfg) == runner.outcome()


def test_a_batch_is_classified_world_by_world(paper):
    cfg = quick_success()
    ro = run(cfg, [1, 2], [StillController(), StillController()])
    for w in (0, 1):
        out = classify_outcome(ro.final, cfg, world=w)
        assert out.success == bool(ro.success[w])
        assert out.completion_time_s == (ro.final.success_frame[w] * cfg.dt
                                         if ro.success[w] else None)


@pytest.mark.parametrize("fields, words", [
    ((1, None, "time limit", None), ["success"]),
    ((True, None, "success", None), ["completion_time_s", "exactly when"]),
    ((False, 3.0, "time limit", None), ["exactly when"]),
    ((False, None, "timeout", None), ["ended", "timeout"]),
    ((False, None, "success", None), ['"success" without success']),
    ((False, None, "aborted", None), ["abort_reason"]),
    ((False, None, "time limit", "why"), ["abort_reason"]),
    ((True, float("nan"), "success", None), ["completion_time_s"]),
])
def test_an_outcome_refuses_contradictions(fields, words):
    with pytest.raises(ValueError) as err:
        Outcome(*fields)
    for w in words:
        assert w in str(err.value)


def test_an_outcome_round_trips_through_its_dict():
    for out in (Outcome(True, 1.5, "success"), Outcome(False, None, "incomplete", "cut")):
        assert Outcome.from_dict({**out.to_dict(), "frames": 9}) == out
    with pytest.raises(ValueError, match="lacks ended"):
        Outcome.from_dict({"success": True, "completion_time_s": 1.0})
    assert set(ENDINGS) == {"success", "time limit", "aborted", "incomplete"}


def test_the_headless_rerun_gives_the_real_outcome():
    from herding.record import trial_from_rollout
    from policies import registry
    from server.replay import rerun

    cfg = quick_success()
    ro = run(cfg, [1], [StillController(), StillController()])
    trial = trial_from_rollout(ro, 0, [{"name": "still"}, {"name": "still"}])
    again = rerun(trial, registry.make_described)
    assert again.outcome == trial.outcome
    assert again.outcome["completion_time_s"] == 25 * cfg.dt and again.outcome["success"]
