"""The herding world: a batched, pure simulation of two herders and their targets.

numpy only; no I/O clock, no knowledge of who drives the herders. Two modules reach further:
``herding.cli``, the command line, which wires the world to ``policies`` and ``server``, and
``herding.envs.vec``, the stable-baselines3 VecEnv shell (torch), imported only for training.
"""

from herding.config import PRESETS, ConfigError, TaskConfig, preset
from herding.dynamics import step
from herding.world import WorldState, reset

__all__ = ["PRESETS", "ConfigError", "TaskConfig", "WorldState", "preset", "reset", "step"]
