"""Speed of the batched world: world-frames per second, with and without DPMP herders.

    .venv/bin/python benchmarks/speed.py            # the full table (about half a minute)
    .venv/bin/python benchmarks/speed.py --quick    # fewer frames, for a smoke run

For each batch size B it times ``step`` over a number of frames (physics alone, herders still),
then the same loop with two controllers reading the state every frame, and reports
world-frames/s = B × frames / seconds, once with the numpy code (the reference, "numpy") and
once with the compiled kernels (``herding.jit``, "numba"), side by side in the same run,
with their ratio. The controllers: none, ``dpmp``, ``dpmp-coc`` (its default cube=product,
θ̇·θ̇·θ̇) and ``dpmp-coc`` with cube=power (θ̇³ by numpy's power, what recordings made before
the choice existed hold). The
per-world loop is the same numpy code stepping each world on its own (batch 1), one after
another. Finally it times the paper's evaluation (60 trials of up to 90 s, measures included)
end to end under each kernel. The machine's load average is printed first and last: the
figures are only comparable on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from herding import jit
from herding.config import preset
from herding.dynamics import step
from herding.rollout import command
from herding.world import reset
from policies.evaluate import evaluate_pair
from policies.registry import make

MODELS: dict[str, tuple[str | None, dict]] = {
    "none": (None, {}),
    "dpmp": ("dpmp", {}),
    "dpmp-coc": ("dpmp-coc", {}),
    "coc-power": ("dpmp-coc", {"cube": "power"}),
}
"""Benchmark label → (registry name, parameters)."""


def _make(model: str | None, params: dict) -> list | None:
    return [make(model, **params), make(model, **params)] if model else None


def load() -> str:
    """The 1, 5 and 15 minute load averages."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def batched_fps(batch: int, frames: int, model: str | None, params: dict | None = None) -> float:
    """World-frames/s of one batch stepped ``frames`` times (after 20 warm-up frames)."""
    cfg = preset("paper")
    state = reset(cfg, np.arange(batch))
    ctrls = _make(model, params or {})
    if ctrls:
        for h, c in enumerate(ctrls):
            c.reset(state, cfg, h)
    still = np.zeros((batch, 2, 2))
    for k in range(frames + 20):
        if k == 20:
            t0 = time.perf_counter()
        state = step(state, command(state, cfg, ctrls) if ctrls else still, cfg)
    return batch * frames / (time.perf_counter() - t0)


def per_world_fps(worlds: int, frames: int, model: str | None, params: dict | None = None
                  ) -> float:
    """World-frames/s of a plain loop over ``worlds`` single worlds (same code, batch 1)."""
    cfg = preset("paper")
    states = [reset(cfg, [i]) for i in range(worlds)]
    ctrls = [_make(model, params or {}) for _ in range(worlds)]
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
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    parser.add_argument("--no-eval", action="store_true", help="skip the 60-trial evaluations")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args()
    frames = 50 if args.quick else 300
    paths = ["numpy", "numba"] if jit.available() else ["numpy"]

    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.machine()}, frames per timing: {frames}, kernels: {', '.join(paths)}, "
          f"load average at start: {load()}")
    if jit.available():  # compile (or load the cached compiled code) before timing
        with jit.use("numba"):
            for model, params in MODELS.values():
                batched_fps(4, 2, model, params)
    rows = []
    header = (f"{'batch':>6} {'controllers':>12} {'numpy wf/s':>12} {'numba wf/s':>12} "
              f"{'numba/numpy':>11} {'per-world loop':>15} {'numpy/loop':>10}")
    print(header)
    print("-" * len(header))
    for label in args.models:
        model, params = MODELS[label]
        with jit.use("numpy"):
            baseline = per_world_fps(8, max(frames // 6, 10), model, params)
        for b in args.batches:
            n = frames if b <= 1024 else max(frames // 3, 20)
            fps = {}
            for path in paths:
                with jit.use(path):
                    fps[path] = batched_fps(b, n, model, params)
            new = fps.get("numba")
            rows.append({"batch": b, "controllers": label, "world_frames_per_s": fps["numpy"],
                         "numba_world_frames_per_s": new,
                         "numba_over_numpy": new / fps["numpy"] if new else None,
                         "per_world_loop_fps": baseline, "ratio": fps["numpy"] / baseline})
            cells = (f"{new:>12,.0f} {new / fps['numpy']:>10.2f}×" if new
                     else f"{'—':>12} {'—':>11}")
            print(f"{b:>6} {label:>12} {fps['numpy']:>12,.0f} {cells} {baseline:>15,.0f} "
                  f"{fps['numpy'] / baseline:>9.1f}×", flush=True)

    evals: dict[str, dict[str, float]] = {}
    if not args.no_eval:
        for model in ("dpmp", "dpmp-coc"):
            for path in paths:
                with jit.use(path):
                    r = evaluate_pair((model, model), preset("paper"), list(range(1000, 1060)))
                evals.setdefault(model, {})[path] = r.wall_s
                print(f"60 trials × 90 s, {model} pair, {path}: {r.wall_s:.2f} s wall "
                      f"(success {100 * r.success_rate:.1f}%)", flush=True)
    print(f"load average at the end: {load()}")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "eval_60_trials_wall_s": evals,
                                         "load_average_end": load()}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
