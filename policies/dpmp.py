"""Dynamical perceptual-motor primitive (DPMP) herders (MODEL.md §3).

Each herder works in polar coordinates (r, θ) about the containment centre in its own frame
(θ = 0 towards its own side, see ``herding.frames``). The DPMP state is the herder's *intended*
position; the herder is commanded towards it and follows within its speed limit and the walls.
When a limit binds (the actual position differs from the intended one) the intended position
is re-synchronised with the actual one; the oscillator's velocities carry on.

``DPMP`` is the paper's simplified model (Eqs. 1–2, search & recover only)::

    r̈ = −b_r ṙ − ε_r (r − (r_T + r_min)) + ξ_r
    θ̈ = −b_θ θ̇ − β θ̇³ − γ θ² θ̇ − ω² (θ − θ_T) + ξ_θ

``DPMPCOC`` is the full model with coupled oscillatory containment: when the selected target
is within r_c of the centre it switches to containment (H = 0), with a Hopf bifurcation on
b_θ and a coupling to the partner (see the class docstring); ``gamma_sr`` and ``alpha_b_sr``
may give γ and α_b values of their own while recovering ([inferred], for fitting people; by
default PNAS's one value in both modes). θ − θ_T is not wrapped: a herder
goes round by its own side, never across the partner's.

With numba installed both models run as compiled loops (the kernels at the end of this
module, ``herding.jit``), bit for bit the same as the numpy code here, which is the reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, astuple, dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.frames import SIGN, cartesian, polar
from herding.jit import active, ensure, jit, on_warm_up
from herding.portable import NATIVE, PORTABLE, cos_scalar, sin_scalar
from herding.rng import STREAMS, uniform, uniform_row
from herding.world import WorldState, blank
from policies.selection import select_target

__all__ = ["DPMP", "DPMPCOC", "DPMPParams", "Selector"]

Selector = Callable[[WorldState, TaskConfig, int, float], np.ndarray]
"""Picks each world's target: (state, config, herder, lookahead_s) → (B,) indices."""


@dataclass(frozen=True)
class DPMPParams:
    """DPMP parameters (units: s, m, rad). Sources in MODEL.md §3."""

    b_r: float = 10.9987
    """Radial damping, s⁻¹ (PNAS code)."""
    eps_r: float = 98.70672
    """Radial stiffness, s⁻² (PNAS code)."""
    r_min: float = 0.061539
    """How far beyond the target (from the centre) the herder aims, m (PNAS code)."""
    beta: float = 0.161641
    """Rayleigh coefficient on θ̇³ (PNAS code)."""
    gamma: float = 7.22282
    """Van der Pol coefficient on θ² θ̇ (PNAS code)."""
    omega_sr: float = 11.304
    """Angular stiffness ω while searching & recovering, rad/s: 2 × 5.652, as the lab's
    2020–23 DPMP controller uses (with 5.652 the herder lags a moving target)."""
    b_theta: float = 10.9987
    """Angular damping b_θ, s⁻¹: constant in the simplified model, the initial value in the
    full one. [inferred] the paper does not give it."""
    noise: float = 1.0
    """ξ_r, ξ_θ ~ U(−noise, noise) added to r̈ (m/s²) and θ̈ (rad/s²) every frame (PNAS code)."""
    delay_min_s: float = 0.3
    """Shortest start delay before the herder moves, s (PNAS code)."""
    delay_max_s: float = 1.2
    """Longest start delay, s (PNAS code)."""
    lookahead_s: float = 0.0
    """Velocity look-ahead of target selection, s (0 = the paper; the lab's later code: 1)."""
    substeps: int = 2
    """Explicit Euler substeps per 0.02 s frame. One step of 0.02 s is unstable once θ̇
    exceeds √(1/(β dt)) ≈ 18 rad/s (the cubic Rayleigh term); 2 substeps are stable, and the
    success rate is converged (2, 5 and 10 substeps agree within sampling noise)."""
    resync_tol: float = 1e-6
    """Gap between actual and intended position beyond which the state re-synchronises, m."""
    # --- coupled oscillatory containment (full model only) ---
    r_c: float = 0.062
    """Containment engages when the selected target is within this radius, m (PNAS code)."""
    alpha_c: float = -0.2
    """Coupling: linear coefficient (PNAS code)."""
    beta_c: float = 0.2
    """Coupling: coefficient on the squared phase difference (PNAS code)."""
    delta: float = 23.08993
    """Rate of the b_θ dynamics, s⁻¹ (PNAS code)."""
    alpha_b: float = 80.59288
    """Gain of b_θ on the target's distance beyond r_c + r_min, s⁻¹ m⁻¹ (PNAS code)."""
    kappa_r: float = 1.0
    """Relaxation rate of ω towards ω_pref, s⁻¹ (PNAS code)."""
    kappa_c: float = 2.0
    """Coupling gain of the ω dynamics (PNAS code)."""
    omega_pref: float = 5.652
    """Preferred containment frequency ω, rad/s (≈ 0.9 Hz; PNAS code)."""
    role_split: float = 0.0
    """Difference between the two herders' stand-off distances, m: herder 0 aims r_min +
    role_split/2 beyond its target (and orbits that much farther out in containment), herder 1
    r_min − role_split/2. [inferred] Not in PNAS (0: both herders alike); a widening for
    fitting human pairs, whose two herders keep different distances from the centre (the
    experts' median gap 2.6–3.0 cm, the DPMP's 1.5 cm; issue 24)."""
    gamma_sr: float | None = None
    """Van der Pol coefficient while searching & recovering (H = 1; the simplified model's
    only mode); None: ``gamma`` (PNAS: one γ in both modes). [inferred] Not in PNAS; a
    widening for fitting human pairs (issue 24): one γ both bounds the containment sweep and
    damps the recovery runs (γ θ² θ̇ with θ up to π), so a fit that narrows the sweep slows the
    gathering. As ``omega_sr`` gives ω its own value while recovering."""
    alpha_b_sr: float | None = None
    """Gain of b_θ on the target's distance while searching & recovering (H = 1), s⁻¹ m⁻¹;
    None: ``alpha_b`` (PNAS). [inferred] Not in PNAS; a widening for fitting human pairs
    (issue 24): with one α_b, a strong containment cycle (b_θ < 0 near the centre) means heavy
    angular damping (b_θ ≫ 0) while a far target is recovered. Full model only."""

    UNSET_MEANS_SHARED: ClassVar[dict[str, str]] = {"gamma_sr": "gamma",
                                                     "alpha_b_sr": "alpha_b"}
    """The parameters that may be None, each with the one whose value None stands for."""

    @property
    def gamma_recovering(self) -> float:
        """γ while searching & recovering: ``gamma_sr``, or ``gamma`` when it is None."""
        return self.gamma if self.gamma_sr is None else self.gamma_sr

    @property
    def alpha_b_recovering(self) -> float:
        """α_b while searching & recovering: ``alpha_b_sr``, or ``alpha_b`` when it is None."""
        return self.alpha_b if self.alpha_b_sr is None else self.alpha_b_sr

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in self.UNSET_MEANS_SHARED:
                continue
            if not np.isfinite(v):
                raise InputError(f"DPMP parameter {f.name}={v!r} must be finite")
        if self.substeps < 1:
            raise InputError(f"DPMP parameter substeps={self.substeps!r} must be >= 1")
        if not 0 <= self.role_split < 2 * self.r_min:
            raise InputError(f"DPMP parameter role_split={self.role_split!r} must be in "
                             f"[0, 2 r_min) = [0, {2 * self.r_min!r}) (both stand-offs "
                             "positive)")
        if not 0 <= self.delay_min_s <= self.delay_max_s:
            raise InputError(
                f"DPMP delays must satisfy 0 <= delay_min_s <= delay_max_s, got "
                f"{self.delay_min_s!r}, {self.delay_max_s!r}"
            )


class DPMP:
    """The simplified DPMP herder (paper Eqs. 1–2) with the S&R target selection.

    One instance drives one herder slot across a batch. Parameters: ``DPMPParams`` fields as
    keyword arguments (e.g. ``DPMP(omega_sr=5.652)``). ``select``: who picks the target,
    select(state, config, herder, lookahead_s) → (B,) indices; default the S&R heuristic
    (the DRL target-selection agent puts its network here). ``arithmetic``: where its angles
    and their sines come from: ``"native"`` (numpy's arctan2, sin and cos, as the CPU
    dispatches them: what every figure and recording before issue 19 used, and still the
    default) or ``"portable"`` (``herding.portable``: the same trial, bit for bit, on every
    machine); recorded in ``describe`` (absent in older recordings: native).
    """

    name: str = "dpmp"
    default_params: ClassVar[DPMPParams] = DPMPParams()
    cube: str = "product"
    """How θ̇³ is computed (see ``DPMPCOC``); the simplified model multiplies."""

    def __init__(self, select: Selector | None = None, arithmetic: str = "native",
                 **params: Any) -> None:
        if arithmetic not in ("native", "portable"):
            raise InputError(f"arithmetic={arithmetic!r}: choose native or portable")
        self.arithmetic = arithmetic
        self.math = PORTABLE if arithmetic == "portable" else NATIVE
        self.select = select or select_target
        known = {f.name for f in fields(DPMPParams)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise InputError(f"unknown {self.name} parameter(s): {', '.join(unknown)}")
        self.params = replace(self.default_params, **params)
        self._s: dict[str, np.ndarray] = {}
        half = self.params.role_split / 2
        self._herder_params = (
            replace(self.params, r_min=self.params.r_min + half, role_split=0.0),
            replace(self.params, r_min=self.params.r_min - half, role_split=0.0))
        """Each herder's parameters: ``params`` with its share of the role split (with none,
        both are ``params``, bit for bit: r_min ± 0.0 is r_min)."""
        self._kernel_params: dict[int, np.ndarray] = {}
        self._batch_key: tuple[object, ...] | None = None

    def describe(self) -> dict[str, Any]:
        """Name, parameters and arithmetic, for recordings and summaries."""
        return {"name": self.name, "params": asdict(self.params), "arithmetic": self.arithmetic}

    # ------------------------------------------------------------------ per-world memory
    _KEYS: ClassVar[tuple[str, ...]] = ("r", "th", "rd", "thd", "b", "om", "ix", "iy", "delay")

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """Start the oscillator at the herder's actual position, at rest, with a new delay."""
        p = self._herder_params[herder]
        b = state.batch
        if mask is None or self._s.get("r", np.empty(0)).shape[0] != b:
            mask = np.ones(b, dtype=bool)
            self._s = {k: np.zeros(b) for k in self._KEYS}
        x, y = self._relative(state.herder_pos[:, herder], config, herder)
        u = uniform(state.seed, "dpmp_delay", herder, 1)[:, 0]
        delay_s = p.delay_min_s + (p.delay_max_s - p.delay_min_s) * u
        r, th = polar(x, y, self.math)
        fresh = {
            "r": r, "th": th, "rd": 0.0, "thd": 0.0,
            "b": p.b_theta, "om": p.omega_pref, "ix": x, "iy": y,
            "delay": state.frame + np.round(delay_s / config.dt),
        }
        for k, v in fresh.items():
            self._s[k] = np.where(mask, v, self._s[k])

    def batch_key(self) -> tuple[object, ...] | None:
        """DPMPs of one class, parameters and arithmetic with the S&R selection compute every
        world alike (``herding.drivers.Batchable``); one with another selector, None (its
        selector's memory is not this one's: ``TargetSelection`` batches its own)."""
        return self.dynamics_key() if self.select is select_target else None

    def dynamics_key(self) -> tuple[object, ...]:
        """What its dynamics depend on besides the per-world memory: the class, parameters,
        arithmetic and cube."""
        if self._batch_key is None:  # astuple copies deeply: once
            self._batch_key = (type(self), astuple(self.params), self.arithmetic, self.cube)
        return self._batch_key

    def memory(self) -> tuple[np.ndarray, ...]:
        """The oscillator's per-world state, (B,) each, in ``_KEYS``' order."""
        return tuple(self._s[k] for k in self._KEYS)

    def set_memory(self, memory: tuple[np.ndarray, ...]) -> None:
        """Take another batch's oscillator state as this one's."""
        self._s = dict(zip(self._KEYS, memory, strict=True))

    @staticmethod
    def _relative(pos: np.ndarray, config: TaskConfig, herder: int) -> tuple[np.ndarray, ...]:
        """World positions (B, 2) → own-frame offsets (x, y) from the region centre, m."""
        sg = SIGN[herder]
        return (pos[:, 0] - config.region_x) * sg, (pos[:, 1] - config.region_y) * sg

    # ------------------------------------------------------------------ the dynamics
    def _accelerations(
        self, s: dict[str, np.ndarray], env: dict[str, np.ndarray], p: DPMPParams
    ) -> tuple[np.ndarray | float, ...]:
        """(r̈, θ̈, ḃ_θ, ω̇) of the simplified model with the herder's parameters ``p``: S&R
        only, b_θ and ω constant."""
        thd = s["thd"]
        rdd = -p.b_r * s["rd"] - p.eps_r * (s["r"] - env["r_t"] - p.r_min) + env["xi_r"]
        thdd = (
            -(s["b"] + p.beta * thd * thd + p.gamma_recovering * s["th"] ** 2) * thd
            - p.omega_sr**2 * (s["th"] - env["th_t"])
            + env["xi_th"]
        )
        return rdd, thdd, 0.0, 0.0

    def _kernel(self, state: WorldState) -> bool | None:
        """Which compiled model runs this frame: False (simplified), True (full), None (the
        numpy code: no numba, a subclass with its own dynamics, or unusual dtypes)."""
        if active() != "numba":
            return None
        dyn = type(self)._accelerations
        full = dyn is DPMPCOC._accelerations
        if not (full or dyn is DPMP._accelerations):
            return None
        if not (state.herder_pos.dtype == state.target_pos.dtype == state.herder_vel.dtype
                == np.float64 and state.frame.dtype == np.int64
                and state.seed.dtype == np.uint64):
            return None
        return full

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """Integrate one frame and command the herder towards its intended position."""
        p = self._herder_params[herder]
        s = self._s
        full = self._kernel(state)
        if full is not None:
            return self._compiled_act(state, config, herder, full)
        x, y = self._relative(state.herder_pos[:, herder], config, herder)

        # Re-synchronise the intended position where the speed limit or a wall kept the herder
        # off it; before the start delay has passed, the herder rests where it is. A state that
        # has become non-finite restarts at rest.
        off = (x - s["ix"]) ** 2 + (y - s["iy"]) ** 2 > p.resync_tol**2
        waiting = state.frame < s["delay"]
        rest = waiting | ~np.isfinite(s["rd"] + s["thd"])
        sync = off | rest
        r_a, th_a = polar(x, y, self.math)
        s["r"] = np.where(sync, r_a, s["r"])
        s["th"] = np.where(sync, th_a, s["th"])
        s["rd"] = np.where(rest, 0.0, s["rd"])
        s["thd"] = np.where(rest, 0.0, s["thd"])

        # What the herder perceives: its target and its partner (about the partner's own side).
        k = self.select(state, config, herder, p.lookahead_s)
        tx, ty = self._relative(state.target_pos[np.arange(state.batch), k], config, herder)
        partner = 1 - herder
        qx, qy = self._relative(state.herder_pos[:, partner], config, partner)
        qv = state.herder_vel[:, partner] * SIGN[partner]
        xi = (2.0 * uniform(state.seed, "dpmp_noise", 2 * state.frame + herder, 2) - 1.0) * p.noise
        r_t, th_t = polar(tx, ty, self.math)
        env = {
            "r_t": r_t, "th_t": th_t,
            "th_j": self.math.atan2(qx, -qy),  # the partner's angle about its own side
            "thd_j": (qx * qv[:, 1] - qy * qv[:, 0]) / np.maximum(qx * qx + qy * qy, 1e-6),
            "xi_r": xi[:, 0], "xi_th": xi[:, 1],
        }

        # Explicit Euler (positions with the old velocities), ``substeps`` per frame.
        h = config.dt / p.substeps
        for _ in range(p.substeps):
            rdd, thdd, bd, omd = self._accelerations(s, env, p)
            s["r"] = s["r"] + h * s["rd"]
            s["th"] = s["th"] + h * s["thd"]
            s["rd"] = s["rd"] + h * rdd
            s["thd"] = s["thd"] + h * thdd
            s["b"] = s["b"] + h * bd
            s["om"] = s["om"] + h * omd
        r = np.maximum(s["r"], 0.0)
        th = np.pi - np.mod(np.pi - s["th"], 2.0 * np.pi)  # wrap into (−π, π]
        s["r"], s["th"] = r, th
        ix, iy = cartesian(r, th, self.math)
        s["ix"] = np.where(waiting, x, ix)
        s["iy"] = np.where(waiting, y, iy)
        sg = SIGN[herder] / config.dt
        cmd = np.empty((state.batch, 2))
        np.multiply(s["ix"] - x, sg, out=cmd[:, 0])
        np.multiply(s["iy"] - y, sg, out=cmd[:, 1])
        return cmd

    def _compiled_act(self, state: WorldState, config: TaskConfig, herder: int,
                      full: bool) -> np.ndarray:
        """``act`` by the compiled kernels: the simplified model (full=False) or the full one
        (full=True, its θ̇³ one numpy ``**`` per substep under cube='power'). The per-world
        memory is updated in place."""
        p = self._herder_params[herder]
        vec = self._kernel_params.get(herder)
        if vec is None:
            vec = self._kernel_params[herder] = _kernel_vector(p)
        k = np.ascontiguousarray(self.select(state, config, herder, p.lookahead_s), np.int64)
        ensure()
        s = self._s
        for key in self._KEYS:  # the numpy path leaves fresh arrays; the kernels write in place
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
        _perceive(hp, np.ascontiguousarray(state.target_pos), k, herder, sg, sgp, region_x,
                  region_y, rel, num, den)
        ang = self.math.atan2(num, den)
        env = np.empty((6, b))
        _prepare(rel, ang, np.ascontiguousarray(state.herder_vel), frame,
                 np.ascontiguousarray(state.seed), herder, sgp, p.resync_tol**2, float(p.noise),
                 s["r"], s["th"], s["rd"], s["thd"], s["ix"], s["iy"], s["delay"], env)
        h = config.dt / p.substeps
        if full and self.cube != "power":
            _coc_substeps(vec, h, p.substeps, s["r"], s["th"], s["rd"], s["thd"], s["b"],
                          s["om"], env)
        elif full:
            for _ in range(p.substeps):
                _coc_substep(vec, h, s["r"], s["th"], s["rd"], s["thd"], s["b"], s["om"], env,
                             s["thd"] ** 3)
        else:
            _simple_substeps(vec, h, p.substeps, s["r"], s["th"], s["rd"], s["thd"], s["b"],
                             s["om"], env)
        cmd = np.empty((b, 2))
        _finish(rel, frame, float(SIGN[herder] / config.dt), s["r"], s["th"], s["ix"],
                s["iy"], s["delay"], cmd, self.arithmetic == "portable")
        return cmd


class DPMPCOC(DPMP):
    """The full DPMP with coupled oscillatory containment (PNAS; MODEL.md §3).

    H = 1 (search & recover) while the selected target's radius r_T ≥ r_c, else H = 0::

        r̈ = −b_r ṙ − ε_r [r − H (r_T + r_min) − (1−H)(r_c + r_min)] + ξ_r
        θ̈ = −b_θ θ̇ − β θ̇³ − γ θ² θ̇ − ω_H² (θ − H θ_T)
             + (1−H)(θ̇ − θ̇_j)[α_c + β_c (θ − θ_j)²] + ξ_θ
        ḃ_θ = −δ [b_θ − α_b (r_T − (r_c + r_min))]
        ω̇ = κ_r (ω_pref − ω) + (1−H) κ_c θ_j θ̇ / √(θ² + θ̇²)

    with ω_H = ω_S&R while H = 1 and ω while H = 0. θ_j, θ̇_j are the partner's angle and
    angular velocity about its own side ([inferred]: the frames of the two herders differ by
    180°, so this is the partner's angle in my frame less π; it keeps the coupling continuous
    when the partner crosses its θ = 0). Integrated with 10 substeps per frame: b_θ grows large
    for far targets and one explicit step of 0.02 s would be unstable.
    """

    name: str = "dpmp-coc"
    default_params: ClassVar[DPMPParams] = DPMPParams(substeps=10)
    CUBES: ClassVar[tuple[str, ...]] = ("power", "product")

    def __init__(self, select: Selector | None = None, cube: str = "product",
                 arithmetic: str = "native", **params: Any) -> None:
        """cube: how the Rayleigh term's θ̇³ is computed. 'product' (the default): θ̇·θ̇·θ̇,
        plain IEEE arithmetic, the same bits on every machine and in the compiled kernel, and
        about 3× faster there at batch 4096. 'power': numpy's ``θ̇ ** 3``, which on x86 with
        AVX-512 is numpy's own SIMD pow, about 100 ns a value for negative θ̇ and a last bit
        that other machines need not share; every recording of ``dpmp-coc`` made before the
        choice existed (its description has no 'cube') used it, and re-runs with it
        (``policies.registry.make_described``). The two differ in the last bit of about 5 % of
        values. A trial is reproducible under either; the choice is part of the model
        (``describe``), not of the machine."""
        if cube not in self.CUBES:
            raise InputError(f"cube={cube!r}: choose one of {self.CUBES}")
        if cube == "power" and arithmetic == "portable":
            raise InputError("cube='power' is numpy's pow, which differs between machines: "
                             "portable arithmetic computes θ̇³ as a product (cube='product')")
        self.cube = cube
        super().__init__(select, arithmetic, **params)

    def describe(self) -> dict[str, Any]:
        """Name, parameters and the θ̇³ arithmetic ('cube'; absent in old recordings: power)."""
        return {**super().describe(), "cube": self.cube}

    def _accelerations(
        self, s: dict[str, np.ndarray], env: dict[str, np.ndarray], p: DPMPParams
    ) -> tuple[np.ndarray, ...]:
        sr = env["r_t"] >= p.r_c  # H = 1
        r_goal = np.where(sr, env["r_t"] + p.r_min, p.r_c + p.r_min)
        rdd = -p.b_r * s["rd"] - p.eps_r * (s["r"] - r_goal) + env["xi_r"]
        omega = np.where(sr, p.omega_sr, s["om"])
        th_goal = np.where(sr, env["th_t"], 0.0)
        dth = s["th"] - env["th_j"]
        coupling = np.where(sr, 0.0, (s["thd"] - env["thd_j"]) * (p.alpha_c + p.beta_c * dth**2))
        cube = s["thd"] ** 3 if self.cube == "power" else s["thd"] * s["thd"] * s["thd"]
        gamma = np.where(sr, p.gamma_recovering, p.gamma)
        thdd = (
            -s["b"] * s["thd"]
            - p.beta * cube
            - gamma * s["th"] ** 2 * s["thd"]
            - omega**2 * (s["th"] - th_goal)
            + coupling
            + env["xi_th"]
        )
        alpha_b = np.where(sr, p.alpha_b_recovering, p.alpha_b)
        bd = -p.delta * (s["b"] - alpha_b * (env["r_t"] - (p.r_c + p.r_min)))
        phase = s["thd"] / np.sqrt(np.maximum(s["th"] ** 2 + s["thd"] ** 2, 1e-18))
        omd = p.kappa_r * (p.omega_pref - s["om"]) + np.where(
            sr, 0.0, p.kappa_c * env["th_j"] * phase
        )
        return rdd, thdd, bd, omd


# ------------------------------------------------------------------ the kernels (numba)
# ``DPMP.act`` and ``DPMPCOC.act`` per world: the same operations in the same order as the
# numpy code above. numpy's ``arctan2`` and ``power`` (SIMD code on AVX-512 that differs from
# the C library in the last bit) stay numpy calls between the compiled parts
# (``herding.portable.atan2`` under portable arithmetic, whose sin and cos are compiled here as
# ``herding.portable``'s scalar kernels): the angles of one frame are taken in one ``arctan2``
# call, and the full model's θ̇³ under cube='power' is one ``power`` call per substep (under
# cube='product' it is θ̇·θ̇·θ̇ in both paths, and all substeps are one compiled loop).
_NOISE = np.uint64(STREAMS["dpmp_noise"])


def _kernel_vector(p: DPMPParams) -> np.ndarray:
    """The DPMPParams numbers the kernels read, computed as the numpy code computes them."""
    return np.array([p.b_r, p.eps_r, p.r_min, p.beta, p.gamma, p.omega_sr**2, p.omega_sr,
                     p.r_c, p.r_c + p.r_min, p.alpha_c, p.beta_c, p.delta, p.alpha_b, p.kappa_r,
                     p.kappa_c, p.omega_pref, p.gamma_recovering, p.alpha_b_recovering],
                    dtype=np.float64)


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
    b_r, eps_r, r_min, beta, gamma, om2 = p[0], p[1], p[2], p[3], p[16], p[5]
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
def _coc_rates(p: np.ndarray, env: np.ndarray, w: int, rw: float, tw: float, rdw: float,
               tdw: float, bw: float, ow: float,
               cube: float) -> tuple[float, float, float, float]:
    """(r̈, θ̈, ḃ_θ, ω̇) of ``DPMPCOC._accelerations`` in world w, given its θ̇³ (cube)."""
    (b_r, eps_r, r_min, beta, gamma, omega_sr, r_c, rcm, alpha_c, beta_c, delta, alpha_b,
     kappa_r, kappa_c, omega_pref, gamma_sr, alpha_b_sr) = (
        p[0], p[1], p[2], p[3], p[4], p[6], p[7], p[8], p[9], p[10], p[11], p[12], p[13],
        p[14], p[15], p[16], p[17])
    r_t, th_t, th_j, thd_j, xi_r, xi_th = (env[0, w], env[1, w], env[2, w], env[3, w],
                                           env[4, w], env[5, w])
    sr = r_t >= r_c
    r_goal = r_t + r_min if sr else rcm
    rdd = -b_r * rdw - eps_r * (rw - r_goal) + xi_r
    omega = omega_sr if sr else ow
    th_goal = th_t if sr else 0.0
    dth = tw - th_j
    coupling = 0.0 if sr else (tdw - thd_j) * (alpha_c + beta_c * (dth * dth))
    thdd = ((-bw) * tdw - beta * cube - (gamma_sr if sr else gamma) * (tw * tw) * tdw
            - (omega * omega) * (tw - th_goal) + coupling + xi_th)
    bd = -delta * (bw - (alpha_b_sr if sr else alpha_b) * (r_t - rcm))
    phase = tdw / np.sqrt(max(tw * tw + tdw * tdw, 1e-18))
    omd = kappa_r * (omega_pref - ow) + (0.0 if sr else kappa_c * th_j * phase)
    return rdd, thdd, bd, omd


@jit
def _coc_substep(p: np.ndarray, h: float, r: np.ndarray, th: np.ndarray, rd: np.ndarray,
                 thd: np.ndarray, b: np.ndarray, om: np.ndarray, env: np.ndarray,
                 cube: np.ndarray) -> None:
    """One substep of the full model and Euler, per world; cube = θ̇³ (numpy's power)."""
    for w in range(r.shape[0]):
        rw, tw, rdw, tdw, bw, ow = r[w], th[w], rd[w], thd[w], b[w], om[w]
        rdd, thdd, bd, omd = _coc_rates(p, env, w, rw, tw, rdw, tdw, bw, ow, cube[w])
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
    for w in range(r.shape[0]):
        rw, tw, rdw, tdw, bw, ow = r[w], th[w], rd[w], thd[w], b[w], om[w]
        for _ in range(substeps):
            rdd, thdd, bd, omd = _coc_rates(p, env, w, rw, tw, rdw, tdw, bw, ow,
                                            tdw * tdw * tdw)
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


@on_warm_up
def _warm_dpmp() -> None:
    """Both models (and so the selection) once on a blank world, in every compiled variant."""
    config = TaskConfig()
    state = blank(config)
    for model in (DPMP(), DPMPCOC(), DPMPCOC(cube="power"), DPMPCOC(arithmetic="portable")):
        for herder in (0, 1):
            model.reset(state, config, herder)
            model.act(state, config, herder)
