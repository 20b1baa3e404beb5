"""Where a sweep's independent jobs run: in local processes or as Ray tasks.

``as_finished(fn, jobs, ray_address, workers)`` is the one place that chooses. Without
``ray_address``, a pool of ``workers`` processes on this machine; with it, one Ray task (one
CPU) per job on a running Ray cluster: ``auto`` (the cluster this machine is a node of),
``HOST:6379`` (its head's address) or ``ray://HOST:10001`` (Ray Client, from a machine outside
the cluster). ray is the optional ``ray`` extra, imported only when asked for. Every job seeds
itself, so a job's result does not depend on where or when it runs; ``map_jobs`` returns the
results in the jobs' order, whatever order they finish in, so a sweep's results are the same
either way (``tests/policies/test_ray.py``).

A Ray worker imports ``fn``'s module from its own environment: every machine of the cluster
needs this project installed (README, "Sweeps on Ray"). Environment variables of this process
(e.g. ``HERDING_KERNEL``) do not travel to other machines.
"""

from __future__ import annotations

import argparse
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from herding.config import ConfigError

__all__ = ["RAY_EXTRA", "add_ray_option", "as_finished", "connect", "map_jobs"]

J = TypeVar("J")
R = TypeVar("R")

RAY_EXTRA = "install the ray extra: pip install -e '.[ray]'"
"""What to do when ray is not installed."""
REACH_TIMEOUT_S = 5.0
"""How long a HOST:PORT address has to accept a TCP connection before it counts as unreachable,
s (ray.init itself waits on an address that does not answer far longer)."""


def add_ray_option(parser: argparse.ArgumentParser, what: str) -> None:
    """The ``--ray ADDRESS`` option of a sweep's command; ``what`` names its jobs."""
    parser.add_argument(
        "--ray", metavar="ADDRESS",
        help=f"run {what} as Ray tasks on a running Ray cluster: auto (the cluster this "
        "machine is a node of), HOST:6379 or ray://HOST:10001 (the ray extra; see the "
        "README, 'Sweeps on Ray'); the results are those of a run without it")


def _host_port(address: str) -> tuple[str, int]:
    """'HOST:PORT' or 'ray://HOST:PORT' → (HOST, PORT); ConfigError when it is neither."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(f"--ray {address}: expected auto, HOST:PORT or ray://HOST:PORT")
    return host, int(port)


def connect(address: str) -> None:
    """Connect this process to the Ray cluster at ``address`` (see the module docstring), once.

    A process that is already connected (its own ``ray.init``, e.g. a test's local instance)
    keeps that connection. Raises ConfigError, in one sentence, when ray is not installed or
    the cluster cannot be reached."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--ray {address}: ray is not installed; {RAY_EXTRA}") from None
    if address != "auto":
        host, port = _host_port(address)
        try:
            socket.create_connection((host, port), timeout=REACH_TIMEOUT_S).close()
        except OSError as err:
            raise ConfigError(f"--ray {address}: cannot reach the Ray cluster: nothing "
                              f"answers at {host}:{port} ({err})") from None
    if ray.is_initialized():
        return
    try:
        ray.init(address=address)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise ConfigError(f"--ray {address}: cannot reach the Ray cluster ({err})") from None


def as_finished(fn: Callable[[J], R], jobs: Sequence[J], ray_address: str | None = None,
                workers: int | None = None) -> Iterator[tuple[int, R]]:
    """``(i, fn(jobs[i]))`` for every job, in the order the jobs finish, each job in a process
    of its own: without ``ray_address`` in a pool of ``workers`` processes on this machine
    (default one per core, at most one per job), with it as Ray tasks of one CPU each on that
    cluster (``connect``). ``fn`` is a module-level function, the jobs and results picklable.
    A job's error is raised here; the jobs not yet started are then cancelled."""
    if not jobs:
        return
    if ray_address is None:
        workers = workers or max(1, min(len(jobs), os.cpu_count() or 1))
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
            try:
                for future in as_completed(futures):
                    yield futures[future], future.result()
            finally:
                for future in futures:
                    future.cancel()
        return
    connect(ray_address)
    import ray

    task = ray.remote(num_cpus=1)(fn)
    index = {task.remote(job): i for i, job in enumerate(jobs)}
    left = list(index)
    try:
        while left:
            ready, left = ray.wait(left, num_returns=1)
            yield index[ready[0]], ray.get(ready[0])
    finally:
        for ref in left:
            ray.cancel(ref)


def map_jobs(fn: Callable[[J], R], jobs: Sequence[J], ray_address: str | None = None,
             workers: int | None = None,
             progress: Callable[[int, int], None] | None = None) -> list[R]:
    """``[fn(job) for job in jobs]``, run as ``as_finished`` runs them; the results in the
    jobs' order. progress(done, total): called as each job finishes (jobs)."""
    results: list[Any] = [None] * len(jobs)
    for done, (i, result) in enumerate(as_finished(fn, jobs, ray_address, workers), 1):
        results[i] = result
        if progress:
            progress(done, len(jobs))
    return results
