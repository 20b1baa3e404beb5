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
b_θ and a coupling to the partner (see the class docstring). θ − θ_T is not wrapped: a herder
goes round by its own side, never across the partner's.

With numba installed both models run as compiled loops (``policies.fast``), bit for bit the
same as the numpy code here, which is the reference.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np

from herding import kernels
from herding.config import TaskConfig
from herding.frames import SIGN, cartesian, polar
from herding.portable import NATIVE, PORTABLE
from herding.rng import uniform
from herding.world import WorldState
from policies import fast  # noqa: F401 (registers the compiled kernels and their warm-up)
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

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v):
                raise ValueError(f"DPMP parameter {f.name}={v!r} must be finite")
        if self.substeps < 1:
            raise ValueError(f"DPMP parameter substeps={self.substeps!r} must be >= 1")
        if not 0 <= self.delay_min_s <= self.delay_max_s:
            raise ValueError(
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
            raise ValueError(f"arithmetic={arithmetic!r}: choose native or portable")
        self.arithmetic = arithmetic
        self.math = PORTABLE if arithmetic == "portable" else NATIVE
        self.select = select or select_target
        known = {f.name for f in fields(DPMPParams)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ValueError(f"unknown {self.name} parameter(s): {', '.join(unknown)}")
        self.params = replace(self.default_params, **params)
        self._s: dict[str, np.ndarray] = {}
        self._kernel_params: np.ndarray | None = None

    def describe(self) -> dict[str, Any]:
        """Name, parameters and arithmetic, for recordings and summaries."""
        return {"name": self.name, "params": asdict(self.params), "arithmetic": self.arithmetic}

    # ------------------------------------------------------------------ per-world memory
    _KEYS: ClassVar[tuple[str, ...]] = ("r", "th", "rd", "thd", "b", "om", "ix", "iy", "delay")

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """Start the oscillator at the herder's actual position, at rest, with a new delay."""
        p = self.params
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

    @staticmethod
    def _relative(pos: np.ndarray, config: TaskConfig, herder: int) -> tuple[np.ndarray, ...]:
        """World positions (B, 2) → own-frame offsets (x, y) from the region centre, m."""
        sg = SIGN[herder]
        return (pos[:, 0] - config.region_x) * sg, (pos[:, 1] - config.region_y) * sg

    # ------------------------------------------------------------------ the dynamics
    def _accelerations(
        self, s: dict[str, np.ndarray], env: dict[str, np.ndarray]
    ) -> tuple[np.ndarray | float, ...]:
        """(r̈, θ̈, ḃ_θ, ω̇) of the simplified model: S&R only, b_θ and ω constant."""
        p = self.params
        thd = s["thd"]
        rdd = -p.b_r * s["rd"] - p.eps_r * (s["r"] - env["r_t"] - p.r_min) + env["xi_r"]
        thdd = (
            -(s["b"] + p.beta * thd * thd + p.gamma * s["th"] ** 2) * thd
            - p.omega_sr**2 * (s["th"] - env["th_t"])
            + env["xi_th"]
        )
        return rdd, thdd, 0.0, 0.0

    def _kernel(self, state: WorldState) -> bool | None:
        """Which compiled model runs this frame: False (simplified), True (full), None (the
        numpy code: no numba, a subclass with its own dynamics, or unusual dtypes)."""
        if kernels.active() != "numba":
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
        p = self.params
        s = self._s
        full = self._kernel(state)
        if full is not None:
            from policies import fast

            if self._kernel_params is None:
                self._kernel_params = fast.params_vector(p)
            k = self.select(state, config, herder, p.lookahead_s)
            return fast.dpmp_act(self, state, config, herder, np.asarray(k), full,
                                 self.cube == "power")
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
            rdd, thdd, bd, omd = self._accelerations(s, env)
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
            raise ValueError(f"cube={cube!r}: choose one of {self.CUBES}")
        if cube == "power" and arithmetic == "portable":
            raise ValueError("cube='power' is numpy's pow, which differs between machines: "
                             "portable arithmetic computes θ̇³ as a product (cube='product')")
        self.cube = cube
        super().__init__(select, arithmetic, **params)

    def describe(self) -> dict[str, Any]:
        """Name, parameters and the θ̇³ arithmetic ('cube'; absent in old recordings: power)."""
        return {**super().describe(), "cube": self.cube}

    def _accelerations(
        self, s: dict[str, np.ndarray], env: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, ...]:
        p = self.params
        sr = env["r_t"] >= p.r_c  # H = 1
        r_goal = np.where(sr, env["r_t"] + p.r_min, p.r_c + p.r_min)
        rdd = -p.b_r * s["rd"] - p.eps_r * (s["r"] - r_goal) + env["xi_r"]
        omega = np.where(sr, p.omega_sr, s["om"])
        th_goal = np.where(sr, env["th_t"], 0.0)
        dth = s["th"] - env["th_j"]
        coupling = np.where(sr, 0.0, (s["thd"] - env["thd_j"]) * (p.alpha_c + p.beta_c * dth**2))
        cube = s["thd"] ** 3 if self.cube == "power" else s["thd"] * s["thd"] * s["thd"]
        thdd = (
            -s["b"] * s["thd"]
            - p.beta * cube
            - p.gamma * s["th"] ** 2 * s["thd"]
            - omega**2 * (s["th"] - th_goal)
            + coupling
            + env["xi_th"]
        )
        bd = -p.delta * (s["b"] - p.alpha_b * (env["r_t"] - (p.r_c + p.r_min)))
        phase = s["thd"] / np.sqrt(np.maximum(s["th"] ** 2 + s["thd"] ** 2, 1e-18))
        omd = p.kappa_r * (p.omega_pref - s["om"]) + np.where(
            sr, 0.0, p.kappa_c * env["th_j"] * phase
        )
        return rdd, thdd, bd, omd
