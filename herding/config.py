"""The task's numbers: one frozen, validated dataclass and the named presets.

Every value of ``shared/design/MODEL.md`` §1–2 is a named field here, in SI units (metres,
seconds, m/s). Values marked [inferred] in MODEL.md are documented as such below; they are
choices where the sources are silent, kept as parameters and never tuned toward a result.

Coordinates: x along the field's long axis, y along its short axis, origin at the field centre.
Herder 0 starts at the bottom (y < 0), herder 1 at the top.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from herding.errors import InputError

__all__ = ["PRESETS", "ConfigError", "TaskConfig", "preset"]


class ConfigError(InputError):
    """A configuration value is invalid; the message names the field and the value."""


INSIDE_RULES = ("touching", "centre")
CONTACT_MODELS = ("inelastic", "none")
SPAWN_LAYOUTS = ("uniform", "hexagon")


@dataclass(frozen=True)
class TaskConfig:
    """Everything that defines a herding trial, apart from the seed.

    Field groups follow MODEL.md: the task (§1), the target law (§2) and the curriculum knobs.
    """

    # --- the task (MODEL.md §1) ---
    dt: float = 0.02
    """Simulation step, s (50 Hz; paper §4.1)."""
    field_width: float = 1.8
    """Field extent along x, m; walls at x = ±field_width/2 block all agents."""
    field_height: float = 1.0
    """Field extent along y, m; walls at y = ±field_height/2."""
    n_herders: int = 2
    """Herders (HAs). The models and environments are written for 2."""
    herder_diameter: float = 0.03
    """Herder disc diameter, m (lab data)."""
    herder_max_speed: float = 1.0
    """Herder speed limit per axis, m/s (paper §4.1): commands are clipped to ±this on x and y."""
    herder_start_y: float = 0.25
    """|y| of the herders' start, m: herder 0 at (0, −this), herder 1 at (0, +this).
    [inferred] mid-way between centre and wall in the paper's preset."""
    n_targets: int = 4
    """Targets (TAs): 3–7 in the tasks, 2 in the first stage of the AD curriculum."""
    target_diameter: float = 0.025
    """Target disc diameter, m (lab data)."""
    spawn_layout: str = "uniform"
    """'uniform': targets uniform in ±spawn_half_x × ±spawn_half_y around the region centre
    (paper §4.1); 'hexagon': one at the region centre and the rest on a hexagon of radius
    spawn_hexagon_radius (PNAS Exp. 1, a gathered herd)."""
    spawn_half_x: float = 0.6
    """Half-width of the uniform spawn area along x, m (paper §4.1)."""
    spawn_half_y: float = 0.3
    """Half-height of the uniform spawn area along y, m (paper §4.1)."""
    spawn_hexagon_radius: float = 0.096
    """Radius of the hexagon spawn, m (PNAS Exp. 1)."""
    region_x: float = 0.0
    """Containment region centre x, m."""
    region_y: float = 0.0
    """Containment region centre y, m."""
    region_radius: float = 0.096
    """Containment region radius, m. [inferred] the lab's constant in every table-top version."""
    inside_rule: str = "touching"
    """'touching': a target is inside when its disc touches the circle (centre within
    region_radius + target radius; agrees with the lab's per-frame flag on 99.9 % of frames);
    'centre': its centre is within region_radius."""
    success_hold_s: float = 10.0
    """Success: all targets inside continuously for this long, s (paper §4.1)."""
    trial_length_s: float = 90.0
    """A trial that has not succeeded by then fails, s (paper §4.1)."""
    end_on_success: bool = True
    """End the trial at success (the paper). False: run the full trial_length_s and measure
    containment (PNAS Exp. 1's task of keeping a gathered herd contained)."""

    # --- the target law (MODEL.md §2) ---
    repulsion_distance: float = 0.12
    """d_c: a herder repels a target within this distance, m (PNAS code)."""
    repulsion_gain: float = 6.0
    """Gain on the summed repulsion vector R (PNAS code)."""
    repulsion_force_max: float = 30.0
    """Norm cap of the repulsive force (PNAS `RepulsionForceMax`)."""
    random_step: float = 0.5
    """Each step the random force gains u ~ U(−random_step, random_step)² (PNAS code)."""
    random_force_max: float = 10.0
    """Norm cap of the random-walk force (PNAS code)."""
    random_scale: float = 1.0
    """Curriculum knob: multiplies the random-walk increment (paper: 0.25 → 0.5 → 1)."""
    force_scale: float = 0.6
    """The PNAS law's factor on the force before it is applied."""
    rolling_factor: float = 5.0 / 7.0
    """k_roll: a rolling solid sphere gets 5/7 of a sliding body's acceleration (Unity physics)."""
    target_max_speed: float = 0.0875
    """Target speed cap, m/s = 7 rad/s (Unity's default max angular velocity) × 0.0125 m.
    [inferred] from the lab's human trials (free targets cruise at p50 0.080, p95 0.090 m/s)."""
    contact_model: str = "inelastic"
    """'inelastic': targets are hard discs that collide perfectly inelastically (Unity's default
    bounciness 0); 'none': targets pass through each other (for the sensitivity study)."""
    contact_friction: float = 0.0
    """μ, Coulomb friction between touching targets, for the 'inelastic' model. The lab's
    targets were Unity spheres rolling on the floor: where two touch, their surfaces slip
    past each other sideways (the discs' relative tangential velocity) and, from their spin,
    vertically (by the sum of their velocities along the line of centres: a pushed pair
    rolling the same way slips most); friction opposes that slip, changing each sphere's
    velocity by at most μ times the contact's normal change (the normal force and friction
    both reach a rolling sphere's velocity through k_roll, so their ratio is μ). It slows or
    stops the slip, never reverses it, and adds no energy. 0: frictionless discs, the world's
    physics before 2026-12-21 (every recording re-runs). [inferred] Unity's default friction
    is 0.6 (whether the lab's software kept it is not known); ``herding calibrate``'s
    contained targets measure what matches, docs/results.md "Contained targets"."""
    contact_iterations: int = 1
    """Passes of the pairwise contact solver per step; overlap left by one pass is resolved
    on the next step. [inferred] a numerical choice."""

    def __post_init__(self) -> None:
        self._validate()

    # ------------------------------------------------------------------ derived values
    @property
    def half_width(self) -> float:
        """Half of field_width, m."""
        return self.field_width / 2.0

    @property
    def half_height(self) -> float:
        """Half of field_height, m."""
        return self.field_height / 2.0

    @property
    def target_radius(self) -> float:
        """Target disc radius, m."""
        return self.target_diameter / 2.0

    @property
    def herder_radius(self) -> float:
        """Herder disc radius, m."""
        return self.herder_diameter / 2.0

    @property
    def inside_radius(self) -> float:
        """Distance from the region centre within which a target's centre counts as inside, m."""
        if self.inside_rule == "touching":
            return self.region_radius + self.target_radius
        return self.region_radius

    @property
    def trial_frames(self) -> int:
        """Frames in a full trial."""
        return round(self.trial_length_s / self.dt)

    @property
    def success_frames(self) -> int:
        """Consecutive all-inside frames that make a success."""
        return round(self.success_hold_s / self.dt)

    # ------------------------------------------------------------------ conversion
    def replace(self, **changes: Any) -> TaskConfig:
        """A copy with some fields changed (validated); unknown names raise ConfigError."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ConfigError(f"unknown config field(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-ready dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TaskConfig:
        """Build from a dict such as ``to_dict`` gives; unknown keys raise ConfigError."""
        if not isinstance(data, dict):
            raise ConfigError(f"config must be a mapping, got {type(data).__name__}")
        return cls().replace(**data)

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        def need(cond: bool, name: str, why: str) -> None:
            if not cond:
                raise ConfigError(f"{name}={getattr(self, name)!r}: {why}")

        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", float):
                need(
                    isinstance(value, (int, float)) and not isinstance(value, bool),
                    f.name,
                    "must be a number",
                )
                need(math.isfinite(value), f.name, "must be finite")
            elif f.type in ("int", int):
                need(isinstance(value, int) and not isinstance(value, bool), f.name,
                     "must be an integer")
            elif f.type in ("bool", bool):
                need(isinstance(value, bool), f.name, "must be true or false")
        positive = [
            "dt", "field_width", "field_height", "herder_diameter", "herder_max_speed",
            "target_diameter", "region_radius", "success_hold_s", "trial_length_s",
            "repulsion_distance", "target_max_speed", "force_scale", "rolling_factor",
            "random_force_max", "repulsion_force_max", "spawn_hexagon_radius",
        ]
        for name in positive:
            need(getattr(self, name) > 0, name, "must be > 0")
        for name in ["spawn_half_x", "spawn_half_y", "random_step", "random_scale",
                     "repulsion_gain", "herder_start_y"]:
            need(getattr(self, name) >= 0, name, "must be >= 0")
        need(self.n_herders == 2, "n_herders", "the models are written for exactly 2 herders")
        need(2 <= self.n_targets <= 7, "n_targets", "must be between 2 and 7")
        need(self.contact_iterations >= 1, "contact_iterations", "must be >= 1")
        need(self.contact_friction >= 0, "contact_friction", "must be >= 0")
        need(self.inside_rule in INSIDE_RULES, "inside_rule", f"must be one of {INSIDE_RULES}")
        need(self.contact_model in CONTACT_MODELS, "contact_model",
             f"must be one of {CONTACT_MODELS}")
        need(self.spawn_layout in SPAWN_LAYOUTS, "spawn_layout",
             f"must be one of {SPAWN_LAYOUTS}")
        need(self.trial_frames >= 1, "trial_length_s", "must last at least one step")
        free_x = self.half_width - self.target_radius
        free_y = self.half_height - self.target_radius
        need(free_x > 0, "field_width", "too narrow for a target")
        need(free_y > 0, "field_height", "too narrow for a target")
        need(abs(self.region_x) + self.region_radius <= self.half_width, "region_x",
             "the containment region must lie inside the field")
        need(abs(self.region_y) + self.region_radius <= self.half_height, "region_y",
             "the containment region must lie inside the field")
        need(self.herder_start_y <= self.half_height - self.herder_radius, "herder_start_y",
             "the herders must start inside the field")
        if self.spawn_layout == "uniform":
            need(abs(self.region_x) + self.spawn_half_x <= free_x, "spawn_half_x",
                 f"spawn area leaves the field (at most {free_x - abs(self.region_x):.4g} m)")
            need(abs(self.region_y) + self.spawn_half_y <= free_y, "spawn_half_y",
                 f"spawn area leaves the field (at most {free_y - abs(self.region_y):.4g} m)")
            capacity = self.spawn_capacity
            need(self.n_targets <= capacity, "n_targets",
                 f"only {capacity} targets of diameter {self.target_diameter} m fit in the "
                 f"spawn area ±{self.spawn_half_x} × ±{self.spawn_half_y} m")
        else:
            need(self.spawn_hexagon_radius >= self.target_diameter, "spawn_hexagon_radius",
                 "hexagon spawn discs would overlap the centre one")
            need(self.n_targets <= 7, "n_targets", "the hexagon spawn holds at most 7 targets")
            reach = self.spawn_hexagon_radius + self.target_radius
            need(abs(self.region_x) + reach <= self.half_width
                 and abs(self.region_y) + reach <= self.half_height,
                 "spawn_hexagon_radius", "the hexagon spawn leaves the field")

    @property
    def spawn_cells(self) -> tuple[int, int]:
        """Columns and rows of the spawn grid: cells at least one target diameter wide."""
        d = self.target_diameter
        return (int(2 * self.spawn_half_x // d) + 1, int(2 * self.spawn_half_y // d) + 1)

    @property
    def spawn_capacity(self) -> int:
        """How many non-overlapping targets the uniform spawn can place."""
        nx, ny = self.spawn_cells
        return nx * ny


PRESETS: dict[str, TaskConfig] = {
    # The paper's task (Patil et al. 2021 §4.1).
    "paper": TaskConfig(),
    # The lab's 2020 table-top layout (FabLtt/ExplainedDecisions data): 1.9 × 1.0 m, region
    # Ø 0.192 m, success = 15 s within 120 s; herders start near the walls (z ≈ ±0.44 in the data).
    "lab-2020": TaskConfig(
        field_width=1.9, field_height=1.0, region_radius=0.096, success_hold_s=15.0,
        trial_length_s=120.0, herder_start_y=0.44,
    ),
    # PNAS Exp. 1: a gathered herd of 7 on a hexagon of radius 0.096 m plus one at the centre,
    # 1.17 × 0.62 m field, region Ø 0.192 m, 60 s of keeping it contained.
    "pnas-exp1": TaskConfig(
        field_width=1.17, field_height=0.62, n_targets=7, spawn_layout="hexagon",
        spawn_hexagon_radius=0.096, region_radius=0.096, trial_length_s=60.0,
        end_on_success=False, herder_start_y=0.155,
    ),
}


def preset(name: str, **overrides: Any) -> TaskConfig:
    """A named preset, optionally with fields overridden; an unknown name raises ConfigError."""
    try:
        base = PRESETS[name]
    except KeyError:
        raise ConfigError(
            f"unknown preset {name!r}; choose one of {', '.join(sorted(PRESETS))}"
        ) from None
    return base.replace(**overrides) if overrides else base

