"""Target selection: which target a herder pursues (paper §3.2, the S&R heuristic).

Among the targets closer to me than to the other herder, pursue the one farthest from the
containment centre; if none is closer to me, the one nearest to me. Contained targets are not
excluded. ``lookahead_s`` > 0 judges every distance at the targets' positions that far ahead
(x + v·lookahead_s), as the lab's later controllers do. With numba installed the same rule
runs compiled (``policies.fast``).
"""

from __future__ import annotations

from typing import cast

import numpy as np

from herding import kernels
from herding.config import TaskConfig
from herding.world import WorldState

__all__ = ["select_target"]


def select_target(
    state: WorldState, config: TaskConfig, herder: int, lookahead_s: float = 0.0
) -> np.ndarray:
    """(B,) index of the target ``herder`` pursues in every world."""
    if (kernels.active() == "numba" and state.target_pos.dtype == np.float64
            and state.target_vel.dtype == np.float64 and state.herder_pos.dtype == np.float64):
        from policies import fast

        return fast.select(state, config, herder, lookahead_s)
    tp = state.target_pos
    if lookahead_s:
        tp = tp + state.target_vel * lookahead_s
    x, y = tp[..., 0], tp[..., 1]
    hp = state.herder_pos
    d_me = (x - hp[:, herder, None, 0]) ** 2 + (y - hp[:, herder, None, 1]) ** 2
    d_other = (x - hp[:, 1 - herder, None, 0]) ** 2 + (y - hp[:, 1 - herder, None, 1]) ** 2
    r = (x - config.region_x) ** 2 + (y - config.region_y) ** 2
    mine = d_me < d_other
    farthest_mine = np.argmax(np.where(mine, r, -1.0), 1)
    return cast(np.ndarray, np.where(mine.any(1), farthest_mine, np.argmin(d_me, 1)))
