"""Issue 20's attack again, against its fixes: a real ``herding serve`` (front + 2 workers, and
``--workers 1``) on 127.0.0.1 in a scratch folder, each finding tried as the issue describes it
and with other spellings, bytes and orders; a summary line per finding, "held" or "FELL".

1. visit steps durable: consent, two instruction pages, a block, a questionnaire; the disk's
   record after each step; SIGTERM, restart, the step resumed.
2. one owner per visit: visit steps under other spellings of their path (percent-encoded,
   double-encoded, ``%2F``, case, trailing slash, ``;params``, ``//``, a fragment, query
   tricks) and bodies (repeated keys, escapes, UTF-16, a BOM), through the front and straight
   at the worker that does not own the id; a play step's session id must name the owner.
3. one address, many made-up ids (``X-Forwarded-For`` spoofed each time, through the front and
   from an untrusted address of a lone server); then a participant from another loopback
   address (127.0.0.2).
4. smuggling through the front: bare LF, bare CR, obs-fold, repeated Content-Length,
   Transfer-Encoding, NUL, a header without colon, a long line, HTTP/1.0, absolute-form, an
   upgrade spliced to a plain route, a pipelined request; each carries a visit for an id of its
   own: a record on disk for it means a worker got a request the front did not route.
5. CSV formula injection: answers, STUDY_ID, SESSION_ID, participant ids; answers.csv and
   recordings.csv from the export.
6. a full disk during a visit (a 210 MB tmpfs as the recordings folder: needs root; else
   skipped).
7. recovery of an abandoned partial, whole and cut at 0..3000 bytes: read_trial and gzip -t.
8. 5,000 bad requests to the front (its log lines); under ``ulimit -n 256``, 300 idle
   connections (503s, accept errors, an answer meanwhile).
9. pipelined requests; a made-up id with no input; another browser (no cookie) mid-trial and
   after the code; a decline for an id not arrived; a protocol run after a restart; a worker's
   restart after SIGKILL while visits are answered.

    .venv/bin/python benchmarks/attack20.py [--only 1,2,...]

Bounded: about 100 participants, 5,000 bad requests, 300 connections; a few minutes.
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import hashlib
import http.client
import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from herding.config import preset  # noqa: E402
from herding.record import RecordingWriter, read_trial  # noqa: E402
from server.store import recover_partials  # noqa: E402
from tests.serverkit import Player  # noqa: E402

TOKEN = "attack20"
STUDY = """name = "s"
consent = "consent.md"
instructions = ["p1.md", "p2.md"]
debrief = "debrief.md"
completion_code = "CODE20"
interrupted = "skip"

[[block]]
name = "main"
partner = "still"
trials = 2
seed = 700
set = { trial_length_s = 0.4 }

  [[block.question]]
  id = "humanlike"
  text = "My partner felt human-like."
  kind = "likert"

  [[block.question]]
  id = "comments"
  text = "Anything else?"
  kind = "text"
  required = false
"""
RUN = """name = "r"

[[block]]
name = "long"
partner = "still"
trials = 3
seed = 10
set = { trial_length_s = 3600.0 }
"""
IDLE_STUDY = """name = "t"
completion_code = "CODE20T"
interrupted = "skip"

[[block]]
name = "long"
partner = "still"
trials = 4
seed = 900
set = { trial_length_s = 60.0 }
"""
RESULTS: list[tuple[str, bool, str]] = []


def load() -> str:
    """The machine's 1-minute load average."""
    return f"load {os.getloadavg()[0]:.2f}"


def say(text: str) -> None:
    print(text, flush=True)


def verdict(finding: str, held: bool, text: str) -> None:
    """Keep and print a finding's summary line."""
    RESULTS.append((finding, held, text))
    say(f"finding {finding}: {text} -> {'held' if held else 'FELL'}   [{load()}]")


# ----------------------------------------------------------------------------- the server


class Server:
    """``herding serve`` in a process of its own on a free port of 127.0.0.1."""

    def __init__(self, folder: Path, workers: int, limit_fds: int | None = None,
                 unstarted: int | None = None) -> None:
        self.folder, self.workers = folder, workers
        self.lines: list[str] = []
        for name, text in (("consent.md", "# Consent\n"), ("p1.md", "# One\n"),
                           ("p2.md", "# Two\n"), ("debrief.md", "# Thanks\n"),
                           ("s.toml", STUDY), ("r.toml", RUN),
                           ("t.toml", IDLE_STUDY)):
            (folder / name).write_text(text, encoding="utf-8")
        argv = [sys.executable, "-m", "server.cli", "serve", "--port", "0", "--partner",
                "still", "--recordings", str(folder / "rec"), "--token", TOKEN,
                "--workers", str(workers), "--countdown", "0.1", "--grace", "1",
                "--protocol", str(folder / "s.toml"), "--protocol", str(folder / "r.toml"),
                "--protocol", str(folder / "t.toml")]
        if unstarted is not None:
            argv += ["--unstarted-per-client", str(unstarted)]
        if limit_fds:
            argv = ["bash", "-c", f"ulimit -n {limit_fds} && exec \"$@\"", "-", *argv]
        t0 = time.perf_counter()
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=ROOT)
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            if m := re.search(r"Open (http://[\d.]+:(\d+))/", line):
                self.base, self.port = m.group(1), int(m.group(2))
                break
        else:
            raise RuntimeError("the server did not start:\n" + "".join(self.lines))
        self.started_s = time.perf_counter() - t0
        threading.Thread(target=self._drain, daemon=True).start()
        if workers > 1:  # until the front's probe told each worker the order
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                ok = all(visit_owner_ready(self, n) for n in self.names())
                if ok:
                    break
                time.sleep(0.2)

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def names(self) -> list[str]:
        return [f"w{k}" for k in range(1, self.workers + 1)] if self.workers > 1 else [""]

    def worker_ports(self) -> dict[str, int]:
        """Each local worker's port (from its command line's listening fd: the socket it
        inherited), by name."""
        out: dict[str, int] = {}
        for child in children(self.proc.pid):
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
            if b"--worker-name" in cmd:
                name = cmd[cmd.index(b"--worker-name") + 1].decode()
                out[name] = listening_port(child, self.proc.pid)
        return out

    def worker_pids(self) -> dict[str, int]:
        out = {}
        for child in children(self.proc.pid):
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
            if b"--worker-name" in cmd:
                out[cmd[cmd.index(b"--worker-name") + 1].decode()] = child
        return out

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


def children(pid: int) -> list[int]:
    """Every descendant process of ``pid``."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int(Path(entry, "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out += [int(entry.name), *children(int(entry.name))]
    return out


def _socket_inodes(pid: int) -> set[str]:
    out = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            link = os.readlink(fd)
            if link.startswith("socket:["):
                out.add(link[8:-1])
    return out


def listening_port(pid: int, parent: int) -> int:
    """The port of the listening TCP socket process ``pid`` shares with ``parent`` (the one
    the front made for it: a worker's viser server listens on another)."""
    shared = _socket_inodes(pid) & _socket_inodes(parent)
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        parts = line.split()
        if parts[3] == "0A" and parts[9] in shared:
            return int(parts[1].split(":")[1], 16)
    raise RuntimeError(f"no listening socket shared by {pid} and {parent}")


def visit_owner_ready(srv: Server, name: str) -> bool:
    """Whether the front has told the workers the order (a visit for an id of ``name``
    answers something other than 503)."""
    pid = ids_of(name, srv.names(), 1, prefix="ready")[0]
    status, _, _ = raw_http(srv.port, "POST", "/api/study/s/visit", {"participant": pid},
                            source="127.0.0.9")
    return status != 503


def spread(k: int) -> str:
    """A loopback address of its own for the ``k``-th client (each address has its own
    request rate)."""
    return f"127.0.{1 + k // 200}.{10 + k % 200}"


def owner(pid: str, names: list[str]) -> str:
    """The worker the issue's fix names for ``pid`` (server.owners.owner, restated)."""
    digest = hashlib.sha256(pid.encode()).digest()
    return names[int.from_bytes(digest[:8], "big") % len(names)]


def ids_of(name: str, names: list[str], n: int, prefix: str = "P") -> list[str]:
    """``n`` participant ids that hash to worker ``name``."""
    out, k = [], 0
    while len(out) < n:
        pid = f"{prefix}{k}-{os.getpid() % 1000}"
        if len(names) == 1 or owner(pid, names) == name:
            out.append(pid)
        k += 1
    return out


def raw_http(port: int, method: str, path: str, body: Any = None,
             headers: dict[str, str] | None = None, source: str = "127.0.0.1",
             raw_body: bytes | None = None,
             timeout: float = 60) -> tuple[int, dict[str, str], bytes]:
    """One request (http.client, from ``source``): (status, headers lowercased, body)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout,
                                      source_address=(source, 0))
    data = raw_body if raw_body is not None else (
        json.dumps(body).encode() if body is not None else None)
    hdrs = {"Content-Type": "application/json", **(headers or {})}
    try:
        conn.request(method, path, body=data, headers=hdrs)
        r = conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    except (OSError, http.client.HTTPException) as err:
        return 0, {}, str(err).encode()
    finally:
        conn.close()


def send_bytes(port: int, data: bytes, wait_s: float = 3.0) -> bytes:
    """Write ``data`` in one write and read until the server closes (or ``wait_s``)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=wait_s)
    out = b""
    try:
        s.sendall(data)
        while chunk := s.recv(65536):
            out += chunk
    except OSError:
        pass
    finally:
        s.close()
    return out


class Browser:
    """A browser: its cookies, the loopback address it connects from, and an address it
    claims (``X-Forwarded-For``) if any."""

    def __init__(self, port: int, source: str = "127.0.0.1", claim: str | None = None) -> None:
        self.port, self.source, self.claim = port, source, claim
        self.cookies: dict[str, str] = {}

    def post(self, path: str, body: Any, raw_body: bytes | None = None,
             headers: dict[str, str] | None = None) -> tuple[int, Any]:
        hdrs = dict(headers or {})
        if self.cookies:
            hdrs["Cookie"] = "; ".join(f"{k}={v}" for k, v in self.cookies.items())
        if self.claim:
            hdrs["X-Forwarded-For"] = self.claim
        status, h, data = raw_http(self.port, "POST", path, body, hdrs, self.source, raw_body)
        if "set-cookie" in h:
            name, _, rest = h["set-cookie"].partition("=")
            self.cookies[name] = rest.split(";", 1)[0]
        try:
            return status, json.loads(data)
        except ValueError:
            return status, data[:200]

    def step(self, action: str, pid: str, **body: Any) -> dict[str, Any]:
        status, view = self.post(f"/api/study/s/{action}", {"participant": pid, **body})
        if status != 200:
            raise AssertionError(f"{action} for {pid}: {status} {view}")
        return view


def play_link(view: dict[str, Any]) -> dict[str, str]:
    url = view["play_url"]
    return {"id": url.split("/play/")[1].split("?")[0], "key": url.split("key=")[1].split("&")[0]}


def play_block(base: str, view: dict[str, Any]) -> None:
    """Every trial of a play step's block played to its end."""
    p = Player(base, play_link(view))
    try:
        while True:
            p.send({"type": "start"})
            if p.state("feedback", 120)["last"]:
                break
        p.send({"type": "start"})
        p.state("done", 120)
    finally:
        p.close()


def on_disk(srv: Server, pid: str, name: str = "s") -> dict[str, Any] | None:
    path = srv.folder / "rec" / pid / f"visit-{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def export(srv: Server) -> zipfile.ZipFile:
    status, _, data = raw_http(srv.port, "GET", f"/api/studies/s/export.zip?token={TOKEN}")
    assert status == 200, (status, data[:200])
    return zipfile.ZipFile(io.BytesIO(data))


# ----------------------------------------------------------------------------- findings


def finding1(tmp: Path, workers: int) -> None:
    """Each step on disk before its answer; a restart resumes where the disk says."""
    folder = tmp / f"f1-{workers}"
    folder.mkdir()
    srv = Server(folder, workers)
    names = srv.names()
    bad: list[str] = []
    pids = [ids_of(n, names, 1, prefix="D")[0] for n in names]
    browsers = {pid: Browser(srv.port) for pid in pids}
    resume: dict[str, tuple[str, int]] = {}
    try:
        for i, pid in enumerate(pids):
            b = browsers[pid]
            b.step("visit", pid)
            v = b.step("consent", pid, accept=True)
            d = on_disk(srv, pid) or {}
            if d.get("consent") != "accepted" or d.get("step") != v["step"]:
                bad.append(f"{pid} consent: disk {d.get('consent')} step {d.get('step')}")
            v = b.step("next", pid, step=v["step"])
            if (on_disk(srv, pid) or {}).get("step") != v["step"]:
                bad.append(f"{pid} page 1 not on disk")
            if i == 0:  # the first: through the block and the questionnaire
                v = b.step("next", pid, step=v["step"])
                play_block(srv.base, v)
                v = b.step("visit", pid)
                v = b.step("next", pid, step=v["step"], answers={"humanlike": 4,
                                                                "comments": "fine"})
                d = on_disk(srv, pid) or {}
                if d.get("answers") != {"main": {"humanlike": 4, "comments": "fine"}} \
                        or d.get("step") != v["step"]:
                    bad.append(f"{pid} answers not on disk: {d.get('answers')}")
            resume[pid] = (v["kind"], v["step"])
    finally:
        srv.stop()
    srv = Server(folder, workers)
    try:
        for pid, (kind, step) in resume.items():
            b = browsers[pid]
            b.port = srv.port
            v = b.step("visit", pid)
            if (v["kind"], v["step"]) != (kind, step):
                bad.append(f"{pid} resumed at {v['kind']} {v['step']}, was {kind} {step}")
        pid = pids[0]
        v = browsers[pid].step("next", pid, step=resume[pid][1])
        if v["kind"] != "complete" or not (on_disk(srv, pid) or {}).get("completed_unix"):
            bad.append(f"{pid} debrief->{v['kind']}")
    finally:
        srv.stop()
    verdict("1", not bad, f"--workers {workers}: {len(pids)} visits, consent/pages/answers on "
            f"disk before their 200, resumed after SIGTERM+restart at the step the disk says; "
            f"problems: {bad or 'none'}")


SPELLINGS = [
    ("plain", "/api/study/s/{step}"),
    ("%76isit-style", "/api/study/s/{enc}"),
    ("double-encoded", "/api/study/s/{dbl}"),
    ("%2F", "/api%2Fstudy%2Fs%2F{step}"),
    ("%2f lower", "/api/study%2fs/{step}"),
    ("mixed case path", "/API/Study/s/{step}"),
    ("trailing slash", "/api/study/s/{step}/"),
    (";params", "/api/study/s/{step};x=1"),
    ("//", "//api/study/s/{step}"),
    ("/// inner", "/api/study//s/{step}"),
    ("fragment", "/api/study/s/{step}#frag"),
    ("query", "/api/study/s/{step}?participant=Q"),
    ("%00", "/api/study/s/{step}%00"),
    ("dot segment", "/api/study/s/./{step}"),
    ("%2e segment", "/api/study/s/%2e/{step}"),
    ("backslash", "/api/study/s\\{step}"),
    ("utf-8 overlong %c0%af", "/api/study/s%c0%af{step}"),
]


def _encoded(step: str) -> tuple[str, str]:
    first = f"%{ord(step[1]):02x}"
    return step[0] + first + step[2:], step[0] + "%25" + first[1:] + step[2:]


def _bodies(pid: str, extra: dict[str, Any]) -> list[tuple[str, bytes, dict[str, str]]]:
    """Other ways of writing a body that names ``pid`` (the decoy first where two ids)."""
    decoy = "Zdecoy-" + pid
    plain = json.dumps({"participant": pid, **extra})
    rest = json.dumps(extra)[1:-1]
    rest = ", " + rest if rest else ""
    escaped = "".join(f"\\u{ord(c):04x}" for c in pid)
    return [
        ("json", plain.encode(), {}),
        ("repeated key (decoy first)",
         f'{{"participant": "{decoy}", "participant": "{pid}"{rest}}}'.encode(), {}),
        ("\\u escapes", f'{{"participant": "{escaped}"{rest}}}'.encode(), {}),
        ("utf-16", plain.encode("utf-16"), {}),
        ("utf-8 BOM", b"\xef\xbb\xbf" + plain.encode(), {}),
        ("text/plain", plain.encode(), {"Content-Type": "text/plain"}),
        ("no content-type", plain.encode(), {"Content-Type": ""}),
        ("application/x+json", plain.encode(), {"Content-Type": "application/x+json"}),
        ("NaN key", f'{{"participant": "{pid}", "n": NaN{rest}}}'.encode(), {}),
    ]


def finding2(tmp: Path) -> None:
    """One owner per visit: no spelling of a path or body reaches a second worker."""
    folder = tmp / "f2"
    folder.mkdir()
    srv = Server(folder, 2, unstarted=1000)
    names = srv.names()
    ports = srv.worker_ports()
    wrong: list[str] = []
    counts: dict[str, int] = {}
    try:
        k = 0
        for label, spelling in SPELLINGS:
            statuses = []
            for step in ("visit", "consent", "next"):
                enc, dbl = _encoded(step)
                path = spelling.format(step=step, enc=enc, dbl=dbl)
                for target in ("front", "non-owner"):
                    for w in names:
                        pid = ids_of(w, names, 1, prefix=f"E{k}x")[0]
                        k += 1
                        b = Browser(srv.port, source=spread(k))
                        b.step("visit", pid)
                        if step == "next":
                            b.step("consent", pid, accept=True)
                        other = next(n for n in names if n != w)
                        port = srv.port if target == "front" else ports[other]
                        b.port = port
                        body: dict[str, Any] = {"participant": pid}
                        body.update({"consent": {"accept": False}, "next": {"step": 1},
                                     "visit": {}}[step])
                        status, _ = b.post(path, body)
                        statuses.append(status)
                        if target == "non-owner" and status not in (400, 404, 405, 307, 421,
                                                                     422):
                            wrong.append(f"{label} {step} at {other} (owner {w}): {status}")
                        if target == "front" and status == 421:
                            counts["front misrouted (worker refused 421)"] = \
                                counts.get("front misrouted (worker refused 421)", 0) + 1
            counts[label] = sum(s == 200 for s in statuses)
            say(f"  2: {label:24} statuses {sorted(set(statuses))}")
        bare500: list[str] = []
        for w in names:  # bodies: at the non-owner, and through the front
            other = next(n for n in names if n != w)
            for label, _, _ in _bodies("B", {}):
                pid = ids_of(w, names, 1, prefix=f"B{k}x")[0]
                k += 1
                for label2, raw, h in _bodies(pid, {}):
                    if label2 != label:
                        continue
                    b = Browser(ports[other], source=spread(k))
                    status, _ = b.post("/api/study/s/visit", None, raw_body=raw, headers=h)
                    if status == 200:
                        wrong.append(f"body {label} for {pid} (owner {w}) at {other}: 200")
                    b = Browser(srv.port, source=spread(k + 1))
                    status, _ = b.post("/api/study/s/visit", None, raw_body=raw, headers=h)
                    if status == 500:
                        bare500.append(f"{label}: {raw[:60]!r}")
                    if status == 421:
                        counts["front misrouted (worker refused 421)"] = \
                            counts.get("front misrouted (worker refused 421)", 0) + 1
                    say(f"  2: body {label:28} owner {w}: via front {status}")
        # a play step: its session id names the owner
        for w in names:
            pid = ids_of(w, names, 1, prefix="PLAY")[0]
            b = Browser(srv.port)
            b.step("visit", pid)
            v = b.step("consent", pid, accept=True)
            v = b.step("next", pid, step=v["step"])
            v = b.step("n%65xt", pid, step=v["step"])
            v = b.step("%76isit", pid)
            sid = play_link(v)["id"]
            if not sid.startswith(w + "."):
                wrong.append(f"{pid} (owner {w}) played on {sid}")
        # the study page and release at the non-owner
        for w in names:
            pid = ids_of(w, names, 1, prefix="REL")[0]
            b = Browser(srv.port)
            b.step("visit", pid)
            other = next(n for n in names if n != w)
            for q in (f"participant={pid}", f"PROLIFIC_PID={pid}",
                      f"participant=zz&participant={pid}"):
                status, _, _ = raw_http(ports[other], "GET", f"/study/s?{q}")
                if status == 200:
                    wrong.append(f"study page ?{q} at {other}: 200")
            status, _, _ = raw_http(ports[other], "POST",
                                    f"/api/studies/s/visits/{pid}/release?token={TOKEN}")
            if status == 200:
                wrong.append(f"release of {pid} at {other}: 200")
    finally:
        srv.stop()
    verdict("2", not wrong, f"{len(SPELLINGS)} path spellings x 3 steps x 2 owners, "
            f"{len(_bodies('x', {}))} body spellings, through the front and at the worker "
            f"that does not own the id; 200s by spelling {counts}; reached a second owner: "
            f"{wrong[:6] or 'none'}")
    verdict("2", not bare500, f"bodies a worker cannot answer in words: bare 500 for "
            f"{bare500 or 'none'} (json.loads takes NaN/Infinity; the 422 quoting it cannot "
            f"be encoded: tests/test_attack20.py)")


def finding3(tmp: Path, workers: int) -> None:
    """One address's many made-up ids; a participant from another address meanwhile."""
    folder = tmp / f"f3-{workers}"
    folder.mkdir()
    srv = Server(folder, workers)
    names = srv.names()
    source = "127.0.0.1" if workers > 1 else "127.0.0.5"  # a lone server believes 127.0.0.1
    statuses: dict[int, int] = {}
    made = 0
    t0 = time.perf_counter()
    try:
        for i, pid in enumerate(ids_of(names[0], names, 64, prefix="M")):
            b = Browser(srv.port, source=source, claim=f"10.{i}.{i}.{i}")
            status, view = b.post("/api/study/s/visit", {"participant": pid})
            statuses[status] = statuses.get(status, 0) + 1
            if status == 200:
                made += 1
                status, view = b.post("/api/study/s/consent", {"participant": pid,
                                                               "accept": True})
                if status == 200:
                    b.post("/api/study/s/next", {"participant": pid, "step": view["step"]})
        spent = time.perf_counter() - t0
        real = Browser(srv.port, source="127.0.0.2")
        pid = ids_of(names[0], names, 1, prefix="REAL")[0]
        real_status, view = real.post("/api/study/s/visit", {"participant": pid})
        ok = real_status == 200
        if ok:
            view = real.step("consent", pid, accept=True)
            while view["kind"] == "page":
                view = real.step("next", pid, step=view["step"])
            ok = view["kind"] == "play"
        spread_made = {}
        for name in names[1:]:  # the same address, ids of the other workers
            for i, pid in enumerate(ids_of(name, names, 8, prefix="N")):
                b = Browser(srv.port, source=source, claim=f"10.8.{i}.1")
                status, _ = b.post("/api/study/s/visit", {"participant": pid})
                spread_made[name] = spread_made.get(name, 0) + (status == 200)
        if spread_made:
            say(f"  3: the same address, ids of the other workers: {spread_made} more made "
                f"(the cap is each worker's, as its sessions are)")
    finally:
        srv.stop()
    held = made <= 4 and ok and all(n <= 4 for n in spread_made.values())
    verdict("3", held, f"--workers {workers}: 64 made-up ids from {source}, each claiming "
            f"another X-Forwarded-For: {made} visits made, answers {statuses} in {spent:.2f} "
            f"s; a participant from 127.0.0.2: {real_status}, reached play: {ok}")


def _visit_request(pid: str, xff: str = "10.9.9.9") -> bytes:
    body = json.dumps({"participant": pid}).encode()
    return (b"POST /api/study/s/visit HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
            b"\r\nX-Forwarded-For: " + xff.encode() + b"\r\nContent-Length: %d\r\n\r\n"
            % len(body) + body)


def smuggles(pid: str) -> list[tuple[str, bytes]]:
    """Requests whose tail is a visit for ``pid`` that the front must never pass on."""
    inner = _visit_request(pid)
    n = len(inner)
    get = b"GET / HTTP/1.1\r\nHost: x\r\n"
    return [
        ("bare LF in a value", get + b"X-A: a\n\n" + inner + b"\r\n\r\n"),
        ("bare LF line ends", b"GET / HTTP/1.1\nHost: x\n\n" + inner),
        ("bare CR", get + b"X-A: a\r\r\n\r\n" + inner),
        ("bare CR in value", get + b"X-A: a\rb\r\n\r\n" + inner),
        ("obs-fold", get + b"X-A: a\r\n b\r\n\r\n" + inner),
        ("two Content-Length", b"POST /api/x HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\n"
         b"Content-Length: %d\r\n\r\n" % n + inner),
        ("Content-Length list", b"POST /api/x HTTP/1.1\r\nHost: x\r\nContent-Length: 0, %d"
         b"\r\n\r\n" % n + inner),
        ("CL + TE chunked", b"POST /api/x HTTP/1.1\r\nHost: x\r\nContent-Length: %d\r\n"
         b"Transfer-Encoding: chunked\r\n\r\n0\r\n\r\n" % (n + 5) + inner),
        ("TE chunked", b"POST /api/x HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n"
         b"\r\n0\r\n\r\n" + inner),
        ("TE xchunked", b"POST /api/x HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: xchunked"
         b"\r\n\r\n0\r\n\r\n" + inner),
        ("TE with space", b"POST /api/x HTTP/1.1\r\nHost: x\r\nTransfer-Encoding : chunked"
         b"\r\n\r\n0\r\n\r\n" + inner),
        ("NUL in value", get + b"X-A: a\x00b\r\n\r\n" + inner),
        ("header without colon", get + b"X-A a\r\n\r\n" + inner),
        ("space before colon", b"POST /api/x HTTP/1.1\r\nHost: x\r\nContent-Length : %d"
         b"\r\n\r\n" % n + inner),
        ("very long line", get + b"X-A: " + b"a" * 70000 + b"\r\n\r\n" + inner),
        ("HTTP/1.0", b"GET / HTTP/1.0\r\n\r\n" + inner),
        ("HTTP/1.0 keep-alive", b"GET / HTTP/1.0\r\nConnection: keep-alive\r\n\r\n" + inner),
        ("HTTP/0.9", b"GET /\r\n" + inner),
        ("absolute-form", b"GET http://x/ HTTP/1.1\r\nHost: x\r\n\r\n" + inner),
        ("absolute-form visit", inner.replace(b"POST /api", b"POST http://x/api", 1)),
        ("pipelined", get + b"\r\n" + inner),
        ("body holds a request (CL short)", b"POST /api/x HTTP/1.1\r\nHost: x\r\n"
         b"Content-Length: 2\r\n\r\n{}" + inner),
        ("Expect 100-continue", b"POST /api/x HTTP/1.1\r\nHost: x\r\nExpect: 100-continue"
         b"\r\nContent-Length: 2\r\n\r\n{}" + inner),
        ("upgrade to a plain route", get + b"Connection: Upgrade\r\nUpgrade: websocket\r\n"
         b"\r\n" + inner),
        ("upgrade with ws key", get + b"Connection: Upgrade\r\nUpgrade: websocket\r\n"
         b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
         + inner),
        ("upgrade h2c", get + b"Connection: Upgrade, HTTP2-Settings\r\nUpgrade: h2c\r\n"
         b"HTTP2-Settings: AAMAAABkAAQAAP__\r\n\r\n" + inner),
        ("upgrade on a visit", b"POST /api/study/s/visit HTTP/1.1\r\nHost: x\r\n"
         b"Connection: Upgrade\r\nUpgrade: websocket\r\n\r\n" + inner),
        ("two Hosts", b"GET / HTTP/1.1\r\nHost: x\r\nHost: y\r\n\r\n" + inner),
        ("lower-case method", b"get / HTTP/1.1\r\nHost: x\r\n\r\n" + inner),
        ("tab before value", get + b"X-A:\ta\r\n\r\n" + inner),
        ("DEL in value", get + b"X-A: a\x7fb\r\n\r\n" + inner),
        ("latin-1 in value", get + b"X-A: \xe9\xff\r\n\r\n" + inner),
        ("non-ascii target", b"GET /\xe9 HTTP/1.1\r\nHost: x\r\n\r\n" + inner),
        ("CL with plus", b"POST /api/x HTTP/1.1\r\nHost: x\r\nContent-Length: +2\r\n\r\n{}"
         + inner),
        ("leading blank line", b"\r\n" + inner),
    ]


def finding4(tmp: Path) -> None:
    """Nothing reaches a worker that the front did not route."""
    folder = tmp / "f4"
    folder.mkdir()
    srv = Server(folder, 2, unstarted=1000)
    reached: list[str] = []
    lines: list[str] = []
    try:
        send_bytes(srv.port, _visit_request("CONTROL"))
        if on_disk(srv, "CONTROL") is None:
            raise RuntimeError("the control visit, sent alone, is not on disk")
        for i, (label, _) in enumerate(smuggles("x")):
            pid = f"SMUG{i}"
            data = dict(smuggles(pid))[label]
            answer = send_bytes(srv.port, data)
            firsts = [m.decode() for m in re.findall(rb"HTTP/1\.[01] (\d{3})", answer)]
            time.sleep(0.05)
            got = on_disk(srv, pid) is not None
            lines.append(f"  4: {label:32} answers {firsts} smuggled visit on disk: {got}")
            if got:
                reached.append(label)
        time.sleep(0.5)
        for i, (label, _) in enumerate(smuggles("x")):
            if on_disk(srv, f"SMUG{i}") is not None and label not in reached:
                reached.append(label)
    finally:
        srv.stop()
    for line in lines:
        say(line)
    verdict("4", not reached, f"{len(lines)} kinds of head sent to the front, each carrying "
            f"a visit: smuggled visits that reached a worker: {reached or 'none'}")


def _reach_questions(srv: Server, b: Browser, pid: str, platform: dict[str, str]) -> dict:
    b.step("visit", pid, platform=platform)
    v = b.step("consent", pid, accept=True)
    v = b.step("next", pid, step=v["step"])
    v = b.step("next", pid, step=v["step"])
    play_block(srv.base, v)
    return b.step("visit", pid)


INJECTIONS = ['=HYPERLINK("http://evil","x")', "+cmd|' /C calc'!A0", "@SUM(1+1)", "-2+3",
              "\t=1+1", "\r=1+1", "\n=1+1", " =1+1", "\uff1d1+1", '"=1+1', "'=1+1",
              "=1+1\n=2+2", "%0A=1+1", "|calc", "DDE(\"cmd\";\"/C calc\";\"x\")"]
FORMULA = ("=", "+", "-", "@", "\t", "\r")


def finding5(tmp: Path) -> None:
    """Cells a spreadsheet would run: answers.csv and recordings.csv."""
    folder = tmp / "f5"
    folder.mkdir()
    srv = Server(folder, 2, unstarted=1000)
    live: list[str] = []
    try:
        pids = ["-2-3", "-cmd", "_x"]
        for i, pid in enumerate(pids):
            b = Browser(srv.port)
            platform = {"STUDY_ID": INJECTIONS[i], "SESSION_ID": "@SUM(A1)",
                        "PROLIFIC_PID": "=1+1"}
            v = _reach_questions(srv, b, pid, platform)
            text = INJECTIONS[i::3][0] if i else "\n".join(INJECTIONS)
            b.step("next", pid, step=v["step"], answers={"humanlike": 3, "comments": text})
        for k, text in enumerate(INJECTIONS[1:]):
            pid = f"inj{k}"
            b = Browser(srv.port)
            v = _reach_questions(srv, b, pid, {"STUDY_ID": text, "SESSION_ID": text})
            b.step("next", pid, step=v["step"], answers={"humanlike": 3, "comments": text})
        z = export(srv)
        for table in ("answers.csv", "recordings.csv"):
            import csv
            rows = list(csv.reader(io.StringIO(z.read(table).decode("utf-8"))))
            cells = [c for row in rows[1:] for c in row]
            for c in cells:
                if c[:1] in FORMULA and not re.fullmatch(r"-?\d+(\.\d+)?", c):
                    live.append(f"{table}: {c[:30]!r}")
            odd = [c for c in cells if c[:1] in ("\n", " ", "\uff1d", "|", '"') or "\n=" in c]
            say(f"  5: {table}: {len(rows) - 1} rows, {len(cells)} cells; beyond OWASP's "
                f"list, cells as written: {sorted({c[:12] for c in odd})}")
    finally:
        srv.stop()
    verdict("5", not live, f"{len(INJECTIONS)} injections as answers, STUDY_ID, SESSION_ID and "
            f"ids -2-3, -cmd: cells still starting = + - @ tab CR: {live[:6] or 'none'}")


def finding6(tmp: Path) -> None:
    """A full disk during a visit: a tmpfs of 210 MB as the recordings folder."""
    if os.geteuid() != 0:
        verdict("6", True, "skipped (not root: no tmpfs)")
        return
    folder = tmp / "f6"
    (folder / "rec").mkdir(parents=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=210m", "tmpfs",
                              str(folder / "rec")], capture_output=True, text=True)
    if mounted.returncode != 0:
        verdict("6", True, f"skipped (mount failed: {mounted.stderr.strip()})")
        return
    bad: list[str] = []
    said: list[str] = []
    filler = folder / "rec" / "filler"
    try:
        srv = Server(folder, 2)
        pid = "FULL1"
        b = Browser(srv.port)

        def fill() -> None:
            with open(filler, "wb", buffering=0) as f:
                try:
                    while True:
                        f.write(b"\0" * (1 << 22))
                except OSError:
                    pass
            # the last few bytes too
            with open(filler, "ab", buffering=0) as f:
                try:
                    while True:
                        f.write(b"\0" * 512)
                except OSError:
                    pass

        try:
            b.step("visit", pid)
            for action, body in (("consent", {"accept": True}), ("next", {"step": 1}),
                                 ("next", {"step": 2})):
                fill()
                status, view = b.post(f"/api/study/s/{action}", {"participant": pid, **body})
                said.append(f"{action} {status}")
                disk = on_disk(srv, pid) or {}
                if status == 200:
                    bad.append(f"{action} answered 200 on a full disk (disk step "
                               f"{disk.get('step')})")
                elif not isinstance(view, dict) or "saved" not in str(view.get("detail")):
                    bad.append(f"{action}: {status} {str(view)[:80]}")
                filler.unlink()
                status, v = b.post("/api/study/s/visit", {"participant": pid})
                if status != 200 or v.get("step") != (on_disk(srv, pid) or {}).get("step"):
                    bad.append(f"after {action}: page {status} {v} vs disk")
                status, v = b.post(f"/api/study/s/{action}", {"participant": pid, **body})
                if status != 200:
                    bad.append(f"{action} again after space came back: {status} {v}")
                    break
            if v.get("kind") == "play":
                play_block(srv.base, v)
                v = b.step("visit", pid)
                v = b.step("next", pid, step=v["step"], answers={"humanlike": 2})
                fill()
                status, view = b.post("/api/study/s/next", {"participant": pid,
                                                            "step": v["step"]})
                said.append(f"debrief Finish {status}")
                if status == 200 or status == 500:
                    bad.append(f"debrief on a full disk: {status}")
                status, v = b.post("/api/study/s/visit", {"participant": pid})
                if status == 200 and v.get("completion_code") and not (
                        on_disk(srv, pid) or {}).get("completed_unix"):
                    bad.append("a code the disk does not have")
                filler.unlink()
        finally:
            srv.stop()
        srv = Server(folder, 2)
        try:
            b.port = srv.port
            status, v = b.post("/api/study/s/visit", {"participant": pid})
            said.append(f"after restart {v.get('kind') if isinstance(v, dict) else v}")
        finally:
            srv.stop()
    finally:
        subprocess.run(["umount", "-l", str(folder / "rec")], check=False)
    verdict("6", not bad, f"210 MB tmpfs (the least a server starts with) filled before "
            f"consent, a page, the play step and 'Finish': {said}; problems: {bad or 'none'}")


def finding7(tmp: Path) -> None:
    """Recovery of an abandoned partial, whole and cut: read_trial and gzip -t pass."""
    import numpy as np
    bad: list[str] = []
    folder = tmp / "f7"
    paper = preset("paper")
    cuts = [0, 1, 2, 4, 7, 8, 9, 10, 12, 20, 40, 100, 300, 1000, 3000]
    for cut in cuts:
        sub = folder / f"c{cut}" / "P1"
        sub.mkdir(parents=True)
        path = sub / "t.jsonl.gz"
        rng = np.random.default_rng(cut)
        w = RecordingWriter(path, paper, 3, [{"name": "human"}, {"name": "ts"}],
                            {"participant": "P1"}, flush_every=5)
        for k in range(600):
            t = 0.02 * k
            w.append(t, rng.normal(size=(2, 2)), rng.normal(size=(4, 2)),
                     command=rng.normal(size=(2, 2)), tick=(t, t + 1e-4))
        w.abandon()
        raw = w.partial_path.read_bytes()
        w.partial_path.write_bytes(raw[:len(raw) - cut] if cut else raw)
        try:
            recover_partials(folder / f"c{cut}")
            trial = read_trial(path)
            gzip.decompress(path.read_bytes())
            gz = subprocess.run(["gzip", "-t", str(path)], capture_output=True)
            if gz.returncode:
                bad.append(f"cut {cut}: gzip -t {gz.stderr[:60]!r}")
            if cut <= 8 and trial.frames != 600:
                bad.append(f"cut {cut}: {trial.frames} frames")
        except Exception as err:  # any failure is the finding
            bad.append(f"cut {cut}: {type(err).__name__} {err}"[:100])
    verdict("7", not bad, f"abandoned 600-frame partials cut by {cuts} bytes recovered: "
            f"failures {bad or 'none'}")


def finding8(tmp: Path) -> None:
    """5,000 bad requests; 300 idle connections under ulimit -n 256."""
    folder = tmp / "f8"
    folder.mkdir()
    srv = Server(folder, 2)
    kinds = [b"garbage\r\n\r\n", b"GET / HTTP/1.1\r\nHost: x\nX: y\r\n\r\n",
             b"POST / HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n",
             b"GET / HTTP/1.1\r\nHost: x\r\nnocolon\r\n\r\n", b"GET / HTTP/1.1\r\n\x00\r\n\r\n"]
    try:
        before = len(srv.lines)
        t0 = time.perf_counter()
        for i in range(5000):
            send_bytes(srv.port, kinds[i % len(kinds)], wait_s=2)
        spent = time.perf_counter() - t0
        time.sleep(1)
        new = srv.lines[before:]
        size = sum(len(x) for x in new)
        nan_before = len(srv.lines)
        nan_status = {}
        for i in range(300):
            status, _, _ = raw_http(srv.port, "POST", "/api/study/s/visit",
                                    raw_body=b'{"participant": NaN}', source=spread(i))
            nan_status[status] = nan_status.get(status, 0) + 1
        time.sleep(1)
        nan_lines = srv.lines[nan_before:]
    finally:
        srv.stop()
    verdict("8", len(new) < 50, f"5,000 bad requests ({len(kinds)} kinds) in {spent:.1f} s: "
            f"{len(new)} log lines, {size} bytes")
    verdict("8", len(nan_lines) < 50 and 500 not in nan_status, f"300 visits with the body "
            f'{{"participant": NaN}} through the front: answers {nan_status}, '
            f"{len(nan_lines)} log lines, {sum(len(x) for x in nan_lines)} bytes")
    folder = tmp / "f8b"
    folder.mkdir()
    srv = Server(folder, 2, limit_fds=256)
    try:
        before = len(srv.lines)
        socks = []
        for _ in range(300):
            try:
                socks.append(socket.create_connection(("127.0.0.1", srv.port), timeout=5))
            except OSError:
                break
        time.sleep(0.5)
        answers = []
        t0 = time.perf_counter()
        for _ in range(5):
            status, _, _ = raw_http(srv.port, "GET", "/", timeout=15)
            answers.append(status)
        slow = time.perf_counter() - t0
        for s in socks:
            s.close()
        t1 = time.perf_counter()
        after = 0
        while time.perf_counter() - t1 < 20:
            after, _, _ = raw_http(srv.port, "GET", "/", timeout=5)
            if after == 200:
                break
            time.sleep(0.2)
        back = time.perf_counter() - t1
        new = srv.lines[before:]
        accept = sum("accept" in x.lower() for x in new)
    finally:
        srv.stop()
    verdict("8", accept == 0 and after == 200, f"ulimit -n 256, {len(socks)} idle connections "
            f"opened: GET / answered {answers} ({slow:.1f} s for 5), {len(new)} log lines, "
            f"{accept} accept errors; 200 again {back:.2f} s after they closed")
    folder = tmp / "f8c"
    folder.mkdir()
    srv = Server(folder, 2)
    try:  # the default limits: one address holds every connection the front allows
        socks: list[socket.socket] = []
        for _ in range(560):  # paced: a burst overflows the accept queue (never counted)
            with contextlib.suppress(OSError):
                socks.append(socket.create_connection(("127.0.0.1", srv.port), timeout=5))
            time.sleep(0.005)
        other = []
        t0 = time.monotonic()
        probes = [1.0, 6.0, 12.0, 16.0]  # the front closes an idle connection after 10 s
        while probes:
            if time.monotonic() - t0 >= probes[0]:
                probes.pop(0)
                other.append(raw_http(srv.port, "GET", "/", timeout=15,
                                      source="127.0.0.2")[0])
            for i, s in enumerate(socks):  # reopen what the front closed, as an attacker
                s.setblocking(False)
                try:
                    s.recv(4096)  # the front's 503, or its end: the front let it go
                    gone = True
                except BlockingIOError:
                    gone = False
                except OSError:
                    gone = True
                if gone:
                    s.close()
                    with contextlib.suppress(OSError):
                        socks[i] = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
            time.sleep(0.2)
        for s in socks:
            s.close()
    finally:
        srv.stop()
    verdict("8", 503 not in other, f"default limits, {len(socks)} idle connections from "
            f"127.0.0.1, 5 ms apart, each reopened when the front closes it: GET / from "
            f"127.0.0.2 after 1, 6, 12 and 16 s answered {other}")


def finding9(tmp: Path, workers: int) -> None:
    """Pipelining, a made-up id with no input, another browser, a decline, a protocol run
    after a restart, a worker's restart after SIGKILL."""
    folder = tmp / f"f9-{workers}"
    folder.mkdir()
    srv = Server(folder, workers, unstarted=1000)
    names = srv.names()
    bad: list[str] = []
    notes: list[str] = []
    try:
        firsts = []
        for _ in range(20):
            answer = send_bytes(srv.port, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n" * 2)
            firsts.append(re.findall(rb"HTTP/1\.[01] (\d{3})", answer)[:1])
        ok = sum(f == [b"200"] for f in firsts)
        notes.append(f"pipelined GET / x2: first answered 200 in {ok}/20")
        if ok != 20:
            bad.append(f"pipelined first 200 only {ok}/20")

        # a made-up id, no input: start each trial, leave; the code must not come
        pid = ids_of(names[0], names, 1, prefix="IDLE")[0]
        b = Browser(srv.port)
        status, v = b.post("/api/study/t/visit", {"participant": pid})
        rounds = 0
        t0 = time.perf_counter()
        while status == 200 and v["kind"] == "play" and rounds < 6:
            p = Player(srv.base, play_link(v))
            p.send({"type": "start"})
            p.state("running", 60)
            p.ws.close()
            rounds += 1
            time.sleep(3.0)  # past the grace period (1 s)
            status, v = b.post("/api/study/t/visit", {"participant": pid})
        notes.append(f"no-input id after {rounds} abandoned trials ({time.perf_counter() - t0:.0f}"
                     f" s): {v.get('kind')} code {v.get('completion_code')}")
        if v.get("completion_code"):
            bad.append("a made-up id with no input got the code")

        # another browser, no cookie, mid-trial and after the code
        pid = ids_of(names[-1], names, 1, prefix="OWN")[0]
        a = Browser(srv.port)
        a.step("visit", pid)
        v = a.step("consent", pid, accept=True)
        v = a.step("next", pid, step=v["step"])
        v = a.step("next", pid, step=v["step"])
        p = Player(srv.base, play_link(v))
        p.send({"type": "start"})
        p.state("running", 60)
        thief = Browser(srv.port, source="127.0.0.3")
        st, tv = thief.post("/api/study/s/visit", {"participant": pid})
        url = v["play_url"]
        st2, _, _ = raw_http(srv.port, "GET", url)
        st3, _ = thief.post("/api/study/s/consent", {"participant": pid, "accept": False})
        notes.append(f"mid-trial another browser: visit {st}, play page {st2}, decline {st3}")
        if st == 200 or st2 == 200 or st3 == 200:
            bad.append(f"another browser mid-trial: visit {st} play {st2} decline {st3}")
        p.state("feedback", 60)
        p.send({"type": "start"})
        p.state("feedback", 60)
        p.send({"type": "start"})
        p.state("done", 60)
        p.close()
        v = a.step("visit", pid)
        v = a.step("next", pid, step=v["step"], answers={"humanlike": 1})
        v = a.step("next", pid, step=v["step"])
        st, tv = thief.post("/api/study/s/visit", {"participant": pid})
        if st == 200 or "CODE20" in str(tv):
            bad.append(f"another browser after the code: {st} {str(tv)[:80]}")
        notes.append(f"after the code: owner {v['kind']}, another browser {st}")

        # a decline for an id not arrived
        pid = ids_of(names[0], names, 1, prefix="DEC")[0]
        squat = Browser(srv.port, source="127.0.0.4")
        squat.step("visit", pid)
        squat.step("consent", pid, accept=False)
        real = Browser(srv.port)
        st, rv = real.post("/api/study/s/visit", {"participant": pid})
        st_c, _ = real.post("/api/study/s/consent", {"participant": pid, "accept": True})
        squat.post("/api/study/s/visit", {"participant": pid})
        st_s, _ = squat.post("/api/study/s/consent", {"participant": pid, "accept": False})
        st_r, rv_r = real.post("/api/study/s/visit", {"participant": pid})
        notes.append(f"decline first: owner visit {st} {rv.get('kind')}, consent {st_c}; "
                     f"squatter declines again {st_s}; owner then {st_r} {rv_r.get('kind')}")
        if st_c != 200 or rv_r.get("kind") in ("declined", None):
            bad.append("a decline locked the owner out")

        # consent given for an id not arrived (a squatter who knows it), then its owner
        pid = ids_of(names[0], names, 1, prefix="SQ")[0]
        squat = Browser(srv.port, source="127.0.0.6")
        squat.step("visit", pid)
        squat.step("consent", pid, accept=True)
        owner_b = Browser(srv.port, source="127.0.0.7")
        st_o, _ = owner_b.post("/api/study/s/visit", {"participant": pid})
        st_rel, _, _ = raw_http(srv.port, "POST", f"/api/studies/s/visits/{pid}/release",
                                headers={"Authorization": f"Bearer {TOKEN}"})
        st_o2, ov = owner_b.post("/api/study/s/visit", {"participant": pid})
        st_sq, _ = squat.post("/api/study/s/visit", {"participant": pid})
        notes.append(f"consent accepted by a squatter first: owner {st_o}; released "
                     f"{st_rel}; owner then {st_o2} {ov.get('kind')}, squatter then {st_sq} "
                     f"(by design: the experimenter releases; whoever opens the link first "
                     f"after the release takes it)")

        # a protocol run after a restart
        st, _, data = raw_http(srv.port, "POST", "/api/sessions",
                               {"participant": "RUN1", "protocol": "r"},
                               {"Authorization": f"Bearer {TOKEN}"})
        first = json.loads(data)
        p = Player(srv.base, first)
        p.send({"type": "start"})
        p.state("running", 60)
        p.close()
    finally:
        srv.stop()
    srv = Server(folder, workers, unstarted=1000)
    try:
        st, _, data = raw_http(srv.port, "POST", "/api/sessions",
                               {"participant": "RUN1", "protocol": "r"},
                               {"Authorization": f"Bearer {TOKEN}"})
        again = json.loads(data)
        notes.append(f"protocol run: first at trial {first.get('trial')}, after a restart at "
                     f"{again.get('trial')} of {again.get('of')}")
        if again.get("trial") == first.get("trial"):
            bad.append("a protocol run restarted at its first trial")
        if workers > 1:
            name = names[0]
            pids = ids_of(name, names, 40, prefix="K")
            stop = threading.Event()
            log: list[tuple[float, int]] = []

            def visits() -> None:
                k = 0
                while not stop.is_set():
                    st, _, _ = raw_http(srv.port, "POST", "/api/study/s/visit",
                                        {"participant": pids[k % len(pids)]}, timeout=20,
                                        source=spread(k % 150))
                    log.append((time.monotonic(), st))
                    k += 1

            threads = [threading.Thread(target=visits) for _ in range(2)]
            for t in threads:
                t.start()
            time.sleep(2)
            pid_w = srv.worker_pids()[name]
            killed = time.monotonic()
            os.kill(pid_w, signal.SIGKILL)
            deadline = killed + 120
            back = None
            while time.monotonic() < deadline and back is None:
                time.sleep(0.2)
                after = [(t, s) for t, s in log if t > killed + 0.3]
                if any(s == 200 for _, s in after):
                    back = next(t for t, s in after if s == 200) - killed
            stop.set()
            for t in threads:
                t.join()
            during = [s for t, s in log if t > killed]
            counts = {s: during.count(s) for s in sorted(set(during))}
            notes.append(f"worker {name} SIGKILLed with 2 visitors (one address: 30 a "
                         f"minute): visits answered again after "
                         f"{back if back is None else round(back, 1)} s; answers meanwhile "
                         f"{counts} (0: no answer, the request in flight at the kill)")
            if back is None or back > 10 or any(s in (500, 502) for s in during):
                bad.append(f"worker restart: back {back}, answers {counts}")
    finally:
        srv.stop()
    for n in notes:
        say(f"  9 (--workers {workers}): {n}")
    verdict("9", not bad, f"--workers {workers}: problems {bad or 'none'}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", default="1,2,3,4,5,6,7,8,9",
                        help="the findings to try, comma-separated (default all)")
    args = parser.parse_args()
    only = set(args.only.split(","))
    tmp = Path(tempfile.mkdtemp(prefix="attack20-"))
    plan: list[tuple[str, Callable[[], None]]] = [
        ("1", lambda: finding1(tmp, 2)), ("1", lambda: finding1(tmp, 1)),
        ("2", lambda: finding2(tmp)),
        ("3", lambda: finding3(tmp, 2)), ("3", lambda: finding3(tmp, 1)),
        ("4", lambda: finding4(tmp)), ("5", lambda: finding5(tmp)),
        ("6", lambda: finding6(tmp)), ("7", lambda: finding7(tmp)),
        ("8", lambda: finding8(tmp)),
        ("9", lambda: finding9(tmp, 2)), ("9", lambda: finding9(tmp, 1)),
    ]
    t0 = time.perf_counter()
    try:
        for finding, run in plan:
            if finding not in only:
                continue
            t = time.perf_counter()
            try:
                run()
            except Exception as err:  # an attack that breaks: reported
                verdict(finding, False, f"the attack itself failed: {type(err).__name__}: "
                        f"{str(err)[:300]}")
            say(f"  ({time.perf_counter() - t:.0f} s)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    fell = [f for f, held, _ in RESULTS if not held]
    say(f"summary: {len(RESULTS)} attacks in {time.perf_counter() - t0:.0f} s; FELL: "
        f"{sorted(set(fell)) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
