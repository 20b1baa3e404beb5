"""The hybrid DPMP–DRL agents of the paper (§3.3): what the network sees and how it moves.

**DRL target selection (TS)**, ``TargetSelection``: every 15 frames (0.3 s) the network picks
which target to pursue (Discrete(T)); a DPMP moves the herder towards it.
Observation (4·(2+T) values, 24 for 4 targets): position and velocity of the herder itself, its
partner and every target, in the herder's own frame (``herding.envs.observation.observe``),
each divided by its bound (field half-size, speed limits) so that all lie in [−1, 1].

**DRL action dynamics (AD)**, ``ActionDynamics``: every 5 frames (0.1 s) the S&R heuristic picks
the target and the network moves the herder: action (a_r, a_θ) ∈ [−1, 1]² is a displacement
(Δr, Δθ) = (a_r · max_dr, a_θ · max_dtheta) of its polar position about the centre, reached at
constant velocity over the 5 frames (the world clips the speed to 1 m/s per axis).
Observation (12): the selected target, the herder and its partner (x, y, vx, vy each), own
frame, scaled as for TS.

**End-to-end DRL (E2E)**, ``EndToEnd``: the paper's point of contrast, one network and no
DPMP or heuristic. Every 5 frames (0.1 s) the network reads TS's full observation and sets the
herder's velocity: action (a_x, a_y) ∈ [−1, 1]² × the speed limit per axis, in the herder's own
frame, held for the 5 frames. [inferred]: the paper does not describe its end-to-end network.

Reward (all, per herder): the paper's per-frame reward summed over the frames of a decision.

``HybridController`` runs a trained network with any of these decision models as an ordinary
controller (evaluation, co-play, the partner of another learner). Two documented options:

- **decision rule** ``decision``: ``"argmax"`` (the most likely action: the most probable
  target for TS, the mean displacement or velocity for AD and E2E) or ``"sampled"`` (an action
  drawn from the network's distribution, from the trial's own counter-based random numbers, so
  a sampled trial is as reproducible as any other). The registry's ``ts``, ``ad`` and ``e2e``
  decide by argmax; ``ts-sampled``, ``ad-sampled`` and ``e2e-sampled`` sample.
- **start delay** ``delay_min_s``, ``delay_max_s``: the herder rests U(min, max) s before its
  first decision. AD and E2E wait U(0.3, 1.2) s like the DPMP (PNAS code); TS waits through its
  own DPMP, so its controller adds none (0, 0). Both options are recorded in ``describe()``;
  a recording made before they were recorded (issue 13) ran by argmax with no delay
  (``recorded_params``).
- **arithmetic** ``arithmetic``: ``"portable"`` (the default: the network in float64 by
  ``policies.netmath.PortableMLP``, and AD's polar displacement, TS's DPMP mover and the
  sampled draws by ``herding.portable``, so a decision is the same bits on every machine) or
  ``"native"`` (SB3's float32 torch network and numpy's functions, as the CPU dispatches them:
  what every recording made before issue 19 used, and what training uses).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, cast

import gymnasium as gym
import numpy as np

from herding.config import TaskConfig
from herding.envs.observation import observation_bounds, observe
from herding.errors import InputError
from herding.frames import SIGN, cartesian, polar
from herding.portable import NATIVE, PORTABLE, Math
from herding.rng import uniform
from herding.world import WorldState, take
from policies.dpmp import DPMP
from policies.netmath import ARITHMETICS, PortableMLP, softmax
from policies.sb3zip import Actor, Unsupported, read_actor
from policies.selection import select_target

__all__ = [
    "ARITHMETICS",
    "DECISIONS",
    "METHODS",
    "OPTIONS",
    "ActionDynamics",
    "EndToEnd",
    "HybridController",
    "ModelError",
    "TargetSelection",
    "card_path",
    "make_decision_model",
    "recorded_params",
    "trained_dir",
]

class ModelError(InputError):
    """A model file or its card is missing, corrupt, or does not fit the task."""


def trained_dir() -> Path:
    """The folder of the shipped agents (the ``trained`` package's data: ts.zip, ad.zip and
    their cards), found through importlib.resources in a checkout or any install."""
    folder = resources.files("trained")
    if not isinstance(folder, Path):  # e.g. a zipped install: SB3 loads from a real file
        raise ModelError(f"the shipped agents are not in a folder on disk ({folder!r})")
    return folder


TRAINED = trained_dir()
"""Where the shipped agents live: trained/ts.zip, trained/ad.zip and their cards."""


def _row_blocks(state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
    """(B, 2 + T, 4) own-frame [x, y, vx, vy] rows (self, partner, targets), scaled to ±1."""
    high = observation_bounds(config)[1]
    obs = observe(state, config, herder) / high
    return cast(np.ndarray, obs.reshape(state.batch, -1, 4))


class TargetSelection:
    """TS: the network picks the target every 15 frames; a DPMP herder pursues it."""

    method: ClassVar[str] = "ts"
    frames_per_decision: int = 15

    def __init__(self, config: TaskConfig, math: Math = NATIVE, **dpmp_params: Any) -> None:
        d = 4 * (2 + config.n_targets)
        self.math = math
        """The mover's angles and sines (its decision, a target index, needs none)."""
        self.observation_space: gym.spaces.Box = gym.spaces.Box(-1.0, 1.0, (d,), np.float32)
        self.action_space: gym.spaces.Space[Any] = gym.spaces.Discrete(config.n_targets)
        self.choice = np.zeros(0, dtype=np.int64)
        self.mover = DPMP(select=lambda state, cfg, h, look: self.choice,
                          arithmetic=math.name, **dpmp_params)

    def reset(self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray) -> None:
        """Restart the DPMP; until the first decision the heuristic's target is pursued."""
        if self.choice.shape[0] != state.batch:
            self.choice = np.zeros(state.batch, dtype=np.int64)
            mask = np.ones(state.batch, dtype=bool)
        self.mover.reset(state, config, herder, mask)
        self.choice = np.where(mask, select_target(state, config, herder), self.choice)

    def observe(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """(B, 24) for 4 targets: self, partner, targets; own frame, scaled to ±1."""
        return _row_blocks(state, config, herder).reshape(state.batch, -1)

    def decide(
        self, state: WorldState, config: TaskConfig, herder: int, action: Any,
        mask: np.ndarray | None = None,
    ) -> None:
        """The target index (B,) for the coming 15 frames (only where ``mask``, if given)."""
        choice = np.asarray(action).reshape(state.batch).astype(np.int64)
        choice = np.clip(choice, 0, config.n_targets - 1)
        self.choice = choice if mask is None else np.where(mask, choice, self.choice)

    def command(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """The DPMP's velocity towards the chosen target."""
        return self.mover.act(state, config, herder)

    def memory(self) -> tuple[np.ndarray, ...]:
        """The chosen targets (B,), then the mover's oscillators."""
        return (self.choice, *self.mover.memory())

    def set_memory(self, memory: tuple[np.ndarray, ...]) -> None:
        """Take another batch's choices and oscillators as these."""
        self.choice = memory[0]
        self.mover.set_memory(memory[1:])


@dataclass(frozen=True)
class _ADLimits:
    max_dr: float = 0.1
    """Largest radial displacement per decision, m (= 1 m/s over 0.1 s). [inferred]"""
    max_dtheta: float = 0.5
    """Largest angular displacement per decision, rad. [inferred]"""


class ActionDynamics:
    """AD: the heuristic picks the target; the network moves the herder every 5 frames."""

    method: ClassVar[str] = "ad"
    frames_per_decision: int = 5
    limits = _ADLimits()

    def __init__(self, config: TaskConfig, math: Math = NATIVE) -> None:
        self.math = math
        """The atan2, sin and cos of the polar displacement."""
        self.observation_space: gym.spaces.Box = gym.spaces.Box(-1.0, 1.0, (12,), np.float32)
        self.action_space: gym.spaces.Space[Any] = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.velocity = np.zeros((0, 2))

    def reset(self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray) -> None:
        """The herder rests until its first decision."""
        if self.velocity.shape[0] != state.batch:
            self.velocity = np.zeros((state.batch, 2))
        self.velocity[mask] = 0.0

    def observe(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """(B, 12): self, partner, the heuristic's target; own frame, scaled to ±1."""
        rows = _row_blocks(state, config, herder)
        k = select_target(state, config, herder)
        target = rows[np.arange(state.batch), 2 + k]
        return np.concatenate([rows[:, 0], rows[:, 1], target], 1)

    def decide(
        self, state: WorldState, config: TaskConfig, herder: int, action: Any,
        mask: np.ndarray | None = None,
    ) -> None:
        """Turn (a_r, a_θ) into the constant velocity that makes the displacement in 5 frames
        (only where ``mask``, if given)."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(state.batch, 2), -1.0, 1.0)
        a = np.where(np.isfinite(a), a, 0.0)
        sign = SIGN[herder]
        dx = (state.herder_pos[:, herder, 0] - config.region_x) * sign
        dy = (state.herder_pos[:, herder, 1] - config.region_y) * sign
        r, th = polar(dx, dy, self.math)
        gx, gy = cartesian(np.maximum(r + a[:, 0] * self.limits.max_dr, 0.0),
                           th + a[:, 1] * self.limits.max_dtheta, self.math)
        span = self.frames_per_decision * config.dt
        velocity = np.stack([(gx - dx) * sign / span, (gy - dy) * sign / span], -1)
        self.velocity = velocity if mask is None else np.where(mask[:, None], velocity,
                                                              self.velocity)

    def command(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """The velocity set at the last decision."""
        return self.velocity

    def memory(self) -> tuple[np.ndarray, ...]:
        """The velocity (B, 2) set at each world's last decision."""
        return (self.velocity,)

    def set_memory(self, memory: tuple[np.ndarray, ...]) -> None:
        """Take another batch's velocities as these."""
        (self.velocity,) = memory


class EndToEnd:
    """E2E: the network sets the herder's velocity every 5 frames from the full observation."""

    method: ClassVar[str] = "e2e"
    frames_per_decision: int = 5

    def __init__(self, config: TaskConfig, math: Math = NATIVE) -> None:
        d = 4 * (2 + config.n_targets)
        self.math = math  # its decision is a scaled velocity: no elementary function
        self.observation_space: gym.spaces.Box = gym.spaces.Box(-1.0, 1.0, (d,), np.float32)
        self.action_space: gym.spaces.Space[Any] = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.velocity = np.zeros((0, 2))

    def reset(self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray) -> None:
        """The herder rests until its first decision."""
        if self.velocity.shape[0] != state.batch:
            self.velocity = np.zeros((state.batch, 2))
        self.velocity[mask] = 0.0

    def observe(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """(B, 24) for 4 targets: TS's observation (self, partner, targets), scaled to ±1."""
        return _row_blocks(state, config, herder).reshape(state.batch, -1)

    def decide(
        self, state: WorldState, config: TaskConfig, herder: int, action: Any,
        mask: np.ndarray | None = None,
    ) -> None:
        """Turn (a_x, a_y) into the world-frame velocity ±1 m/s per axis (only where ``mask``)."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(state.batch, 2), -1.0, 1.0)
        a = np.where(np.isfinite(a), a, 0.0)
        velocity = a * config.herder_max_speed * SIGN[herder]
        self.velocity = velocity if mask is None else np.where(mask[:, None], velocity,
                                                              self.velocity)

    def command(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """The velocity set at the last decision."""
        return self.velocity

    def memory(self) -> tuple[np.ndarray, ...]:
        """The velocity (B, 2) set at each world's last decision."""
        return (self.velocity,)

    def set_memory(self, memory: tuple[np.ndarray, ...]) -> None:
        """Take another batch's velocities as these."""
        (self.velocity,) = memory


METHODS: dict[str, type[TargetSelection | ActionDynamics | EndToEnd]] = {
    "ts": TargetSelection, "ad": ActionDynamics, "e2e": EndToEnd}

DECISIONS = ("argmax", "sampled")
"""The decision rules of a trained network (see the module docstring)."""

OPTIONS = ("decision", "delay_min_s", "delay_max_s", "arithmetic")
"""A trained agent's options (``HybridController``), recorded under its ``params``."""

START_DELAY_S: dict[str, tuple[float, float]] = {
    "ts": (0.0, 0.0), "ad": (0.3, 1.2), "e2e": (0.3, 1.2)}
"""Each method's start delay U(min, max), s: the DPMP's (PNAS code) for AD and E2E; TS's
DPMP mover has its own, so its controller adds none."""


def make_decision_model(method: str, config: TaskConfig, math: Math = NATIVE,
                        ) -> TargetSelection | ActionDynamics | EndToEnd:
    """The decision model of ``method`` ('ts', 'ad' or 'e2e') for ``config``, its elementary
    functions from ``math`` (``herding.portable``)."""
    try:
        return METHODS[method](config, math=math)
    except KeyError:
        raise InputError(f"unknown method {method!r}; choose one of "
                         f"{', '.join(METHODS)}") from None


def recorded_params(driver: dict[str, Any]) -> dict[str, Any]:
    """The options a recorded trained network ran with, to rebuild it: its ``params``
    (``describe``); one recorded before they were (issue 13) decided by argmax with no start
    delay, and one recorded before the arithmetic was (issue 19) computed natively."""
    params = dict(driver.get("params", {"decision": "argmax", "delay_min_s": 0.0,
                                        "delay_max_s": 0.0}))
    params.setdefault("arithmetic", "native")
    return params


def card_path(model_path: Path) -> Path:
    """The model card beside a model zip: NAME.zip → NAME.card.json."""
    return model_path.with_suffix(".card.json")


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file (the card records the zip's, to catch a mismatched pair)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _load_card(model_path: Path) -> dict[str, Any]:
    path = card_path(model_path)
    if not path.exists():
        raise ModelError(f"{model_path}: its model card {path.name} is missing")
    try:
        card: dict[str, Any] = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ModelError(f"{path}: not a readable model card ({err})") from None
    for key in ("method", "n_targets", "sha256"):
        if key not in card:
            raise ModelError(f"{path}: the card has no {key!r}")
    if card["sha256"] != file_sha256(model_path):
        raise ModelError(f"{path}: the card does not match {model_path.name} (sha256 differs)")
    return card


class HybridController:
    """A trained TS, AD or E2E network driving one herder slot, as an ordinary controller.

    ``HybridController.load(path)`` reads a model zip with its card beside it (or the name of a
    shipped agent, 'ts', 'ad' or 'e2e'): in portable arithmetic only its actor's weights,
    without torch or SB3 (``policies.sb3zip``), else the SB3 policy. The constructor takes
    an SB3 policy already in memory (as training's periodic evaluation does) or an
    ``Actor``. ``decision``: 'argmax' or 'sampled';
    ``delay_min_s``/``delay_max_s``: the start delay, s (default: the method's,
    ``START_DELAY_S``); ``arithmetic``: 'portable' or 'native'. See the module docstring.
    """

    def __init__(self, policy: Any, method: str, name: str, card: dict[str, Any] | None = None,
                 path: Path | None = None, decision: str = "argmax",
                 delay_min_s: float | None = None, delay_max_s: float | None = None,
                 arithmetic: str = "portable") -> None:
        if method not in METHODS:
            raise ModelError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
        if decision not in DECISIONS:
            raise InputError(f"decision={decision!r}: choose one of {', '.join(DECISIONS)}")
        if arithmetic not in ARITHMETICS:
            raise InputError(f"arithmetic={arithmetic!r}: choose one of {', '.join(ARITHMETICS)}")
        lo, hi = START_DELAY_S[method]
        lo = lo if delay_min_s is None else float(delay_min_s)
        hi = hi if delay_max_s is None else float(delay_max_s)
        if not 0 <= lo <= hi:
            raise InputError(f"start delay must satisfy 0 <= delay_min_s <= delay_max_s, "
                             f"got {lo!r}, {hi!r}")
        if isinstance(policy, Actor) and arithmetic != "portable":
            raise InputError("an Actor read without torch decides in portable arithmetic only")
        if getattr(policy, "use_sde", False) and decision == "sampled" and (
                arithmetic == "portable"):
            raise InputError("a model that explored by gSDE (sde_sample_freq) samples in "
                             "native arithmetic only (its noise depends on the state)")
        self.policy = policy
        self.method = method
        self.name = name
        self.card = card or {}
        self.path = path
        self.decision = decision
        self.delay_s = (lo, hi)
        self.arithmetic = arithmetic
        self.math = PORTABLE if arithmetic == "portable" else NATIVE
        self._net: PortableMLP | None = None
        self.model: TargetSelection | ActionDynamics | EndToEnd | None = None
        self._next = np.zeros(0, dtype=np.int64)

    @classmethod
    def load(cls, path: str | Path, expect_method: str | None = None,
             **options: Any) -> HybridController:
        """Load a model zip and check it against its card; ModelError names what is wrong.
        ``options``: ``OPTIONS`` (see the class)."""
        p = TRAINED / f"{path}.zip" if str(path) in METHODS else Path(path)
        if not p.exists():
            raise ModelError(f"{p}: no such model file")
        card = _load_card(p)
        method = card["method"]
        if method not in METHODS:
            raise ModelError(f"{card_path(p)}: unknown method {method!r}")
        if expect_method is not None and method != expect_method:
            raise ModelError(f"{p}: a {method!r} model, not {expect_method!r}")
        name = str(path) if str(path) in METHODS else p.stem
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown:
            raise TypeError(f"{name} takes {', '.join(OPTIONS)}, not {', '.join(unknown)}")
        policy: Any = None
        try:
            if options.get("arithmetic", "portable") == "portable":
                try:
                    policy = read_actor(p)
                except Unsupported:
                    pass  # another network: SB3 reads it
            if policy is None:
                from stable_baselines3 import PPO

                policy = PPO.load(p, device="cpu").policy
                policy.set_training_mode(False)
        except Exception as err:  # a corrupt zip raises many kinds of error
            raise ModelError(f"{p}: cannot load the model ({type(err).__name__}: {err})") from None
        expected = make_decision_model(method, _card_config(card)).observation_space.shape
        if _observations(policy) != expected:
            raise ModelError(f"{p}: the network reads {_observations(policy)} values, "
                             f"a {method!r} model for {card['n_targets']} targets reads {expected}")
        return cls(policy, method, name, card, p, **options)

    def describe(self) -> dict[str, Any]:
        """Name, file, card fields and the options (``params``), for recordings and
        summaries."""
        return {"name": self.name, "path": str(self.path) if self.path else None,
                "method": self.method, "sha256": self.card.get("sha256"),
                "steps": self.card.get("steps"),
                "params": {"decision": self.decision, "delay_min_s": self.delay_s[0],
                           "delay_max_s": self.delay_s[1], "arithmetic": self.arithmetic}}

    def _check(self, config: TaskConfig,
               model: TargetSelection | ActionDynamics | EndToEnd) -> None:
        where = self.path or self.name
        if _observations(self.policy) != model.observation_space.shape:
            raise ModelError(
                f"{where}: the network reads {_observations(self.policy)} observations, "
                f"the task gives {model.observation_space.shape} ({config.n_targets} targets)"
            )

    def reset(
        self, state: WorldState, config: TaskConfig, herder: int, mask: np.ndarray | None = None
    ) -> None:
        """Start afresh; the first decision is taken at the next ``act``."""
        if self.model is None or mask is None or self._next.shape[0] != state.batch:
            self.model = make_decision_model(self.method, config, self.math)
            self._check(config, self.model)
            self._next = np.zeros(state.batch, dtype=np.int64)
            mask = np.ones(state.batch, dtype=bool)
        self.model.reset(state, config, herder, mask)
        lo, hi = self.delay_s
        first = state.frame
        if hi > 0:
            u = uniform(state.seed, "agent_delay", herder, 1)[:, 0]
            first = state.frame + np.round((lo + (hi - lo) * u) / config.dt).astype(np.int64)
        self._next = np.where(mask, first, self._next)

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """Decide where a world's decision is due (every 15 or 5 frames), then move."""
        if self.model is None:
            raise RuntimeError("reset() the controller before act()")
        due = state.frame >= self._next
        if due.all() or (due.any() and self.arithmetic != "portable"):
            obs = self.model.observe(state, config, herder)
            action = self._actions(obs, state, herder)
            self.model.decide(state, config, herder, action, mask=None if due.all() else due)
        elif due.any():  # only the worlds due: portable sums do not depend on the batch size
            worlds = np.flatnonzero(due)
            some = take(state, worlds)
            part = self._actions(self.model.observe(some, config, herder), some, herder)
            action = np.zeros((state.batch, *part.shape[1:]), part.dtype)
            action[worlds] = part
            self.model.decide(state, config, herder, action, mask=due)
        if due.any():
            self._next = np.where(due, state.frame + self.model.frames_per_decision, self._next)
        return self.model.command(state, config, herder)

    def batch_key(self) -> tuple[object, ...] | None:
        """Controllers of one network (its file's sha256), method, decision rule, delay,
        mover (TS's DPMP) and portable arithmetic compute every world alike
        (``herding.drivers.Batchable``); native arithmetic, None (torch's sums depend on the
        batch size)."""
        if self.arithmetic != "portable" or self.model is None:
            return None
        weights = self.card.get("sha256") or id(self.policy)
        mover = self.model.mover.dynamics_key() if isinstance(self.model, TargetSelection) \
            else None  # TS's DPMP may be another (``ts-fit``'s fitted one)
        return (type(self), type(self.model), self.method, weights, self.decision, self.delay_s,
                mover)

    def memory(self) -> tuple[np.ndarray, ...]:
        """Each world's next decision frame, then its decision model's memory."""
        if self.model is None:
            raise RuntimeError("reset() the controller before memory()")
        return (self._next, *self.model.memory())

    def set_memory(self, memory: tuple[np.ndarray, ...]) -> None:
        """Take another batch's schedule and decision memory as this one's."""
        if self.model is None:
            raise RuntimeError("reset() the controller before set_memory()")
        self._next = memory[0]
        self.model.set_memory(memory[1:])

    def _actions(self, obs: np.ndarray, state: WorldState, herder: int) -> np.ndarray:
        """(B, ...) actions by the decision rule: the most likely action, or one drawn by
        inverse transform (TS) or Box–Muller (AD, E2E) from the trial's own uniforms."""
        if self.arithmetic == "portable":
            out = self._portable_net()(obs)
            if self.decision == "argmax":
                return cast(np.ndarray, np.argmax(out, 1) if self.method == "ts"
                            else np.clip(out, -1.0, 1.0))
            probs = softmax(out) if self.method == "ts" else None
            if probs is None:
                mean, std = out, self.math.exp(self._log_std())
        else:
            import torch

            with torch.no_grad():
                if self.decision == "argmax":
                    return cast(np.ndarray, self.policy.predict(obs, deterministic=True)[0])
                dist = self.policy.get_distribution(torch.as_tensor(obs)).distribution
            probs = dist.probs.numpy().astype(np.float64) if self.method == "ts" else None
            if probs is None:
                mean = dist.mean.numpy().astype(np.float64)
                std = dist.stddev.numpy().astype(np.float64)
        counter = state.frame.astype(np.int64) * 2 + herder
        if probs is not None:
            u = uniform(state.seed, "agent_decision", counter, 1)
            return cast(
                np.ndarray, np.minimum((np.cumsum(probs, 1) < u).sum(1), probs.shape[1] - 1))
        u = uniform(state.seed, "agent_decision", counter, 2 * mean.shape[1])
        k = mean.shape[1]
        z = np.sqrt(-2.0 * self.math.log1p(-u[:, :k])) * self.math.cos(2.0 * np.pi * u[:, k:])
        return cast(np.ndarray, mean + std * z)

    def _portable_net(self) -> PortableMLP:
        """The actor (hidden layers and action head) as a ``PortableMLP``, built once."""
        if self._net is None:
            self._net = (self.policy.net if isinstance(self.policy, Actor) else
                         PortableMLP.from_torch([*self.policy.mlp_extractor.policy_net,
                                                 self.policy.action_net]))
        return self._net

    def _log_std(self) -> np.ndarray:
        """(n,) the Gaussian's log standard deviations, float64 (AD, E2E)."""
        if isinstance(self.policy, Actor):
            return cast(np.ndarray, self.policy.log_std)  # None only for TS, which has none
        return cast(np.ndarray, self.policy.log_std.detach().numpy().astype(np.float64))


def _observations(policy: Any) -> tuple[int, ...]:
    """The shape of one observation the network reads (an SB3 policy or an ``Actor``)."""
    if isinstance(policy, Actor):
        return (policy.observations,)
    return tuple(policy.observation_space.shape)


def _card_config(card: dict[str, Any]) -> TaskConfig:
    """The task a card was trained for (the paper's, with its target count)."""
    from herding.config import preset

    return preset("paper", n_targets=int(card["n_targets"]))
