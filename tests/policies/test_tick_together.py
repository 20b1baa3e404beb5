"""Many trials ticked as one batch (``herding.rollout.tick_together``, the worker clock's step):
every trial the same, bit for bit, as its own runner ticked alone."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from herding.config import preset
from herding.drivers import StillController
from herding.inputs import KeyEvent, PointerEvent
from herding.rollout import TrialRunner, tick_together
from herding.world import WorldState
from policies import registry
from policies.dpmp import DPMP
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
            assert not any(isinstance(r, Exception) for r in results)
        else:
            results = [runners[i].tick() for i in live]
        for i, (_, cmd) in zip(live, results, strict=True):
            cmds[i].append(cmd)
    return cmds


def _same(a: TrialRunner, b: TrialRunner) -> bool:
    return all(np.array_equal(getattr(a.state, f.name), getattr(b.state, f.name))
               for f in fields(WorldState))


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
    """Stands still; raises from its ``at``-th command on."""

    name = "fails"

    def __init__(self, at: int = 5) -> None:
        self.at, self.calls = at, 0

    def act(self, state, config, herder):
        self.calls += 1
        if self.calls >= self.at:
            raise ValueError("a partner failed")
        return super().act(state, config, herder)


class _FailsOnSeed(DPMP):
    """A DPMP of its own kind that raises whenever it drives the world of seed 13: its batch
    raises, and only alone can it be told which trial it is."""

    def act(self, state, config, herder):
        if 13 in state.seed[state.frame >= 5]:
            raise ValueError("the oscillator failed")
        return super().act(state, config, herder)


@pytest.mark.parametrize("case", ["alone", "singleton", "batched kind"])
def test_a_failing_partner_fails_its_own_trial_and_the_others_keep_their_bits(case):
    """A controller that raises fails its runner only, wherever it acts: alone, after a
    singleton DPMP of another trial has acted, or inside a batch of its own kind (which then
    acts one by one)."""
    def trials() -> list[TrialRunner]:
        if case == "batched kind":
            return [TrialRunner(CONFIG, [registry.make("ts"), _FailsOnSeed()], seeds=[s])
                    for s in (11, 12, 13, 14)]
        partner = _Fails(at=6)
        first = registry.make("dpmp") if case == "singleton" else registry.make("ts")
        return [TrialRunner(CONFIG, [first, StillController()], seeds=[11]),
                TrialRunner(CONFIG, [registry.make("ts"), registry.make("dpmp")], seeds=[12]),
                TrialRunner(CONFIG, [StillController(), partner], seeds=[13]),
                TrialRunner(CONFIG, [registry.make("ts"), registry.make("dpmp")], seeds=[14])]

    alone, together = trials(), trials()
    failed_at = None
    for f in range(40):
        for i, r in enumerate(alone):
            if i != 2 or f < 5:
                r.tick()
        live = [r for i, r in enumerate(together) if i != 2 or failed_at is None]
        results = tick_together(live)
        for r, result in zip(live, results, strict=True):
            if isinstance(result, Exception):
                assert r is together[2] and "failed" in str(result)
                failed_at = f
    assert failed_at == 5 and int(together[2].state.frame[0]) == 5  # its state unchanged
    for i in (0, 1, 3):
        assert _same(alone[i], together[i]), i


def test_one_network_with_other_movers_is_not_one_kind_and_each_keeps_its_own():
    """``ts-fit`` is the shipped TS network with the fitted DPMP as its mover: not batched with
    ``ts``; a batch of ts, ts-fit, human-fit, dpmp and dpmp-coc is each trial alone."""
    names = ["ts", "ts-fit", "human-fit", "dpmp", "dpmp-coc", "ts", "ts-fit", "dpmp"]

    def trials() -> list[TrialRunner]:
        return [TrialRunner(CONFIG, [registry.make("dpmp"), registry.make(n)], seeds=[50 + i])
                for i, n in enumerate(names)]

    alone, together = trials(), trials()
    keys = {n: r.controllers[1].batch_key() for n, r in zip(names, together, strict=True)}
    assert keys["ts"] != keys["ts-fit"] and None not in (keys["ts"], keys["ts-fit"])
    _play(alone, [0, 2, 2, 5, 0, 9, 1, 3], 200, together=False)
    _play(together, [0, 2, 2, 5, 0, 9, 1, 3], 200, together=True)
    for a, b in zip(alone, together, strict=True):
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
