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
   normal velocity removed (perfectly inelastic, equal masses); with ``contact_friction``
   μ > 0 the slip of the rolling spheres' surfaces at the contact (sideways and, from their
   spin, vertical) is opposed by at most μ times that normal impulse (Coulomb friction; it
   can stop the slip, never reverse it). Pairs are solved one matching
   at a time (disjoint pairs together), so every projection is exact and none adds energy.
   The speed cap is applied again after the contacts (a push can speed a disc up).
4. Walls block targets: a target is kept inside and its velocity into the wall removed.
5. Containment: the hold counter, success and the time limit.

Worlds that are done do not change. ``step`` is pure: it returns a new state.

With numba installed the same step runs as one compiled loop over the worlds (``_physics``,
at the end of this module; ``herding.jit``), bit for bit the same; this numpy code is the
reference.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.jit import active, ensure, jit, on_warm_up
from herding.measures import inside
from herding.rng import STREAMS, uniform, uniform_row
from herding.world import WorldState, blank, where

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
    px: np.ndarray, py: np.ndarray, vx: np.ndarray, vy: np.ndarray, diameter: float, passes: int,
    friction: float,
) -> None:
    """Separate overlapping discs and remove approaching normal velocity, in place. (B, T).

    With ``friction`` μ > 0 the contact's slip (the discs' relative tangential velocity, and
    the vertical slip of rolling spheres, −(v_i + v_k)·n) is opposed by a velocity change of
    each disc of at most μ times its normal one (Coulomb: force and friction both reach a
    rolling sphere's velocity through k_roll, so their ratio is μ; TaskConfig.contact_friction),
    applied only to the pairs it acts on (approaching, slipping). μ = 0 computes none of it,
    so the bits are those of frictionless discs.

    Pairs are solved one matching of disjoint pairs at a time (Gauss–Seidel over matchings),
    so each projection is exact and none adds kinetic energy; without friction each is also
    momentum-conserving (friction's vertical part hands momentum to the floor). When few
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
            if friction > 0.0:
                # the slip of the spheres' surfaces at the contact: horizontal (tangent
                # (−ny, nx)) and vertical, from their rolling; change ≤ μ × the normal one
                st = (by[:, :m] - by[:, m:]) * nx - (bx[:, :m] - bx[:, m:]) * ny
                sz = -((bx[:, :m] + bx[:, m:]) * nx + (by[:, :m] + by[:, m:]) * ny)
                slip = np.sqrt(st * st + sz * sz)
                acts = (dv < 0.0) & (slip > 0.0)
                share = np.minimum(-friction * dv, 0.5 * slip) / np.where(acts, slip, 1.0)
                jt, jz = share * st, share * sz
                # only where it acts, as the compiled step: no signed zero is touched elsewhere
                bx[:, :m] = np.where(acts, bx[:, :m] + (jt * ny + jz * nx), bx[:, :m])
                bx[:, m:] = np.where(acts, bx[:, m:] + (-jt * ny + jz * nx), bx[:, m:])
                by[:, :m] = np.where(acts, by[:, :m] + (-jt * nx + jz * ny), by[:, :m])
                by[:, m:] = np.where(acts, by[:, m:] + (jt * nx + jz * ny), by[:, m:])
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
    ``_physics`` computes the same, bit for bit).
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
        raise InputError(f"command has shape {command.shape}, expected {state.herder_pos.shape}")
    if active() == "numba" and _kernel_dtypes(state, command):
        return _compiled_step(state, command, config)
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
        _resolve_contacts(px, py, vx, vy, config.target_diameter, config.contact_iterations,
                          config.contact_friction)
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


# ------------------------------------------------------------------ the kernel (numba)
# ``step`` as one compiled loop over the worlds: the same operations in the same order, per
# world, so the same bits (``tests/herding/test_kernels.py``).
@jit
def _clip(vx: float, vy: float, limit: float, limit_sq: float) -> tuple[float, float]:
    n2 = vx * vx + vy * vy
    if n2 <= limit_sq:  # numpy's scale is limit / sqrt(limit²) = 1.0 exactly: x · 1.0 = x
        return vx, vy
    scale = limit / np.sqrt(max(n2, limit_sq))
    return vx * scale, vy * scale


@jit
def _physics(tp: np.ndarray, tv: np.ndarray, tf: np.ndarray, hp: np.ndarray, hv: np.ndarray,
             cmd: np.ndarray, frame: np.ndarray, hold: np.ndarray, sf: np.ndarray,
             done: np.ndarray, seed: np.ndarray, orders: np.ndarray, sizes: np.ndarray,
             p: np.ndarray, flags: np.ndarray) -> tuple[np.ndarray, ...]:
    """One step of every world (``step``); returns the new arrays."""
    (dt, vmax_h, lim_hx, lim_hy, dc, dc_sq, g_rep, f_rep, amp, f_walk, gain, vmax_t,
     diameter, d_sq, lim_tx, lim_ty, region_x, region_y, inside_sq, friction) = (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11], p[12],
        p[13], p[14], p[15], p[16], p[17], p[18], p[19])
    contacts, passes, success_frames, trial_frames, end_on_success = (
        flags[0], flags[1], flags[2], flags[3], flags[4])
    stream = np.uint64(flags[5])
    b, t = tp.shape[0], tp.shape[1]
    ntp = np.empty_like(tp)
    ntv = np.empty_like(tv)
    ntf = np.empty_like(tf)
    nhp = np.empty_like(hp)
    nhv = np.empty_like(hp)
    nframe = np.empty_like(frame)
    nhold = np.empty_like(hold)
    nsf = np.empty_like(sf)
    ndone = np.empty_like(done)
    u = np.empty(2 * t)
    px = np.empty(t)
    py = np.empty(t)
    vx = np.empty(t)
    vy = np.empty(t)
    near = np.empty(t, dtype=np.bool_)
    fwx = np.empty(t)
    fwy = np.empty(t)
    lim_h = (lim_hx, lim_hy)
    vmax_t_sq = vmax_t * vmax_t
    f_rep_sq = f_rep * f_rep
    f_walk_sq = f_walk * f_walk
    for w in range(b):
        if done[w]:
            ntp[w] = tp[w]
            ntv[w] = tv[w]
            ntf[w] = tf[w]
            nhp[w] = hp[w]
            nhv[w] = hv[w]
            nframe[w], nhold[w], nsf[w], ndone[w] = frame[w], hold[w], sf[w], done[w]
            continue
        # 1. Herders.
        for j in range(2):
            for a in range(2):
                c = cmd[w, j, a]
                if not np.isfinite(c):
                    c = 0.0
                c = max(min(c, vmax_h), -vmax_h)
                q = hp[w, j, a] + c * dt
                q = max(min(q, lim_h[a]), -lim_h[a])
                nhp[w, j, a] = q
                nhv[w, j, a] = (q - hp[w, j, a]) / dt
        # 2. Targets.
        uniform_row(seed[w], stream, np.uint64(frame[w]), u)
        for i in range(t):
            tx, ty = tp[w, i, 0], tp[w, i, 1]
            rx = 0.0
            ry = 0.0
            nr = False
            for j in range(2):
                dx = tx - hp[w, j, 0]
                dy = ty - hp[w, j, 1]
                d2 = max(dx * dx + dy * dy, 1e-12)
                wgt = dc / d2 if d2 < dc_sq else 0.0
                rx += dx * wgt
                ry += dy * wgt
                nr = nr or d2 < dc_sq
            frx, fry = _clip(g_rep * rx, g_rep * ry, f_rep, f_rep_sq)
            fwx[i], fwy[i] = _clip(tf[w, i, 0] + (u[2 * i] - 0.5) * amp,
                                   tf[w, i, 1] + (u[2 * i + 1] - 0.5) * amp, f_walk, f_walk_sq)
            near[i] = nr
            fx = frx if nr else fwx[i]
            fy = fry if nr else fwy[i]
            vx[i], vy[i] = _clip(tv[w, i, 0] + gain * fx, tv[w, i, 1] + gain * fy, vmax_t,
                                 vmax_t_sq)
            px[i] = tx + vx[i] * dt
            py[i] = ty + vy[i] * dt
        # 3. Contacts: one matching of disjoint pairs at a time.
        if contacts:
            for _ in range(passes):
                overlap = False
                for i in range(t):
                    for k in range(i + 1, t):
                        dx = px[i] - px[k]
                        dy = py[i] - py[k]
                        if dx * dx + dy * dy < d_sq:
                            overlap = True
                if not overlap:
                    break
                for rnd in range(sizes.shape[0]):
                    m = sizes[rnd]
                    for q in range(m):
                        i = orders[rnd, q]
                        k = orders[rnd, m + q]
                        ddx = px[i] - px[k]
                        ddy = py[i] - py[k]
                        d2 = ddx * ddx + ddy * ddy
                        if not d2 < d_sq:
                            continue
                        if d2 > 1e-24:
                            d = np.sqrt(d2)
                            nx = ddx / d
                            ny = ddy / d
                        else:
                            d = 1.0
                            nx = 1.0
                            ny = 0.0
                        push = 0.5 * (diameter - d)
                        vn = (vx[i] - vx[k]) * nx + (vy[i] - vy[k]) * ny
                        dv = 0.5 * vn if vn < 0.0 else 0.0
                        px[i] += push * nx
                        px[k] -= push * nx
                        py[i] += push * ny
                        py[k] -= push * ny
                        vx[i] -= dv * nx
                        vx[k] += dv * nx
                        vy[i] -= dv * ny
                        vy[k] += dv * ny
                        if friction > 0.0 and dv < 0.0:
                            st = (vy[i] - vy[k]) * nx - (vx[i] - vx[k]) * ny
                            sz = -((vx[i] + vx[k]) * nx + (vy[i] + vy[k]) * ny)
                            slip = np.sqrt(st * st + sz * sz)
                            if slip > 0.0:
                                share = min(-friction * dv, 0.5 * slip) / slip
                                jt = share * st
                                jz = share * sz
                                vx[i] = vx[i] + (jt * ny + jz * nx)
                                vx[k] = vx[k] + (-jt * ny + jz * nx)
                                vy[i] = vy[i] + (-jt * nx + jz * ny)
                                vy[k] = vy[k] + (jt * nx + jz * ny)
            for i in range(t):
                vx[i], vy[i] = _clip(vx[i], vy[i], vmax_t, vmax_t_sq)
        # 4. Walls; 5. containment.
        all_in = True
        for i in range(t):
            if (px[i] > lim_tx and vx[i] > 0.0) or (px[i] < -lim_tx and vx[i] < 0.0):
                vx[i] = 0.0
            px[i] = max(min(px[i], lim_tx), -lim_tx)
            if (py[i] > lim_ty and vy[i] > 0.0) or (py[i] < -lim_ty and vy[i] < 0.0):
                vy[i] = 0.0
            py[i] = max(min(py[i], lim_ty), -lim_ty)
            ntp[w, i, 0] = px[i]
            ntp[w, i, 1] = py[i]
            ntv[w, i, 0] = vx[i]
            ntv[w, i, 1] = vy[i]
            ntf[w, i, 0] = 0.0 if near[i] else fwx[i]
            ntf[w, i, 1] = 0.0 if near[i] else fwy[i]
            ex = px[i] - region_x
            ey = py[i] - region_y
            all_in = all_in and ex * ex + ey * ey <= inside_sq
        h = hold[w] + 1 if all_in else 0
        f = frame[w] + 1
        s = f if (sf[w] < 0 and h >= success_frames) else sf[w]
        nhold[w], nframe[w], nsf[w] = h, f, s
        ndone[w] = f >= trial_frames or (end_on_success != 0 and s >= 0)
    return ntp, ntv, ntf, nhp, nhv, nframe, nhold, nsf, ndone


@lru_cache(maxsize=64)
def _physics_constants(
    config: TaskConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The step's numbers for ``config``, computed as ``step`` computes them."""
    c = config
    lim = np.array([c.half_width, c.half_height]) - c.herder_radius
    p = np.array([
        c.dt, c.herder_max_speed, lim[0], lim[1], c.repulsion_distance,
        c.repulsion_distance * c.repulsion_distance, c.repulsion_gain, c.repulsion_force_max,
        2.0 * c.random_step * c.random_scale, c.random_force_max,
        c.rolling_factor * c.force_scale * c.dt * c.dt, c.target_max_speed, c.target_diameter,
        c.target_diameter * c.target_diameter, c.half_width - c.target_radius,
        c.half_height - c.target_radius, c.region_x, c.region_y, c.inside_radius**2,
        c.contact_friction,
    ], dtype=np.float64)
    flags = np.array([c.contact_model == "inelastic", c.contact_iterations, c.success_frames,
                      c.trial_frames, c.end_on_success, STREAMS["target_noise"]],
                     dtype=np.int64)
    rounds = _matchings(c.n_targets)
    width = max(1, max(len(o) for o, _ in rounds))
    orders = np.zeros((len(rounds), width), dtype=np.int64)
    sizes = np.zeros(len(rounds), dtype=np.int64)
    for r, (order, m) in enumerate(rounds):
        orders[r, : len(order)] = order
        sizes[r] = m
    return p, flags, orders, sizes


def _compiled_step(state: WorldState, command: np.ndarray, config: TaskConfig) -> WorldState:
    """``step`` by the compiled kernel (the caller checks the dtypes)."""
    ensure()
    p, flags, orders, sizes = _physics_constants(config)
    c = np.ascontiguousarray
    out = _physics(
        c(state.target_pos), c(state.target_vel), c(state.target_force), c(state.herder_pos),
        c(state.herder_vel), c(command), c(state.frame), c(state.hold), c(state.success_frame),
        c(state.done), c(state.seed), orders, sizes, p, flags,
    )
    ntp, ntv, ntf, nhp, nhv, nframe, nhold, nsf, ndone = out
    return WorldState(target_pos=ntp, target_vel=ntv, target_force=ntf, herder_pos=nhp,
                      herder_vel=nhv, frame=nframe, hold=nhold, success_frame=nsf, done=ndone,
                      seed=state.seed)


@on_warm_up
def _warm_physics() -> None:
    config = TaskConfig()
    _compiled_step(blank(config), np.zeros((1, 2, 2)), config)
