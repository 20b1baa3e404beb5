"""The herding world: a batched, pure simulation of two herders and their targets.

numpy only; no torch, no I/O clock, no knowledge of who drives the herders. The one exception
is ``herding.cli``, the command line, which wires the world to ``policies`` and ``server``.
"""

from herding.config import PRESETS, ConfigError, TaskConfig, preset
from herding.dynamics import step
from herding.world import WorldState, reset

__all__ = ["PRESETS", "ConfigError", "TaskConfig", "WorldState", "preset", "reset", "step"]
