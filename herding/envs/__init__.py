"""Learning environments over the world: Gymnasium (one learner) and ParallelEnv-style (two).

Importing this package registers ``HerdingEnv`` with Gymnasium as "Herding-v0" (by entry-point
string, so importing Gymnasium alone does not import the herding package).
"""

from __future__ import annotations

import gymnasium as gym

from herding.envs.observation import observation_bounds, observe
from herding.envs.parallel import HerdingParallelEnv
from herding.envs.single import HerdingEnv

__all__ = ["ENV_ID", "HerdingEnv", "HerdingParallelEnv", "observation_bounds", "observe"]

ENV_ID = "Herding-v0"
"""The Gymnasium id of ``HerdingEnv``."""

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="herding.envs.single:HerdingEnv")
