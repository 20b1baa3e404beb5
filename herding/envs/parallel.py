"""Both herders as learners: a PettingZoo ``ParallelEnv``.

``HerdingParallelEnv`` subclasses ``pettingzoo.ParallelEnv`` and passes PettingZoo's own
``parallel_api_test`` and ``parallel_seed_test`` (``tests/herding/test_envs.py``). One world (a
batch of 1) runs underneath.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium.spaces import Box
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from herding.config import TaskConfig, preset
from herding.dynamics import step
from herding.envs.observation import (
    action_to_world,
    draw_seed,
    episode_end,
    episode_info,
    observation_bounds,
    observe,
)
from herding.errors import InputError
from herding.measures import frame_reward
from herding.world import WorldState, reset

__all__ = ["AGENTS", "HerdingParallelEnv"]

AGENTS = ("herder_0", "herder_1")
"""Agent names; "herder_h" drives herder slot h (0 = bottom, 1 = top)."""


# pettingzoo ships no types (ParallelEnv is Any to the checker).
class HerdingParallelEnv(ParallelEnv[str, np.ndarray, np.ndarray]):  # type: ignore[misc]
    """The herding task (MODEL.md §1) with both herders driven by learners, stepped together.

    ## Description

    Two herders (discs of 0.03 m) on a field (1.8 m × 1.0 m in the paper's preset) must gather
    T targets (4) into the containment region at the centre (radius 0.096 m) and keep them all
    inside for ``success_hold_s`` (10 s). Targets flee a herder within 0.12 m and otherwise
    random-walk (MODEL.md §2). One step is one frame of ``config.dt`` (0.02 s).

    ## Agents

    ``possible_agents = ["herder_0", "herder_1"]``: "herder_0" drives the bottom herder (starts
    at y < 0), "herder_1" the top one. ``agents`` holds both while an episode runs and is empty
    before the first ``reset`` and after the episode has ended.

    ## Observation Space (per agent)

    ``Box(low, high, (4 · (2 + T),), float32)``, 24 values for 4 targets, in the agent's own
    frame: herder_1 sees the world rotated by 180°, (x, y) → (−x, −y), so that both see the
    field from the bottom. Positions are relative to the field centre; herder velocities are the
    velocities achieved on the last step. W, H: field width and height; v_h:
    ``herder_max_speed``; v_t: ``target_max_speed`` (each bound has 1e-6 relative room).

    | index            | observation            | min        | max       | unit |
    |------------------|------------------------|------------|-----------|------|
    | 0, 1             | own x, y               | −W/2, −H/2 | W/2, H/2  | m    |
    | 2, 3             | own vx, vy             | −v_h       | v_h       | m/s  |
    | 4, 5             | partner x, y           | −W/2, −H/2 | W/2, H/2  | m    |
    | 6, 7             | partner vx, vy         | −v_h       | v_h       | m/s  |
    | 8 + 4k, 9 + 4k   | target k x, y          | −W/2, −H/2 | W/2, H/2  | m    |
    | 10 + 4k, 11 + 4k | target k vx, vy        | −v_t       | v_t       | m/s  |

    for k = 0 … T − 1 (the world caps target speeds at v_t, after contacts too).

    ## Action Space (per agent)

    ``Box(−v_h, v_h, (2,), float32)``: the herder's commanded velocity (vx, vy) in the agent's
    own frame, m/s (v_h = 1 m/s per axis in the paper). The world clips each axis to ±v_h and
    stops the herder at the walls; NaN or infinite components count as 0. The dict passed to
    ``step`` must hold an action for every agent in ``agents`` and no other key.

    ## Rewards

    Both agents get the same reward each frame, ``herding.measures.frame_reward`` (MODEL.md §4):
    for each target outside the region −0.01 × its distance from the region centre in m, for
    each target inside +0.01.

    ## Starting State

    ``reset(seed=s)`` starts the trial of seed s (``herding.world.reset(config, s)``): targets at
    rest, placed from the seed by ``config.spawn_layout`` (uniform in ±0.6 m × ±0.3 m in the
    paper); herder 0 at (0, −herder_start_y), herder 1 at (0, +herder_start_y), at rest. A reset
    without a seed draws the trial seed from the environment's generator (seeded by the last
    seeded reset) and reports it in the infos' "seed". ``options`` are accepted, as the
    ParallelEnv API passes them, and ignored: the task is fixed when the environment is made.

    ## Episode End

    Terminated: success, i.e. all targets inside continuously for ``success_hold_s``, when
    ``config.end_on_success`` (the paper). Truncated: the time limit ``trial_length_s`` (90 s,
    4500 frames) is reached without termination. Both agents end together; ``agents`` then
    becomes ``[]`` and a further ``step`` raises RuntimeError.

    ## Infos (per agent, equal)

    "seed" (int), "frame" (int, steps taken), "success" (bool, the criterion has been met),
    "completion_time_s" (float, s from the start when it was met; None before).

    ## Arguments

    config: the task (``TaskConfig``), default ``preset("paper")``. render_mode: must be None
    (there is no renderer; the browser shell draws the world).
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "herding_v0", "render_modes": []}

    def __init__(self, config: TaskConfig | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise InputError(f"render_mode={render_mode!r}: this environment does not render")
        self.config = config if config is not None else preset("paper")
        self.render_mode = render_mode
        self.possible_agents: list[str] = list(AGENTS)
        self.agents: list[str] = []
        low, high = observation_bounds(self.config)
        speed = np.full(2, self.config.herder_max_speed, dtype=np.float32)
        self.observation_spaces = {a: Box(low, high, dtype=np.float32) for a in AGENTS}
        self.action_spaces = {a: Box(-speed, speed, dtype=np.float32) for a in AGENTS}
        self._np_random: np.random.Generator | None = None
        self._state: WorldState | None = None

    @property
    def world_state(self) -> WorldState | None:
        """The world (a batch of 1) at the current frame; None before the first reset."""
        return self._state

    def observation_space(self, agent: str) -> Box:
        """The observation space of ``agent`` (see the class docstring)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> Box:
        """The action space of ``agent``: own-frame commanded velocity, m/s."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start the trial of ``seed`` (drawn when None); ``options`` are ignored (the task
        is the constructor's ``config``).

        Returns (observations, infos), one entry per agent.
        """
        if seed is not None or self._np_random is None:
            self._np_random, _ = seeding.np_random(seed)
        trial_seed = seed if seed is not None else draw_seed(self._np_random)
        state = reset(self.config, trial_seed)
        self._state = state
        self.agents = list(AGENTS)
        return self._observations(state), self._infos(state)

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Advance one frame with every agent's own-frame velocity command (m/s).

        Returns (observations, rewards, terminations, truncations, infos), one entry per agent
        that acted. Raises ValueError if an agent's action is missing or a key is not an agent,
        RuntimeError after the episode has ended.
        """
        if self._state is None or not self.agents:
            raise RuntimeError("the episode has ended (or not started): call reset()")
        missing = [a for a in self.agents if a not in actions]
        unknown = sorted(set(actions) - set(self.agents))
        if missing or unknown:
            raise InputError(
                f"step needs one action per agent {self.agents}; "
                f"missing: {missing}, not agents: {unknown}"
            )
        command = np.stack([action_to_world(actions[a], h) for h, a in enumerate(AGENTS)])
        state = step(self._state, command[None], self.config)
        self._state = state
        reward = float(frame_reward(state.target_pos, self.config)[0])
        terminated, truncated = (bool(x[0]) for x in episode_end(state, self.config))
        observations, infos = self._observations(state), self._infos(state)
        acted = list(self.agents)
        if terminated or truncated:
            self.agents = []
        return (
            observations,
            dict.fromkeys(acted, reward),
            dict.fromkeys(acted, terminated),
            dict.fromkeys(acted, truncated),
            infos,
        )

    def render(self) -> None:
        """Nothing to draw (``render_mode`` is None; the browser shell draws the world)."""

    def close(self) -> None:
        """Nothing to release (no renderer, no files)."""

    def _observations(self, state: WorldState) -> dict[str, np.ndarray]:
        """Each agent's observation of ``state``."""
        return {a: observe(state, self.config, h)[0] for h, a in enumerate(AGENTS)}

    def _infos(self, state: WorldState) -> dict[str, dict[str, Any]]:
        """Each agent's info dict of ``state`` (separate dicts, equal content)."""
        return {a: episode_info(state, self.config) for a in AGENTS}
