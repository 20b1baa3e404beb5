"""The physics: one 0.02 s step of every world in a batch. All of the world's laws live here.

Per step, in this order (MODEL.md §2):

1. Herders: the commanded velocity (m/s, world frame) is cleaned (NaN/inf → 0), clipped to
   ±herder_max_speed per axis, integrated, and stopped by the walls.
2. Targets (the PNAS law), against the herders' positions at the start of the step:
   ``R = Σ_{d_j < d_c} (x − y_j)/d_j · d_c/d_j``; if no herder is within d_c the random-walk
   force ``F ← clip_norm(F + u, 10)``, ``u ~ U(−0.5, 0.5)²`` (× random_scale), persists; else
   ``F = clip_norm(6 R, 30)`` and the walk restarts from 0. ``a = k_roll · F · 0.6 · dt``,
   ``v ← clip_norm(v + a dt, v_max)``, ``x ← x + v dt``. No drag.
3. Contacts: targets are hard discs; overlapping pairs are separated and their approaching
   normal velocity removed (perfectly inelastic, equal masses). Pairs are solved one matching
   at a time (disjoint pairs together), so every projection is exact and none adds energy.
   The speed cap is applied again after the contacts (a push can speed a disc up).
4. Walls block targets: a target is kept inside and its velocity into the wall removed.
5. Containment: the hold counter, success and the time limit.

Worlds that are done do not change. ``step`` is pure: it returns a new state.

With numba installed the same step runs as one compiled loop over the worlds
(``herding.kernels``), bit for bit the same; this numpy code is the reference.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from herding import kernels
from herding.config import TaskConfig
from herding.measures import inside
from herding.rng import uniform
from herding.world import WorldState, where

__all__ = ["clean_command", "containment", "step"]


def _clip_norm(vx: np.ndarray, vy: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale the vectors (vx, vy) down to norm ``limit`` where they are longer."""
    # sqrt(l·l) == l exactly in IEEE arithmetic, so vectors within the limit get scale 1.0.
    scale = limit / np.sqrt(np.maximum(vx * vx + vy * vy, limit * limit))
    return vx * scale, vy * scale


@lru_cache(maxsize=16)
def _matchings(n: int) -> tuple[tuple[np.ndarray, int], ...]:
    """All pairs of n discs split into rounds of disjoint pairs (the circle method).

    Each round is (order, m): discs order[:m] pair with order[m:2m], element by element.
    """
    size = n + (n % 2)
    rounds = []
    players = list(range(size))
    for _ in range(size - 1):
        pairs = [(players[k], players[size - 1 - k]) for k in range(size // 2)]
        pairs = [(i, j) for i, j in pairs if i < n and j < n]
        order = np.array([i for i, _ in pairs] + [j for _, j in pairs])
        rounds.append((order, len(pairs)))
        players = [players[0], players[-1], *players[1:-1]]
    return tuple(rounds)


@lru_cache(maxsize=16)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (i, j) of all pairs i < j of n discs."""
    i, j = np.triu_indices(n, 1)
    return i, j


def _resolve_contacts(
    px: np.ndarray, py: np.ndarray, vx: np.ndarray, vy: np.ndarray, diameter: float, passes: int
) -> None:
    """Separate overlapping discs and remove approaching normal velocity, in place. (B, T).

    Pairs are solved one matching of disjoint pairs at a time (Gauss–Seidel over matchings),
    so each projection is exact and momentum-conserving and none adds kinetic energy. When few
    worlds have an overlap, only those are solved.
    """
    b, t = px.shape
    first, second = _pairs(t)
    d_sq = diameter * diameter
    for _ in range(passes):
        dx = px[:, first] - px[:, second]
        dy = py[:, first] - py[:, second]
        worlds = np.flatnonzero(((dx * dx + dy * dy) < d_sq).any(1))
        if worlds.size == 0:
            return
        subset = worlds.size <= b // 4
        if subset:
            qx, qy, ux, uy = px[worlds], py[worlds], vx[worlds], vy[worlds]
        else:
            qx, qy, ux, uy = px, py, vx, vy
        for order, m in _matchings(t):
            ax, ay, bx, by = qx[:, order], qy[:, order], ux[:, order], uy[:, order]
            ddx = ax[:, :m] - ax[:, m:]
            ddy = ay[:, :m] - ay[:, m:]
            d2 = ddx * ddx + ddy * ddy
            hit = d2 < d_sq
            if not hit.any():
                continue
            apart = d2 > 1e-24
            d = np.sqrt(np.where(apart, d2, 1.0))
            nx = np.where(apart, ddx / d, 1.0)  # coincident discs: separate along x
            ny = np.where(apart, ddy / d, 0.0)
            push = np.where(hit, 0.5 * (diameter - d), 0.0)
            vn = (bx[:, :m] - bx[:, m:]) * nx + (by[:, :m] - by[:, m:]) * ny
            dv = np.where(hit & (vn < 0.0), 0.5 * vn, 0.0)
            ax[:, :m] += push * nx
            ax[:, m:] -= push * nx
            ay[:, :m] += push * ny
            ay[:, m:] -= push * ny
            bx[:, :m] -= dv * nx
            bx[:, m:] += dv * nx
            by[:, :m] -= dv * ny
            by[:, m:] += dv * ny
            qx[:, order], qy[:, order], ux[:, order], uy[:, order] = ax, ay, bx, by
        if subset:
            px[worlds], py[worlds], vx[worlds], vy[worlds] = qx, qy, ux, uy


def _walls(
    px: np.ndarray, py: np.ndarray, vx: np.ndarray, vy: np.ndarray, lim_x: float, lim_y: float
) -> None:
    """Keep centres within ±lim and remove velocity into a wall, in place."""
    for p, v, lim in ((px, vx, lim_x), (py, vy, lim_y)):
        into = ((p > lim) & (v > 0)) | ((p < -lim) & (v < 0))
        np.minimum(p, lim, out=p)
        np.maximum(p, -lim, out=p)
        np.copyto(v, 0.0, where=into)


def clean_command(command: np.ndarray, config: TaskConfig) -> np.ndarray:
    """A herder command (B, 2, 2) in m/s with NaN/inf set to 0 and each axis clipped."""
    cmd = np.where(np.isfinite(command), command, 0.0)
    return np.maximum(np.minimum(cmd, config.herder_max_speed), -config.herder_max_speed)


def _kernel_dtypes(state: WorldState, command: np.ndarray) -> bool:
    """Whether the arrays have the dtypes the compiled step is written for (a float32
    command, say, is computed in float32 by numpy's promotion rules: that stays numpy's)."""
    f8 = np.float64
    return (command.dtype == f8 and state.target_pos.dtype == f8
            and state.target_vel.dtype == f8 and state.target_force.dtype == f8
            and state.herder_pos.dtype == f8 and state.herder_vel.dtype == f8
            and state.frame.dtype == np.int64 and state.hold.dtype == np.int64
            and state.success_frame.dtype == np.int64 and state.done.dtype == np.bool_
            and state.seed.dtype == np.uint64)


def containment(
    target_pos: np.ndarray,
    frame: np.ndarray,
    hold: np.ndarray,
    success_frame: np.ndarray,
    config: TaskConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hold counter, the success frame and the end of a trial at a new frame.

    target_pos: (B, T, 2) the targets at ``frame`` (B,), m; hold and success_frame (B,): their
    values at the frame before. Returns (hold, success_frame, done) at ``frame``: hold counts
    the consecutive frames with every target inside, success_frame is the frame at which it
    first reached ``config.success_frames`` (−1 before), done is the time limit reached (or
    success, with ``end_on_success``). The one definition of containment over time: ``step``
    uses it, and so does the in-page replay of a recording (the compiled step of
    ``herding.kernels`` computes the same, bit for bit).
    """
    hold = np.where(np.all(inside(target_pos, config), -1), hold + 1, 0)
    first = (success_frame < 0) & (hold >= config.success_frames)
    success_frame = np.where(first, frame, success_frame)
    done = frame >= config.trial_frames
    if config.end_on_success:
        done |= success_frame >= 0
    return hold, success_frame, done


def step(state: WorldState, command: np.ndarray, config: TaskConfig) -> WorldState:
    """Advance every world by one frame of ``config.dt`` seconds.

    state: B worlds. command: (B, 2, 2) commanded herder velocities in m/s, world frame;
    non-finite entries are treated as 0. Returns the new state; worlds already done are
    returned unchanged.
    """
    if command.shape != state.herder_pos.shape:
        raise ValueError(f"command has shape {command.shape}, expected {state.herder_pos.shape}")
    if kernels.active() == "numba" and _kernel_dtypes(state, command):
        return kernels.physics_step(state, command, config)
    dt = config.dt
    live = ~state.done

    # 1. Herders.
    hv = clean_command(command, config)
    hp = state.herder_pos + hv * dt
    lim = np.array([config.half_width, config.half_height]) - config.herder_radius
    hp = np.maximum(np.minimum(hp, lim), -lim)
    hv = (hp - state.herder_pos) / dt

    # 2. Targets: repulsion from the herders' positions at the start of the step.
    tx = state.target_pos[..., 0]
    ty = state.target_pos[..., 1]
    dc = config.repulsion_distance
    rx = np.zeros_like(tx)
    ry = np.zeros_like(ty)
    near = np.zeros(tx.shape, dtype=bool)
    for j in range(state.herder_pos.shape[1]):
        dx = tx - state.herder_pos[:, j, None, 0]
        dy = ty - state.herder_pos[:, j, None, 1]
        d2 = np.maximum(dx * dx + dy * dy, 1e-12)
        w = np.where(d2 < dc * dc, dc / d2, 0.0)  # (x − y)/d · d_c/d = (x − y) d_c / d²
        rx += dx * w
        ry += dy * w
        near |= d2 < dc * dc
    fx_rep, fy_rep = _clip_norm(
        config.repulsion_gain * rx, config.repulsion_gain * ry, config.repulsion_force_max
    )
    t = tx.shape[1]
    u = uniform(state.seed, "target_noise", state.frame, 2 * t).reshape(-1, t, 2)
    amp = 2.0 * config.random_step * config.random_scale
    fx_walk, fy_walk = _clip_norm(
        state.target_force[..., 0] + (u[..., 0] - 0.5) * amp,
        state.target_force[..., 1] + (u[..., 1] - 0.5) * amp,
        config.random_force_max,
    )
    fx = np.where(near, fx_rep, fx_walk)
    fy = np.where(near, fy_rep, fy_walk)
    gain = config.rolling_factor * config.force_scale * dt * dt  # a = k F 0.6 dt; dv = a dt
    vx, vy = _clip_norm(
        state.target_vel[..., 0] + gain * fx,
        state.target_vel[..., 1] + gain * fy,
        config.target_max_speed,
    )
    px = tx + vx * dt
    py = ty + vy * dt

    # 3–4. Contacts and walls.
    if config.contact_model == "inelastic":
        _resolve_contacts(px, py, vx, vy, config.target_diameter, config.contact_iterations)
        # The cap is the rolling sphere's maximum angular velocity: it binds after contacts too.
        vx, vy = _clip_norm(vx, vy, config.target_max_speed)
    _walls(px, py, vx, vy, config.half_width - config.target_radius,
           config.half_height - config.target_radius)

    # 5. Containment, success and the time limit.
    tp = np.stack([px, py], -1)
    frame = state.frame + 1
    hold, success_frame, done = containment(tp, frame, state.hold, state.success_frame, config)

    walk = np.stack([np.where(near, 0.0, fx_walk), np.where(near, 0.0, fy_walk)], -1)
    new = WorldState(
        target_pos=tp,
        target_vel=np.stack([vx, vy], -1),
        target_force=walk,
        herder_pos=hp,
        herder_vel=hv,
        frame=frame,
        hold=hold,
        success_frame=success_frame,
        done=done,
        seed=state.seed,
    )
    return new if live.all() else where(live, new, state)

