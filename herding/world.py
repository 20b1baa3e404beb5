"""The world's state: plain arrays with a leading batch axis, and the start of a trial.

A trial is identified by (config, seed). ``reset`` places the targets from the seed's own
random stream, so a world's spawn does not depend on the batch it is in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import cast

import numpy as np

from herding.config import TaskConfig
from herding.jit import warm_up
from herding.rng import as_seeds, uniform

__all__ = ["WorldState", "blank", "reset", "split", "stack", "take", "where"]

_SPAWN_ROUNDS = 16  # candidate spawns drawn per world; the first without overlaps is used


@dataclass(frozen=True)
class WorldState:
    """B worlds at one instant. Positions in m (field centre at the origin), velocities in m/s.

    target_pos, target_vel, target_force: (B, T, 2); target_force is the persistent
    random-walk force of the PNAS law (dimensionless force units, mass 1).
    herder_pos, herder_vel: (B, 2, 2); herder_vel is the velocity actually achieved last step.
    frame: (B,) int64 steps taken. hold: (B,) int64 consecutive frames with all targets inside.
    success_frame: (B,) int64 frame at which the hold first reached the success time, −1 if not.
    done: (B,) bool, the trial has ended (success with end_on_success, or the time limit).
    seed: (B,) uint64 trial seeds.
    """

    target_pos: np.ndarray
    target_vel: np.ndarray
    target_force: np.ndarray
    herder_pos: np.ndarray
    herder_vel: np.ndarray
    frame: np.ndarray
    hold: np.ndarray
    success_frame: np.ndarray
    done: np.ndarray
    seed: np.ndarray

    @property
    def batch(self) -> int:
        """Number of worlds B."""
        return int(self.frame.shape[0])

    @property
    def n_targets(self) -> int:
        """Targets per world T."""
        return int(self.target_pos.shape[1])


_FIELDS = tuple(f.name for f in fields(WorldState))
"""WorldState's field names, in order (``dataclasses.fields`` costs more than the slicing)."""


def _overlaps(pos: np.ndarray, min_dist: float) -> np.ndarray:
    """True where any two discs of a layout (..., T, 2) are closer than min_dist."""
    d = pos[..., :, None, :] - pos[..., None, :, :]
    d2 = d[..., 0] ** 2 + d[..., 1] ** 2
    t = pos.shape[-2]
    d2 = d2 + np.eye(t) * 1e9
    return cast(np.ndarray, np.any(d2 < min_dist**2, axis=(-1, -2)))


def _spawn_targets(config: TaskConfig, seeds: np.ndarray) -> np.ndarray:
    """Start positions (B, T, 2) of the targets, from each seed's 'spawn' stream."""
    t = config.n_targets
    centre = np.array([config.region_x, config.region_y])
    if config.spawn_layout == "hexagon":
        angles = np.arange(t - 1) * (np.pi / 3.0)
        ring = config.spawn_hexagon_radius * np.stack([np.cos(angles), np.sin(angles)], -1)
        layout = np.concatenate([np.zeros((1, 2)), ring], 0) + centre
        return np.broadcast_to(layout, (seeds.shape[0], t, 2)).copy()
    b = seeds.shape[0]
    half = np.array([config.spawn_half_x, config.spawn_half_y])
    u = np.stack([uniform(seeds, "spawn", k, 2 * t) for k in range(_SPAWN_ROUNDS)], 1)
    cand = centre + (2.0 * u.reshape(b, _SPAWN_ROUNDS, t, 2) - 1.0) * half
    ok = ~_overlaps(cand, config.target_diameter)
    # First candidate without overlap; if none (a crowded spawn area), the last one, which the
    # contact solver then separates on the first steps.
    pick = np.where(ok.any(1), ok.argmax(1), _SPAWN_ROUNDS - 1)
    return cast(np.ndarray, cand[np.arange(b), pick])


def blank(config: TaskConfig) -> WorldState:
    """One world at its start with the targets in a row (no spawn): a tiny input on which a
    module of compiled kernels warms them up (``herding.jit.warm_up``)."""
    t = config.n_targets
    pos = np.stack([np.linspace(-0.3, 0.3, t), np.full(t, 0.2)], -1)[None]
    return WorldState(
        target_pos=pos, target_vel=np.zeros((1, t, 2)), target_force=np.zeros((1, t, 2)),
        herder_pos=np.array([[[0.0, -config.herder_start_y], [0.0, config.herder_start_y]]]),
        herder_vel=np.zeros((1, 2, 2)), frame=np.zeros(1, dtype=np.int64),
        hold=np.zeros(1, dtype=np.int64), success_frame=np.full(1, -1, dtype=np.int64),
        done=np.zeros(1, dtype=bool), seed=np.zeros(1, dtype=np.uint64),
    )


def reset(config: TaskConfig, seeds: int | np.ndarray | Sequence[int]) -> WorldState:
    """The start of one trial per seed: targets at rest at their spawn, herders at their start.

    Herder 0 starts at (0, −herder_start_y), herder 1 at (0, +herder_start_y); the targets
    spawn per ``config.spawn_layout``. Seeds are non-negative integers. With the compiled
    kernels, the first reset of a process compiles them (``herding.jit.warm_up``), so that
    no trial's first step does.
    """
    warm_up()
    s = as_seeds(seeds)
    b, t = s.shape[0], config.n_targets
    herders = np.array([[0.0, -config.herder_start_y], [0.0, config.herder_start_y]])
    return WorldState(
        target_pos=_spawn_targets(config, s),
        target_vel=np.zeros((b, t, 2)),
        target_force=np.zeros((b, t, 2)),
        herder_pos=np.broadcast_to(herders, (b, 2, 2)).copy(),
        herder_vel=np.zeros((b, 2, 2)),
        frame=np.zeros(b, dtype=np.int64),
        hold=np.zeros(b, dtype=np.int64),
        success_frame=np.full(b, -1, dtype=np.int64),
        done=np.zeros(b, dtype=bool),
        seed=s,
    )


def where(mask: np.ndarray, a: WorldState, b: WorldState) -> WorldState:
    """Per world: ``a`` where mask (B,) is true, else ``b``."""
    out = {}
    for name in _FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        m = mask.reshape(mask.shape + (1,) * (x.ndim - 1))
        out[name] = np.where(m, x, y)
    return WorldState(**out)


def stack(states: Sequence[WorldState]) -> WorldState:
    """The worlds of ``states`` as one batch, in order (each field concatenated)."""
    return WorldState(**{name: np.concatenate([getattr(s, name) for s in states])
                         for name in _FIELDS})


def split(state: WorldState, sizes: Sequence[int]) -> list[WorldState]:
    """``stack``'s inverse: the batch cut into consecutive states of ``sizes`` worlds (views
    of its arrays, not copies)."""
    if sum(sizes) != state.batch:
        raise ValueError(f"sizes {list(sizes)} do not add up to the batch of {state.batch}")
    out, start = [], 0
    for n in sizes:
        out.append(WorldState(**{name: getattr(state, name)[start:start + n]
                                 for name in _FIELDS}))
        start += n
    return out


def take(state: WorldState, worlds: np.ndarray) -> WorldState:
    """The worlds of ``state`` at the indices ``worlds`` (K,), as a batch of K (copies)."""
    return WorldState(**{name: getattr(state, name)[worlds] for name in _FIELDS})
