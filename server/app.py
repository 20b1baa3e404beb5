"""The co-play server: one FastAPI app on one port, with viser running beside it.

The routes, by concern: the pages (``server.pages``), the REST API (``server.api``), the play
and watch websockets (``server.sockets``) and the viser relay (``server.relay``); ``/web`` serves
the pages' files. Who may do what is in ``server.auth``, the rate limits in
``server.ratelimit``, the server's state (its sessions) in ``server.coplay``; the studies'
links and visits in ``server.study`` (a worker of several answers only its own participants'
visits: ``server.owners``). A page a browser is refused is a plain page
(``server.plain``). The API's description (``/openapi.json``, and the ``/docs`` and
``/redoc`` pages that show it) is the experimenter's, like the data it describes: it needs the
token.
"""

from __future__ import annotations

import asyncio
import contextlib
import urllib.parse
from collections.abc import AsyncIterator

from fastapi import APIRouter, Depends, FastAPI, HTTPException
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from herding import jit
from policies import dpmp  # noqa: F401 (registers the DPMP's kernels, warmed at startup)
from policies.netmath import describe_platform
from server import api, pages, relay, sockets, study
from server.auth import experimenter
from server.coplay import SWEEP_S, CoPlay, ServerOptions
from server.owners import VisitOwners
from server.plain import invalid_request, plain_refusal
from server.ratelimit import ClientBuckets

__all__ = ["ServerOptions", "create_app"]


def create_app(options: ServerOptions) -> FastAPI:
    """The co-play app (its CoPlay state is ``app.state.coplay``)."""
    coplay = CoPlay(options)

    async def sweep() -> None:
        while True:  # sessions that expired go, even when nobody asks for a new one
            await asyncio.sleep(SWEEP_S)
            await asyncio.to_thread(coplay.sweep)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # The world's and the DPMP's kernels are compiled (or loaded from numba's cache)
        # before the server answers: a first trial that compiled them (seconds on a fresh
        # install) would hold up its request and fall behind its first ticks.
        await asyncio.to_thread(jit.warm_up)
        # Every recording names the platform, torch's version and CPU dispatch included:
        # described once here (without importing torch, policies.netmath), not on a first
        # trial, where torch's import (seconds, holding the interpreter lock) held up every
        # other trial of the worker (measured: 16 sessions gave up 24 s).
        await asyncio.to_thread(describe_platform)
        sweeper = asyncio.create_task(sweep())
        yield
        sweeper.cancel()
        await asyncio.to_thread(coplay.close)

    app = FastAPI(title="Herding co-play", lifespan=lifespan, docs_url=None, redoc_url=None,
                  openapi_url=None,
                  description="Human–AI herding in the browser: sessions, input, recordings.")
    app.state.coplay = coplay
    app.state.buckets = ClientBuckets()
    app.mount("/web", StaticFiles(directory=pages.WEB), name="web")
    app.add_exception_handler(HTTPException, plain_refusal)
    app.add_exception_handler(RequestValidationError, invalid_request)
    for router in (pages.router, api.router, sockets.router, relay.router, _docs(app)):
        app.include_router(router)
    study.attach(app, coplay)
    if options.worker:  # one of several workers: it answers only its own participants' visits
        app.add_middleware(VisitOwners, worker=options.worker, token=options.token)
    return app


def _docs(app: FastAPI) -> APIRouter:
    """``/openapi.json``, ``/docs`` (Swagger UI) and ``/redoc``, for the experimenter only
    (401 without the token, like ``server.auth.experimenter``'s other routes)."""
    router = APIRouter(include_in_schema=False, dependencies=[Depends(experimenter)])
    title = f"{app.title}: the API"

    def schema_url() -> str:  # the pages fetch the schema themselves: with the token
        return "/openapi.json?token=" + urllib.parse.quote(app.state.coplay.options.token)

    @router.get("/openapi.json")
    def openapi() -> JSONResponse:
        return JSONResponse(app.openapi())

    @router.get("/docs")
    def docs() -> HTMLResponse:
        return get_swagger_ui_html(openapi_url=schema_url(), title=title)

    @router.get("/redoc")
    def redoc() -> HTMLResponse:
        return get_redoc_html(openapi_url=schema_url(), title=title)

    return router
