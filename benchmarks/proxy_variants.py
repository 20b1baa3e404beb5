"""Variants of the cloned human proxy, each played as a pair from the experts' starts (issue 13).

The shipped proxy (``herding train human-proxy``, ``policies/proxy.py``) never herds. This script
re-clones it with one change at a time, all behaviour cloning of the same 10 expert trials (the
last 2 in file-name order held out, as the shipped one; no reinforcement learning, the world and
the task untouched), and plays each as a pair with itself on the ``lab-2020`` preset, trial i
starting where expert trial i mod 12 started (``policies.compare.start_state``) with seed
SEED + i. A variant (``Variant``) sets:

- ``velocity_window``: the inputs' velocities (herders' and targets') are the backward
  difference over this many frames (1: frame to frame, the shipped; the trials' frame-to-frame
  velocities are mostly sampling noise, ``benchmarks/herder_speed.py``);
- ``herder_velocities``: False zeroes both herders' velocities in the input, in training and in
  play (the copycat inputs);
- ``mirror``: adds every frame mirrored left–right (x → −x; the field and the region are
  symmetric about x = 0, and each herder's own frame keeps it at the bottom);
- ``sort_targets``: the targets' rows ordered by their distance from the herder, nearest first
  (the network need not learn that the targets are interchangeable);
- ``lookahead``: the cloned velocity is the mean over this many frames ahead (5 shipped);
- ``input_noise``: Gaussian noise of this standard deviation on every scaled training input.

Per variant: the training and validation MSE of the [−1, 1]-scaled velocity (the validation MSE
is comparable between variants of the same lookahead only), the success rate, the fraction of
target-frames (all frames of all trials) with the target's centre within the region's radius of
its centre, and the median distance of the targets from the region's centre in the last frame,
m.

    .venv/bin/python benchmarks/proxy_variants.py                      # ../shared/human
    .venv/bin/python benchmarks/proxy_variants.py --humans DIR --trials 20 --epochs 30

Prints the table and writes ``RESULTS/proxy_variants.{txt,json}`` (default benchmarks/results).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from herding.config import TaskConfig, preset
from herding.envs.observation import observation_bounds, observe
from herding.files import atomic_write, atomic_write_json
from herding.frames import SIGN
from herding.humans import human_group, read_human_dir
from herding.record import Trial
from herding.rollout import run
from herding.world import WorldState
from policies.compare import start_state
from policies.proxy import LOOKAHEAD_FRAMES, TASK, VALIDATION_TRIALS, demonstrations, fit_network

ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class Variant:
    """One way of cloning the experts; the defaults are the shipped proxy's."""

    name: str
    velocity_window: int = 1
    herder_velocities: bool = True
    mirror: bool = False
    sort_targets: bool = False
    lookahead: int = LOOKAHEAD_FRAMES
    input_noise: float = 0.0


VARIANTS = (
    Variant("shipped"),
    Variant("velocities over 0.1 s", velocity_window=5),
    Variant("velocities over 0.2 s", velocity_window=10),
    Variant("no herder velocities", herder_velocities=False),
    Variant("0.1 s + mirror", velocity_window=5, mirror=True),
    Variant("0.1 s + mirror + sorted", velocity_window=5, mirror=True, sort_targets=True),
    Variant("no herder vel. + mirror + sorted", herder_velocities=False, mirror=True,
            sort_targets=True),
    Variant("0.1 s + mirror + sorted, 0.5 s ahead", velocity_window=5, mirror=True,
            sort_targets=True, lookahead=25),
    Variant("the same + noise 0.05", velocity_window=5, mirror=True, sort_targets=True,
            lookahead=25, input_noise=0.05),
    Variant("the same + noise 0.15", velocity_window=5, mirror=True, sort_targets=True,
            lookahead=25, input_noise=0.15),
)
"""The variants measured, one change at a time from the shipped proxy, then combined."""


def transform(x: np.ndarray, variant: Variant, n_targets: int) -> np.ndarray:
    """Scaled observations (N, 4 · (2 + T)) as the variant's network reads them."""
    rows = x.reshape(len(x), 2 + n_targets, 4).copy()
    if not variant.herder_velocities:
        rows[:, :2, 2:] = 0.0
    if variant.sort_targets:
        gap = rows[:, 2:, :2] - rows[:, :1, :2]  # scaled, x and y by their half-widths
        order = np.argsort(np.hypot(gap[..., 0], gap[..., 1]), axis=1)
        rows[:, 2:] = np.take_along_axis(rows[:, 2:], order[..., None], 1)
    return rows.reshape(len(x), -1).astype(np.float32)


def variant_demonstrations(trials: Sequence[Trial], config: TaskConfig,
                           variant: Variant) -> tuple[np.ndarray, np.ndarray]:
    """``policies.proxy.demonstrations`` with the variant's windows, mirror and input."""
    x, y = demonstrations(trials, config, variant.lookahead, variant.velocity_window)
    if variant.mirror:
        flip = np.tile([-1.0, 1.0, -1.0, 1.0], 2 + config.n_targets).astype(np.float32)
        x, y = np.concatenate([x, x * flip]), np.concatenate([y, y * [-1.0, 1.0]])
    return transform(x, variant, config.n_targets), y.astype(np.float32)


class VariantProxy:
    """A variant's network as a controller (as ``policies.proxy.HumanProxy``)."""

    def __init__(self, net: Any, variant: Variant) -> None:
        self.net, self.variant = net, variant

    def reset(self, state: WorldState, config: TaskConfig, herder: int,
              mask: np.ndarray | None = None) -> None:
        """Nothing to remember."""

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """(B, 2) velocity, m/s, world frame."""
        import torch

        obs = observe(state, config, herder) / observation_bounds(config)[1]
        with torch.no_grad():
            a = self.net(torch.as_tensor(transform(obs, self.variant, config.n_targets)))
        return a.numpy().astype(np.float64) * config.herder_max_speed * SIGN[herder]


def measure(variant: Variant, experts: Sequence[Trial], trials: int, seed: int, epochs: int,
            train_seed: int) -> dict[str, Any]:
    """Clone the variant (from ``train_seed``), play ``trials`` trials as a pair (seeds from
    ``seed``); its figures."""
    config = preset(TASK, n_targets=experts[0].target_pos.shape[1])
    fit, held = experts[:-VALIDATION_TRIALS], experts[-VALIDATION_TRIALS:]
    x, y = variant_demonstrations(fit, config, variant)
    xv, yv = variant_demonstrations(held, config, variant)
    net, history = fit_network(x, y, xv, yv, epochs, train_seed, log=lambda line: None,
                               input_noise=variant.input_noise)
    net.eval()
    seeds = np.arange(seed, seed + trials)
    starts = [experts[i % len(experts)] for i in range(trials)]
    proxy = VariantProxy(net, variant)
    ro = run(config, seeds, [proxy, proxy], start=start_state(config, seeds, starts))
    assert ro.target_pos is not None
    centre = np.array([config.region_x, config.region_y])
    radius = np.linalg.norm(ro.target_pos - centre, axis=-1)  # (F + 1, B, T), m
    return {"variant": dataclasses.asdict(variant), "samples": len(x),
            "train_mse": history[-1]["train_mse"], "validation_mse": history[-1]["validation_mse"],
            "trials": trials, "success": float(ro.success.mean()),
            "inside": float((radius < config.region_radius).mean()),
            "final_target_radius_m": float(np.median(radius[-1]))}


def format_report(result: dict[str, Any]) -> str:
    """The table of every variant's figures."""
    lines = [f"{result['experts']} expert trials, the last {VALIDATION_TRIALS} held out; "
             f"{result['epochs']} epochs from seed {result['train_seed']}; {result['trials']} "
             f"trials per variant as a pair on {TASK} from the experts' starts, seeds "
             f"{result['seed']}–{result['seed'] + result['trials'] - 1}", ""]
    head = (f"{'variant':<38} {'train mse':>9} {'val mse':>8} {'success':>8} {'inside':>7} "
            f"{'final r (m)':>11}")
    lines += [head, "-" * len(head)]
    for r in result["variants"]:
        lines.append(f"{r['variant']['name']:<38} {r['train_mse']:>9.4f} "
                     f"{r['validation_mse']:>8.4f} {r['success']:>8.1%} {r['inside']:>7.3f} "
                     f"{r['final_target_radius_m']:>11.2f}")
    return "\n".join(lines) + "\n"


def main() -> int:
    """Measure every variant; print and write the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--humans", default=str(ROOT.parent / "shared" / "human"),
                    help="folder of human trials (default ../shared/human)")
    ap.add_argument("--trials", type=int, default=20, help="trials per variant (default 20)")
    ap.add_argument("--seed", type=int, default=1000,
                    help="first trial seed (default 1000)")
    ap.add_argument("--train-seed", type=int, default=0,
                    help="training seed (default 0, the shipped proxy's)")
    ap.add_argument("--epochs", type=int, default=30, help="training epochs (default 30)")
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results"),
                    help="folder for proxy_variants.{txt,json}")
    args = ap.parse_args()
    if args.trials < 1 or args.epochs < 1:
        ap.error("--trials and --epochs must be >= 1")
    import torch

    torch.set_num_threads(1)
    experts = sorted((t for t in read_human_dir(args.humans) if human_group(t) == "expert"),
                     key=lambda t: str(t.meta.get("file")))
    if len(experts) <= VALIDATION_TRIALS:
        print(f"--humans {args.humans}: {len(experts)} expert trials", file=sys.stderr)
        return 2
    rows = []
    for variant in VARIANTS:
        rows.append(measure(variant, experts, args.trials, args.seed, args.epochs,
                            args.train_seed))
        print(f"{variant.name}: success {rows[-1]['success']:.1%}", file=sys.stderr, flush=True)
    result = {"experts": len(experts), "epochs": args.epochs, "trials": args.trials,
              "seed": args.seed, "train_seed": args.train_seed, "variants": rows}
    report = format_report(result)
    print(report, end="")
    out = Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "proxy_variants.txt", report)
    atomic_write_json(out / "proxy_variants.json", result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
