"""AD's first curriculum stage, played by simple policies and by trained checkpoints: why AD
from scratch does not learn it (issue 23).

The task is the first stage of AD's default curriculum (``curriculum_config("ad", 0)``: 2
targets, a 1.2 × 0.8 m field, a 20 cm repulsion, a quarter of the random motion), in AD's
training environment with its training reward, --worlds worlds (seeds from 900000). Each
policy plays one trial per world to its end; reported per policy: the return per herder
(undiscounted, the whole trial, the training reward), the success rate, the mean action
(a_r, a_θ: the radial and angular displacement per decision, in [−1, 1]) and the herders' mean
distance from the centre over the second half of the decisions.

- still: both herders keep still (action 0);
- random: Gaussian actions of std 1/3 (the paper's initial exploration) and 1, clipped;
- seek_goal: the demonstrator AD's cloning warm start imitates (``policies.pretrain``);
- each CHECKPOINT: a trained AD model zip, its deterministic action.

    .venv/bin/python benchmarks/ad_first_stage.py
    .venv/bin/python benchmarks/ad_first_stage.py runs/ad/checkpoints/ad_1499904_steps.zip
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import TaskConfig
from herding.envs.batched import BatchedHerding
from herding.world import WorldState
from policies.hybrid import make_decision_model
from policies.pretrain import seek_goal
from policies.train import curriculum_config

Policy = Callable[[np.ndarray, WorldState, np.random.Generator], np.ndarray]
"""``policy(obs (2B, 12), state, rng)`` → actions (2B, 2), rows herder 0, 1 of world 0, ..."""


def play(policy: Policy, config: TaskConfig, worlds: int, seed: int = 900000
         ) -> dict[str, float]:
    """One trial per world of ``policy`` on both herders in AD's training environment."""
    core = BatchedHerding(config, lambda c: make_decision_model("ad", c), worlds)
    core.seed_sequence(seed)
    obs = core.reset()
    rows = 2 * worlds
    ret, live, won = np.zeros(rows), np.ones(rows, bool), np.zeros(rows, bool)
    rng = np.random.default_rng(0)
    actions, radii = [], []
    while live.any():
        state: WorldState = core.state  # type: ignore[assignment]
        act = np.clip(policy(obs, state, rng), -1.0, 1.0)
        actions.append(act[live].mean(0))
        radii.append(float(np.linalg.norm(state.herder_pos - [config.region_x, config.region_y],
                                          axis=-1).mean()))
        r = core.step(act)
        ret += np.where(live, r["reward"], 0.0)
        won |= live & r["terminated"]
        live &= ~(r["terminated"] | r["truncated"])
        obs = r["obs"]
    mean_action = np.mean(actions, 0)
    return {"return": float(ret.mean()), "success": float(won[::2].mean()),
            "action_r": float(mean_action[0]), "action_theta": float(mean_action[1]),
            "herder_radius_m": float(np.mean(radii[len(radii) // 2:]))}


def simple_policies(config: TaskConfig) -> dict[str, Policy]:
    """The reference policies of the module docstring."""

    def random(std: float) -> Policy:
        return lambda obs, state, rng: rng.normal(0.0, std, (obs.shape[0], 2))

    def seek(obs: np.ndarray, state: WorldState, rng: np.random.Generator) -> np.ndarray:
        act = np.empty((obs.shape[0], 2))
        for h in (0, 1):
            act[h::2] = seek_goal(state, config, h)
        return act

    return {"still": lambda obs, state, rng: np.zeros((obs.shape[0], 2)),
            "random, std 1/3": random(1 / 3), "random, std 1": random(1.0), "seek_goal": seek}


def checkpoint_policy(path: Path) -> Policy:
    """A trained AD model zip's deterministic action."""
    from stable_baselines3 import PPO

    model = PPO.load(str(path), device="cpu")

    def act(obs: np.ndarray, state: WorldState, rng: np.random.Generator) -> Any:
        return model.predict(obs, deterministic=True)[0]

    return act


def main() -> int:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", nargs="*", help="trained AD model zips to play too")
    ap.add_argument("--worlds", type=int, default=64, help="trials per policy (default 64)")
    args = ap.parse_args()
    if args.worlds < 1:
        ap.error("--worlds must be >= 1")
    missing = [c for c in args.checkpoint if not Path(c).is_file()]
    if missing:
        ap.error(f"no such file: {', '.join(missing)}")
    config = curriculum_config("ad", 0.0)
    policies = simple_policies(config)
    for c in args.checkpoint:
        policies[c] = checkpoint_policy(Path(c))
    print(f"AD's first stage ({config.n_targets} targets, {config.field_width:g} × "
          f"{config.field_height:g} m, d_c {config.repulsion_distance:g} m, random motion × "
          f"{config.random_scale:g}), {args.worlds} trials per policy")
    print("policy | return per herder | success | mean a_r | mean a_θ | herders from the "
          "centre, m (2nd half)")
    for name, policy in policies.items():
        r = play(policy, config, args.worlds)
        print(f"{name} | {r['return']:.1f} | {100 * r['success']:.0f} % | {r['action_r']:+.2f} "
              f"| {r['action_theta']:+.2f} | {r['herder_radius_m']:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
