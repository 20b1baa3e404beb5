"""The pages: the start page, the play and watch pages (viser's client with our script), the
end page and the experimenter's page. The files are in ``web/``.

- ``GET /``: the start page (join a partner by code; with the experimenter's ``?token=``, quick
  play), or, under ``herding replay``, straight to the replay. Studies have their own links
  (``server.study``).
- ``GET /play/{session}?seat=0|1&key=K``: the play page (each seat has its own key; a study's
  block opens only in the browser that holds the visit, ``server.visit``).
- ``GET /watch/{session}`` (experimenter): the same view without input.
- ``GET /experimenter`` (experimenter): live sessions and recordings; ``GET /end``.
"""

from __future__ import annotations

import urllib.parse
from pathlib import Path
from typing import Annotated, Any

import viser
from fastapi import APIRouter, Depends, Request
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response

from server.assets import web_dir
from server.auth import Seated, experimenter, seated
from server.coplay import CoPlay, coplay
from server.plain import MESSAGES, plain_page
from server.visit import ELSEWHERE, PairVisits, StudyVisit, cookie_name, study_link

__all__ = ["VISER_CLIENT", "WEB", "router"]

WEB = web_dir()
"""The pages (``web/``, package data)."""
VISER_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
"""viser's built client, one HTML file."""

router = APIRouter(include_in_schema=False)


def _viser_page(request: Request, path: str, viser_path: str,
                **params: Any) -> HTMLResponse | RedirectResponse:
    """viser's client page with our script and style at the top of <head> (before viser's
    scripts, so our capture-phase listeners run first). Without a ``websocket`` parameter it
    redirects to itself with one, ``viser_path``, keeping the other parameters (viser reads
    ``?websocket=`` to know where to connect). The redirect is relative and names no host:
    the request's ``Host`` header never reaches a link that carries a key or token. The
    page's own script (``web/play.js``) makes the path a ``ws://`` address on the host the
    browser loaded the page from, before viser reads it."""
    if "websocket" not in request.query_params:
        query = urllib.parse.urlencode({**request.query_params, **params,
                                        "websocket": viser_path})
        return RedirectResponse(f"{path}?{query}", status_code=307)
    html = VISER_CLIENT.read_text(encoding="utf-8")
    return HTMLResponse(html.replace("<head>", "<head>\n"
                                     '<link rel="stylesheet" href="/web/play.css">\n'
                                     '<script src="/web/play.js"></script>\n', 1))


def _not_the_visits_browser(request: Request, visit: StudyVisit) -> Response | None:
    """None if this browser holds the visit whose block a play page plays; else what it
    gets: a plain 403 (another browser holds it), a way back to the study link (the visit
    has ended), or a plain 503 (its record cannot be read)."""
    try:
        visit.reload()
    except OSError:
        return plain_page(503, *MESSAGES[503])
    record = visit.record
    if not visit.owned_by(request.cookies.get(cookie_name(record.study, record.participant))):
        return plain_page(403, "This game is open in another browser", ELSEWHERE)
    if record.stopped is not None:
        return RedirectResponse(study_link(record.study, record.participant), status_code=303)
    return None


@router.get("/", response_model=None)
def start_page(state: Annotated[CoPlay, Depends(coplay)]) -> FileResponse | RedirectResponse:
    if state.front is not None:
        front = state.sessions[state.front]
        return RedirectResponse(f"/play/{state.front}?seat=0&key={front.seats[0].key}",
                                status_code=307)
    return FileResponse(WEB / "index.html")


@router.get("/favicon.ico", response_class=FileResponse)
def favicon() -> FileResponse:
    return FileResponse(WEB / "favicon.svg", media_type="image/svg+xml")


@router.get("/end", response_class=FileResponse)
def end_page() -> FileResponse:
    return FileResponse(WEB / "end.html")


@router.get("/experimenter", response_class=FileResponse, dependencies=[Depends(experimenter)])
def experimenter_page() -> FileResponse:
    return FileResponse(WEB / "experimenter.html")


@router.get("/play/{sid}", response_class=HTMLResponse)
def play_page(request: Request, place: Annotated[Seated, Depends(seated)]) -> Any:
    session, seat = place
    hooks = getattr(session, "hooks", None)
    visit = hooks if isinstance(hooks, StudyVisit) and seat == 0 \
        else hooks.visits[seat] if isinstance(hooks, PairVisits) else None
    if visit is not None:  # a study's block (a pair's: each seat's own): the visit's browser
        refusal = _not_the_visits_browser(request, visit)
        if refusal is not None:
            return refusal
    key = session.seats[seat].key
    return _viser_page(request, f"/play/{session.id}", f"/viser/{session.id}/{seat}?key={key}",
                       seat=seat)


@router.get("/watch/{sid}", response_class=HTMLResponse, dependencies=[Depends(experimenter)])
def watch_page(request: Request, sid: str, state: Annotated[CoPlay, Depends(coplay)]) -> Any:
    """The experimenter watches a live session (no input)."""
    state.session(sid)
    token = urllib.parse.quote(state.options.token)
    return _viser_page(request, f"/watch/{sid}", f"/viser/{sid}/view?token={token}")
