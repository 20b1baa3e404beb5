"""Compiled kernels of the DPMP herders and the S&R selection (``herding.kernels``).

Bit for bit the numpy code of ``policies.dpmp`` and ``policies.selection``: the same
operations in the same order, per world. numpy's ``arctan2`` and ``power`` (SIMD code on
AVX-512 that differs from the C library in the last bit) stay numpy calls between the
compiled parts (``herding.portable.atan2`` under portable arithmetic, whose sin and cos are
compiled here as ``herding.portable``'s scalar kernels): the angles of one frame are taken in
one ``arctan2`` call, and the full
model's θ̇³ under cube='power' is one ``power`` call per substep (under cube='product' it is
θ̇·θ̇·θ̇ in both paths, and all substeps are one compiled loop).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from herding.kernels import ensure, jit, on_warm_up, uniform_row
from herding.portable import cos_scalar, sin_scalar
from herding.rng import STREAMS

__all__ = ["dpmp_act", "select"]

_NOISE = np.uint64(STREAMS["dpmp_noise"])


@jit
def _select(tp: np.ndarray, tv: np.ndarray, hp: np.ndarray, herder: int, look: float,
            use_look: bool, region_x: float, region_y: float, out: np.ndarray) -> None:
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


def select(state: Any, config: Any, herder: int, lookahead_s: float) -> np.ndarray:
    """``policies.selection.select_target`` by the compiled kernel."""
    ensure()
    out = np.empty(state.batch, dtype=np.int64)
    _select(np.ascontiguousarray(state.target_pos), np.ascontiguousarray(state.target_vel),
            np.ascontiguousarray(state.herder_pos), herder, float(lookahead_s),
            bool(lookahead_s), float(config.region_x), float(config.region_y), out)
    return out


@jit
def _perceive(hp: np.ndarray, tp: np.ndarray, k: np.ndarray, herder: int, sg: float,
              sgp: float, region_x: float, region_y: float, rel: np.ndarray, num: np.ndarray,
              den: np.ndarray) -> None:
    """Own-frame offsets of the herder, its target and its partner (rel: x, y, tx, ty, qx,
    qy), and the arguments of their angles (num, den: arctan2(num, den))."""
    partner = 1 - herder
    for w in range(hp.shape[0]):
        x = (hp[w, herder, 0] - region_x) * sg
        y = (hp[w, herder, 1] - region_y) * sg
        tx = (tp[w, k[w], 0] - region_x) * sg
        ty = (tp[w, k[w], 1] - region_y) * sg
        qx = (hp[w, partner, 0] - region_x) * sgp
        qy = (hp[w, partner, 1] - region_y) * sgp
        rel[0, w], rel[1, w], rel[2, w], rel[3, w], rel[4, w], rel[5, w] = x, y, tx, ty, qx, qy
        num[0, w], num[1, w], num[2, w] = x, tx, qx
        den[0, w], den[1, w], den[2, w] = -y, -ty, -qy


@jit
def _prepare(rel: np.ndarray, ang: np.ndarray, hv: np.ndarray, frame: np.ndarray,
             seed: np.ndarray, herder: int, sgp: float, tol_sq: float, noise: float,
             r: np.ndarray, th: np.ndarray, rd: np.ndarray, thd: np.ndarray, ix: np.ndarray,
             iy: np.ndarray, delay: np.ndarray, env: np.ndarray) -> None:
    """Re-synchronise and rest (``DPMP.act``'s first part); env: r_T, θ_T, θ_j, θ̇_j, ξ_r, ξ_θ."""
    partner = 1 - herder
    u = np.empty(2)
    for w in range(rel.shape[1]):
        x, y, tx, ty, qx, qy = rel[0, w], rel[1, w], rel[2, w], rel[3, w], rel[4, w], rel[5, w]
        ox = x - ix[w]
        oy = y - iy[w]
        off = ox * ox + oy * oy > tol_sq
        waiting = frame[w] < delay[w]
        rest = waiting or not np.isfinite(rd[w] + thd[w])
        if off or rest:
            r[w] = np.sqrt(x * x + y * y)
            th[w] = ang[0, w]
        if rest:
            rd[w] = 0.0
            thd[w] = 0.0
        qvx = hv[w, partner, 0] * sgp
        qvy = hv[w, partner, 1] * sgp
        uniform_row(seed[w], _NOISE, np.uint64(2 * frame[w] + herder), u)
        env[0, w] = np.sqrt(tx * tx + ty * ty)
        env[1, w] = ang[1, w]
        env[2, w] = ang[2, w]
        env[3, w] = (qx * qvy - qy * qvx) / max(qx * qx + qy * qy, 1e-6)
        env[4, w] = (2.0 * u[0] - 1.0) * noise
        env[5, w] = (2.0 * u[1] - 1.0) * noise


@jit
def _simple_substeps(p: np.ndarray, h: float, substeps: int, r: np.ndarray, th: np.ndarray,
                     rd: np.ndarray, thd: np.ndarray, b: np.ndarray, om: np.ndarray,
                     env: np.ndarray) -> None:
    """``DPMP._accelerations`` and the Euler steps of the simplified model, per world."""
    b_r, eps_r, r_min, beta, gamma, om2 = p[0], p[1], p[2], p[3], p[4], p[5]
    for w in range(r.shape[0]):
        r_t, th_t, xi_r, xi_th = env[0, w], env[1, w], env[4, w], env[5, w]
        rw, tw, rdw, tdw, bw, ow = r[w], th[w], rd[w], thd[w], b[w], om[w]
        for _ in range(substeps):
            rdd = -b_r * rdw - eps_r * (rw - r_t - r_min) + xi_r
            thdd = -(bw + beta * tdw * tdw + gamma * (tw * tw)) * tdw - om2 * (tw - th_t) + xi_th
            rw = rw + h * rdw
            tw = tw + h * tdw
            rdw = rdw + h * rdd
            tdw = tdw + h * thdd
            bw = bw + h * 0.0
            ow = ow + h * 0.0
        r[w], th[w], rd[w], thd[w], b[w], om[w] = rw, tw, rdw, tdw, bw, ow


@jit
def _coc_substep(p: np.ndarray, h: float, r: np.ndarray, th: np.ndarray, rd: np.ndarray,
                 thd: np.ndarray, b: np.ndarray, om: np.ndarray, env: np.ndarray,
                 cube: np.ndarray) -> None:
    """One substep of ``DPMPCOC._accelerations`` and Euler, per world; cube = θ̇³ (numpy)."""
    (b_r, eps_r, r_min, beta, gamma, omega_sr, r_c, rcm, alpha_c, beta_c, delta, alpha_b,
     kappa_r, kappa_c, omega_pref) = (p[0], p[1], p[2], p[3], p[4], p[6], p[7], p[8], p[9],
                                      p[10], p[11], p[12], p[13], p[14], p[15])
    for w in range(r.shape[0]):
        r_t, th_t, th_j, thd_j, xi_r, xi_th = (env[0, w], env[1, w], env[2, w], env[3, w],
                                               env[4, w], env[5, w])
        rw, tw, rdw, tdw, bw, ow = r[w], th[w], rd[w], thd[w], b[w], om[w]
        sr = r_t >= r_c
        r_goal = r_t + r_min if sr else rcm
        rdd = -b_r * rdw - eps_r * (rw - r_goal) + xi_r
        omega = omega_sr if sr else ow
        th_goal = th_t if sr else 0.0
        dth = tw - th_j
        coupling = 0.0 if sr else (tdw - thd_j) * (alpha_c + beta_c * (dth * dth))
        thdd = ((-bw) * tdw - beta * cube[w] - gamma * (tw * tw) * tdw
                - (omega * omega) * (tw - th_goal) + coupling + xi_th)
        bd = -delta * (bw - alpha_b * (r_t - rcm))
        phase = tdw / np.sqrt(max(tw * tw + tdw * tdw, 1e-18))
        omd = kappa_r * (omega_pref - ow) + (0.0 if sr else kappa_c * th_j * phase)
        r[w] = rw + h * rdw
        th[w] = tw + h * tdw
        rd[w] = rdw + h * rdd
        thd[w] = tdw + h * thdd
        b[w] = bw + h * bd
        om[w] = ow + h * omd


@jit
def _coc_substeps(p: np.ndarray, h: float, substeps: int, r: np.ndarray, th: np.ndarray,
                  rd: np.ndarray, thd: np.ndarray, b: np.ndarray, om: np.ndarray,
                  env: np.ndarray) -> None:
    """All substeps of the full model with θ̇³ = θ̇·θ̇·θ̇ (cube='product'), per world."""
    (b_r, eps_r, r_min, beta, gamma, omega_sr, r_c, rcm, alpha_c, beta_c, delta, alpha_b,
     kappa_r, kappa_c, omega_pref) = (p[0], p[1], p[2], p[3], p[4], p[6], p[7], p[8], p[9],
                                      p[10], p[11], p[12], p[13], p[14], p[15])
    for w in range(r.shape[0]):
        r_t, th_t, th_j, thd_j, xi_r, xi_th = (env[0, w], env[1, w], env[2, w], env[3, w],
                                               env[4, w], env[5, w])
        rw, tw, rdw, tdw, bw, ow = r[w], th[w], rd[w], thd[w], b[w], om[w]
        sr = r_t >= r_c
        r_goal = r_t + r_min if sr else rcm
        th_goal = th_t if sr else 0.0
        for _ in range(substeps):
            rdd = -b_r * rdw - eps_r * (rw - r_goal) + xi_r
            omega = omega_sr if sr else ow
            dth = tw - th_j
            coupling = 0.0 if sr else (tdw - thd_j) * (alpha_c + beta_c * (dth * dth))
            thdd = ((-bw) * tdw - beta * (tdw * tdw * tdw) - gamma * (tw * tw) * tdw
                    - (omega * omega) * (tw - th_goal) + coupling + xi_th)
            bd = -delta * (bw - alpha_b * (r_t - rcm))
            phase = tdw / np.sqrt(max(tw * tw + tdw * tdw, 1e-18))
            omd = kappa_r * (omega_pref - ow) + (0.0 if sr else kappa_c * th_j * phase)
            rw = rw + h * rdw
            tw = tw + h * tdw
            rdw = rdw + h * rdd
            tdw = tdw + h * thdd
            bw = bw + h * bd
            ow = ow + h * omd
        r[w], th[w], rd[w], thd[w], b[w], om[w] = rw, tw, rdw, tdw, bw, ow


@jit
def _finish(rel: np.ndarray, frame: np.ndarray, sgdt: float, r: np.ndarray, th: np.ndarray,
            ix: np.ndarray, iy: np.ndarray, delay: np.ndarray, cmd: np.ndarray,
            portable: bool) -> None:
    """Clamp r, wrap θ into (−π, π], the intended position and the command (m/s, world);
    portable: sin and cos from ``herding.portable`` rather than the C library."""
    two_pi = 2.0 * np.pi
    for w in range(r.shape[0]):
        rw = r[w]
        rw = rw if (rw >= 0.0 or rw != rw) else 0.0  # np.maximum(r, 0.0)
        a = np.pi - th[w]
        m = np.fmod(a, two_pi)  # np.mod(a, 2π), as numpy computes it
        if m != 0.0:
            if m < 0.0:
                m += two_pi
        elif m == 0.0:
            m = 0.0
        tw = np.pi - m
        r[w] = rw
        th[w] = tw
        if portable:
            gx = rw * sin_scalar(tw)
            gy = -rw * cos_scalar(tw)
        else:
            gx = rw * math.sin(tw)
            gy = -rw * math.cos(tw)
        x, y = rel[0, w], rel[1, w]
        if frame[w] < delay[w]:
            gx, gy = x, y
        ix[w] = gx
        iy[w] = gy
        cmd[w, 0] = (gx - x) * sgdt
        cmd[w, 1] = (gy - y) * sgdt


def params_vector(p: Any) -> np.ndarray:
    """The DPMPParams numbers the kernels read, computed as the numpy code computes them."""
    return np.array([p.b_r, p.eps_r, p.r_min, p.beta, p.gamma, p.omega_sr**2, p.omega_sr,
                     p.r_c, p.r_c + p.r_min, p.alpha_c, p.beta_c, p.delta, p.alpha_b, p.kappa_r,
                     p.kappa_c, p.omega_pref], dtype=np.float64)


def dpmp_act(model: Any, state: Any, config: Any, herder: int, k: np.ndarray,
             full: bool, power: bool) -> np.ndarray:
    """``DPMP.act`` (full=False) or ``DPMPCOC.act`` (full=True) by the compiled kernels.

    model: the controller (its params, its per-world memory ``_s``, updated in place);
    k: (B,) the selected target of every world; power: the full model's θ̇³ is numpy's
    ``θ̇ ** 3`` (cube='power', one numpy call per substep) rather than θ̇·θ̇·θ̇.
    """
    from herding.frames import SIGN

    ensure()
    p = model.params
    s = model._s
    for key in model._KEYS:  # the numpy path leaves fresh arrays; the kernels write in place
        a = s[key]
        if a.dtype != np.float64 or not a.flags.c_contiguous or not a.flags.writeable:
            s[key] = np.array(a, dtype=np.float64)
    b = state.batch
    hp = np.ascontiguousarray(state.herder_pos)
    rel = np.empty((6, b))
    num = np.empty((3, b))
    den = np.empty((3, b))
    partner = 1 - herder
    sg, sgp = float(SIGN[herder]), float(SIGN[partner])
    region_x, region_y = float(config.region_x), float(config.region_y)
    frame = np.ascontiguousarray(state.frame)
    _perceive(hp, np.ascontiguousarray(state.target_pos), np.ascontiguousarray(k, np.int64),
              herder, sg, sgp, region_x, region_y, rel, num, den)
    ang = model.math.atan2(num, den)
    env = np.empty((6, b))
    _prepare(rel, ang, np.ascontiguousarray(state.herder_vel), frame,
             np.ascontiguousarray(state.seed), herder,
             sgp, p.resync_tol**2, float(p.noise), s["r"], s["th"], s["rd"], s["thd"],
             s["ix"], s["iy"], s["delay"], env)
    vec = model._kernel_params
    h = config.dt / p.substeps
    if full and not power:
        _coc_substeps(vec, h, p.substeps, s["r"], s["th"], s["rd"], s["thd"], s["b"], s["om"],
                      env)
    elif full:
        for _ in range(p.substeps):
            _coc_substep(vec, h, s["r"], s["th"], s["rd"], s["thd"], s["b"], s["om"], env,
                         s["thd"] ** 3)
    else:
        _simple_substeps(vec, h, p.substeps, s["r"], s["th"], s["rd"], s["thd"], s["b"],
                         s["om"], env)
    cmd = np.empty((b, 2))
    _finish(rel, frame, float(SIGN[herder] / config.dt), s["r"], s["th"], s["ix"],
            s["iy"], s["delay"], cmd, model.arithmetic == "portable")
    return cmd


@on_warm_up
def _warm_dpmp() -> None:
    from herding.config import TaskConfig
    from herding.world import _blank
    from policies.dpmp import DPMP, DPMPCOC

    config = TaskConfig()
    state = _blank(config)
    for model in (DPMP(), DPMPCOC(), DPMPCOC(cube="power"), DPMPCOC(arithmetic="portable")):
        for herder in (0, 1):
            model.reset(state, config, herder)
            model.act(state, config, herder)
