"""A stable-baselines3 ``VecEnv`` over ``BatchedHerding`` (imports stable-baselines3 and torch).

Each row (herder of a world) is one of SB3's environments. Ended rows carry
``terminal_observation`` and ``TimeLimit.truncated`` in their info, as SB3 expects, and
``success``; wrap it in SB3's ``VecMonitor`` for episode statistics. With
``success_bootstraps`` a row that ended at success is reported as truncated too, so the learner
bootstraps the value of the state it reached instead of counting the success terminal.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from herding.config import TaskConfig
from herding.envs.batched import BatchedHerding

__all__ = ["HerdingVecEnv"]


class HerdingVecEnv(VecEnv):
    """SB3 vectorised environment: num_envs = 2 × worlds rows sharing one policy.

    Observation, action and reward per row are those of the decision model of ``core``
    (``policies.hybrid``: target selection or action dynamics).
    """

    def __init__(self, core: BatchedHerding, success_bootstraps: bool = False) -> None:
        self.core = core
        self.success_bootstraps = success_bootstraps
        self.render_mode = None
        self._actions: np.ndarray | None = None
        super().__init__(core.num_rows, core.observation_space, core.action_space)

    @property
    def config(self) -> TaskConfig:
        """The task the worlds run now."""
        return self.core.config

    def set_config(self, config: TaskConfig) -> None:
        """Switch every world to ``config`` at the end of the next step (a curriculum stage)."""
        self.core.set_config(config)

    def reset(self) -> np.ndarray:
        """New trials everywhere; (num_envs, D) observations."""
        seeds = [s for s in self._seeds if s is not None]
        if seeds:
            self.core.seed(int(seeds[0]))
        self._reset_seeds()
        return self.core.reset()

    def step_async(self, actions: np.ndarray) -> None:
        """Remember the actions for ``step_wait``."""
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """One decision for every row: (obs, rewards, dones, infos)."""
        if self._actions is None:
            raise RuntimeError("step_async must come before step_wait")
        r = self.core.step(self._actions)
        self._actions = None
        dones = r["terminated"] | r["truncated"]
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for row, final in r["terminal_obs"].items():
            infos[row] = {
                "terminal_observation": final,
                "TimeLimit.truncated": bool(r["truncated"][row] or (
                    self.success_bootstraps and r["terminated"][row])),
                "success": bool(r["success"][row]),
            }
        return r["obs"], r["reward"], dones, infos

    def close(self) -> None:
        """Nothing to release."""

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the trial sequence (applied at the next reset)."""
        if seed is not None:
            self.core.seed(int(seed))
        return [seed] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of this (single, batched) environment, once per index."""
        return [getattr(self, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute on the batched environment (all rows share it)."""
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        """Call a method of the batched environment once, and report it per index."""
        out = getattr(self, method_name)(*method_args, **kwargs)
        return [out] * len(list(self._get_indices(indices)))

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """No gymnasium wrappers are inside."""
        return [False] * len(list(self._get_indices(indices)))
