"""Compiled kernels (numba) for the hot loops, bit for bit the same as the numpy code.

The numpy code in ``herding.dynamics``, ``herding.rng``, ``policies.selection`` and
``policies.dpmp`` is the reference. Where numba is installed, the same computations run as
compiled loops over the worlds of a batch, with the same floating-point operations in the same
order (no fastmath, no fused multiply-add, Intel SVML off). Only +, −, ×, ÷, √, comparisons,
fmod and sin/cos (which numpy takes from the C library as numba does) are compiled; the
functions numpy vectorises with its own SIMD code and that differ from the C library in the
last bit (``arctan2`` and ``power`` on x86 with AVX-512) stay numpy calls between the compiled
parts. So a trial gives the same bits with either kernel, recordings need not name one, and a
trial alone still equals the same trial inside a batch (every world is computed on its own).
``tests/test_kernels.py`` checks the two paths against each other.

Which path runs: ``active()``. The environment variable ``HERDING_KERNEL`` picks it at import
(``numba``: require numba; ``numpy``: never import numba; unset or ``auto``: numba where
installed); ``use(name)`` switches it for a block (tests, benchmarks). numba is imported and
the kernels compiled (or loaded from numba's on-disk cache) at their first use. Without numba
the project works unchanged on the numpy path.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

if TYPE_CHECKING:
    from herding.config import TaskConfig
    from herding.world import WorldState

__all__ = ["KERNELS", "active", "available", "physics_step", "use"]

KERNELS = ("numpy", "numba")
"""The kernel names: the numpy reference and the compiled loops."""

_choice = os.environ.get("HERDING_KERNEL", "auto").strip().lower() or "auto"
if _choice not in ("auto", *KERNELS):
    raise ValueError(f"HERDING_KERNEL={_choice!r}: choose auto, numpy or numba")

numba: Any = None
"""The numba module once the kernels are compiled (imported on first use: ``import herding``
does not pay for it)."""


def _findable() -> bool:
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):  # e.g. sys.modules["numba"] = None
        return False


if _choice == "numba" and not _findable():
    raise ImportError("HERDING_KERNEL=numba, but numba is not installed")
_active = "numba" if _choice != "numpy" and _findable() else "numpy"
_KERNELS: list[tuple[str, str, Any]] = []
"""(module, name, function) of every kernel, in definition order (callees first)."""
_compiled: dict[int, Any] = {}
"""id(function) → its compiled dispatcher."""


def available() -> bool:
    """Whether the compiled kernels can run (numba installed and allowed)."""
    return _choice != "numpy" and _findable()


def active() -> str:
    """The kernel in use: 'numba' or 'numpy'."""
    return _active


@contextmanager
def use(name: str) -> Iterator[None]:
    """Run a block with kernel ``name`` ('numpy' or 'numba'); 'numba' needs numba."""
    global _active
    if name not in KERNELS:
        raise ValueError(f"unknown kernel {name!r}; choose one of {KERNELS}")
    if name == "numba" and not available():
        raise RuntimeError("the numba kernel needs numba (pip install numba)")
    before, _active = _active, name
    try:
        yield
    finally:
        _active = before


_Kernel = TypeVar("_Kernel", bound=Callable[..., Any])


def jit(fn: _Kernel) -> _Kernel:
    """Mark ``fn`` as a kernel: ``ensure`` compiles it with numba.njit, with the settings
    that keep numpy's bits (no fastmath), and puts the compiled function in its place."""
    _KERNELS.append((fn.__module__, fn.__name__, fn))
    return fn


def ensure() -> None:
    """Import numba and compile (or load from numba's cache) every kernel defined so far; a
    module of kernels imported later has its kernels compiled at the next call."""
    global numba
    if len(_compiled) == len(_KERNELS):
        return
    if numba is None:
        # numba vectorises math calls with Intel's SVML when it finds it; those differ from
        # the C library in the last bit, so it stays off (before numba is first imported).
        os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")
        import numba as nb

        numba = nb
    for _module, _name, fn in _KERNELS:
        if id(fn) not in _compiled:
            _compiled[id(fn)] = numba.njit(cache=True, fastmath=False, error_model="numpy",
                                           nogil=True)(fn)
    for module in {m for m, _, _ in _KERNELS}:  # every binding, imported names included
        space = vars(sys.modules[module])
        for name, value in list(space.items()):
            if id(value) in _compiled:
                space[name] = _compiled[id(value)]


_WARM_UPS: list[Any] = []
_warmed = 0
"""How many of ``_WARM_UPS`` have run."""


def on_warm_up(fn: Any) -> Any:
    """Register ``fn()`` to be run by ``warm_up`` (a module of kernels calls its own)."""
    _WARM_UPS.append(fn)
    return fn


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel now, by running each once on a tiny
    input, so that none does so later inside a real-time loop (a first call costs 0.1–0.5 s
    from the cache, seconds without it). Each warm-up runs once per process (those of a
    module of kernels imported later at the next call); nothing on the numpy path.
    ``herding.world.reset`` calls it, and the co-play server before it answers."""
    global _warmed
    if _warmed == len(_WARM_UPS) or active() != "numba":
        return
    ensure()
    while _warmed < len(_WARM_UPS):
        _warmed += 1
        _WARM_UPS[_warmed - 1]()


# ---------------------------------------------------------------------------- random numbers
# The same SplitMix64 hash as herding.rng, in wrapping uint64 arithmetic.
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S32 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(32)
_LOW32 = np.uint64(0xFFFFFFFF)
_TO_UNIT = 2.0**-32


@jit
def _mix(z: Any) -> Any:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@jit
def uniform_row(seed: Any, stream: Any, counter: Any, out: np.ndarray) -> None:
    """One world's ``herding.rng.uniform(seed, stream, counter, n)`` row into out (n,)."""
    n = out.shape[0]
    key = _mix(seed * _GOLDEN + stream)
    key = _mix(key ^ (counter * _M2 + _GOLDEN))
    half = (n + 1) // 2
    if half == 1:
        out[0] = np.float64(key >> _S32) * _TO_UNIT
        if n > 1:
            out[1] = np.float64(key & _LOW32) * _TO_UNIT
        return
    for i in range(half):
        bits = _mix(key + np.uint64(i + 1) * _GOLDEN)
        out[i] = np.float64(bits >> _S32) * _TO_UNIT
        if half + i < n:
            out[half + i] = np.float64(bits & _LOW32) * _TO_UNIT


# ---------------------------------------------------------------------------- the physics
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
    """One step of every world (``herding.dynamics.step``); returns the new arrays."""
    (dt, vmax_h, lim_hx, lim_hy, dc, dc_sq, g_rep, f_rep, amp, f_walk, gain, vmax_t,
     diameter, d_sq, lim_tx, lim_ty, region_x, region_y, inside_sq) = (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11], p[12],
        p[13], p[14], p[15], p[16], p[17], p[18])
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
def _physics_constants(config: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The step's numbers for ``config``, computed as ``herding.dynamics.step`` computes them."""
    from herding.dynamics import _matchings
    from herding.rng import STREAMS

    c = config
    lim = np.array([c.half_width, c.half_height]) - c.herder_radius
    p = np.array([
        c.dt, c.herder_max_speed, lim[0], lim[1], c.repulsion_distance,
        c.repulsion_distance * c.repulsion_distance, c.repulsion_gain, c.repulsion_force_max,
        2.0 * c.random_step * c.random_scale, c.random_force_max,
        c.rolling_factor * c.force_scale * c.dt * c.dt, c.target_max_speed, c.target_diameter,
        c.target_diameter * c.target_diameter, c.half_width - c.target_radius,
        c.half_height - c.target_radius, c.region_x, c.region_y, c.inside_radius**2,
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


def physics_step(state: WorldState, command: np.ndarray, config: TaskConfig) -> WorldState:
    """``herding.dynamics.step`` by the compiled kernel (the caller checks the dtypes)."""
    from herding.world import WorldState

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
    from herding.config import TaskConfig
    from herding.world import _blank

    config = TaskConfig()
    physics_step(_blank(config), np.zeros((1, 2, 2)), config)
