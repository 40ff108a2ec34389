"""The FastAPI application: ``create_app(settings)``."""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI
from starlette.types import ASGIApp, Receive, Scope, Send

import pymeshlab_filters

from . import problems
from .config import Settings
from .jobs import Dispatcher, JobStore, Runner
from .routers import filter as filter_router
from .routers import health, jobs

DESCRIPTION = """
Multiscale Anisotropic Harmonic Filters over HTTP. Upload a PLY or OBJ mesh (with its MTL and
textures, or one zip of them) and get back a binary PLY whose vertex `quality` is
`R² = |r|²`, the strength of the signal's variation at each vertex, plus the real and
imaginary parts and the direction as extra vertex properties. `/v1/filter` answers at once
for small meshes; `/v1/jobs` takes any size and keeps the result. Errors are
`application/problem+json` (RFC 9457).
"""


class BodyLimit:
    """Refuse request bodies over a size with 413 before they are stored."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers", [])).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            response = problems.problem(413, f"the request is larger than {self.limit} bytes")
            await response(scope, receive, send)
            return
        seen = 0

        async def counted() -> dict:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise problems.UploadError(413, "the request is larger than the limit")
            return message

        await self.app(scope, counted, send)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    store = JobStore(settings)
    runner = Runner(settings)
    dispatcher = Dispatcher(store, runner)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        dispatcher.start()
        try:
            yield
        finally:
            dispatcher.stop()

    app = FastAPI(title="MAHF service", version=pymeshlab_filters.__version__,
                  description=DESCRIPTION, lifespan=lifespan)
    app.state.settings = settings
    app.state.store = store
    app.state.runner = runner
    app.state.dispatcher = dispatcher
    problems.install(app)
    app.include_router(health.router)
    app.include_router(filter_router.router)
    app.include_router(jobs.router)
    # multipart overhead on top of the files themselves
    app.add_middleware(BodyLimit, limit=settings.max_upload_bytes + (1 << 20))
    return app
