"""Who may do what: the experimenter's token and each seat's key, as FastAPI dependencies.

The experimenter's routes need the token (``?token=`` or ``Authorization: Bearer``, either one
valid is enough): 401 over HTTP, close code 4401 on a websocket. A seat opens only with its own
key (``?key=``; the session id alone opens nothing): 403 / 4403, and 404 / 4404 for a session
or seat that does not exist.
Keys and tokens are compared in constant time.
"""

from __future__ import annotations

import secrets
from collections.abc import Mapping
from typing import Any
from typing import Protocol as Interface

from fastapi import HTTPException, WebSocketException
from starlette.requests import HTTPConnection

from server.stage import Stage

__all__ = ["Live", "Seated", "experimenter", "key_ok", "live", "seated", "token_ok"]


class _Token(Interface):
    token: str


class Live(Interface):
    """What the checks of this module and the viser relay read of the server's state
    (``server.coplay.CoPlay``, which builds the relay): the live sessions by id, the one
    session of an id (404 if none) and the experimenter's token."""

    sessions: Mapping[str, Stage]
    options: _Token

    def session(self, sid: str) -> Stage: ...


def live(conn: HTTPConnection) -> Live:
    """The server's state a request or websocket reaches (``app.state.coplay``)."""
    state: Live = conn.app.state.coplay
    return state


def token_ok(expected: str, headers: Any, query: Any) -> bool:
    """Whether a request carries the experimenter's token, as ``?token=`` or as
    ``Authorization: Bearer``: either one valid is enough, so a wrong header never hides a
    right query parameter. Both are compared in constant time."""
    auth = headers.get("authorization", "")
    given = [query.get("token") or "", auth[7:].strip() if auth.lower().startswith("bearer ")
             else ""]
    ok = [secrets.compare_digest(g.encode(), expected.encode()) for g in given]
    return any(ok)


def key_ok(session: Stage, seat: int, key: str) -> bool:
    """Whether ``key`` is the seat's own key."""
    return secrets.compare_digest(key.encode(), session.seats[seat].key.encode())


def _is_socket(conn: HTTPConnection) -> bool:
    return conn.scope["type"] == "websocket"


def experimenter(conn: HTTPConnection) -> None:
    """Refuse a request or websocket without the experimenter's token (401 / 4401)."""
    state = live(conn)
    if token_ok(state.options.token, conn.headers, conn.query_params):
        return
    if _is_socket(conn):
        raise WebSocketException(4401, "this needs the experimenter's token")
    raise HTTPException(401, "this needs the experimenter's token (printed when the server "
                        "started): ?token=... or Authorization: Bearer ...",
                        headers={"WWW-Authenticate": "Bearer"})


Seated = tuple[Stage, int]
"""A session and one of its people's seats, opened with the seat's key."""


def seated(conn: HTTPConnection, sid: str, seat: int = 0, key: str = "") -> Seated:
    """The session ``sid`` and ``seat`` (``?seat=0|1``), if ``?key=`` is that seat's key:
    404 / 4404 for no such session or seat, 403 / 4403 for a missing or wrong key."""
    state = live(conn)
    session = state.sessions.get(sid)
    if _is_socket(conn):
        if session is None or seat not in session.people_seats():
            raise WebSocketException(4404, "no such session or seat")
        if not key_ok(session, seat, key):
            raise WebSocketException(4403, "this seat's key is missing or wrong")
        return session, seat
    session = state.session(sid)
    if seat not in session.people_seats():
        raise HTTPException(404, f"this session has no seat {seat}")
    if not key_ok(session, seat, key):
        raise HTTPException(403, "this link lacks its seat's key; use the link you were given")
    return session, seat
