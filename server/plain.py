"""Pages in plain words for everything a participant's browser can be refused.

A browser that opens a page (not ``/api``, not a websocket) and is refused gets one of these
instead of JSON: a title and a sentence that say what happened and what to do, never a path,
an id or a traceback (``plain_refusal`` is the app's handler for ``HTTPException``).
A request the routes' models refuse is answered 422 by ``invalid_request``, without echoing
the input back.
"""

from __future__ import annotations

import html
import json

from fastapi import HTTPException, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, Response

__all__ = ["MESSAGES", "invalid_request", "plain_page", "plain_refusal"]

MESSAGES: dict[int, tuple[str, str]] = {
    401: ("This page is for the experimenter",
          "It opens only with the experimenter's link. If you are taking part in a study, "
          "open the study link you were given."),
    403: ("This link is not complete",
          "Part of the link is missing or wrong. Open the full link you were given, or ask "
          "the experimenter for a new one."),
    404: ("This link is not valid",
          "It may have been mistyped, or the session it opened has ended. If you are taking "
          "part in a study, open the study link you were given again: it takes you back to "
          "where you were."),
    409: ("This link was already used", "Ask the experimenter for a new one."),
    429: ("Too many requests", "Please wait a few seconds and reload this page."),
    503: ("The server is busy", "Please wait a minute and reload this page."),
}
"""The title and sentence for each status a participant's page can meet."""
_OTHER = ("Something went wrong", "Please reload this page in a moment. If it happens again, "
          "tell the experimenter.")


def plain_page(status: int, title: str, message: str) -> HTMLResponse:
    """A small page with a title and a message (both escaped)."""
    body = (f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>Herding: {html.escape(title)}</title>"
            f'<link rel="stylesheet" href="/web/style.css"></head>\n'
            f'<body><main class="message"><h1>{html.escape(title)}</h1>'
            f"<p>{html.escape(message)}</p></main></body></html>\n")
    return HTMLResponse(body, status_code=status)


async def plain_refusal(request: Request, exc: Exception) -> Response:
    """The app's handler for HTTPException: a plain page for a page's request, the usual JSON
    answer for the REST API (``/api/...``)."""
    assert isinstance(exc, HTTPException)
    if request.url.path.startswith("/api/"):
        return await http_exception_handler(request, exc)
    title, message = MESSAGES.get(exc.status_code, _OTHER)
    response = plain_page(exc.status_code, title, message)
    for name, value in (exc.headers or {}).items():
        response.headers[name] = value
    return response


async def invalid_request(request: Request, exc: Exception) -> Response:
    """The app's handler for a request its models refuse: 422 with where and what (``loc``,
    ``msg``, ``type``), never the input itself. FastAPI's own answer quotes the input, and a
    body holding ``NaN``, ``Infinity`` or a lone surrogate (which Python's JSON parser
    accepts) cannot be written back as JSON: that was a bare 500 and a traceback in the log."""
    assert isinstance(exc, RequestValidationError)
    detail = [{"loc": [part if isinstance(part, int) else str(part) for part in e.get("loc", ())],
               "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
              for e in exc.errors()]
    body = json.dumps({"detail": detail}, ensure_ascii=True)  # a lone surrogate as \ud800
    return Response(body, status_code=422, media_type="application/json")
