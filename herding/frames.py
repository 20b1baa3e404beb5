"""Frames of reference: each herder sees the field from its own side.

Herder 0 sits at the bottom (y < 0) and sees the world as it is. Herder 1 sits at the top and
sees it rotated by 180°: (x, y) → (−x, −y) about the field centre. One policy thus serves
both herders. Polar coordinates are about the containment centre, with θ = 0 pointing to the
herder's own side (−y in its own frame) and θ increasing counter-clockwise, in (−π, π].
"""

from __future__ import annotations

from typing import cast

import numpy as np

from herding.portable import NATIVE, Math

__all__ = ["SIGN", "cartesian", "own_frame", "polar", "to_polar"]

#: Multiplier that takes world vectors into herder h's own frame (and back): +1, −1.
SIGN = np.array([1.0, -1.0])


def own_frame(vec: np.ndarray, herder: int) -> np.ndarray:
    """World positions or velocities (..., 2) seen by ``herder`` (0 or 1). Its own inverse."""
    return cast(np.ndarray, vec * SIGN[herder])


def polar(dx: np.ndarray, dy: np.ndarray,
          math: Math = NATIVE) -> tuple[np.ndarray, np.ndarray]:
    """Own-frame offsets from the centre (m) → (r in m, θ in rad).

    θ = 0 points to −y (the herder's own side); θ = π/2 points to +x. ``math``: numpy's
    arctan2 or the portable one (``herding.portable``).
    """
    return np.sqrt(dx * dx + dy * dy), math.atan2(dx, -dy)


def cartesian(r: np.ndarray, theta: np.ndarray,
              math: Math = NATIVE) -> tuple[np.ndarray, np.ndarray]:
    """(r in m, θ in rad) → own-frame offsets (dx, dy) from the centre, m; inverse of ``polar``.
    ``math``: numpy's sin and cos or the portable ones."""
    return r * math.sin(theta), -r * math.cos(theta)


def to_polar(pos: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Own-frame positions (..., 2) → (r, θ) about ``centre`` (own frame, (2,)); see ``polar``."""
    return polar(pos[..., 0] - centre[..., 0], pos[..., 1] - centre[..., 1])
