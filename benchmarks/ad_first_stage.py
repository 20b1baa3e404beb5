"""AD's first curriculum stage, played by simple policies and by trained checkpoints: why AD
from scratch does not learn it (issue 23).

The task is the first stage of AD's default curriculum (``curriculum_config("ad", 0)``: 2
targets, a 1.2 × 0.8 m field, a 20 cm repulsion, a quarter of the random motion), in AD's
training environment with its training reward, --worlds worlds (seeds from 900000). Each
policy plays one trial per world to its end; reported per policy: the return per herder
(undiscounted, the whole trial, the training reward), the success rate, the mean action
(a_r, a_θ: the radial and angular displacement per decision, in [−1, 1]) and the herders' mean
distance from the centre over each trial's own second half. Each checkpoint plays with its
observations scaled as its card says it was trained (``obs_scale``), and its Gaussian before
the ±1 clip at the first observation of each start is printed too.

- still: both herders keep still (action 0);
- random: Gaussian actions of std 1/3 (the paper's initial exploration) and 1, clipped;
- seek_goal: the demonstrator AD's cloning warm start imitates (``policies.pretrain``);
- with --landscape: both herders turning at a constant angular action a_θ (and no radial
  one), and the demonstrator, each with Gaussian noise of std 0, 0.05, 0.1 and 1/3 added to
  every decision's action (the exploration of a Gaussian policy): how the return changes with
  the policy's mean and its noise around the policy PPO starts from; and the demonstrator
  with each action held for 3, 5 and 10 decision periods (``train_hold``); and the turns
  (with a_θ 0 too) with noise of another std on the radial and the angular action;
- each CHECKPOINT: a trained AD model zip, its deterministic action, deciding every 5 frames
  as it plays, and also holding each action as it trained if its card has a ``train_hold``.

    .venv/bin/python benchmarks/ad_first_stage.py
    .venv/bin/python benchmarks/ad_first_stage.py --landscape
    .venv/bin/python benchmarks/ad_first_stage.py runs/ad/checkpoints/ad_1499904_steps.zip
    .venv/bin/python benchmarks/ad_first_stage.py --curve LABEL=RUN_FOLDER ... --out NAME

With --curve, every checkpoint of each training run folder plays the first stage as it plays
(a decision every 5 frames) instead: ``NAME.json`` holds per run its record
(``benchmarks/curves.py``: seed, recipe, the hyperparameters that differ from it, CPU seconds,
the held-out curve) and the first-stage curve as [step, return per herder, success] rows;
``NAME.png`` draws the returns by step beside keeping still and the demonstrator.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from curves import run_record

from herding.config import TaskConfig
from herding.envs.batched import BatchedHerding
from herding.world import WorldState
from policies.hybrid import card_path
from policies.pretrain import seek_goal
from policies.train import (
    Hyperparameters,
    checkpoint_step,
    curriculum_config,
    training_decision_model,
)

Policy = Callable[[np.ndarray, WorldState, np.random.Generator], np.ndarray]
"""``policy(obs (2B, 12), state, rng)`` → actions (2B, 2), rows herder 0, 1 of world 0, ..."""


def play(policy: Policy, config: TaskConfig, worlds: int, seed: int = 900000,
         obs_scale: str = "stage", hold: int = 0) -> dict[str, float]:
    """One trial per world of ``policy`` on both herders in AD's training environment, its
    observations scaled as a run with ``obs_scale`` trained (``Hyperparameters.obs_scale``),
    each action held for ``hold`` decision periods (``Hyperparameters.train_hold``; 0: one).
    The mean action is over every live row's decisions; the herders' distance from the
    centre is each trial's mean over its own second half, averaged over the trials."""
    hp = Hyperparameters(obs_scale=obs_scale, train_hold=hold)
    core = BatchedHerding(config, lambda c: training_decision_model("ad", c, hp), worlds)
    core.seed_sequence(seed)
    obs = core.reset()
    rows = 2 * worlds
    ret, live, won = np.zeros(rows), np.ones(rows, bool), np.zeros(rows, bool)
    rng = np.random.default_rng(0)
    action_sum, action_n = np.zeros(2), 0
    radii: list[list[float]] = [[] for _ in range(worlds)]
    centre = np.array([config.region_x, config.region_y])
    while live.any():
        state: WorldState = core.state  # type: ignore[assignment]
        act = np.clip(policy(obs, state, rng), -1.0, 1.0)
        action_sum += act[live].sum(0)
        action_n += int(live.sum())
        r_now = np.linalg.norm(state.herder_pos - centre, axis=-1).mean(-1)  # (worlds,)
        for w in np.flatnonzero(live[::2]):
            radii[w].append(float(r_now[w]))
        r = core.step(act)
        ret += np.where(live, r["reward"], 0.0)
        won |= live & r["terminated"]
        live &= ~(r["terminated"] | r["truncated"])
        obs = r["obs"]
    mean_action = action_sum / max(1, action_n)
    return {"return": float(ret.mean()), "success": float(won[::2].mean()),
            "action_r": float(mean_action[0]), "action_theta": float(mean_action[1]),
            "herder_radius_m": float(np.mean([np.mean(x[len(x) // 2:]) for x in radii]))}


def with_noise(base: Policy, std: float | tuple[float, float]) -> Policy:
    """``base`` with Gaussian noise of ``std`` (one for both actions, or radial, angular)
    added to every action, as a Gaussian policy explores."""
    scale = np.broadcast_to(np.asarray(std, dtype=float), (2,))
    return lambda obs, state, rng: base(obs, state, rng) + scale * rng.normal(0.0, 1.0, (
        obs.shape[0], 2))


def keep_still(obs: np.ndarray, state: WorldState, rng: np.random.Generator) -> np.ndarray:
    """Both herders keep still (action 0)."""
    return np.zeros((obs.shape[0], 2))


def simple_policies(config: TaskConfig) -> dict[str, Policy]:
    """The reference policies of the module docstring."""

    def seek(obs: np.ndarray, state: WorldState, rng: np.random.Generator) -> np.ndarray:
        act = np.empty((obs.shape[0], 2))
        for h in (0, 1):
            act[h::2] = seek_goal(state, config, h)
        return act

    return {"still": keep_still, "random, std 1/3": with_noise(keep_still, 1 / 3),
            "random, std 1": with_noise(keep_still, 1.0), "seek_goal": seek}


NOISE_STDS = (0.0, 0.05, 0.1, 1 / 3)
"""The exploration noises of ``--landscape`` (action units)."""
TURNS = (0.1, 0.2, 0.5)
"""Its constant angular actions a_θ (action units; 1 is 0.5 rad a decision)."""


HOLDS = (3, 5, 10)
"""The action holds (decision periods) of ``--landscape``'s held demonstrator."""
SPLIT_NOISES = ((1 / 3, 0.0), (0.0, 1 / 3), (0.1, 1 / 3), (0.05, 1 / 3))
"""``--landscape``'s noises of another std on each action (radial, angular), on the turns."""


def landscape(config: TaskConfig) -> dict[str, tuple[Policy, int]]:
    """The ``--landscape`` policies, each with its action hold (0: none): constant turns and
    the demonstrator with each noise, and the demonstrator with each hold."""
    seek = simple_policies(config)["seek_goal"]

    def turn(a: float) -> Policy:
        return lambda obs, state, rng: np.tile([0.0, a], (obs.shape[0], 1))

    out: dict[str, tuple[Policy, int]] = {}
    for std in NOISE_STDS:
        for a in TURNS:
            out[f"turn a_θ {a:g}, noise std {std:.2g}"] = with_noise(turn(a), std), 0
        out[f"seek_goal, noise std {std:.2g}"] = with_noise(seek, std), 0
    for radial, angular in SPLIT_NOISES:
        for a in (0.0, *TURNS):
            out[f"turn a_θ {a:g}, noise std {radial:.2g} radial, {angular:.2g} angular"] = (
                with_noise(turn(a), (radial, angular)), 0)
    for hold in HOLDS:
        out[f"seek_goal, each action held {hold} periods"] = seek, hold
    return out


class Checkpoint:
    """A trained AD model zip: its deterministic action, the observation scale and action
    hold its card records (``stage`` and none if it has no card), and its Gaussian before
    the clip."""

    def __init__(self, path: Path) -> None:
        from stable_baselines3 import PPO

        self.model = PPO.load(str(path), device="cpu")
        card = card_path(path)
        hp = json.loads(card.read_text()).get("hyperparameters", {}) if card.is_file() else {}
        self.obs_scale = str(hp.get("obs_scale", "stage"))
        self.hold = int(hp.get("train_hold", 0))

    def act(self, obs: np.ndarray, state: WorldState, rng: np.random.Generator) -> Any:
        """The mean action (SB3's deterministic prediction, clipped to the action space)."""
        return self.model.predict(obs, deterministic=True)[0]

    def gaussian(self, config: TaskConfig, worlds: int, seed: int = 900000
                 ) -> tuple[np.ndarray, np.ndarray, float]:
        """The median over the first observations of ``worlds`` starts (both herders) of the
        policy's Gaussian mean and std (a_r, a_θ) before the ±1 clip, and the share of rows
        whose radial mean lies more than 2 std beyond +1 (nearly every sample clipped)."""
        import torch

        hp = Hyperparameters(obs_scale=self.obs_scale)
        core = BatchedHerding(config, lambda c: training_decision_model("ad", c, hp), worlds)
        core.seed_sequence(seed)
        obs = core.reset()
        with torch.no_grad():
            dist = self.model.policy.get_distribution(torch.as_tensor(obs, dtype=torch.float32))
            mean, std = dist.distribution.mean.numpy(), dist.distribution.stddev.numpy()
        clipped = float(np.mean(mean[:, 0] - 2 * std[:, 0] > 1.0))
        return np.median(mean, 0), np.median(std, 0), clipped


def first_stage_curve(folder: Path, config: TaskConfig, worlds: int) -> list[list[float]]:
    """[step, return per herder, success] of every checkpoint of the run in ``folder``,
    each playing the first stage as it plays (no hold), by step."""
    rows = []
    for path in sorted((folder / "checkpoints").glob("ad_*_steps.zip"), key=checkpoint_step):
        c = Checkpoint(path)
        r = play(c.act, config, worlds, obs_scale=c.obs_scale)
        rows.append([checkpoint_step(path), r["return"], r["success"]])
        print(f"{folder} {rows[-1][0]:>11,} steps: return {r['return']:.1f}, success "
              f"{100 * r['success']:.0f} %", flush=True)
    return rows


def write_curves(runs: list[tuple[str, Path]], config: TaskConfig, worlds: int,
                 out: Path) -> dict[str, Any]:
    """``--curve``: every run's first-stage curve, in ``out``.json and ``out``.png."""
    from herding.files import atomic_write_json

    refs = {name: play(p, config, worlds)["return"]
            for name, p in simple_policies(config).items() if name in ("still", "seek_goal")}
    records = [{**run_record(label, folder), "first_stage": first_stage_curve(
        folder, config, worlds)} for label, folder in runs]
    data = {"task": "AD's first curriculum stage", "worlds": worlds, "references": refs,
            "runs": records}
    atomic_write_json(out.with_suffix(".json"), data)
    draw_curves(data, out.with_suffix(".png"))
    return data


def draw_curves(data: dict[str, Any], path: Path) -> None:
    """The figure of ``write_curves``' data: each run's first-stage return by step."""
    from functools import partial

    import matplotlib

    from herding.files import atomic_write

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    colours = plt.get_cmap("tab20")
    for i, r in enumerate(data["runs"]):
        if r["first_stage"]:
            x, y, _ = zip(*r["first_stage"], strict=True)
            ax.plot(np.array(x) / 1e6, y, marker="o", ms=3, lw=1.2, color=colours(i % 20),
                    linestyle=("-", "--", ":")[i // 20 % 3], label=r["label"])
    for name, value in data["references"].items():
        ax.axhline(value, color="grey", lw=0.8, ls="--")
        ax.annotate(name, (0, value), fontsize=7, color="grey", va="bottom")
    ax.set(xlabel="training steps (M)",
           ylabel=f"first-stage return per herder ({data['worlds']} trials)",
           title="AD from scratch: its first curriculum stage, each checkpoint as it plays")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    atomic_write(path, partial(fig.savefig, dpi=110))
    plt.close(fig)


def main() -> int:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", nargs="*", help="trained AD model zips to play too")
    ap.add_argument("--worlds", type=int, default=64, help="trials per policy (default 64)")
    ap.add_argument("--landscape", action="store_true",
                    help="also constant turns and the demonstrator under exploration noise")
    ap.add_argument("--curve", nargs="+", metavar="LABEL=RUN_FOLDER", default=[],
                    help="play every checkpoint of these training runs instead (needs --out)")
    ap.add_argument("--out", help="with --curve: output path without extension")
    args = ap.parse_args()
    if args.worlds < 1:
        ap.error("--worlds must be >= 1")
    config = curriculum_config("ad", 0.0)
    if args.curve:
        if not args.out or args.checkpoint or args.landscape:
            ap.error("--curve takes --out, and neither checkpoints nor --landscape")
        runs = []
        for item in args.curve:
            label, sep, folder = item.partition("=")
            if not sep or not (Path(folder) / "checkpoints").is_dir():
                ap.error(f"{item!r}: expected LABEL=RUN_FOLDER, a training run's folder")
            runs.append((label, Path(folder)))
        write_curves(runs, config, args.worlds, Path(args.out))
        return 0
    missing = [c for c in args.checkpoint if not Path(c).is_file()]
    if missing:
        ap.error(f"no such file: {', '.join(missing)}")
    policies: dict[str, tuple[Policy, str, int]] = {
        name: (p, "stage", 0) for name, p in simple_policies(config).items()}
    if args.landscape:
        policies.update({name: (p, "stage", hold)
                         for name, (p, hold) in landscape(config).items()})
    checkpoints = {c: Checkpoint(Path(c)) for c in args.checkpoint}
    for name, c in checkpoints.items():
        policies[name] = (c.act, c.obs_scale, 0)
        if c.hold > 1:  # also as it trained: each action held
            policies[f"{name}, each action held {c.hold} periods as trained"] = (
                c.act, c.obs_scale, c.hold)
    print(f"AD's first stage ({config.n_targets} targets, {config.field_width:g} × "
          f"{config.field_height:g} m, d_c {config.repulsion_distance:g} m, random motion × "
          f"{config.random_scale:g}), {args.worlds} trials per policy")
    print("policy | return per herder | success | mean a_r | mean a_θ | herders from the "
          "centre, m (each trial's 2nd half)")
    for name, (policy, scale, hold) in policies.items():
        r = play(policy, config, args.worlds, obs_scale=scale, hold=hold)
        print(f"{name} | {r['return']:.1f} | {100 * r['success']:.0f} % | {r['action_r']:+.2f} "
              f"| {r['action_theta']:+.2f} | {r['herder_radius_m']:.2f}", flush=True)
    if checkpoints:
        print(f"\neach checkpoint's Gaussian before the ±1 clip at the first observation of "
              f"{args.worlds} starts (medians over both herders' rows)")
        print("checkpoint | observations scaled by | mean a_r, a_θ | std a_r, a_θ | rows with "
              "the radial mean > 2 std past +1")
        for name, c in checkpoints.items():
            mean, std, clipped = c.gaussian(config, args.worlds)
            print(f"{name} | {c.obs_scale} | {mean[0]:+.2f}, {mean[1]:+.2f} | {std[0]:.3f}, "
                  f"{std[1]:.3f} | {100 * clipped:.0f} %", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
