"""Running the co-play server in tests: a short-trial protocol, a started server, and a
scripted participant over the play websocket."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from websockets.sync.client import ClientConnection, connect

from policies import registry
from server.app import ServerOptions, create_app
from server.protocol import load_protocol
from server.run import serving


def protocol(partner: str = "dpmp", trials: int = 1, length_s: float = 1.0, *,
             name: str = "short", block: str = "agent", seed: int = 11, **fields: Any) -> str:
    """A protocol file's text: one block named ``block`` of ``trials`` trials of ``length_s``
    seconds each with ``partner``, from ``seed``; ``fields``: more keys of the block (strings,
    numbers and booleans, written as TOML values: ``predict=True``)."""
    lines = [f"name = {json.dumps(name)}", "[[block]]", f"name = {json.dumps(block)}",
             f"partner = {json.dumps(partner)}", f"trials = {int(trials)}", f"seed = {int(seed)}",
             f"set = {{ trial_length_s = {float(length_s)!r} }}"]
    lines += [f"{key} = {json.dumps(value)}" for key, value in fields.items()]
    return "\n".join(lines) + "\n"


def human_protocol(length_s: float = 1.0, **fields: Any) -> str:
    """The protocol ``pair``: one trial of ``length_s`` s, two people (block ``people``)."""
    return protocol("human", 1, length_s, name="pair", block="people", seed=21, **fields)


HUMAN_PROTOCOL = human_protocol()
"""Two people, one 1-s trial (protocol ``pair``)."""


TOKEN = "experimenter-secret"
"""The experimenter's token of the test servers."""
WAIT_S = 120.0
"""How long a player waits for a message before the test fails, s: the wait ends at the
message itself, so this only bounds a failure, and is long enough for a machine whose cores
are loaded twice over (a countdown once took more than 20 s to reach "running" there)."""


def check_partner(name: str) -> None:
    if name != "human" and name not in registry.REGISTRY:
        raise ValueError(f"unknown partner {name!r}")


def options(tmp_path: Path, protocols: list[str], **kw: Any) -> ServerOptions:
    """Server options with the given protocol texts, recordings in tmp_path/recordings."""
    loaded = []
    for i, text in enumerate(protocols):
        path = tmp_path / f"protocol{i}.toml"
        path.write_text(text, encoding="utf-8")
        loaded.append(load_protocol(path, check_partner))
    settings = {"countdown_s": 0.0, "partner": "dpmp", "partners": ["dpmp", "human"],
                "token": TOKEN, **kw}
    return ServerOptions(recordings=tmp_path / "recordings", check_partner=check_partner,
                         make_partner=registry.make, protocols=loaded, **settings)


@contextmanager
def server(opts: ServerOptions) -> Iterator[str]:
    """A running server; yields its base URL."""
    with serving(create_app(opts)) as base:
        yield base


def serve_in_subprocess(protocol: Path, recordings: Path, *args: str, **popen: Any,
                        ) -> tuple[subprocess.Popen[str], str, list[str]]:
    """`herding serve` (dpmp partner, no countdown, the test token, the default workers: one
    per core) in its own process: (process, base URL, its output so far). Its output keeps
    being read, so that its logging never blocks on a full pipe; ``lines`` keeps growing.
    ``args``: more options of ``herding serve``; ``popen``: more subprocess.Popen arguments
    (e.g. ``preexec_fn``)."""
    return launch([sys.executable, "-m", "server.cli", "serve", "--port", "0", "--partner",
                   "dpmp", "--protocol", str(protocol), "--recordings", str(recordings),
                   "--countdown", "0", "--token", TOKEN, *args], **popen)


def launch(argv: list[str], **popen: Any) -> tuple[subprocess.Popen[str], str, list[str]]:
    """A server process started with ``argv``, once it prints the URL to open: (process, base
    URL, its output so far, which keeps growing: the output keeps being read)."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            **popen)
    lines: list[str] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        m = re.search(r"Open (http://[\d.]+:\d+)/", line)
        if m:
            threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
            return proc, m.group(1), lines
        if proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError("the server did not start: " + "".join(lines))


def request(base: str, path: str, body: Any = None, token: str | None = None,
            headers: dict[str, str] | None = None, timeout: float = 10) -> tuple[int, Any]:
    """(status, parsed JSON or bytes) of a GET, or a POST with a JSON body; with ``token``,
    as the experimenter; ``timeout`` s for the answer."""
    data = None if body is None else json.dumps(body).encode()
    head = {"Content-Type": "application/json", **(headers or {})}
    if token:
        head["Authorization"] = f"Bearer {token}"
    req = urllib.request.Request(base + path, data=data, headers=head)
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            status, raw, kind = r.status, r.read(), r.headers.get("content-type", "")
    except urllib.error.HTTPError as err:
        status, raw, kind = err.code, err.read(), err.headers.get("content-type", "")
    return status, json.loads(raw) if "json" in kind else raw


def response_headers(base: str, path: str, headers: dict[str, str]) -> dict[str, str]:
    """The response headers of a GET (whatever its status)."""
    req = urllib.request.Request(base + path, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return dict(r.headers)
    except urllib.error.HTTPError as err:
        return dict(err.headers)


class Player:
    """A scripted participant on the play websocket."""

    def __init__(self, base: str, session: dict[str, Any], seat: int = 0) -> None:
        """session: the server's answer to creating or joining it (its id and seat key)."""
        url = (base.replace("http://", "ws://")
               + f"/ws/play/{session['id']}?seat={seat}&key={session['key']}")
        # an unbounded queue keeps the client reading (and answering keep-alive pings) while
        # a test does not look at its messages, as a browser would
        self.ws: ClientConnection = connect(url, max_size=None, max_queue=None)
        self.messages: list[dict[str, Any]] = []
        self.send({"type": "hello", "aspect": 1.8})

    def send(self, msg: dict[str, Any] | str | bytes) -> None:
        self.ws.send(msg if isinstance(msg, (str, bytes)) else json.dumps(msg))

    def key(self, key: str, down: bool) -> None:
        self.send({"type": "key", "key": key, "down": down, "t": time.time() * 1e3})

    def wait(self, pred: Callable[[dict[str, Any]], bool], timeout: float = WAIT_S) -> dict:
        """The first message (from now on) for which pred holds; fails after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                msg = json.loads(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            except TimeoutError:
                break
            self.messages.append(msg)
            if pred(msg):
                return msg
        raise AssertionError(f"no such message within {timeout} s; last: {self.messages[-3:]}")

    def state(self, state: str, timeout: float = WAIT_S) -> dict:
        return self.wait(lambda m: m.get("type") == "status" and m.get("state") == state,
                         timeout)

    def finish(self, timeout: float = WAIT_S) -> dict:
        """Play to the end: the last trial's outcome is shown (state "feedback" with
        ``last``), and going on from it ends the session. Returns that feedback status."""
        shown = self.wait(lambda m: m.get("type") == "status" and m.get("state") == "feedback"
                          and m.get("last"), timeout)
        self.send({"type": "start"})
        self.state("done", timeout)
        return shown

    def close(self) -> None:
        self.ws.close()


@dataclass
class Pair:
    """Two people in one session: ``first`` started it (seat 0), ``second`` joined it by its
    code (seat 1); ``session`` and ``joined`` are the server's answers to each."""

    session: dict[str, Any]
    joined: dict[str, Any]
    first: Player
    second: Player

    def close(self) -> None:
        self.first.close()
        self.second.close()


def join_pair(base: str, protocol: str = "pair", participant: str = "P2",
              **body: Any) -> Pair:
    """A session of ``protocol`` started as the experimenter does (``body``: more fields of
    the request), its first person on the play websocket, and a second person
    (``participant``) who joined it by its code."""
    session = start_session(base, protocol=protocol, **body)
    first = Player(base, session, seat=0)
    status, joined = request(base, "/api/join", {"code": session["code"],
                                                 "participant": participant})
    assert status == 200, joined
    return Pair(session, joined, first, Player(base, joined, seat=1))


def start_session(base: str, **body: Any) -> dict[str, Any]:
    """A new session, started as the experimenter does (quick play, or a protocol). The
    process's first session may compile the world's kernels (``herding.jit``): up to a
    minute on a busy machine."""
    status, data = request(base, "/api/sessions", {"participant": "P1", **body}, token=TOKEN,
                           timeout=60)
    assert status == 201, data
    return data


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    """Until ``condition()`` is true (polled every 20 ms), however loaded the machine; fails
    naming ``what`` after ``timeout_s`` seconds."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what} did not happen in {timeout_s} s"
        time.sleep(0.02)
