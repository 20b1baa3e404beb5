"""What a trained agent's decision costs in each arithmetic: ``native`` (SB3's float32 torch
network, numpy's functions) against ``portable`` (float64 ``PortableMLP``, ``herding.portable``),
side by side in one run.

One decision = the observation, the network and the decision model's command (TS: the target;
AD: the polar displacement; E2E: the velocity), as ``HybridController.act`` makes it at a due
frame. Timed for a batch of one world (a co-play session) and of 64 (evaluation), median of
``--repeats`` timings of ``--calls`` decisions each, in µs of the process's CPU time per
decision. Also the portable elementary functions against numpy's, per call on a batch of one.

    .venv/bin/python benchmarks/decision_cost.py [--out benchmarks/results/decision_cost]

Measure on a quiet machine (``uptime`` load under 0.5): the script prints the load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from herding import portable
from herding.config import preset
from herding.world import reset
from policies import registry


def _time(fn, calls: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean CPU time of ``calls`` calls of fn(), µs: the
    process's own CPU time (``time.process_time``), which other work on the machine distorts
    far less than the wall clock (torch and numpy run single-threaded here: see ``main``)."""
    fn()
    samples = []
    for _ in range(repeats):
        t = time.process_time()
        for _ in range(calls):
            fn()
        samples.append((time.process_time() - t) / calls * 1e6)
    return statistics.median(samples)


def decision_costs(calls: int, repeats: int) -> list[dict]:
    """µs per decision of ts, ad and e2e in each arithmetic, batches of 1 and 64."""
    config = preset("paper")
    rows = []
    for name in ("ts", "ad", "e2e"):
        for batch in (1, 64):
            state = reset(config, list(range(batch)))
            row = {"agent": name, "batch": batch}
            for arithmetic in ("native", "portable"):
                agent = registry.make(name, arithmetic=arithmetic)
                agent.reset(state, config, 1)
                model = agent.model

                def decide(agent=agent, model=model, state=state):
                    obs = model.observe(state, config, 1)
                    model.decide(state, config, 1, agent._actions(obs, state, 1))

                row[arithmetic] = _time(decide, calls, repeats)
            row["ratio"] = row["portable"] / row["native"]
            rows.append(row)
    return rows


def function_costs(calls: int, repeats: int) -> list[dict]:
    """µs per call on a batch of one: numpy's function against the portable one."""
    x = np.array([0.7])
    pairs = [("sin", np.sin, portable.sin), ("cos", np.cos, portable.cos),
             ("atan2", lambda v: np.arctan2(v, 0.3), lambda v: portable.atan2(v, 0.3)),
             ("exp", np.exp, portable.exp), ("log1p", np.log1p, portable.log1p),
             ("tanh", np.tanh, portable.tanh)]
    return [{"function": name, "native": _time(lambda f=f: f(x), calls, repeats),
             "portable": _time(lambda g=g: g(x), calls, repeats)} for name, f, g in pairs]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=200, help="decisions per timing (default 200)")
    ap.add_argument("--repeats", type=int, default=7, help="timings per figure (default 7)")
    ap.add_argument("--out", type=Path, help="write OUT.json and OUT.txt")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # a decision's CPU time, not several threads' sum
    load = os.getloadavg()[0]
    lines = [f"load average at the start: {load:.2f}" + ("" if load < 0.5 else
                                                          "  (NOT a quiet machine)"),
             "", "CPU µs per decision", "agent  batch  native µs  portable µs  portable/native"]
    decisions = decision_costs(args.calls, args.repeats)
    for r in decisions:
        lines.append(f"{r['agent']:<5}  {r['batch']:>5}  {r['native']:>9.1f}  "
                     f"{r['portable']:>11.1f}  {r['ratio']:>15.2f}")
    lines += ["", "function  numpy µs  portable µs (batch of one)"]
    functions = function_costs(args.calls * 5, args.repeats)
    for r in functions:
        lines.append(f"{r['function']:<8}  {r['native']:>8.2f}  {r['portable']:>11.2f}")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".txt").write_text(text + "\n")
        args.out.with_suffix(".json").write_text(json.dumps(
            {"load_average": load, "decisions": decisions, "functions": functions}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
