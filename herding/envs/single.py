"""One herder as a learner, the other driven by a controller: a Gymnasium environment.

Registered as "Herding-v0" (``herding.envs``); ``gymnasium.make("Herding-v0", partner=...)``.
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Box

from herding.config import TaskConfig, preset
from herding.drivers import Controller, StillController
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

__all__ = ["HerdingEnv"]


class HerdingEnv(gym.Env[np.ndarray, np.ndarray]):
    """The herding task (MODEL.md §1): the agent drives one herder, a partner the other.

    ## Description

    Two herders (discs of 0.03 m) on a field (1.8 m × 1.0 m in the paper's preset) must gather
    T targets (4) into the containment region at the centre (radius 0.096 m) and keep them all
    inside for ``success_hold_s`` (10 s). Targets flee a herder within 0.12 m and otherwise
    random-walk (MODEL.md §2). The agent drives herder ``herder``; ``partner`` (any
    ``herding.drivers.Controller``) drives the other one. One step is one frame of
    ``config.dt`` (0.02 s).

    ## Observation Space

    ``Box(low, high, (4 · (2 + T),), float32)``, 24 values for 4 targets, in the agent's own
    frame: herder 1 sees the world rotated by 180°, (x, y) → (−x, −y), so that either herder
    sees the field from the bottom. Positions are relative to the field centre; herder
    velocities are the velocities achieved on the last step. W, H: field width and height; v_h:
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

    ## Action Space

    ``Box(−v_h, v_h, (2,), float32)``: the herder's commanded velocity (vx, vy) in the agent's
    own frame, m/s (v_h = 1 m/s per axis in the paper). The world clips each axis to ±v_h and
    stops the herder at the walls; NaN or infinite components count as 0.

    ## Rewards

    Each frame, ``herding.measures.frame_reward`` (MODEL.md §4): for each target outside the
    region −0.01 × its distance from the region centre in m, for each target inside +0.01.

    ## Starting State

    ``reset(seed=s)`` starts the trial of seed s (``herding.world.reset(config, s)``): targets at
    rest, placed from the seed by ``config.spawn_layout`` (uniform in ±0.6 m × ±0.3 m in the
    paper); herder 0 at (0, −herder_start_y), herder 1 at (0, +herder_start_y), at rest. The
    partner is reset for the new trial. A reset without a seed draws the trial seed from
    ``np_random`` (seeded by the last seeded reset) and reports it in ``info["seed"]``.

    ## Episode End

    Terminated: success, i.e. all targets inside continuously for ``success_hold_s``, when
    ``config.end_on_success`` (the paper). Truncated: the time limit ``trial_length_s`` (90 s,
    4500 frames) is reached without termination. A ``step`` after the end raises RuntimeError.

    ## Info

    "seed" (int), "frame" (int, steps taken), "success" (bool, the criterion has been met),
    "completion_time_s" (float, s from the start when it was met; None before).

    ## Arguments

    config: the task (``TaskConfig``), default ``preset("paper")``. partner: the controller of
    the other herder, default ``StillController()``; the environment drives its own deep copy
    (``self.partner``), so that one object can configure several environments (as
    ``gymnasium.make_vec`` does) without their sharing a controller's per-world memory.
    herder: the slot the agent drives, 0 (bottom, default) or 1 (top). render_mode: must be
    None (there is no renderer; the browser shell draws the world).
    """

    # A class attribute, which gymnasium.Env declares as an instance variable.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}  # type: ignore[misc]

    def __init__(
        self,
        config: TaskConfig | None = None,
        partner: Controller | None = None,
        herder: int = 0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise InputError(f"render_mode={render_mode!r}: this environment does not render")
        if herder not in (0, 1):
            raise InputError(f"herder must be 0 or 1, got {herder!r}")
        partner = partner if partner is not None else StillController()
        if not isinstance(partner, Controller):
            raise TypeError(f"partner must be a herding.drivers.Controller, got {partner!r}")
        self.config = config if config is not None else preset("paper")
        self.partner = copy.deepcopy(partner)
        self.herder = herder
        self.render_mode = render_mode
        low, high = observation_bounds(self.config)
        speed = np.full(2, self.config.herder_max_speed, dtype=np.float32)
        self.observation_space = Box(low, high, dtype=np.float32)
        self.action_space = Box(-speed, speed, dtype=np.float32)
        self._state: WorldState | None = None

    @property
    def world_state(self) -> WorldState | None:
        """The world (a batch of 1) at the current frame; None before the first reset."""
        return self._state

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start the trial of ``seed`` (drawn from ``np_random`` when None).

        ``options`` must be empty. Returns (observation, info).
        """
        super().reset(seed=seed)
        if options:
            raise InputError(f"reset takes no options, got {sorted(options)}")
        trial_seed = seed if seed is not None else draw_seed(self.np_random)
        state = reset(self.config, trial_seed)
        self._state = state
        self.partner.reset(state, self.config, 1 - self.herder)
        return observe(state, self.config, self.herder)[0], episode_info(state, self.config)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one frame with the agent's own-frame velocity command (2,), m/s.

        Returns (observation, reward, terminated, truncated, info).
        """
        if self._state is None or bool(self._state.done[0]):
            raise RuntimeError("the episode has ended (or not started): call reset()")
        state = self._state
        command = np.empty((1, 2, 2))
        command[:, self.herder] = action_to_world(action, self.herder)
        command[:, 1 - self.herder] = self.partner.act(state, self.config, 1 - self.herder)
        state = step(state, command, self.config)
        self._state = state
        terminated, truncated = episode_end(state, self.config)
        return (
            observe(state, self.config, self.herder)[0],
            float(frame_reward(state.target_pos, self.config)[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            episode_info(state, self.config),
        )
