"""Who drives a herder, as the world sees it: the controller protocol, and the drivers that need
no model (standing still, replaying a recording).

A controller drives one herder slot (0 = bottom, 1 = top) across a batch of worlds. It reads the
whole world state (its observation) and returns the commanded velocity of its herder in every
world, in m/s, world frame. The world clips the command to the speed limit and the walls.
Controllers may keep per-world memory (an oscillator's state, a start delay); ``reset`` starts
it afresh for the worlds in ``mask``.

A controller whose memory is all per-world arrays may also be ``Batchable``: controllers of
one kind (equal ``batch_key``), each driving its own trials, can then act as one batch
(``herding.rollout.tick_together``, how a server's worker clock steps its live trials), with
each world's command the same, bit for bit, as its own controller's alone.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Protocol, runtime_checkable

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.world import WorldState

__all__ = ["Batchable", "Controller", "ReplayController", "StillController"]


@runtime_checkable
class Controller(Protocol):
    """Batched observation → batched command, for one herder slot."""

    name: str

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """Start afresh for the worlds where ``mask`` (B,) is true (all if None)."""

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """Commanded velocity (B, 2) of ``herder`` in every world, m/s, world frame."""


@runtime_checkable
class Batchable(Protocol):
    """A controller whose per-world memory can be stacked with that of others of its kind."""

    def batch_key(self) -> Hashable | None:
        """Controllers with equal keys compute every world alike (the same model, parameters
        and arithmetic; one world's command depends on its own row of the state and memory
        only): they may act as one batch. None: this one may not (e.g. an arithmetic whose
        sums depend on the batch size)."""

    def memory(self) -> tuple[np.ndarray, ...]:
        """Every per-world array the controller keeps, in a fixed order, each with the batch
        as its first axis."""

    def set_memory(self, memory: tuple[np.ndarray, ...]) -> None:
        """Take ``memory`` (as ``memory`` returns it, for another batch size) as its own."""


class StillController:
    """A herder that does not move (the default partner)."""

    name = "still"

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """Nothing to remember."""

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """Zero velocity for every world."""
        return np.zeros((state.batch, 2))


class ReplayController:
    """Follows recorded herder paths frame by frame.

    paths: (B, F, 2) positions in m, world frame, one path per world (or (F, 2) for all worlds).
    At frame k the command is the velocity that brings the herder from where it is to
    ``paths[:, k + 1]`` in one step; past the end of a path the herder stands still. Within the
    config's speed limit the herder follows the path exactly; faster recorded moves are clipped
    and caught up afterwards.
    """

    name = "replay"

    def __init__(self, paths: np.ndarray) -> None:
        p = np.asarray(paths, dtype=np.float64)
        if p.ndim == 2:
            p = p[None]
        if p.ndim != 3 or p.shape[-1] != 2 or p.shape[1] < 1:
            raise InputError(f"paths must have shape (B, F, 2) or (F, 2), got {np.shape(paths)}")
        if not np.all(np.isfinite(p)):
            raise InputError("paths contain NaN or infinite positions")
        self.paths = p

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """Replays are stateless: the frame counter says where in the path a world is."""
        if self.paths.shape[0] not in (1, state.batch):
            raise InputError(
                f"replay has {self.paths.shape[0]} paths for a batch of {state.batch} worlds"
            )

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """Velocity towards the next recorded position (0 past the end)."""
        n = self.paths.shape[1]
        nxt = np.minimum(state.frame + 1, n - 1)
        rows = np.arange(state.batch) if self.paths.shape[0] > 1 else np.zeros(state.batch, int)
        goal = self.paths[rows, nxt]
        cmd = (goal - state.herder_pos[:, herder]) / config.dt
        return np.where((state.frame + 1 < n)[:, None], cmd, 0.0)
