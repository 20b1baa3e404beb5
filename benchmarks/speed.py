"""Speed of the batched world: world-frames per second, with and without DPMP herders.

    .venv/bin/python benchmarks/speed.py            # the full table (about a minute)
    .venv/bin/python benchmarks/speed.py --quick    # fewer frames, for a smoke run

For each batch size B it times ``step`` over a number of frames (physics alone, herders still),
then the same loop with two controllers reading the state every frame, and reports
world-frames/s = B × frames / seconds. The baseline is a plain per-world loop: the same code
stepping each world on its own (batch 1), one after another. Finally it times the paper's
evaluation (60 trials of up to 90 s, DPMP pair, measures included) end to end.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from herding.config import preset
from herding.dynamics import step
from herding.rollout import command
from herding.world import reset
from policies.evaluate import evaluate_pair
from policies.registry import make


def batched_fps(batch: int, frames: int, model: str | None) -> float:
    """World-frames/s of one batch stepped ``frames`` times (after 20 warm-up frames)."""
    cfg = preset("paper")
    state = reset(cfg, np.arange(batch))
    ctrls = [make(model), make(model)] if model else None
    if ctrls:
        for h, c in enumerate(ctrls):
            c.reset(state, cfg, h)
    still = np.zeros((batch, 2, 2))
    for k in range(frames + 20):
        if k == 20:
            t0 = time.perf_counter()
        state = step(state, command(state, cfg, ctrls) if ctrls else still, cfg)
    return batch * frames / (time.perf_counter() - t0)


def per_world_fps(worlds: int, frames: int, model: str | None) -> float:
    """World-frames/s of a plain loop over ``worlds`` single worlds (same code, batch 1)."""
    cfg = preset("paper")
    states = [reset(cfg, [i]) for i in range(worlds)]
    ctrls = [[make(model), make(model)] if model else None for _ in range(worlds)]
    for s, cs in zip(states, ctrls, strict=True):
        for h, c in enumerate(cs or []):
            c.reset(s, cfg, h)
    still = np.zeros((1, 2, 2))
    t0 = time.perf_counter()
    for _ in range(frames):
        for i in range(worlds):
            cs = ctrls[i]
            states[i] = step(states[i], command(states[i], cfg, cs) if cs else still, cfg)
    return worlds * frames / (time.perf_counter() - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args()
    frames = 50 if args.quick else 300

    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.machine()}, frames per timing: {frames}")
    rows = []
    header = (f"{'batch':>6} {'controllers':>12} {'world-frames/s':>15} "
              f"{'per-world loop':>15} {'ratio':>7}")
    print(header)
    print("-" * len(header))
    baseline: dict[str | None, float] = {}
    for model in (None, "dpmp", "dpmp-coc"):
        baseline[model] = per_world_fps(8, max(frames // 6, 10), model)
        for b in args.batches:
            n = frames if b <= 1024 else max(frames // 3, 20)
            fps = batched_fps(b, n, model)
            ratio = fps / baseline[model]
            rows.append({"batch": b, "controllers": model or "none", "world_frames_per_s": fps,
                         "per_world_loop_fps": baseline[model], "ratio": ratio})
            print(f"{b:>6} {model or 'none':>12} {fps:>15,.0f} {baseline[model]:>15,.0f} "
                  f"{ratio:>6.1f}×", flush=True)

    evals = {}
    for model in ("dpmp", "dpmp-coc"):
        r = evaluate_pair((model, model), preset("paper"), list(range(1000, 1060)))
        evals[model] = r.wall_s
        print(f"60 trials × 90 s, {model} pair: {r.wall_s:.2f} s wall "
              f"(success {100 * r.success_rate:.1f}%)", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "eval_60_trials_wall_s": evals}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
