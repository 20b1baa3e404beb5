"""One owner per study visit: which worker of several holds a participant's visit, decided
by one function at the front (``server.front``, to route) and at each worker (to refuse what
it does not own).

A participant's worker is a hash of their id over the workers in the front's order
(``owner``). The front reads the id where the worker's routes will (``participant_of_body``,
``participant_of_query``: the same parsing as FastAPI's and Starlette's), and tells each worker
that order on its load probe (``GET /api/load`` with the experimenter's token and the
``X-Herding-Workers`` header, ``WORKERS_HEADER``). A worker's ``VisitOwners`` middleware then
refuses a visit step, a study page or the experimenter's request about one visit (its
release) of a participant who hashes to another worker (421), so
that no encoding of a path, nor a request the front never saw, reaches a second owner. A
worker that has not heard the order yet refuses visits (503) until its front's probe comes.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Sequence

from fastapi.responses import JSONResponse
from starlette.datastructures import Headers, QueryParams

from server.auth import token_ok
from server.ids import WORKER_NAME
from server.limits import ASGIApp, Message, Receive, Scope, Send
from server.plain import plain_page

__all__ = ["STUDY_PAGE", "VISIT_PATH", "VISIT_STEP", "WORKERS_HEADER", "VisitOwners", "owner",
           "participant_of_body", "participant_of_query"]

WORKERS_HEADER = "X-Herding-Workers"
"""The header of the front's load probe that names its workers in order (comma-separated)."""
VISIT_STEP = re.compile(r"/api/study/[^/]+/[^/]+")
"""A visit's step (``POST``; its JSON body names the participant), on the decoded path."""
STUDY_PAGE = re.compile(r"/study/[^/]+")
"""A study link's page (``GET``; its query names the participant), on the decoded path."""
VISIT_PATH = re.compile(r"/api/studies/[^/]+/visits/([^/]+)(?:/[^/]+)?")
"""The experimenter's requests about one visit (e.g. ``POST ../visits/ID/release``); group 1
is the participant, on the decoded path (as the route's path parameter)."""
_NOT_OURS = ("This link reached the wrong server",
             "Please reload this page. If it happens again, tell the experimenter.")


def owner(participant: str, workers: Sequence[str]) -> str:
    """The worker (one of ``workers``, in the front's order) that holds ``participant``'s
    visit: the first 8 bytes of their id's SHA-256 over the workers."""
    digest = hashlib.sha256(participant.encode("utf-8", "replace")).digest()
    return workers[int.from_bytes(digest[:8], "big") % len(workers)]


def participant_of_body(body: bytes) -> str:
    """The participant a visit step's JSON body names, as the route reads it (``json.loads``
    of the bytes, the last of repeated keys); "" if it names none (the route refuses it)."""
    try:
        data = json.loads(body)
    except ValueError:
        return ""
    who = data.get("participant") if isinstance(data, dict) else None
    return who if isinstance(who, str) else ""


def participant_of_query(query: str | bytes) -> str:
    """The participant a study link's query names, as the study page reads it (Starlette's
    query parameters: the last of repeated names; ``PROLIFIC_PID`` before ``participant``)."""
    params = QueryParams(query)
    return params.get("PROLIFIC_PID") or params.get("participant") or ""


class VisitOwners:
    """ASGI middleware of a worker: a visit step, study page or experimenter's request about
    the visit of a participant who hashes to another worker is refused (421), and every one
    before the front said the order (503).
    The order comes from the front's load probe, which carries the experimenter's token."""

    def __init__(self, app: ASGIApp, worker: str, token: str) -> None:
        """worker: this worker's name; token: the experimenter's (the front's probe has it)."""
        self.app = app
        self.worker = worker
        self.token = token
        self.workers: list[str] | None = None
        """The front's workers in order, once its probe said them."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path, method = scope["path"], scope["method"]
        if path == "/api/load":
            self._learn(scope)
        elif m := VISIT_PATH.fullmatch(path):
            if not await self._ours(m.group(1), scope, send):
                return
        elif method == "GET" and STUDY_PAGE.fullmatch(path):
            who = participant_of_query(scope["query_string"])
            if not await self._ours(who, scope, send):
                return
        elif method == "POST" and VISIT_STEP.fullmatch(path):
            body, receive = await _buffered(receive)
            if not await self._ours(participant_of_body(body), scope, send):
                return
        await self.app(scope, receive, send)

    def _learn(self, scope: Scope) -> None:
        """Take the order from a load probe with the token that names this worker."""
        headers = Headers(scope=scope)
        named = headers.get(WORKERS_HEADER)
        if named is None:
            return
        names = named.split(",")
        if token_ok(self.token, headers, QueryParams(scope["query_string"])) \
                and self.worker in names \
                and all(WORKER_NAME.fullmatch(n) for n in names):
            self.workers = names

    async def _ours(self, participant: str, scope: Scope, send: Send) -> bool:
        """Whether this worker answers for ``participant`` (else it has refused: 421, or 503
        before it knows the order). No participant: the route refuses the request itself."""
        if not participant:
            return True
        if self.workers is not None and owner(participant, self.workers) == self.worker:
            return True
        status = 421 if self.workers is not None else 503
        if scope["path"].startswith("/api/"):
            text = ("this participant's visit is held by another worker" if status == 421
                    else "this worker has not been told its place among the workers yet")
            response = JSONResponse({"detail": text}, status_code=status)
        else:
            response = plain_page(status, *_NOT_OURS)
        await response(scope, _nothing, send)
        return False


async def _nothing() -> Message:
    return {"type": "http.disconnect"}


async def _buffered(receive: Receive) -> tuple[bytes, Receive]:
    """The request's whole body, and a ``receive`` that gives it again (then the rest)."""
    chunks = []
    message: Message = {"type": "http.request", "body": b"", "more_body": True}
    while message["type"] == "http.request" and message.get("more_body", False):
        message = await receive()
        chunks.append(message.get("body", b""))
    body = b"".join(chunks)
    replayed = False

    async def again() -> Message:
        nonlocal replayed
        if replayed:
            return await receive()
        replayed = True
        if message["type"] != "http.request":
            return message
        return {"type": "http.request", "body": body, "more_body": False}

    return body, again
