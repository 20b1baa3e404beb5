"""Load: N co-play sessions at once on one server, each a scripted participant with an agent.

For each N in --sessions (default 1 4 8 16), and for each worker count in --workers (default:
``herding serve``'s own default, one worker per core), starts a fresh ``herding serve``
(127.0.0.1, a free port), creates N sessions whose one trial lasts --seconds with the --partner
agent (the trial does not end on success), and connects, per session, a scripted participant
that sends what the play page sends over the play websocket (held keys, changes only, and
pointer steering at 60 messages/s, in turns; a ping a second; ``scripted.participant``) and
a scripted tab that receives the viser scene. All trials start together. Then it reads every
trial's recording and prints one row per N:

- tick lateness (actual − scheduled start of a tick), ms: the median over sessions of each
  session's p50 and p99, and the worst session's p99 and max;
- ticks more than one 20 ms period late (caught up, never dropped), summed over sessions, how
  many sessions fell behind (their recordings are flagged ``fell_behind``), and the most real
  time a session's schedule gave up (more than 0.2 s behind, a trial moves its clock on rather
  than catch up; it then lasts that much longer);
- skipped frames: frames missing from the recordings (expected − recorded), summed;
- CPU: the server's processes' CPU time (the front and its workers) over the trials' wall time
  (100 % = one core), per session-tick, and the workers' part of it split by thread: the worker
  clock's (the ticks: inputs, decisions, the world's step, recording, scene frames) and the
  event loop's (the network: websockets in and out); and the whole machine's busy share of
  its cores (the scripted clients run on the same machine), with the share its host stole
  (``steal`` in /proc/stat: a virtual machine's cores waiting while the host runs something
  else), and a yardstick: the CPU time of a fixed piece of Python and numpy work just before
  the level, the machine's speed at the moment (rows are comparable where their yardsticks
  are alike).

Everything listens on 127.0.0.1 and every run is bounded by --seconds plus a timeout.

    # the README's table:
    .venv/bin/python benchmarks/load.py --sessions 1 4 8 16 32 --workers 1 2 --seconds 20
    # side by side with an older commit, in turn, level by level:
    git worktree add /tmp/base COMMIT
    .venv/bin/python benchmarks/load.py --sessions 8 16 32 --workers 2 --against /tmp/base
    .venv/bin/python benchmarks/load.py --sessions 8 --seconds 60 --json out.json
"""

from __future__ import annotations

import argparse
import http.client
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import scripted

from herding.record import read_trial
from server.clock import CLOCK_THREAD, CLOCKS
from server.serve_config import ServeConfig

TOKEN = "load-benchmark"
STOP_WAIT_S = 30.0
"""How long a level waits for its server to stop after SIGTERM before killing it, s (an
overloaded server may still be draining its sessions; the row says so)."""

def _cpu_seconds(pid: int, task: int | None = None) -> float:
    """User + system CPU time of a process (or of its thread ``task``), s."""
    where = f"/proc/{pid}" if task is None else f"/proc/{pid}/task/{task}"
    fields = Path(f"{where}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _split_cpu(workers: list[int]) -> dict[str, float]:
    """The workers' CPU time by what their threads do, s: ``ticks``, the worker clock's
    thread (named ``CLOCK_THREAD``; none on a checkout older than the name), ``network``,
    the main thread (the event loop: the websockets in and out), and ``other``."""
    out = {"ticks": 0.0, "network": 0.0, "other": 0.0}
    for pid in workers:
        try:
            tasks = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
        except OSError:  # ended
            continue
        for tid in tasks:
            try:
                name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
                cpu = _cpu_seconds(pid, tid)
            except OSError:  # the thread ended
                continue
            kind = "network" if tid == pid else "ticks" if name == CLOCK_THREAD else "other"
            out[kind] += cpu
    return out


def _machine_busy() -> tuple[int, int, int]:
    """(busy, stolen, total) jiffies of all CPUs: stolen, the time a virtual machine's CPUs
    were ready to run but its host ran something else (``steal`` in /proc/stat)."""
    v = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:9]]
    idle = v[3] + v[4]
    return sum(v) - idle, v[7] if len(v) > 7 else 0, sum(v)


def _yardstick_ms() -> float:
    """The CPU time of a fixed piece of Python and numpy work, ms, the best of 3: this
    machine's speed at the moment, measured the same way before every level (a host that
    runs other machines' work beside it can make the same code run slower by half without
    stealing any time from it)."""
    best = math.inf
    rng = np.random.default_rng(0)
    x = rng.random((4, 2))
    for _ in range(3):
        t0 = time.process_time()
        acc = 0.0
        for i in range(20_000):
            acc += float(np.hypot(*(x[i % 4] - x[(i + 1) % 4]))) + i % 7
        best = min(best, time.process_time() - t0)
    return 1e3 * best


def _post(base: str, path: str, body: dict[str, Any], source: str) -> dict[str, Any]:
    """POST a JSON body from the address ``source`` (each participant has their own: a server
    lets one address hold only a few sessions not yet started)."""
    host, port = base.removeprefix("http://").rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=30, source_address=(source, 0))
    try:
        conn.request("POST", path, body=json.dumps(body).encode(),
                     headers={"Content-Type": "application/json",
                              "Authorization": f"Bearer {TOKEN}"})
        r = conn.getresponse()
        if r.status >= 400:
            raise RuntimeError(f"{path}: {r.status} {r.read()[:200]!r}")
        return json.loads(r.read())
    finally:
        conn.close()


def _family(pid: int) -> list[int]:
    """The process ``pid`` and its children (a front's workers)."""
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                kids.append(int(entry.name))
    return [pid, *kids]


def _family_cpu(pids: list[int]) -> float:
    """Their CPU time, s (a process that has ended counts 0)."""
    total = 0.0
    for pid in pids:
        try:
            total += _cpu_seconds(pid)
        except OSError:
            pass
    return total


def _stat(f: Any, values: list[float]) -> float:
    """``f(values)`` as a float, NaN when there are none (no recording could be read)."""
    return float(f(values)) if values else float("nan")


def run(n: int, seconds: float, partner: str, tmp: Path, max_trials: int,
        workers: int | None, clock: str | None = "worker",
        tree: Path | None = None) -> dict[str, Any]:
    """One load level: n sessions for ``seconds`` on a server with ``workers`` worker
    processes (None: ``herding serve``'s default, one per core) whose trials ``clock`` ticks
    (``herding serve --clock``; None: the server's default, for a checkout older than the
    flag), the server of this checkout or of the checkout ``tree``; returns its figures."""
    yardstick = _yardstick_ms()
    proto = tmp / f"load{n}.toml"
    proto.write_text(f'name = "load"\n[[block]]\nname = "load"\npartner = "{partner}"\n'
                     f"trials = 1\nseed = 7000\n"
                     f"set = {{ trial_length_s = {seconds}, end_on_success = false }}\n")
    rec = Path(tempfile.mkdtemp(prefix=f"rec{n}-", dir=tmp))  # its own, for repeated levels
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--partner", partner,
         "--protocol", str(proto), "--recordings", str(rec), "--countdown", "1",
         "--token", TOKEN, "--max-trials", str(max_trials),
         *([] if clock is None else ["--clock", clock]),
         *([] if workers is None else ["--workers", str(workers)])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        cwd=tree, env=None if tree is None else {**os.environ, "PYTHONPATH": str(tree)})
    try:
        base = None
        while base is None:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                raise RuntimeError("the server did not start")
            m = re.search(r"Open (http://[\d.]+:\d+)/", line)
            base = m.group(1) if m else None
        threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
        made = [_post(base, "/api/sessions", {"participant": f"L{i:02d}", "protocol": "load"},
                      f"127.0.0.{10 + i}") for i in range(n)]
        go, stop = threading.Event(), threading.Event()
        threads = [threading.Thread(target=f, args=a, daemon=True) for m in made
                   for f, a in ((scripted.participant, (base, m["id"], m["key"], stop, 60.0,
                                                         go)),
                                (scripted.tab, (base, m["id"], TOKEN, stop)))]
        for t in threads:
            t.start()
        time.sleep(2.0)  # every socket and tab connected
        family = _family(proc.pid)
        cpu0, busy0, wall0 = _family_cpu(family), _machine_busy(), time.perf_counter()
        split0 = _split_cpu(family[1:] or family)
        go.set()
        rounds = math.ceil(n / max_trials) if max_trials else 1  # queued sessions run later
        deadline = time.monotonic() + rounds * (seconds + 5) + 30
        while len(list(rec.rglob("*.jsonl.gz"))) < n and time.monotonic() < deadline:
            time.sleep(0.25)
        waited_out = len(list(rec.rglob("*.jsonl.gz"))) < n  # CPU is counted up to here
        wall = time.perf_counter() - wall0
        split = {k: v - split0[k] for k, v in _split_cpu(family[1:] or family).items()}
        cpu, busy = _family_cpu(family) - cpu0, _machine_busy()  # (the split's span within)
        stop.set()
        for t in threads:
            t.join(timeout=5)
    finally:
        proc.terminate()
        try:
            proc.wait(STOP_WAIT_S)
            stop_clean = True
        except subprocess.TimeoutExpired:  # overloaded and still draining: stopped by force
            print(f"  the server did not stop within {STOP_WAIT_S:.0f} s of SIGTERM; killed",
                  file=sys.stderr, flush=True)
            proc.kill()
            proc.wait(STOP_WAIT_S)
            stop_clean = False
    expected = round(seconds / 0.02) + 1
    p50s, p99s, maxes, behind, fell, skipped, lost, wall_s = [], [], [], 0, 0, 0, 0.0, []
    ticks = 0
    paths = sorted(rec.rglob("*.jsonl.gz"))  # a recording cut off is still *.jsonl.gz.partial
    cut_off = len(list(rec.rglob("*.jsonl.gz.partial")))
    for path in paths:
        trial = read_trial(path)
        late = (trial.tick_s[1:, 1] - trial.tick_s[1:, 0]) * 1e3
        p50s.append(np.percentile(late, 50))
        p99s.append(np.percentile(late, 99))
        maxes.append(late.max())
        behind += int(np.sum(late > 20.0))
        fell += bool(trial.outcome.get("fell_behind"))
        lost = max(lost, trial.outcome.get("schedule_lost_s", 0.0))
        wall_s.append(trial.tick_s[-1, 1])
        skipped += expected - trial.frames
        ticks += trial.frames - 1
    skipped += (n - len(paths)) * expected
    return {
        "code": "this" if tree is None else str(tree),
        "sessions": n, "workers": len(family) - 1 or 1, "clock": clock or "default",
        "seconds": seconds,
        "partner": partner,
        "recordings": len(paths),
        "server_stopped_cleanly": stop_clean,
        "recordings_cut_off": cut_off,
        "wait_ran_out": waited_out,
        "lateness_ms": {"median_p50": _stat(np.median, p50s), "median_p99": _stat(np.median, p99s),
                        "worst_p99": _stat(np.max, p99s), "worst_max": _stat(np.max, maxes)},
        "ticks_over_20ms": behind, "sessions_fell_behind": fell, "skipped_frames": skipped,
        "worst_schedule_lost_s": lost, "longest_trial_wall_s": _stat(np.max, wall_s),
        "server_cpu_percent_of_a_core": 100 * cpu / wall,
        "server_cpu_per_session_tick_us": 1e6 * cpu / max(1, ticks),
        "worker_cpu_per_session_tick_us": {k: 1e6 * v / max(1, ticks) for k, v in split.items()},
        "machine_busy_percent": 100 * (busy[0] - busy0[0]) / max(1, busy[2] - busy0[2]),
        "machine_steal_percent": 100 * (busy[1] - busy0[1]) / max(1, busy[2] - busy0[2]),
        "yardstick_ms": yardstick,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, nargs="+", default=[1, 4, 8, 16],
                    help="load levels: concurrent sessions (default 1 4 8 16; at most 64, a "
                    "server's most)")
    ap.add_argument("--seconds", type=float, default=30.0, help="trial length, s (default 30)")
    ap.add_argument("--partner", default="ts", help="every session's agent (default ts)")
    ap.add_argument("--max-trials", type=int, default=0,
                    help="the server's --max-trials (default 0: no limit, every session runs "
                    "at once)")
    ap.add_argument("--workers", type=int, nargs="+", metavar="W",
                    help="run every load level on a server with each of these worker counts "
                    "(herding serve --workers; default: its default, one per core)")
    ap.add_argument("--clock", nargs="+", choices=CLOCKS, default=[ServeConfig().clock],
                    help="run every level with each of these clocks (herding serve --clock: "
                    "worker, one per worker process, the default; trial, one per trial), side "
                    "by side")
    ap.add_argument("--against", type=Path, metavar="DIR",
                    help="before each level on this checkout, run it on the server of the "
                    "checkout DIR (e.g. `git worktree add /tmp/base COMMIT`), with that "
                    "server's default clock: the two side by side, in turn")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    if args.against is not None and not (args.against / "server" / "cli.py").is_file():
        ap.error(f"--against {args.against}: not a checkout of this project (no server/cli.py)")
    if any(not 1 <= n <= 64 for n in args.sessions) or not 1 <= args.seconds <= 300:
        ap.error("sessions must be 1..64 and seconds 1..300")
    if args.workers and any(not 1 <= w <= 16 for w in args.workers):
        ap.error("workers must be 1..16")
    rows = []
    print(f"{'code':>5} {'clock':>7} {'W':>2} {'N':>3}  {'p50':>6} {'p99':>6} "
          f"{'worst p99':>9} {'max':>7}  "
          f"{'>20ms':>6} "
          f"{'fell':>4} {'lost s':>6} {'skipped':>7}  {'server CPU':>10} {'µs/tick':>7} "
          f"{'ticks':>5} {'net':>4} {'machine':>7} {'stolen':>6} {'yardstick':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for workers in args.workers or [None]:
            for n in args.sessions:
                against = [] if args.against is None else [(args.against.resolve(), None)]
                for tree, clock in [*against, *((None, c) for c in args.clock)]:
                    print(f"  running {n} session(s) for {args.seconds:.0f} s on "
                          f"{'the default' if workers is None else workers} worker(s), "
                          f"{clock or 'its default'} clock, "
                          f"{'this checkout' if tree is None else tree} ...",
                          file=sys.stderr, flush=True)
                    r = run(n, args.seconds, args.partner, Path(tmp), args.max_trials,
                            workers, clock, tree)
                    rows.append(r)
                    _row(r)
    print("code: this checkout, or --against's (other). W: worker processes. lateness in ms: "
          "medians over sessions of each session's p50 and p99; the worst session's p99 and "
          "max. >20ms: ticks a period late (caught up); "
          "fell: sessions flagged fell_behind; lost s: the most real time a session's schedule "
          "gave up (it ran that much longer); skipped: frames missing. server CPU: the server's "
          "processes (front and workers) together, 100 % = one core; µs/tick: that CPU time "
          "per session-tick (a trial's tick, with its recording, scene and input); ticks, net: "
          "the workers' part of it on their clock's thread and on their event loop's (the "
          "websockets); machine: "
          "the share of all cores busy; stolen: the share the host took from this virtual "
          "machine's cores; yardstick: the CPU time of a fixed piece of work just before "
          "the level (the machine's speed then: compare rows of like yardsticks).")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


def _row(r: dict[str, Any]) -> None:
    """Print one row of the table."""
    lat, n = r["lateness_ms"], r["sessions"]
    code = "this" if r["code"] == "this" else "other"
    print(f"{code:>5} {r['clock']:>7} {r['workers']:>2} {n:>3}  {lat['median_p50']:6.3f} "
          f"{lat['median_p99']:6.2f} "
          f"{lat['worst_p99']:9.2f} {lat['worst_max']:7.1f}  {r['ticks_over_20ms']:>6} "
          f"{r['sessions_fell_behind']:>4} {r['worst_schedule_lost_s']:6.1f} "
          f"{r['skipped_frames']:>7}  "
          f"{r['server_cpu_percent_of_a_core']:9.0f}% "
          f"{r['server_cpu_per_session_tick_us']:7.0f} "
          f"{r['worker_cpu_per_session_tick_us']['ticks']:5.0f} "
          f"{r['worker_cpu_per_session_tick_us']['network']:4.0f} "
          f"{r['machine_busy_percent']:6.0f}% "
          f"{r['machine_steal_percent']:5.1f}% {r['yardstick_ms']:7.0f}ms"
          + ("" if not r["wait_ran_out"] else
             f"  (not all ended in the wait: {r['recordings']} of {n} read; CPU and ticks "
             "cover different spans)")
          + ("" if r["server_stopped_cleanly"] else "  (killed at the end)"),
          flush=True)


if __name__ == "__main__":
    sys.exit(main())
