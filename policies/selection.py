"""Target selection: which target a herder pursues (paper §3.2, the S&R heuristic).

Among the targets closer to me than to the other herder, pursue the one farthest from the
containment centre; if none is closer to me, the one nearest to me. Contained targets are not
excluded. ``lookahead_s`` > 0 judges every distance at the targets' positions that far ahead
(x + v·lookahead_s), as the lab's later controllers do. With numba installed the same rule
runs compiled (``_select``, ``herding.jit``), bit for bit the same.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from herding.config import TaskConfig
from herding.jit import active, ensure, jit
from herding.world import WorldState

__all__ = ["select_target"]


def select_target(
    state: WorldState, config: TaskConfig, herder: int, lookahead_s: float = 0.0
) -> np.ndarray:
    """(B,) index of the target ``herder`` pursues in every world."""
    if (active() == "numba" and state.target_pos.dtype == np.float64
            and state.target_vel.dtype == np.float64 and state.herder_pos.dtype == np.float64):
        return _compiled_select(state, config, herder, lookahead_s)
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


# ------------------------------------------------------------------ the kernel (numba)
@jit
def _select(tp: np.ndarray, tv: np.ndarray, hp: np.ndarray, herder: int, look: float,
            use_look: bool, region_x: float, region_y: float, out: np.ndarray) -> None:
    """Each world's target (B,) into out, by the comparisons of ``select_target``."""
    b, t = tp.shape[0], tp.shape[1]
    other = 1 - herder
    for w in range(b):
        best_mine = -1
        r_best = -1.0
        best_near = 0
        d_best = 0.0
        for i in range(t):
            x = tp[w, i, 0]
            y = tp[w, i, 1]
            if use_look:
                x = x + tv[w, i, 0] * look
                y = y + tv[w, i, 1] * look
            ax = x - hp[w, herder, 0]
            ay = y - hp[w, herder, 1]
            d_me = ax * ax + ay * ay
            bx = x - hp[w, other, 0]
            by = y - hp[w, other, 1]
            d_other = bx * bx + by * by
            cx = x - region_x
            cy = y - region_y
            r = cx * cx + cy * cy
            if d_me < d_other and (best_mine < 0 or r > r_best):
                best_mine = i
                r_best = r
            if i == 0 or d_me < d_best:
                best_near = i
                d_best = d_me
        out[w] = best_mine if best_mine >= 0 else best_near


def _compiled_select(state: WorldState, config: TaskConfig, herder: int,
                     lookahead_s: float) -> np.ndarray:
    """``select_target`` by the compiled kernel (the caller checks the dtypes)."""
    ensure()
    out = np.empty(state.batch, dtype=np.int64)
    _select(np.ascontiguousarray(state.target_pos), np.ascontiguousarray(state.target_vel),
            np.ascontiguousarray(state.herder_pos), herder, float(lookahead_s),
            bool(lookahead_s), float(config.region_x), float(config.region_y), out)
    return out
