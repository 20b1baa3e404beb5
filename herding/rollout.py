"""Trials run frame by frame with two controllers: the one trial runner, and a whole run.

``TrialRunner`` is a trial's loop, one frame at a time: reset the world and both controllers,
then each ``tick`` reads both controllers (herder 0's first) and steps the world; ``outcome``
classifies how it ended (``herding.outcome``). ``run`` drives it as fast as the machine allows
until every world is done (evaluation, calibration, benchmarks, the headless re-run); the
co-play server drives it on its real-time clock, one tick every 0.02 s, and
``tick_together`` ticks many runners at once (a server's worker clock: every live trial of
the process), each exactly as its own ``tick`` would.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from herding.config import TaskConfig
from herding.drivers import Batchable, Controller
from herding.dynamics import step
from herding.errors import InputError
from herding.outcome import Outcome, classify_outcome
from herding.world import WorldState, reset, split, stack

__all__ = ["Rollout", "TrialRunner", "command", "run", "tick_together"]


@dataclass(frozen=True)
class Rollout:
    """The frames of a batch of trials (when recorded) and where each ended.

    herder_pos, herder_vel: (F + 1, B, 2, 2); target_pos, target_vel: (F + 1, B, T, 2), with
    frame 0 the start and F the longest trial's length; a world's rows after its end repeat its
    final state. final: the state after the last step. None where ``record=False``.
    """

    config: TaskConfig
    final: WorldState
    herder_pos: np.ndarray | None
    herder_vel: np.ndarray | None
    target_pos: np.ndarray | None
    target_vel: np.ndarray | None

    @property
    def length(self) -> np.ndarray:
        """(B,) frames each trial lasted."""
        return self.final.frame

    @property
    def success(self) -> np.ndarray:
        """(B,) the success criterion was met."""
        return self.final.success_frame >= 0


def command(state: WorldState, config: TaskConfig, controllers: Sequence[Controller]) -> np.ndarray:
    """Both controllers' commands stacked as (B, 2, 2), m/s, world frame."""
    out = np.empty((state.batch, len(controllers), 2))
    for h, c in enumerate(controllers):
        out[:, h] = c.act(state, config, h)
    return out


class TrialRunner:
    """A batch of trials, one frame per ``tick``, with ``controllers[h]`` driving herder h.

    seeds: the trials (``reset(config, seeds)``), or start: an initial state at frame 0 instead
    (e.g. targets placed where a recording had them). Construction resets the world and both
    controllers (herder 0's first); ``state`` is the world now.
    """

    def __init__(
        self,
        config: TaskConfig,
        controllers: Sequence[Controller],
        seeds: int | np.ndarray | Sequence[int] | None = None,
        start: WorldState | None = None,
    ) -> None:
        if len(controllers) != 2:
            raise InputError(f"need one controller per herder (2), got {len(controllers)}")
        if (seeds is None) == (start is None):
            raise InputError("give the trials' seeds or a start state, not both or neither")
        if start is not None and np.any(start.frame != 0):
            raise InputError("a start state must be at frame 0 (recorded frames count from it)")
        self.config = config
        self.controllers = tuple(controllers)
        self._seeds = seeds
        self._start = start
        self.reset()

    @property
    def state(self) -> WorldState:
        """The worlds now."""
        return self._state

    @state.setter
    def state(self, state: WorldState) -> None:
        self._state = state
        self._done = bool(state.done.all())  # read a few times a tick: once per state

    def reset(self) -> WorldState:
        """Start the trials afresh: the start state, and every controller reset to it."""
        # __init__ holds that exactly one of the seeds and the start state is given.
        seeds = cast("int | np.ndarray | Sequence[int]", self._seeds)
        self.state = self._start if self._start is not None else reset(self.config, seeds)
        for h, c in enumerate(self.controllers):
            c.reset(self.state, self.config, h)
        return self.state

    @property
    def done(self) -> bool:
        """Every trial of the batch has ended."""
        return self._done

    def tick(self) -> tuple[WorldState, np.ndarray]:
        """One frame: both controllers' commands (B, 2, 2), m/s, then the step. Returns the
        new state and the commands that produced it."""
        if self.done:
            raise RuntimeError("every trial has ended; reset() to run them again")
        cmd = command(self.state, self.config, self.controllers)
        self.state = step(self.state, cmd, self.config)
        return self.state, cmd

    def outcome(self, abort_reason: str | None = None, world: int = 0) -> Outcome:
        """How trial ``world`` ended (``herding.outcome.classify_outcome``); ``abort_reason``:
        why it was stopped before its end, if it was."""
        return classify_outcome(self.state, self.config, abort_reason, world)


def tick_together(
    runners: Sequence[TrialRunner],
) -> list[tuple[WorldState, np.ndarray] | Exception]:
    """One frame of every runner, as each one's ``tick``: returns each one's new state and
    commands, the same bits as its own tick would give, or the exception its controllers or
    its step raised (that runner's state unchanged; the others go on as if it were not
    there).

    The runners of one task (equal configs) are stepped as one batch, and among their
    controllers of one herder slot, those of one kind (``herding.drivers.Batchable``, equal
    ``batch_key``) act as one batch: one controller takes the others' memory, acts for every
    world, and each gets its rows back once every runner has stepped. Every other controller
    acts on its own runner's worlds, herder 0's before herder 1's, as ``tick`` has them. A
    kind whose batch raises gets its memory back and its controllers act one by one, so that
    only the runner whose controller fails fails.
    """
    for r in runners:
        if r.done:
            raise RuntimeError("every trial of a runner has ended; reset() to run it again")
    groups: list[list[int]] = []
    for i, r in enumerate(runners):
        for g in groups:
            first = runners[g[0]].config
            if r.config is first or r.config == first:
                g.append(i)
                break
        else:
            groups.append([i])
    out: list[tuple[WorldState, np.ndarray] | Exception] = [
        RuntimeError("not stepped") for _ in runners]
    batched: list[_Batched] = []
    try:
        for g in groups:
            config = runners[g[0]].config
            states = [runners[i].state for i in g]
            sizes = [s.batch for s in states]
            batch = states[0] if len(states) == 1 else stack(states)
            cmd = np.zeros((batch.batch, 2, 2))
            failed: list[Exception | None] = [None] * len(g)
            starts = np.concatenate([[0], np.cumsum(sizes)])
            for h in range(2):
                _act_together([runners[i].controllers[h] for i in g], states, starts, batch,
                              config, h, cmd[:, h], batched, failed)
            try:
                new = step(batch, cmd, config)
            except Exception:  # a row the world cannot step: each on its own
                new = None
            parts = split(new, sizes) if new is not None else [None] * len(g)
            for j, (i, state, c) in enumerate(zip(g, parts, np.split(cmd, starts[1:-1]),
                                                  strict=True)):
                error = failed[j]
                if error is None and state is None:
                    try:
                        state = step(states[j], c, config)
                    except Exception as err:
                        error = err
                out[i] = error if error is not None else (cast(WorldState, state), c)
    except BaseException:
        for b in reversed(batched):
            b.kind[0].set_memory(b.own)
        raise
    for b in batched:
        b.give_back()
    for r, result in zip(runners, out, strict=True):
        if not isinstance(result, Exception):
            r.state = result[0]
    return out


@dataclass(eq=False)
class _Batched:
    """Controllers of one kind that acted as one: ``kind[0]`` holds every world's memory
    (its own was ``own``) until ``give_back`` hands each its ``sizes`` rows."""

    kind: list[Batchable]
    sizes: list[int]
    own: tuple[np.ndarray, ...]

    def give_back(self) -> None:
        """Each controller takes its rows of the memory the first one holds."""
        merged = self.kind[0].memory()
        at = 0
        for k, n in zip(self.kind, self.sizes, strict=True):
            k.set_memory(tuple(v[at:at + n] for v in merged))
            at += n


def _act_together(controllers: list[Controller], states: list[WorldState], starts: np.ndarray,
                  batch: WorldState, config: TaskConfig, herder: int, out: np.ndarray,
                  batched: list[_Batched], failed: list[Exception | None]) -> None:
    """Commands (B, 2) of ``herder`` in ``out``: ``controllers[i]`` drives ``states[i]``,
    worlds ``starts[i]`` to ``starts[i + 1]`` of ``batch``. Controllers of one kind act as
    one, each kind added to ``batched`` (before it acts) to be given its memory back; a runner
    whose controller raises has its exception in ``failed[i]`` (and its controllers act no more)."""

    def alone(i: int) -> None:
        try:
            out[starts[i]:starts[i + 1]] = controllers[i].act(states[i], config, herder)
        except Exception as err:
            failed[i] = err

    kinds: dict[object, list[int]] = {}
    for i, c in enumerate(controllers):
        if failed[i] is not None:
            continue
        batch_key = getattr(c, "batch_key", None)  # a Batchable (isinstance is slow)
        key = batch_key() if batch_key is not None else None
        if key is None:
            alone(i)
        else:
            kinds.setdefault(key, []).append(i)
    for members in kinds.values():
        if len(members) == 1:
            alone(members[0])
            continue
        kind = [cast(Batchable, controllers[i]) for i in members]
        worlds = batch if len(members) == len(controllers) else stack(
            [states[i] for i in members])
        own = [k.memory() for k in kind]
        kind[0].set_memory(tuple(np.concatenate(arrays) for arrays in zip(*own, strict=True)))
        taken = _Batched(kind, [states[i].batch for i in members], own[0])
        batched.append(taken)
        try:
            cmd = cast(Controller, kind[0]).act(worlds, config, herder)
        except Exception:  # which one failed is not known: each on its own memory, alone
            batched.remove(taken)
            kind[0].set_memory(own[0])
            for i in members:
                alone(i)
            continue
        at = 0
        for i in members:
            n = states[i].batch
            out[starts[i]:starts[i + 1]] = cmd[at:at + n]
            at += n


def run(
    config: TaskConfig,
    seeds: int | np.ndarray | Sequence[int],
    controllers: Sequence[Controller],
    *,
    record: bool = True,
    start: WorldState | None = None,
    max_frames: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Rollout:
    """Run the trials given by ``seeds`` with ``controllers[h]`` driving herder h.

    start: an initial state to use instead of ``reset(config, seeds)`` (e.g. targets placed
    where a recording had them). max_frames: stop after this many frames even if not done.
    progress: called as progress(frames_done, frames_total) every 50 frames.
    """
    runner = TrialRunner(config, controllers, None if start is not None else seeds, start)
    state = runner.state
    total = config.trial_frames if max_frames is None else min(max_frames, config.trial_frames)
    frames: list[WorldState] = [state] if record else []
    k = 0
    while k < total and not runner.done:
        state, _ = runner.tick()
        k += 1
        if record:
            frames.append(state)
        if progress is not None and k % 50 == 0:
            progress(k, total)
    if progress is not None:
        progress(total, total)
    if not record:
        return Rollout(config, state, None, None, None, None)
    return Rollout(
        config=config,
        final=state,
        herder_pos=np.stack([s.herder_pos for s in frames]),
        herder_vel=np.stack([s.herder_vel for s in frames]),
        target_pos=np.stack([s.target_pos for s in frames]),
        target_vel=np.stack([s.target_vel for s in frames]),
    )
