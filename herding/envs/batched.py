"""The batched training core: many worlds, both herders of each one a row, one shared policy.

``BatchedHerding`` runs B worlds; row ``2w + h`` is herder h of world w (parameter sharing: both
herders are driven by one network, each seeing the field from its own side). A *decision model*
turns a row's action into herder motion over ``frames_per_decision`` frames (the hybrid agents:
a target index that a DPMP pursues, or a polar displacement); the per-frame reward is summed
between decisions. Worlds that end are reset at once with the next training seed, and their
final observation is kept for the learner (``terminal_obs``).

This module is numpy only; ``policies.vec`` wraps it as a stable-baselines3 ``VecEnv``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from herding.config import TaskConfig
from herding.dynamics import step
from herding.errors import InputError
from herding.measures import frame_reward
from herding.world import WorldState, reset, where

__all__ = ["TRAINING_SEED_BASE", "BatchedHerding", "DecisionModel", "SingleWorldView", "StepResult"]

TRAINING_SEED_BASE = 1_000_000_000
"""Training trials use seeds from here on (seed · 10⁷ apart per run seed); evaluation seeds are
below it, so no evaluation trial is ever seen in training."""


class DecisionModel(Protocol):
    """How one herder slot's actions become motion, in every world of a batch."""

    frames_per_decision: int
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Space[Any]

    def reset(self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray) -> None:
        """Start afresh in the worlds where ``mask`` (B,) is true."""

    def observe(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """(B, D) float32 observation of ``herder`` in every world."""

    def decide(
        self, state: WorldState, config: TaskConfig, herder: int, action: Any,
        mask: np.ndarray | None = None,
    ) -> None:
        """Take the actions (B, ...) of ``herder`` for the coming frames (where ``mask``)."""

    def command(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """(B, 2) commanded velocity of ``herder`` this frame, m/s, world frame."""


def per_row(x: np.ndarray) -> np.ndarray:
    """Per-world values (B,) repeated for both herder rows (2B,)."""
    return np.repeat(x, 2)


class StepResult(dict[str, Any]):
    """What ``BatchedHerding.step`` returns: obs, reward, terminated, truncated (per row),
    terminal_obs (rows that ended → their final observation) and success (per row)."""


class BatchedHerding:
    """B worlds × 2 herders = 2B rows, driven by decision models built by ``make_model``.

    config: the task (changeable between episodes with ``set_config``). make_model(config) →
    a DecisionModel; one is built per herder slot. seed: the run's seed; world resets draw
    trial seeds TRAINING_SEED_BASE + seed · 10⁷ + 0, 1, 2, … in order.
    """

    def __init__(
        self,
        config: TaskConfig,
        make_model: Callable[[TaskConfig], DecisionModel],
        n_worlds: int,
        seed: int = 0,
    ) -> None:
        if n_worlds < 1:
            raise InputError(f"n_worlds={n_worlds}: must be >= 1")
        self.n_worlds = n_worlds
        self.make_model = make_model
        self._seed_next = 0
        self.seed(seed)
        self.config = config
        self.models = [make_model(config), make_model(config)]
        self._pending: TaskConfig | None = None
        self.state: WorldState | None = None

    # ---------------------------------------------------------------- properties
    @property
    def num_rows(self) -> int:
        """2B: one row per herder per world."""
        return 2 * self.n_worlds

    @property
    def observation_space(self) -> gym.spaces.Box:
        """One row's observation space."""
        return self.models[0].observation_space

    @property
    def action_space(self) -> gym.spaces.Space[Any]:
        """One row's action space."""
        return self.models[0].action_space

    @property
    def frames_per_decision(self) -> int:
        """World frames between two decisions."""
        return self.models[0].frames_per_decision

    # ---------------------------------------------------------------- control
    def seed(self, seed: int) -> None:
        """Restart the trial-seed sequence of this run at ``seed``."""
        if seed < 0:
            raise InputError(f"seed={seed}: must be >= 0")
        self._seed_base = TRAINING_SEED_BASE + seed * 10_000_000
        self._seed_next = 0

    def seed_sequence(self, first: int) -> None:
        """Draw trial seeds first, first + 1, … from now on (demonstrations use their own)."""
        self._seed_base = first
        self._seed_next = 0

    def _next_seeds(self, n: int) -> np.ndarray:
        seeds = self._seed_base + self._seed_next + np.arange(n)
        self._seed_next += n
        return seeds

    def set_config(self, config: TaskConfig) -> None:
        """Use ``config`` from the end of the next step on: every world then ends (truncated
        unless it succeeded) and restarts under the new config (a curriculum stage)."""
        new = self.make_model(config)
        if new.observation_space.shape != self.observation_space.shape:
            raise InputError(
                f"config changes the observation from {self.observation_space.shape} to "
                f"{new.observation_space.shape}; a policy cannot follow"
            )
        self._pending = config

    def _observe(self, state: WorldState) -> np.ndarray:
        obs = np.empty((self.num_rows, *self.observation_space.shape), dtype=np.float32)
        for h, m in enumerate(self.models):
            obs[h::2] = m.observe(state, self.config, h)
        return obs

    def reset(self) -> np.ndarray:
        """New trials in every world; returns the (2B, D) observations."""
        if self._pending is not None:
            self.config, self._pending = self._pending, None
            self.models = [self.make_model(self.config), self.make_model(self.config)]
        self.state = reset(self.config, self._next_seeds(self.n_worlds))
        everyone = np.ones(self.n_worlds, dtype=bool)
        for h, m in enumerate(self.models):
            m.reset(self.state, self.config, h, everyone)
        return self._observe(self.state)

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one action per row, run frames_per_decision frames, auto-reset ended worlds."""
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape[0] != self.num_rows:
            raise InputError(f"expected {self.num_rows} actions (one per row), got {actions.shape}")
        cfg, state = self.config, self.state
        for h, m in enumerate(self.models):
            m.decide(state, cfg, h, actions[h::2])
        reward = np.zeros(self.n_worlds)
        cmd = np.empty((self.n_worlds, 2, 2))
        for _ in range(self.frames_per_decision):
            live = ~state.done
            for h, m in enumerate(self.models):
                cmd[:, h] = m.command(state, cfg, h)
            state = step(state, cmd, cfg)
            reward += np.where(live, frame_reward(state.target_pos, cfg), 0.0)
            if not live.any():
                break
        success = state.success_frame >= 0
        ended = state.done.copy()
        if self._pending is not None:  # a new curriculum stage: every episode ends here
            ended[:] = True
        terminated = ended & success & cfg.end_on_success
        truncated = ended & ~terminated
        result = StepResult(
            reward=per_row(reward).astype(np.float32),
            terminated=per_row(terminated),
            truncated=per_row(truncated),
            success=per_row(success),
            terminal_obs={},
        )
        if ended.any():
            final = self._observe(state)
            for r in np.flatnonzero(per_row(ended)):
                result["terminal_obs"][int(r)] = final[r]
            if self._pending is not None:
                self.reset()
                state = self.state
            else:
                fresh = reset(cfg, self._next_seeds(int(ended.sum())))
                full = _scatter(fresh, ended, state)
                for h, m in enumerate(self.models):
                    m.reset(full, cfg, h, ended)
                state = full
        self.state = state
        result["obs"] = self._observe(state)
        return result


def _scatter(fresh: WorldState, mask: np.ndarray, state: WorldState) -> WorldState:
    """``state`` with the worlds where ``mask`` replaced, in order, by those of ``fresh``."""
    idx = np.cumsum(mask) - 1  # position of each masked world in ``fresh``
    expanded = type(state)(**{
        name: getattr(fresh, name)[np.clip(idx, 0, None)] for name in state.__dataclass_fields__
    })
    return where(mask, expanded, state)


class SingleWorldView(gym.Env):
    """One world of ``BatchedHerding`` as a plain gymnasium environment (for checkers and
    single-world experiments): the agent's action drives herder 0; herder 1 takes the same
    action in its own frame unless ``partner_action(obs) → action`` is given.

    Observation, action and reward: those of the decision model (one row). Start: a trial of
    the seed given to ``reset`` (or the next training seed). End: terminated at success,
    truncated at the time limit.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        config: TaskConfig,
        make_model: Callable[[TaskConfig], DecisionModel],
        partner_action: Callable[[np.ndarray], Any] | None = None,
    ) -> None:
        self.core = BatchedHerding(config, make_model, 1)
        self.observation_space = self.core.observation_space
        self.action_space = self.core.action_space
        self.partner_action = partner_action
        self._obs: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """A new trial; ``seed`` restarts the trial-seed sequence."""
        super().reset(seed=seed)
        if seed is not None:
            self.core.seed(seed)
        obs = self.core.reset()
        self._obs = obs
        return obs[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One decision of herder 0 (and of its partner)."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        other = action if self.partner_action is None else self.partner_action(self._obs[1])
        r = self.core.step(np.stack([np.asarray(action), np.asarray(other)]))
        ended = bool(r["terminated"][0] or r["truncated"][0])
        obs = r["terminal_obs"][0] if ended else r["obs"][0]
        self._obs = None if ended else r["obs"]
        info = {"success": bool(r["success"][0])}
        return obs, float(r["reward"][0]), bool(r["terminated"][0]), bool(r["truncated"][0]), info
