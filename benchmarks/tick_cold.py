"""A live tick's own CPU time, hot and cold: why a session-tick costs more in a server.

Runs one trial of the real-time tick (``herding.rollout.TrialRunner.tick``: the world's step and
both drivers' decisions, a person's controller and the --partner agent) on the main thread, in
three ways, and prints the thread CPU time per tick (``time.thread_time``, so waits for the
interpreter lock are left out):

- back to back: tick after tick, as an evaluation or a micro-benchmark runs it;
- paced: a 1 ms sleep between ticks, as a live trial sleeps between its ticks (its caches and
  the processor go cold meanwhile);
- paced beside --busy threads, each doing small numpy work with short sleeps, as the other
  sessions' threads, the network's event loop and viser's do in a worker.

A server's figure (``benchmarks/load.py``: CPU per session-tick) is the paced one plus the
scene, the recording and the network; the back-to-back figure is what batching or a faster
kernel can be judged against.

    .venv/bin/python benchmarks/tick_cold.py              # ts, 1000 ticks, 8 busy threads
    .venv/bin/python benchmarks/tick_cold.py --partner dpmp --busy 4
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np

from herding.config import TaskConfig
from herding.rollout import TrialRunner
from policies import registry
from policies.human import HumanController

SWITCH_INTERVAL_S = 0.0005
"""The interpreter's thread switch interval, s: the server's (``server.run.SWITCH_INTERVAL_S``)."""


def _busy(stop: threading.Event) -> None:
    """Small numpy work with short sleeps, until ``stop``."""
    a = np.random.default_rng(0).random(64)
    while not stop.is_set():
        for _ in range(100):
            a = np.sin(a) + 0.001
        time.sleep(0.002)


def tick_cpu_us(partner: str, ticks: int, pause_s: float, busy: int) -> float:
    """Mean thread CPU time of a tick, µs: ``ticks`` ticks of a fresh trial (restarted when it
    ends), ``pause_s`` of sleep between ticks, ``busy`` busy threads beside."""
    cfg = TaskConfig()
    stop = threading.Event()
    threads = [threading.Thread(target=_busy, args=(stop,), daemon=True) for _ in range(busy)]
    for t in threads:
        t.start()
    try:
        runner = TrialRunner(cfg, [HumanController(), registry.make(partner)], seeds=[5])
        total = 0.0
        for _ in range(ticks):
            t0 = time.thread_time()
            runner.tick()
            total += time.thread_time() - t0
            if runner.done:
                runner = TrialRunner(cfg, [HumanController(), registry.make(partner)], seeds=[5])
            if pause_s:
                time.sleep(pause_s)
        return 1e6 * total / ticks
    finally:
        stop.set()
        for t in threads:
            t.join()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--partner", default="ts", help="the agent beside the person (default ts)")
    ap.add_argument("--ticks", type=int, default=1000, help="ticks per way (default 1000)")
    ap.add_argument("--busy", type=int, default=8, help="busy threads in the third way "
                    "(default 8)")
    args = ap.parse_args()
    if args.ticks < 1 or args.busy < 0:
        ap.error("--ticks must be >= 1 and --busy >= 0")
    before = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        tick_cpu_us(args.partner, 50, 0.0, 0)  # load the agent, compile the kernels
        rows = [("back to back", 0.0, 0), ("paced, 1 ms between ticks", 0.001, 0),
                (f"paced, beside {args.busy} busy threads", 0.001, args.busy)]
        print(f"{args.partner}: thread CPU per tick, {args.ticks} ticks each")
        for name, pause, busy in rows:
            us = tick_cpu_us(args.partner, args.ticks, pause, busy)
            print(f"  {name:<36} {us:7.0f} µs", flush=True)
    finally:
        sys.setswitchinterval(before)
    return 0


if __name__ == "__main__":
    sys.exit(main())
