"""Session ids and worker names.

A server alone names its sessions with an unguessable secret; a worker of a server with
several (``herding serve --workers``, or a host of a multi-host deployment) puts its name
first, ``NAME.SECRET``, so that the front (``server.front``) or a reverse proxy
(``server.proxyconf``) sends every path naming the session to the worker that holds it.
"""

from __future__ import annotations

import re
import secrets

__all__ = ["WORKER_NAME", "new_session_id", "short_id"]

WORKER_NAME = re.compile(r"[a-z][a-z0-9]{0,15}")
"""A worker's name (``herding serve --worker-name``): it leads each of its session ids,
``NAME.SECRET``, so that a front or a reverse proxy routes a session's paths to its worker."""


def new_session_id(worker: str = "") -> str:
    """A fresh, unguessable session id; ``WORKER.SECRET`` for a worker's session (the secret's
    alphabet, URL-safe base64, has no dot)."""
    secret = secrets.token_urlsafe(16)
    return f"{worker}.{secret}" if worker else secret


def short_id(session_id: str) -> str:
    """The session id as recording names hold it: its worker's name (if any) and the first 8
    symbols of its secret."""
    worker, _, secret = session_id.rpartition(".")
    return f"{worker}.{secret[:8]}" if worker else secret[:8]
