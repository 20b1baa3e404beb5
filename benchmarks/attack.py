"""Attack figures (issue 12): what one anonymous client costs a `herding serve` process.

Starts ``herding serve`` in its own process on 127.0.0.1 (a free port, a scratch recordings
folder) and measures, printing each figure with the machine's load average beside it:

1. **A 150 MB body** POSTed to ``/api/sessions``, once with a ``Content-Length`` and once
   chunked: the answer, and the server's peak RSS growth, MB (``VmHWM`` after the attack
   minus ``VmRSS`` before it; the peak is reset first through ``/proc/PID/clear_refs``).
2. **180 connections held open**, 150 idle and 30 trickling their headers one byte a second:
   the start page's answer time while they are open (the slowest of 5 requests), s, and how
   long the server takes to have closed them all, s.
3. **Recovery of a cut-off 60,000-frame recording** (20 minutes of a live trial, random
   positions, so it compresses worse than a real one): ``server.store.recover_partials``'s
   time, s, against reading and re-writing it (``read_partial_trial`` then ``write_trial``,
   what recovery did before), and the server's start-up time with and without it in its
   folder, s.

    .venv/bin/python benchmarks/attack.py
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from herding.record import read_partial_trial, write_trial
from server.store import recover_partials

BODY_BYTES = 150 * 10**6
IDLE, SLOW = 150, 30
FRAMES = 60_000


def load() -> str:
    """The machine's 1, 5 and 15 minute load averages (2 cores)."""
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f}"


def serve(folder: Path) -> tuple[subprocess.Popen[str], str, float]:
    """`herding serve` on a free port with ``folder`` as its recordings: (process, base URL,
    seconds until it listened)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--partner", "dpmp",
         "--recordings", str(folder), "--token", "attack"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        m = re.search(r"Open (http://[\d.]+:\d+)/", line)
        if m:
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
            return proc, m.group(1), time.perf_counter() - t0
    raise RuntimeError("the server did not start")


def stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


def status_kb(pid: int, field: str) -> int:
    """A ``/proc/PID/status`` field (VmRSS, VmHWM), kB."""
    text = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(rf"^{field}:\s+(\d+) kB", text, re.M).group(1))


def address(base: str) -> tuple[str, int]:
    host, port = base.removeprefix("http://").rsplit(":", 1)
    return host, int(port)


def big_body(base: str, pid: int, chunked: bool) -> tuple[str, float]:
    """POST a BODY_BYTES body; (the server's first answer line, peak RSS growth in MB)."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    before = status_kb(pid, "VmRSS")
    sock = socket.create_connection(address(base), timeout=30)
    framing = b"Transfer-Encoding: chunked" if chunked else b"Content-Length: %d" % BODY_BYTES
    sock.sendall(b"POST /api/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
                 b"\r\n" + framing + b"\r\n\r\n")
    piece = b" " * (1 << 20)
    answer = b""
    try:
        for _ in range(BODY_BYTES // len(piece)):
            sock.sendall(b"%x\r\n%s\r\n" % (len(piece), piece) if chunked else piece)
        if chunked:
            sock.sendall(b"0\r\n\r\n")
    except OSError:
        pass  # the server closed the connection: refused
    try:
        answer = sock.recv(200)
    except OSError as err:
        answer = f"(no answer: {err.strerror or err})".encode()
    sock.close()
    time.sleep(0.5)
    growth = (status_kb(pid, "VmHWM") - before) / 1024
    return answer.split(b"\r\n", 1)[0].decode(errors="replace") or "(closed)", growth


def held_connections(base: str) -> tuple[float, float, int]:
    """Hold IDLE idle and SLOW slow-header connections; (slowest start-page answer, s, time
    until the server closed them all, s, how many it had not closed after 60 s)."""
    socks = [socket.create_connection(address(base)) for _ in range(IDLE + SLOW)]
    t0 = time.monotonic()
    done = threading.Event()

    def trickle() -> None:
        for s in socks[IDLE:]:
            s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")
        while not done.wait(1.0):
            for s in socks[IDLE:]:
                try:
                    s.sendall(b"X")
                except OSError:
                    pass

    threading.Thread(target=trickle, daemon=True).start()
    time.sleep(0.5)
    slowest = 0.0
    for _ in range(5):
        t = time.perf_counter()
        with urllib.request.urlopen(base + "/", timeout=30) as r:
            r.read()
        slowest = max(slowest, time.perf_counter() - t)
    closed_at: dict[int, float] = {}
    for s in socks:
        s.setblocking(False)
    while len(closed_at) < len(socks) and time.monotonic() - t0 < 60:
        for i, s in enumerate(socks):
            if i in closed_at:
                continue
            try:
                if not s.recv(4096):
                    closed_at[i] = time.monotonic() - t0
            except BlockingIOError:
                pass
            except OSError:
                closed_at[i] = time.monotonic() - t0
        time.sleep(0.05)
    done.set()
    for s in socks:
        s.close()
    return slowest, max(closed_at.values(), default=float("nan")), len(socks) - len(closed_at)


def cut_off_recording(path: Path) -> None:
    """Write FRAMES live frames to ``path``'s .partial in a child process that then dies
    without closing it, as a crash leaves it."""
    code = f"""
import os, numpy as np
from herding.config import preset
from herding.record import RecordingWriter
rng = np.random.default_rng(0)
w = RecordingWriter({str(path)!r}, preset("paper"), 1, [{{"name": "human"}}, {{"name": "ts"}}],
                    {{"participant": "P1"}}, flush_every=5)
for k in range({FRAMES}):
    w.append(0.02 * k, rng.normal(size=(2, 2)), rng.normal(size=(4, 2)),
             rng.normal(size=(2, 2)), rng.normal(size=(4, 2)),
             rng.normal(size=(2, 2)), (0.02 * k, 0.02 * k + 1e-4))
    if k % 7 == 0:
        w.add_input({{"k": k, "kind": "key", "key": "up", "down": True, "t_page": 1.0,
                     "arrive_s": 0.02 * k, "herder": 0}})
os._exit(0)
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def main() -> int:
    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="attack-"))
    try:
        proc, base, _ = serve(tmp / "rec")
        try:
            for chunked in (False, True):
                answer, growth = big_body(base, proc.pid, chunked)
                how = "chunked" if chunked else "Content-Length"
                print(f"150 MB body ({how}) to /api/sessions: {answer!r}; peak RSS growth "
                      f"{growth:.1f} MB   [{load()}]", flush=True)
            slowest, closed, left = held_connections(base)
            print(f"{IDLE} idle + {SLOW} slow-header connections: start page answered in "
                  f"{slowest:.3f} s at worst (5 requests); all closed by the server after "
                  f"{closed:.1f} s ({left} left open after 60 s)   [{load()}]", flush=True)
        finally:
            stop(proc)

        folder = tmp / "crash"
        (folder / "P1").mkdir(parents=True)
        name = folder / "P1" / "trial.jsonl.gz"
        cut_off_recording(name)
        partial = name.with_name(name.name + ".partial")
        size = partial.stat().st_size / 2**20
        spare = tmp / "spare.jsonl.gz.partial"
        shutil.copy(partial, spare)
        t = time.perf_counter()
        ((_, what),) = recover_partials(folder)
        fast = time.perf_counter() - t
        t = time.perf_counter()
        write_trial(tmp / "old.jsonl.gz", read_partial_trial(spare))
        old = time.perf_counter() - t
        print(f"recovery of a {FRAMES}-frame partial ({size:.1f} MB): {fast:.2f} s ({what}); "
              f"reading and re-writing it: {old:.2f} s   [{load()}]", flush=True)

        shutil.copy(spare, partial)
        name.unlink()
        name.with_name(name.name + ".crashed").unlink()
        proc, _, with_partial = serve(folder)
        stop(proc)
        proc, _, empty = serve(tmp / "empty")
        stop(proc)
        print(f"server start-up with that partial in its folder: {with_partial:.2f} s; with "
              f"an empty folder: {empty:.2f} s   [{load()}]", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
