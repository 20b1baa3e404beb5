"""Felt latency (issue 21): a key press → the scene's update in the page, and → the herder
drawn moved, over a link of a given round trip, with and without prediction.

A server runs in this process (127.0.0.1, a free port) with two one-block protocols, one with
``predict = true``; a headless Chromium (Debian's ``/usr/bin/chromium``, driven by playwright,
flags as tests/web/test_browser.py's) opens each one's play page through a delaying TCP proxy on
127.0.0.1 (tests/server/test_connection.py's ``DelayingProxy``, holding every chunk half the round
trip each way; none at 0 ms), starts the trial and presses D or A (whichever heads for the
field's middle) ``--presses`` times, each held until both moments below are seen, then let go
until the herder is at rest. Per press, on the page's own clock, from the keydown event's
time stamp:

- **scene**: the first frame message of the own herder that shows it moved (≥ 5 mm) arrives
  in the page. A predicting block's server sends these each tick; for the other block this
  benchmark makes the server send them too (``Stage.send_frames``, right after the tick's
  viser update, on the same link), so both are timed alike;
- **drawn**: the start of the animation frame that drew the herder moved (≥ 5 mm); it shows
  when that frame is composited, a little later (the longer, the slower the frames). Without
  prediction the canvas itself, read back in each animation frame after viser's client has
  drawn it (the WebGL context is made with ``preserveDrawingBuffer``; the centre of the own
  disc's blue pixels; the read-back waits for the frame's drawing, which slows the page a
  little); with prediction the page's own drawing of it (``#herding-own``, placed by
  web/play.js in the frame).

Prints a table (median and 90th percentile, ms) and writes ``benchmarks/results/latency.txt``
and ``.json`` (with the machine's load average). Bounded: each page's presses stop at
``--budget-s`` / (round trips × 2) seconds.

    .venv/bin/python benchmarks/latency.py                   # 0 / 50 / 150 ms, 10 presses
    .venv/bin/python benchmarks/latency.py --rtt 0 150 --presses 20
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from server.app import create_app  # noqa: E402
from server.run import serving  # noqa: E402
from server.stage import Stage  # noqa: E402
from tests.server.test_connection import DelayingProxy, port_of  # noqa: E402
from tests.serverkit import options, protocol, start_session  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "latency"
MOVED_M = 0.005
"""How far the herder must have gone for a frame or a drawing to count as showing it, m."""
HOOK = """
window.latency = (() => {
  const MOVED = @MOVED@;
  const L = { gl: null, canvas: null, armed: null, presses: [], frames: [] };
  // the canvas kept readable after it is shown, so the drawn disc can be read back
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, attrs) {
    if (kind === "webgl2" || kind === "webgl") {
      const gl = getContext.call(this, kind, { ...(attrs || {}), preserveDrawingBuffer: true });
      if (gl) { L.gl = gl; L.canvas = this; }
      return gl;
    }
    return getContext.call(this, kind, attrs);
  };
  addEventListener("keydown", (e) => {
    if (L.armed && L.armed.press === null && !e.repeat) L.armed.press = e.timeStamp;
  }, true);
  // the play socket's frame messages, as they arrive
  const Native = window.WebSocket;
  window.WebSocket = class extends Native {
    constructor(...args) {
      super(...args);
      if (String(args[0]).includes("/ws/play/")) this.addEventListener("message", (ev) => {
        const m = JSON.parse(ev.data);
        if (m.type !== "frame") return;
        const now = performance.now();
        L.frames.push(m.own[0]);
        if (L.frames.length > 6) L.frames.shift();
        const a = L.armed;
        if (a && a.press !== null && a.scene === null && (m.own[0] - a.x0) * a.dir > MOVED)
          a.scene = now;
      });
    }
  };
  function blueCentre(xy) {  // the own disc's blue pixels around world point xy: centre, m
    const gl = L.gl, v = window.herding.view, r = L.canvas.getBoundingClientRect();
    const scale = gl.drawingBufferHeight / r.height;  // buffer pixels per CSS pixel
    const px = r.height / (2 * v.height * Math.tan(v.fov / 2));  // CSS pixels per metre
    const cx = gl.drawingBufferWidth / 2 + (xy[0] - v.centre[0]) * px * scale;
    const cy = gl.drawingBufferHeight / 2 + (xy[1] - v.centre[1]) * px * scale;  // from below
    const w = Math.round(0.12 * px * scale), x0 = Math.max(0, Math.round(cx) - w);
    const y0 = Math.max(0, Math.round(cy) - 1), n = 2 * w + 1;
    const buf = new Uint8Array(n * 3 * 4), bound = gl.getParameter(gl.FRAMEBUFFER_BINDING);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.readPixels(x0, y0, n, 3, gl.RGBA, gl.UNSIGNED_BYTE, buf);
    gl.bindFramebuffer(gl.FRAMEBUFFER, bound);
    let sum = 0, count = 0;
    for (let i = 0; i < n * 3; i++) {
      const [rr, g, b] = [buf[4 * i], buf[4 * i + 1], buf[4 * i + 2]];
      if (b > 120 && rr < 80 && g > 60 && g < 170) { sum += x0 + (i % n); count += 1; }
    }
    return count ? (sum / count - gl.drawingBufferWidth / 2) / (px * scale) + v.centre[0] : null;
  }
  L.arm = (dir, predict) => {
    const own = window.herding.own;
    const a = { dir, predict, press: null, scene: null, drawn: null, x0: own.server[0],
      y0: own.server[1], c0: null };
    if (!predict) a.c0 = blueCentre([a.x0, a.y0]);
    L.armed = a;
    if (predict) {  // the page's drawing: the animation frame in which play.js places it
      let drawn = own.drawn;
      Object.defineProperty(own, "drawn", { configurable: true, get: () => drawn, set: (v) => {
        drawn = v;
        if (a.press !== null && a.drawn === null && (v[0] - a.x0) * dir > MOVED)
          a.drawn = document.timeline.currentTime;
      } });
    } else (function look(t) {  // the canvas, read back after viser's client drew this frame
      if (L.armed !== a) return;
      if (a.press !== null && a.drawn === null) {
        const c = blueCentre([a.x0, a.y0]);
        if (c !== null && a.c0 !== null && (c - a.c0) * dir > MOVED) a.drawn = t;
      }
      requestAnimationFrame(look);
    })(performance.now());
    return a.c0 !== null || predict;
  };
  L.result = () => {
    const a = L.armed;
    return a && a.scene !== null && a.drawn !== null ?
      { scene_ms: a.scene - a.press, drawn_ms: a.drawn - a.press } : null;
  };
  L.still = (predict) => {  // the herder at rest: the last frames alike (and drawn there)
    const f = L.frames, own = window.herding.own;
    return f.length >= 6 && f.every((x) => x === f[0]) &&
      (!predict || Math.abs(own.drawn[0] - own.server[0]) < 1e-3);
  };
  return L;
})();
""".replace("@MOVED@", repr(MOVED_M))


def send_frames_always() -> None:
    """Make every seat's page get its herder's frames (``Stage.send_frames``), predicting or
    not, so that the scene's arrival is timed alike in both modes."""
    shown = Stage._show

    def show(self: Stage, world: Any) -> None:
        shown(self, world)
        if world is not None:
            self.send_frames(world, [i for i in range(2) if not self.predicted(i)])

    Stage._show = show  # type: ignore[method-assign]


def pct(xs: list[float], q: float) -> float | None:
    """The q-th percentile of xs (nearest rank), or None for none."""
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q / 100 * len(s) + 0.5) - 1))]


def run_page(browser: Any, base: str, url_base: str, protocol: str, presses: int,
             budget_s: float, viewport: dict[str, int], dpr: float) -> list[dict[str, float]]:
    """One page of ``protocol`` (opened at ``url_base``): its presses' timings, ms."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    predict = protocol == "predict"
    session = start_session(base, participant=f"L-{protocol}-{time.monotonic_ns()}",
                            protocol=protocol)
    context = browser.new_context(viewport=viewport)
    page = context.new_page()
    page.add_init_script(HOOK)
    page.goto(url_base + session["play_url"] + f"&fixedDpr={dpr:g}")
    page.wait_for_function("window.herding && window.herding.status && window.herding.status"
                           ".state === 'ready' && window.herding.view && window.herding.own"
                           ".server && window.latency.gl && window.herding.pongs >= 2",
                           timeout=120e3)
    page.keyboard.press("Space")
    page.wait_for_function("window.herding.status.state === 'running' && "
                           f"window.latency.still({str(predict).lower()})", timeout=60e3)
    out = []
    deadline = time.monotonic() + budget_s
    while len(out) < presses and time.monotonic() < deadline:
        x = page.evaluate("window.herding.own.server[0]")
        key, direction = ("KeyA", -1) if x > 0 else ("KeyD", 1)
        page.wait_for_function(f"window.latency.arm({direction}, {str(predict).lower()})",
                               timeout=30e3, polling=50)
        page.keyboard.down(key)
        try:
            page.wait_for_function("window.latency.result() !== null", timeout=10e3)
            out.append(page.evaluate("window.latency.result()"))
        except PlaywrightTimeout:
            armed = page.evaluate("(({gl, canvas, ...a}) => a)(window.latency.armed)")
            print(f"  a press not seen in 10 s: {armed}", flush=True)
        finally:
            page.keyboard.up(key)
        page.wait_for_function(f"window.latency.still({str(predict).lower()})", timeout=30e3)
    context.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--rtt", type=float, nargs="+", default=[0.0, 50.0, 150.0],
                        help="round trips to measure at, ms (default 0 50 150)")
    parser.add_argument("--presses", type=int, default=10, help="key presses per page")
    parser.add_argument("--budget-s", type=float, default=120.0,
                        help="seconds of presses in all, shared by the pages (default 120)")
    parser.add_argument("--viewport", default="640x360", help="the page's size, CSS px")
    parser.add_argument("--dpr", type=float, default=0.5,
                        help="viser's fixedDpr: canvas pixels per CSS pixel (default 0.5; "
                        "software WebGL draws 4x fewer pixels than at 1)")
    parser.add_argument("--out", type=Path, default=OUT, help="results, without extension")
    args = parser.parse_args()
    import pytest

    try:
        from tests.web.test_browser import CHROMIUM, FLAGS
    except pytest.skip.Exception:
        sys.exit("this needs Debian's /usr/bin/chromium and the playwright package")
    from playwright.sync_api import sync_playwright

    width, height = (int(v) for v in args.viewport.split("x"))
    viewport = {"width": width, "height": height}
    send_frames_always()
    texts = [protocol("still", 1, 3600.0, name="plain"),
             protocol("still", 1, 3600.0, name="predict", predict=True)]
    load_before = os.getloadavg()
    started = time.monotonic()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        app = create_app(options(Path(tmp), texts, countdown_s=0.3))
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        with serving(app) as base:
            per_page = args.budget_s / (2 * len(args.rtt))
            for rtt in args.rtt:
                proxy = DelayingProxy(port_of(base), rtt / 2e3) if rtt > 0 else None
                with proxy if proxy is not None else _Direct(base) as link:
                    for name in ("plain", "predict"):
                        got = run_page(browser, base, link.base, name, args.presses,
                                       per_page, viewport, args.dpr)
                        scene = [g["scene_ms"] for g in got]
                        drawn = [g["drawn_ms"] for g in got]
                        rows.append({"rtt_ms": rtt, "predict": name == "predict",
                                     "presses": len(got), "scene_ms": scene, "drawn_ms": drawn})
                        print(f"rtt {rtt:g} ms, {name}: {len(got)} presses", flush=True)
            for session in list(app.state.coplay.sessions.values()):
                session.close()
        browser.close()
    wall_s = time.monotonic() - started
    table = _table(rows)
    note = (f"load average before: {load_before[0]:.2f} {load_before[1]:.2f} "
            f"{load_before[2]:.2f}; after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
            f"{os.cpu_count()} cores; wall {wall_s:.0f} s; viewport {args.viewport} at "
            f"fixedDpr={args.dpr:g}, Chromium headless, software WebGL (SwiftShader)")
    text = f"{table}\n\n{note}\ncommand: {' '.join(sys.argv)}\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".txt").write_text(text, encoding="utf-8")
    args.out.with_suffix(".json").write_text(json.dumps(
        {"rows": rows, "note": note, "moved_m": MOVED_M, "load_before": load_before,
         "wall_s": wall_s}, indent=1), encoding="utf-8")


class _Direct:
    """No proxy: the page opens the server itself (a round trip of 0 ms added)."""

    def __init__(self, base: str) -> None:
        self.base = base

    def __enter__(self) -> _Direct:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def _table(rows: list[dict[str, Any]]) -> str:
    """Median / p90 per round trip, without and with prediction, side by side."""
    head = ("| round trip | presses | scene (off) | drawn (off) | presses | scene (on) | "
            "drawn (on) |\n|---|---|---|---|---|---|---|")
    lines = [head]
    by = {(r["rtt_ms"], r["predict"]): r for r in rows}
    for rtt in sorted({r["rtt_ms"] for r in rows}):
        cells = [f"{rtt:g} ms"]
        for predict in (False, True):
            r = by[(rtt, predict)]
            cells.append(str(r["presses"]))
            for key in ("scene_ms", "drawn_ms"):
                xs = r[key]
                cells.append(f"{statistics.median(xs):.0f} / {pct(xs, 90):.0f}" if xs else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return ("press → scene update in the page, and → drawn moved, ms: median / p90 "
            "(prediction off | on)\n\n" + "\n".join(lines))


if __name__ == "__main__":
    main()
