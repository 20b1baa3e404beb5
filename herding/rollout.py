"""Run a batch of trials to the end with two controllers, as fast as the machine allows.

This is the loop every headless use shares (evaluation, calibration, benchmarks): reset, then
read both controllers and ``step`` until every world is done.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from herding.config import TaskConfig
from herding.drivers import Controller
from herding.dynamics import step
from herding.world import WorldState, reset

__all__ = ["Rollout", "command", "run"]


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
    return np.stack([c.act(state, config, h) for h, c in enumerate(controllers)], 1)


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
    if len(controllers) != 2:
        raise ValueError(f"need one controller per herder (2), got {len(controllers)}")
    if start is not None and np.any(start.frame != 0):
        raise ValueError("a start state must be at frame 0 (recorded frames count from it)")
    state = start if start is not None else reset(config, seeds)
    for h, c in enumerate(controllers):
        c.reset(state, config, h)
    total = config.trial_frames if max_frames is None else min(max_frames, config.trial_frames)
    frames: list[WorldState] = [state] if record else []
    k = 0
    while k < total and not state.done.all():
        state = step(state, command(state, config, controllers), config)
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
