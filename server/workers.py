"""A server with several workers (``herding serve --workers N``, or ``--remote``): the front
on the public port (``server.front``), the local worker processes it starts and watches, and
the remote ones it checks.

Each local worker is ``herding serve`` given the front's config as data
(``ServeConfig.for_worker``: JSON in its environment, ``server.serve_config.CONFIG_ENV``),
named ``wK``, on a listening socket the front made (127.0.0.1, a free port) and handed over,
so that a worker started again takes up the same port, and each start a channel of its own
for the websockets the front hands over (``server.handoff``). A worker that dies loses only its own
sessions: the front marks it down, starts it again, and the new process recovers its cut-off
recordings (only its own: their names hold its session ids) before it answers; the other
workers go on. A worker dies with the front (it watches the front's pid). Before it starts its
workers, the front recovers every cut-off recording in the folder (a lone server's, or those
of workers that died with an earlier front), holding the folder alone for that moment. Remote
workers (``--remote NAME=URL``, run by hand or by the host's service manager as ``herding
serve --worker-name NAME``) are checked every ``4 × CHECK_S`` and used while they answer.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

from herding.config import ConfigError
from server import handoff
from server.front import Front, Worker
from server.limits import MAX_CONNECTIONS, connection_cap, limit_log_repeats
from server.proxyconf import parse_upstream
from server.run import bind, show_url
from server.serve_config import CONFIG_ENV, ServeConfig
from server.store import FolderLock, recover_partials

__all__ = ["CHECK_S", "READY_S", "LocalWorker", "parse_remote", "run_front"]

log = logging.getLogger("herding.server")

READY_S = 300.0
"""How long a worker may take to start (load its agents, recover its recordings), s."""
CHECK_S = 0.5
"""How often the front looks at its local workers, s (its remote ones: every 4 ×)."""
QUICK_DEATH_S = 30.0
"""A worker that dies this soon after it started, s, three times in a row, is not started
again (something is wrong with it, not with a trial): the others go on."""
STOP_S = 20.0
"""How long the workers have to close their sessions when the server stops, s."""


@dataclass
class LocalWorker:
    """A worker process this front started, with its listening socket."""

    worker: Worker
    sock: socket.socket
    config: ServeConfig
    """Its config (``ServeConfig.for_worker``), handed to it in its environment."""
    proc: subprocess.Popen[bytes] | None = None
    started: float = 0.0
    quick_deaths: int = 0
    given_up: bool = False

    def start(self) -> None:
        """Start its process, with a new channel for handing it websockets over
        (``server.handoff``): the front keeps its own end only, so once the process has gone
        nothing more can be handed to it."""
        if self.worker.handoff is not None:
            self.worker.handoff.close()
        front_end, worker_end = handoff.pair()
        self.worker.handoff = handoff.Channel(front_end)
        fd, channel = self.sock.fileno(), worker_end.fileno()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "server.cli", "serve", "--config-env", "--listen-fd",
                 str(fd), "--handoff-fd", str(channel), "--parent-pid", str(os.getpid())],
                pass_fds=[fd, channel], env={**os.environ, CONFIG_ENV: self.config.to_json()})
        finally:
            worker_end.close()
        self.started = time.monotonic()


def parse_remote(text: str) -> Worker:
    """A remote worker from ``NAME=http://HOST:PORT`` (ValueError if it is not one)."""
    return Worker(*parse_upstream(text))


async def _wait_ready(front: Front, w: Worker, local: LocalWorker | None) -> bool:
    """Whether ``w`` answers its load within ``READY_S`` (False at once if its process ends)."""
    deadline = time.monotonic() + READY_S
    while time.monotonic() < deadline:
        if local is not None and local.proc is not None and local.proc.poll() is not None:
            return False
        if await _answers(front, w):
            return True
        await asyncio.sleep(0.2)
    return False


async def _answers(front: Front, w: Worker) -> bool:
    """Whether ``w`` answers its load now (it is marked up or down accordingly)."""
    w.up = await front.load(w) is not None
    return w.up


async def _watch(front: Front, local: list[LocalWorker], remote: list[Worker],
                 stopped: asyncio.Event) -> None:
    """Start dead local workers again; check remote ones (each probe tells a worker the
    workers' order, ``server.owners``)."""
    tick = 0
    while not stopped.is_set():
        await asyncio.sleep(CHECK_S)
        tick += 1
        for lw in local:
            code = lw.proc.poll() if lw.proc is not None else None
            if code is None or lw.given_up or stopped.is_set():
                continue
            lw.worker.up = False
            quick = time.monotonic() - lw.started < QUICK_DEATH_S
            lw.quick_deaths = lw.quick_deaths + 1 if quick else 0
            if lw.quick_deaths >= 3:
                lw.given_up = True
                log.error("worker %s stopped (exit %s) three times soon after starting; it is "
                          "not started again (the other workers go on)", lw.worker.name, code)
                continue
            log.error("worker %s stopped (exit %s): its sessions are gone; it starts again "
                      "and recovers their recordings", lw.worker.name, code)
            lw.start()
            if await _wait_ready(front, lw.worker, lw):
                log.warning("worker %s is up again", lw.worker.name)
        if tick % 4 == 0:  # every remote one: one started again learns its place at once
            for w in remote:
                was_up = w.up
                if await _answers(front, w) and not was_up:
                    log.warning("remote worker %s answers again", w.name)


def run_front(config: ServeConfig, remote: list[Worker], banner: str, experimenter: str,
              open_path: str) -> int:
    """Run the front on ``config``'s host and port with its local workers
    (``ServeConfig.local_workers``, each handed ``config.for_worker(NAME)``) and the
    ``remote`` ones, until Ctrl-C or SIGTERM; ``config``'s token is resolved
    (``ServeConfig.resolved``). Returns the exit status: 0, or a worker's when one could not
    start. With local workers, it first recovers every cut-off recording in the recordings
    folder (a lone server's or another front's workers', left by a crash), holding the folder
    alone: OSError if another server uses it."""
    token = config.resolved_token()
    public = bind(config.host, config.port)
    count = config.local_workers()
    if count:
        lock = FolderLock(config.recordings)
        try:
            for path, what in recover_partials(config.recordings):
                log.warning("%s: %s", path, what)
        finally:
            lock.release()
    local = []
    for k in range(1, count + 1):
        sock = bind("127.0.0.1", 0)
        os.set_inheritable(sock.fileno(), True)
        name = f"w{k}"
        local.append(LocalWorker(Worker(name, "127.0.0.1", sock.getsockname()[1]), sock,
                                 config.for_worker(name)))
    names = [lw.worker.name for lw in local] + [w.name for w in remote]
    if len(set(names)) != len(names):
        raise ConfigError(f"two workers share a name: {names}")
    front = Front([lw.worker for lw in local] + remote, token,
                  frozenset(config.trusted_proxies), connection_cap(MAX_CONNECTIONS))
    limit_log_repeats()  # a flood of bad requests or refused connections logs a few lines
    return asyncio.run(_main(front, local, remote, public, config.host, banner, experimenter,
                             open_path))


async def _main(front: Front, local: list[LocalWorker], remote: list[Worker],
                public: socket.socket, host: str, banner: str, experimenter: str,
                open_path: str) -> int:
    stopped = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stopped.set)
    for lw in local:
        lw.start()
    try:
        print(f"starting {len(local)} workers ...", flush=True)
        for lw in local:
            if not await _wait_ready(front, lw.worker, lw):
                code = lw.proc.poll() if lw.proc is not None else None
                print(f"worker {lw.worker.name} did not start"
                      + (f" (exit {code}); see its message above" if code is not None else ""),
                      file=sys.stderr)
                return code if code else 1
        for w in remote:
            if not await _answers(front, w):
                log.warning("remote worker %s (%s:%d) does not answer yet", w.name, w.host,
                            w.port)
        show_url(public, host, banner, experimenter, open_path)
        watcher = asyncio.ensure_future(_watch(front, local, remote, stopped))
        await front.serve(public, stopped)
        watcher.cancel()
        return 0
    finally:
        await asyncio.to_thread(_stop, local)


def _stop(local: list[LocalWorker]) -> None:
    """Ask every local worker to close its sessions and stop; kill those that do not in time."""
    procs = [lw.proc for lw in local if lw.proc is not None and lw.proc.poll() is None]
    for p in procs:
        p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_S
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
