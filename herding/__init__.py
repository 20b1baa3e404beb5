"""The herding world: a batched, pure simulation of two herders and their targets.

numpy only; no I/O clock, no knowledge of who drives the herders. Nothing here imports
``policies``, ``server``, torch or stable-baselines3 (``tests/project/test_layering.py``): the
stable-baselines3 VecEnv is ``policies.vec``, the command line ``server.cli``.
"""

from herding.config import PRESETS, ConfigError, TaskConfig, preset
from herding.dynamics import step
from herding.world import WorldState, reset

__all__ = ["PRESETS", "ConfigError", "TaskConfig", "WorldState", "preset", "reset", "step"]
