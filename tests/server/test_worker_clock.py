"""One clock per worker (``server.clock.WorkerClock``): every live trial of a process ticked by
one thread, each on its own schedule, with the same frames as a trial ticked alone."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from herding.record import read_trial
from policies import registry
from server.clock import TickStats, TrialClock, WorkerClock
from server.protocol import quick_protocol
from server.replay import verify
from server.session import Session, SessionSettings
from tests.server.test_session_states import Page

DT = 0.02


def test_every_trial_starts_on_the_grid_and_its_later_work_waits_for_the_others_ticks():
    clock = WorkerClock()
    log: list[tuple[str, int, int]] = []
    lock = threading.Lock()
    clocks = [TrialClock(DT, TickStats(), f"t{i}") for i in range(3)]

    def trial(i: int, ticks: int) -> None:
        def tick(k: int, scheduled_s: float, actual_s: float):
            assert scheduled_s == pytest.approx(k * DT) and actual_s >= scheduled_s
            with lock:
                log.append(("tick", i, k))

            def later() -> None:
                with lock:
                    log.append(("later", i, k))
            return later
        clock.play(clocks[i], tick, lambda: clocks[i].ticks < ticks)

    threads = [threading.Thread(target=trial, args=(i, 10 + 5 * i)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads)
    assert [c.ticks for c in clocks] == [10, 15, 20]
    for c in clocks:  # one grid: the origins are whole periods apart
        periods = (c.origin - clocks[0].origin) / DT
        assert abs(periods - round(periods)) < 1e-6
        assert len(c.lateness) == c.ticks and c.summary()["ticks_behind"] >= 0
    for i in range(3):
        assert [k for what, j, k in log if what == "later" and j == i] == \
            list(range(clocks[i].ticks))
    # within a pass, every due trial's tick comes before any trial's later work
    for n, (what, i, k) in enumerate(log):
        if what == "later":
            assert log.index(("tick", i, k)) < n
    assert clock.trials == 0
    clock.close()


def test_a_failing_tick_ends_only_its_own_trial_and_is_raised_in_its_session():
    clock = WorkerClock()
    ok = TrialClock(DT, TickStats(), "ok")
    bad = TrialClock(DT, TickStats(), "bad")
    errors: list[BaseException] = []

    def fails(k: int, scheduled_s: float, actual_s: float) -> None:
        if k == 3:
            raise ValueError("the partner failed")

    def play_bad() -> None:
        try:
            clock.play(bad, fails, lambda: True)
        except ValueError as err:
            errors.append(err)

    thread = threading.Thread(target=play_bad)
    thread.start()
    clock.play(ok, lambda k, s, a: None, lambda: ok.ticks < 20)
    thread.join(timeout=30)
    assert [str(e) for e in errors] == ["the partner failed"] and bad.ticks == 4
    assert ok.ticks == 20
    clock.close()
    with pytest.raises(RuntimeError, match="closed"):
        clock.play(TrialClock(DT, TickStats(), "late"), lambda k, s, a: None, lambda: True)


class _FailsAt:
    """A partner that stands still, and raises from its ``at``-th command on."""

    name = "fails"

    def __init__(self, at: int) -> None:
        self.at, self.calls = at, 0

    def reset(self, state, config, herder, mask=None) -> None:
        pass

    def act(self, state, config, herder):
        self.calls += 1
        if self.calls >= self.at:
            raise ValueError("the partner failed")
        return np.zeros((state.batch, 2))


def test_a_batch_with_a_failing_partner_ends_only_that_trial_and_the_others_keep_their_frames():
    from herding.config import preset
    from herding.rollout import TrialRunner
    from server.clock import Steps

    config = preset("paper")
    clock = WorkerClock()
    runners = [TrialRunner(config, [registry.make("ts"), partner], seeds=[s]) for s, partner
               in ((1, registry.make("dpmp")), (2, _FailsAt(6)), (3, registry.make("dpmp")))]
    twins = [TrialRunner(config, [registry.make("ts"), registry.make("dpmp")], seeds=[s])
             for s in (1, 3)]
    errors: dict[int, BaseException] = {}

    def play(i: int) -> None:
        runner = runners[i]
        tick = Steps(runner, lambda k: None, lambda k, s, a, world, cmd: None)
        try:
            clock.play(TrialClock(DT, TickStats(), f"t{i}"), tick,
                       lambda: int(runner.state.frame[0]) < 20)
        except ValueError as err:
            errors[i] = err

    threads = [threading.Thread(target=play, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    clock.close()
    assert list(errors) == [1] and int(runners[1].state.frame[0]) == 5
    for runner, twin in zip((runners[0], runners[2]), twins, strict=True):
        assert int(runner.state.frame[0]) == 20
        for _ in range(20):
            twin.tick()
        assert np.array_equal(runner.state.herder_pos, twin.state.herder_pos)
        assert np.array_equal(runner.state.target_pos, twin.state.target_pos)


def _sessions(folder, seeds: list[int], clock: WorkerClock | None,
              partner: str = "dpmp") -> list[Session]:
    """One started session per seed (a still person beside ``partner``, one 1 s trial), all
    ticked by ``clock`` (None: each on its own thread); returns once every trial is done."""
    settings = SessionSettings(folder, registry.make, countdown_s=0.0, clock=clock)
    sessions, pages = [], []
    for seed in seeds:
        protocol = quick_protocol(partner, 1, "paper", seed, registry.make,
                                  changes={"trial_length_s": 1.0})
        s = Session(protocol, f"P{seed}", 0, settings)
        page = Page()
        s.connect(0, page.send)
        sessions.append(s)
        pages.append(page)
    for s in sessions:
        s.press_start(0)
    for page in pages:
        page.reaches("feedback", timeout=120)
    return sessions


@pytest.mark.parametrize("partner", ["dpmp", "ts"])
def test_a_trial_ticked_with_31_others_has_the_frames_it_has_alone(tmp_path, partner):
    """The worker clock steps its trials as one batch (``herding.rollout.tick_together``):
    the DPMP's oscillators, and the ``ts`` agent's network and mover, for 32 worlds at once."""
    clock = WorkerClock()
    seeds = list(range(40, 72))
    together = _sessions(tmp_path / "together", seeds, clock, partner)
    alone = [_sessions(tmp_path / f"alone{seed}", [seed], None, partner)[0]
             for seed in (40, 55, 71)]
    try:
        trials = {int(s.seats[0].participant[1:]): read_trial(s.recordings[0]) for s in together}
        assert len(trials) == 32 and clock.ticked == 32 * 50  # all on the worker's clock
        assert clock.batched > 0  # some of its passes stepped several trials as one
        for t in trials.values():
            assert t.frames == 51 and np.array_equal(t.time_s, np.arange(51) * DT)
        for s in alone:
            one = read_trial(s.recordings[0])
            with_others = trials[int(s.seats[0].participant[1:])]
            assert np.array_equal(one.herder_pos, with_others.herder_pos)
            assert np.array_equal(one.target_pos, with_others.target_pos)
        assert all(verify(t, registry.make_described)["passes"] for t in
                   (trials[40], trials[71]))
    finally:
        for s in together + alone:
            s.close()
        clock.close()
