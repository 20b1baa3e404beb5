"""The co-play server: one FastAPI app on one port, with viser running beside it.

The routes, by concern: the pages (``server.pages``), the REST API (``server.api``), the play
and watch websockets (``server.sockets``) and the viser relay (``server.relay``); ``/web`` serves
the pages' files. Who may do what is in ``server.auth``, the rate limits in
``server.ratelimit``, the server's state (its sessions) in ``server.coplay``; the studies'
links and visits in ``server.study``. A page a browser is refused is a plain page
(``server.plain``).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

from fastapi import FastAPI, HTTPException
from fastapi.staticfiles import StaticFiles

from server import api, pages, relay, sockets, study
from server.coplay import CoPlay, ServerOptions
from server.plain import plain_refusal
from server.ratelimit import ClientBuckets

__all__ = ["ServerOptions", "create_app"]


def create_app(options: ServerOptions) -> FastAPI:
    """The co-play app (its CoPlay state is ``app.state.coplay``)."""
    coplay = CoPlay(options)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        yield
        await asyncio.to_thread(coplay.close)

    app = FastAPI(title="Herding co-play", lifespan=lifespan,
                  description="Human–AI herding in the browser: sessions, input, recordings.")
    app.state.coplay = coplay
    app.state.buckets = ClientBuckets()
    app.mount("/web", StaticFiles(directory=pages.WEB), name="web")
    app.add_exception_handler(HTTPException, plain_refusal)
    for module in (pages, api, sockets, relay):
        app.include_router(module.router)
    study.attach(app, coplay)
    return app
