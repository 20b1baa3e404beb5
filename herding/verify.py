"""Checking a live recording on any machine: the world re-run from its recorded commands, bit
for bit, and every driver's decisions re-made on the recorded states, within a tolerance.

A live recording holds, for every frame, the commands (m/s) that produced it. The world's step
(``herding.dynamics``, its random numbers included) uses only operations IEEE 754 rounds
correctly (+, −, ×, ÷, √, comparisons, min/max) and integer arithmetic, so the world re-run from
those commands gives the same bits on any x86-64 or arm64 machine, whatever SIMD paths numpy
or numba take (``tests/herding/test_verify.py`` runs it under other dispatch). That is the
first half of the replay contract: ``world_from_commands``.

The second half asks whether each driver would command what was recorded. A driver's decision
may use functions that differ in the last bit between machines (the DPMP's arctan2 and power,
a torch network's float32 sums), and a chaotic trial amplifies one such bit into a different
trajectory within seconds, so a closed-loop re-run (``--strict``) is bit for bit only on the
platform that recorded it. ``redecide`` instead feeds each driver the recorded states, frame by
frame, as the live trial did, and compares its command with the recorded one: open loop, so a
last-bit difference stays a last-bit difference. It passes when the largest difference, as a
fraction of the command's range (2 × ``herder_max_speed``), is within ``TOLERANCE``; otherwise
it names the herder, the driver and the first frame beyond it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from herding.drivers import Controller
from herding.dynamics import clean_command, step
from herding.errors import InputError
from herding.record import Trial
from herding.world import WorldState, reset

__all__ = ["TOLERANCE", "DecisionCheck", "WorldCheck", "position_differences", "redecide",
           "world_from_commands"]

TOLERANCE = 1e-5
"""The largest difference between a re-made and a recorded command that passes, as a fraction
of the command's range (2 × herder_max_speed: 2e-5 m/s at 1 m/s, which moves a herder 0.4 µm in
a frame). Portable drivers re-decide to the bit; a torch float32 network recorded natively
(every recording before issue 19) differs across CPUs by the rounding of its 128-term float32
sums, about 1e-7 to 1e-6 of the range (1.9e-7 measured for the legacy ``ad`` recording, made on
another machine); a different decision differs by 1e-2 and more."""


@dataclass(frozen=True)
class WorldCheck:
    """The world re-run from the recorded commands against the recorded frames."""

    frames: int
    """Frames compared (the recording's)."""
    identical: bool
    """Every position of every frame is the same, bit for bit."""
    first_difference: int | None
    """The first frame that differs, or None."""
    max_difference_m: float
    """The largest position difference, m."""

    def to_dict(self) -> dict[str, Any]:
        """As JSON-native values."""
        return asdict(self)


@dataclass(frozen=True)
class DecisionCheck:
    """One herder's driver re-deciding on the recorded states."""

    herder: int
    driver: str
    """The driver's recorded name."""
    frames: int
    """Commands compared (every tick of the recording)."""
    max_difference: float
    """The largest command difference, m/s (per axis, after the world's clipping)."""
    relative: float
    """max_difference as a fraction of the command's range."""
    over_tolerance: int
    """Frames whose difference exceeds ``TOLERANCE``."""
    first_over: int | None
    """The first such frame (the tick that turned it into the next), or None."""

    @property
    def passes(self) -> bool:
        """Every command within the tolerance."""
        return self.over_tolerance == 0

    def to_dict(self) -> dict[str, Any]:
        """As JSON-native values, with ``passes``."""
        return {**asdict(self), "passes": self.passes}


def _live(trial: Trial) -> tuple[Any, int, np.ndarray]:
    if trial.config is None or trial.seed is None:
        raise InputError("only a simulated or live trial (with its config and seed) can be "
                         "checked")
    if trial.commands is None:
        raise InputError("the recording holds no commands (only live trials record them): "
                         "check it by a closed-loop re-run (--strict)")
    return trial.config, trial.seed, trial.commands


def world_from_commands(trial: Trial) -> tuple[WorldCheck, list[WorldState]]:
    """Re-run the world of a live recording from its recorded commands: the check against the
    recorded positions, and the re-run's state at every frame (0 .. F − 1)."""
    config, seed, commands = _live(trial)
    state = reset(config, [seed])
    states = [state]
    for k in range(1, trial.frames):
        state = step(state, commands[k][None], config)
        states.append(state)
    same, first, gap = position_differences(
        (trial.herder_pos, trial.target_pos),
        (np.stack([s.herder_pos[0] for s in states]), np.stack([s.target_pos[0] for s in states])))
    return WorldCheck(trial.frames, same, first, gap), states


def position_differences(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray],
                         ) -> tuple[bool, int | None, float]:
    """Two runs' (herder_pos (F, 2, 2), target_pos (F, T, 2)) compared over their common
    frames, bit for bit: (every position equal, the first frame that differs or None, the
    largest position difference, m)."""
    n = min(a[0].shape[0], b[0].shape[0])
    x = np.concatenate([a[0][:n], a[1][:n]], 1)
    y = np.concatenate([b[0][:n], b[1][:n]], 1)
    same = np.all(x == y, axis=(1, 2))
    first = None if same.all() else int(np.argmin(same))
    return bool(same.all()), first, float(np.max(np.abs(x - y)))


def redecide(trial: Trial, states: list[WorldState],
             driver: Callable[[int, dict[str, Any]], Controller]) -> list[DecisionCheck]:
    """Each herder's driver, rebuilt by ``driver(herder, description)``, reset on frame 0 and
    asked for its command at every recorded state, as the live tick asked it; compared with the
    recorded commands (both clipped as the world clips them)."""
    config, _, commands = _live(trial)
    span = 2.0 * config.herder_max_speed
    checks = []
    for h, description in enumerate(trial.drivers):
        controller = driver(h, description)
        controller.reset(states[0], config, h)
        made = np.zeros((trial.frames - 1, 2))
        for k in range(trial.frames - 1):
            made[k] = controller.act(states[k], config, h)[0]
        pair = np.stack([made, commands[1:, h]], 1)  # (F − 1, 2 [made, recorded], 2)
        clean = clean_command(pair, config)
        gap = np.abs(clean[:, 0] - clean[:, 1]).max(-1) if len(made) else np.zeros(0)
        over = np.flatnonzero(gap > TOLERANCE * span)
        worst = float(gap.max()) if gap.size else 0.0
        checks.append(DecisionCheck(h, str(description.get("name")), int(gap.size), worst,
                                    worst / span, int(over.size),
                                    int(over[0]) if over.size else None))
    return checks
