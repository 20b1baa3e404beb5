"""Many trials ticked as one batch (``herding.rollout.tick_together``, the worker clock's step):
every trial the same, bit for bit, as its own runner ticked alone."""

from __future__ import annotations

import numpy as np
import pytest

from herding.config import preset
from herding.drivers import StillController
from herding.inputs import KeyEvent, PointerEvent
from herding.rollout import TrialRunner, tick_together
from policies import registry
from policies.human import HumanController
from policies.hybrid import HybridController

CONFIG = preset("paper")


def _play(runners: list[TrialRunner], starts: list[int], frames: int, together: bool,
          before=lambda f: None) -> list[list[np.ndarray]]:
    """Tick each runner from frame ``starts[i]`` of the run on (trials that start at different
    moments), alone or all together; each runner's commands, frame by frame."""
    cmds: list[list[np.ndarray]] = [[] for _ in runners]
    for f in range(frames):
        before(f)
        live = [i for i, r in enumerate(runners) if f >= starts[i] and not r.done]
        if not live:
            continue
        if together:
            results = tick_together([runners[i] for i in live])
        else:
            results = [runners[i].tick() for i in live]
        for i, (_, cmd) in zip(live, results, strict=True):
            cmds[i].append(cmd)
    return cmds


def _same(a: TrialRunner, b: TrialRunner) -> bool:
    return all(np.array_equal(getattr(a.state, f), getattr(b.state, f))
               for f in ("herder_pos", "herder_vel", "target_pos", "target_vel", "frame"))


@pytest.mark.parametrize("agent", ["ts", "ad", "e2e", "dpmp", "ts-sampled", "ad-sampled"])
def test_trials_ticked_together_are_their_trials_alone(agent):
    seeds, starts = list(range(30, 38)), [0, 0, 3, 7, 7, 11, 20, 33]
    make = [lambda s=s: TrialRunner(CONFIG, [registry.make("dpmp"), registry.make(agent)],
                                    seeds=[s]) for s in seeds]
    alone, together = [m() for m in make], [m() for m in make]
    c1 = _play(alone, starts, 240, together=False)
    c2 = _play(together, starts, 240, together=True)
    for a, b, x, y in zip(alone, together, c1, c2, strict=True):
        assert _same(a, b)
        assert all(np.array_equal(p, q) for p, q in zip(x, y, strict=True))
    # the agent's commands differ from trial to trial (each row is its own)
    assert len({np.stack(c)[:, 0, 1].tobytes() for c in c2}) == len(seeds)


def test_people_other_agents_and_other_tasks_in_one_batch_are_their_trials_alone():
    three = preset("paper", n_targets=3)

    def trials() -> tuple[list[TrialRunner], list[HumanController]]:
        people = [HumanController() for _ in range(3)]
        runners = [
            TrialRunner(CONFIG, [people[0], registry.make("ts")], seeds=[1]),
            TrialRunner(CONFIG, [registry.make("ad"), people[1]], seeds=[2]),
            TrialRunner(three, [registry.make("dpmp"), registry.make("dpmp")], seeds=[3]),
            TrialRunner(CONFIG, [registry.make("ts"), registry.make("dpmp")], seeds=[4]),
            TrialRunner(three, [people[2], registry.make("dpmp")], seeds=[5]),
            TrialRunner(CONFIG, [StillController(), registry.make("ts")], seeds=[6]),
        ]
        return runners, people

    def inputs(people: list[HumanController]):
        def before(f: int) -> None:
            if f % 25 == 0:
                people[0].push(KeyEvent(key=("up", "left", "down")[f // 25 % 3], down=True))
                people[1].push(PointerEvent(x=0.1 * np.sin(f), y=0.2))
                people[2].push(KeyEvent(key="right", down=f // 25 % 2 == 0))
            for p in people:
                p.drain()
        return before

    alone, pa = trials()
    together, pt = trials()
    _play(alone, [0, 4, 4, 9, 0, 2], 200, together=False, before=inputs(pa))
    _play(together, [0, 4, 4, 9, 0, 2], 200, together=True, before=inputs(pt))
    for a, b in zip(alone, together, strict=True):
        assert _same(a, b)
    assert not np.array_equal(together[0].state.herder_pos[0, 0], [0.0, -CONFIG.herder_start_y])


class _Fails(StillController):
    name = "fails"

    def __init__(self) -> None:
        self.calls = 0

    def act(self, state, config, herder):
        self.calls += 1
        if self.calls == 5:
            raise ValueError("a partner failed")
        return super().act(state, config, herder)


def test_a_batch_that_raises_changes_no_trial_and_gives_every_memory_back():
    def trials() -> list[TrialRunner]:
        return [TrialRunner(CONFIG, [registry.make("ts"), partner], seeds=[s])
                for s, partner in ((7, registry.make("dpmp")), (8, registry.make("dpmp")),
                                   (9, _Fails()))]

    alone, together = trials(), trials()
    for _ in range(4):
        for r in alone:
            r.tick()
        tick_together(together)
    before = [r.state for r in together]
    with pytest.raises(ValueError, match="a partner failed"):
        tick_together(together)
    assert all(r.state is s for r, s in zip(together, before, strict=True))
    for _ in range(30):  # each alone from here: the same as if the batch had never been
        for a, b in zip(alone[:2], together[:2], strict=True):
            a.tick()
            b.tick()
    for a, b in zip(alone[:2], together[:2], strict=True):
        assert _same(a, b)


def test_what_may_be_batched():
    def reset(*agents):
        TrialRunner(CONFIG, agents, seeds=[1])
        return agents

    load = HybridController.load
    ts, native = reset(load("ts"), load("ts", arithmetic="native"))
    again, sampled = reset(load("ts"), load("ts", decision="sampled"))
    assert ts.batch_key() == again.batch_key() is not None
    assert native.batch_key() is None  # torch's sums depend on the batch size
    assert ts.batch_key() != sampled.batch_key()
    assert HybridController.load("ts").batch_key() is None  # not reset: no decision model yet
    assert registry.make("dpmp").batch_key() != registry.make("dpmp-coc").batch_key()
    assert registry.make("dpmp").batch_key() != registry.make("dpmp", omega_sr=5.0).batch_key()
