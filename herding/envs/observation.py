"""What a learner exchanges with the world, batched so that every environment shell shares it.

Observation of herder h (MODEL.md §4, the TS network's input): in h's own frame
(``herding.frames.own_frame``: herder 1 sees the world rotated by 180°, (x, y) → (−x, −y)),
the positions (m, relative to the field centre, the world's origin) and velocities (m/s) of h
itself, then its partner, then the T targets in index order, [x, y, vx, vy] each:
4 · (2 + T) float32 values (24 for 4 targets). Herder velocities are the velocities achieved on
the last step, not the commands.

Action of herder h: its commanded velocity (vx, vy) in its own frame, m/s. The episode ends as
the world's trial does: terminated by success (with ``config.end_on_success``), truncated by the
time limit.

Every function takes a batched ``WorldState`` (B worlds) so that a vectorised shell can use it
unchanged; the single-world environments take world 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.frames import own_frame
from herding.world import WorldState

__all__ = [
    "SEED_LIMIT",
    "action_to_world",
    "draw_seed",
    "episode_end",
    "episode_info",
    "observation_bounds",
    "observe",
]

SEED_LIMIT = 2**32
"""Seeds drawn for unseeded resets lie in [0, SEED_LIMIT), so they stay exact in JSON and in
JavaScript numbers (trial logs, the browser)."""

_ROUNDING = 1e-6
"""Relative room on every observation bound for float64 rounding (e.g. an achieved herder
speed of 1.0000000000000009 m/s against a 1 m/s limit)."""


def _check_herder(herder: int) -> None:
    """Raise ValueError unless ``herder`` is 0 or 1."""
    if herder not in (0, 1):
        raise InputError(f"herder must be 0 or 1, got {herder!r}")


def observe(state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
    """Observation (B, 4 · (2 + T)) float32 of ``herder`` (0 or 1) in every world.

    Row layout: [x, y, vx, vy] of the herder itself, of its partner, then of targets 0..T−1;
    own frame, positions in m from the field centre, velocities in m/s.
    """
    _check_herder(herder)
    if state.n_targets != config.n_targets:
        raise InputError(
            f"state has {state.n_targets} targets but config.n_targets={config.n_targets}"
        )
    order = [herder, 1 - herder]
    pos = np.concatenate([state.herder_pos[:, order], state.target_pos], 1)  # (B, 2 + T, 2)
    vel = np.concatenate([state.herder_vel[:, order], state.target_vel], 1)
    rows = np.concatenate([own_frame(pos, herder), own_frame(vel, herder)], -1)  # (B, 2 + T, 4)
    return rows.reshape(state.batch, -1).astype(np.float32)


def observation_bounds(config: TaskConfig) -> tuple[np.ndarray, np.ndarray]:
    """Low and high bounds (4 · (2 + T),) float32 of ``observe``'s rows, in its layout.

    Positions: ±half the field (m); the walls keep every centre a disc radius inside that.
    Herder velocities: ±herder_max_speed (m/s, the per-axis limit). Target velocities:
    ±target_max_speed (m/s; the world applies the cap after contacts too). Each has a relative
    1e-6 of room for rounding.
    """
    hw, hh = config.half_width, config.half_height
    vh = config.herder_max_speed
    vt = config.target_max_speed
    rows = [[hw, hh, vh, vh]] * 2 + [[hw, hh, vt, vt]] * config.n_targets
    high = np.asarray(rows, dtype=np.float64).reshape(-1) * (1.0 + _ROUNDING)
    return (-high).astype(np.float32), high.astype(np.float32)


def action_to_world(action: Any, herder: int, batch: int | None = None) -> np.ndarray:
    """Own-frame commanded velocities of ``herder``, m/s → world frame, float64.

    action: (2,) when ``batch`` is None, else (batch, 2); another shape raises ValueError.
    Non-finite values pass through (the world treats them as 0).
    """
    _check_herder(herder)
    a = np.asarray(action, dtype=np.float64)
    expected = (2,) if batch is None else (batch, 2)
    if a.shape != expected:
        raise InputError(
            f"an action is a velocity (vx, vy) in m/s of shape {expected}, got shape {a.shape}"
        )
    return own_frame(a, herder)


def draw_seed(rng: np.random.Generator) -> int:
    """A trial seed in [0, SEED_LIMIT) from ``rng`` (for a reset without a seed)."""
    return int(rng.integers(SEED_LIMIT))


def episode_end(state: WorldState, config: TaskConfig) -> tuple[np.ndarray, np.ndarray]:
    """(terminated, truncated), each (B,) bool, for the worlds' current frame.

    terminated: the world ended at success (only when ``config.end_on_success``). truncated: it
    ended at the time limit without termination.
    """
    terminated = state.done & (state.success_frame >= 0) & config.end_on_success
    return terminated, state.done & ~terminated


def episode_info(state: WorldState, config: TaskConfig, index: int = 0) -> dict[str, Any]:
    """The info dict of world ``index``: plain Python values, a new dict on every call.

    seed: the trial's seed. frame: steps taken. success: the success criterion has been met.
    completion_time_s: when it was met, s from the start (None if not met).
    """
    success_frame = int(state.success_frame[index])
    success = success_frame >= 0
    return {
        "seed": int(state.seed[index]),
        "frame": int(state.frame[index]),
        "success": success,
        "completion_time_s": success_frame * config.dt if success else None,
    }
