"""Co-play timing: one session with the shipped ts partner, driven by a scripted participant.

Starts the server in this process (127.0.0.1, a free port), creates a session whose one trial
lasts --seconds (the trial does not end on success, so it runs the whole time), and drives
seat 0 from a scripted websocket client that sends what the play page sends
(``scripted.participant``: a quarter-second of held keys, diagonals included, a message at
each change, then a quarter-second of pointer steering at --rate messages/s, and so on; a
ping a second). A
scripted tab receives the viser scene through the proxy as a browser would (or, with
--browser, a real headless Chromium tab does, rendering in software on the same two cores).
Then it reads the trial's recording and prints:

- frames: recorded vs expected, and whether any tick is missing (every frame k must exist and
  tick k be scheduled at k × 20 ms);
- tick lateness (actual − scheduled start), ms: p50, p99, max; ticks more than 20 ms late;
- server-side input latency (an event's arrival to the start of the tick that applied it),
  ms: p50, p99, max, over all events;
- bytes per second to the viser tab (the scene) and to the play page (status messages).

    .venv/bin/python benchmarks/coplay.py                 # 60 s, as in the README
    .venv/bin/python benchmarks/coplay.py --browser --json out.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import scripted

from herding.record import read_trial
from policies import registry
from server.app import ServerOptions, create_app
from server.messages import SessionRequest
from server.protocol import load_protocol
from server.run import serving

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--no-first-run", "--disable-component-update",
         "--disable-sync"]

def _check(name: str) -> None:
    if name != "human" and name not in registry.REGISTRY:
        raise ValueError(f"unknown partner {name!r}")


def _make(name: str):
    controller = registry.make(name)
    import torch

    torch.set_num_threads(1)
    return controller


def _percentiles(x: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="trial length, s (default 60)")
    ap.add_argument("--rate", type=float, default=60.0,
                    help="pointer messages per second while steering (60)")
    ap.add_argument("--partner", default="ts", help="the agent partner (default ts)")
    ap.add_argument("--browser", action="store_true",
                    help="watch with a real headless Chromium tab (software WebGL on the same "
                    "cores, reniced) instead of the scripted tab")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        proto = Path(tmp) / "bench.toml"
        proto.write_text(
            f'name = "bench"\n[[block]]\nname = "timing"\npartner = "{args.partner}"\n'
            f"trials = 1\nseed = 4242\n"
            f"set = {{ trial_length_s = {args.seconds}, end_on_success = false }}\n",
            encoding="utf-8")
        opts = ServerOptions(recordings=Path(tmp) / "rec", check_partner=_check,
                             make_partner=_make, protocols=[load_protocol(proto, _check)],
                             countdown_s=2.0, partners=[args.partner])
        app = create_app(opts)
        with serving(app) as base:
            session = app.state.coplay.new_session(
                SessionRequest(participant="bench", protocol="bench"))
            sid = session.id
            browser = None
            counts = {"sent": 0, "status_bytes": 0}
            stop = threading.Event()
            if args.browser:
                if not CHROMIUM.exists():
                    print(f"--browser needs {CHROMIUM}", file=sys.stderr)
                    return 2
                from playwright.sync_api import sync_playwright

                pw = sync_playwright().start()
                browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
                page = browser.new_page(viewport={"width": 900, "height": 520})
                page.goto(f"{base}/watch/{sid}?fixedDpr=0.25&token={opts.token}")
                page.wait_for_function("window.herding && window.herding.status",
                                       timeout=30e3)
                # The tab stands in for a participant's own machine: lowest priority here.
                pids = subprocess.run(["pgrep", "-f", "chromium"], capture_output=True,
                                      text=True).stdout.split()
                subprocess.run(["renice", "-n", "19", "-p", *pids], capture_output=True,
                               check=False)
                print("a Chromium tab watches the session", flush=True)
            else:
                threading.Thread(target=scripted.tab, daemon=True,
                                 args=(base, sid, opts.token, stop)).start()
                print("a scripted tab receives the viser scene", flush=True)
            def status_bytes(n: int) -> None:
                counts["status_bytes"] += n

            def play() -> None:
                counts["sent"] = scripted.participant(base, sid, session.seats[0].key, stop,
                                                      args.rate, received=status_bytes)

            player = threading.Thread(target=play)
            player.start()
            while session.state != "running":
                time.sleep(0.01)
            bytes0, t_start = session.bytes_out, time.perf_counter()
            status0 = counts["status_bytes"]
            last = -1
            while session.state == "running":
                done = int(session.stats.ticks)
                if done // 500 != last:
                    last = done // 500
                    print(f"  {done * 0.02:5.1f} / {args.seconds:.0f} s", flush=True)
                time.sleep(0.2)
            elapsed = time.perf_counter() - t_start
            viser_rate = (session.bytes_out - bytes0) / elapsed
            status_rate = (counts["status_bytes"] - status0) / elapsed
            stop.set()
            player.join()
            if browser is not None:
                browser.close()
                pw.stop()
        (path,) = sorted((Path(tmp) / "rec").rglob("*.jsonl.gz"))
        trial = read_trial(path)

    dt = 0.02
    expected = round(args.seconds / dt) + 1
    sched, actual = trial.tick_s[1:, 0], trial.tick_s[1:, 1]
    on_schedule = bool(np.allclose(sched, np.arange(trial.frames - 1) * dt, atol=1e-9))
    late_ms = (actual - sched) * 1e3
    events = [e for e in trial.inputs if "arrive_s" in e]
    latency_ms = np.array([(trial.tick_s[e["k"] + 1, 1] - e["arrive_s"]) * 1e3
                           for e in events])
    out = {
        "partner": args.partner, "seconds": args.seconds, "browser": browser is not None,
        "frames": trial.frames, "frames_expected": expected,
        "no_frame_skipped": trial.frames == expected,
        "schedule_kept": on_schedule,
        "tick_lateness_ms": _percentiles(late_ms),
        "ticks_over_20ms_late": int(np.sum(late_ms > dt * 1e3)),
        "input_events": len(events), "messages_sent": counts["sent"],
        "input_latency_ms": _percentiles(latency_ms),
        "viser_bytes_per_s": viser_rate, "status_bytes_per_s": status_rate,
    }
    print(f"frames {trial.frames} of {expected}; no frame skipped: {out['no_frame_skipped']}; "
          f"every tick scheduled at k × 20 ms: {on_schedule}")
    lat = out["tick_lateness_ms"]
    print(f"tick lateness ms: p50 {lat['p50']:.3f}  p99 {lat['p99']:.3f}  max {lat['max']:.3f}"
          f"  (ticks > 20 ms late: {out['ticks_over_20ms_late']})")
    il = out["input_latency_ms"]
    print(f"input latency ms (arrival → applying tick), {len(events)} events: "
          f"p50 {il['p50']:.2f}  p99 {il['p99']:.2f}  max {il['max']:.2f}")
    print(f"bytes/s per client: viser scene {viser_rate:,.0f}, play-page status "
          f"{status_rate:,.0f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
