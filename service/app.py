"""The FastAPI application: ``create_app(settings)``.

The API process imports neither pymeshlab nor numpy nor scipy: it streams uploads to disk,
checks them, and hands the computing to child processes (:mod:`service.runner`), or, with
``MAHF_SCHEDULER`` set, its jobs to a Dask cluster (:mod:`service.cluster`; the Dask client
brings numpy into the API process, never pymeshlab or scipy).
"""

from __future__ import annotations

import asyncio
from contextlib import asynccontextmanager
from importlib.metadata import PackageNotFoundError, version

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from . import problems
from .checks import Checks
from .config import Settings
from .dispatcher import Dispatcher
from .routers import filter as filter_router
from .routers import health, jobs, page
from .runner import Runner, partitioned
from .security import BrowserGuard, default_hosts
from .store import JobStore
from .uploads import UploadError

DESCRIPTION = """
Multiscale Anisotropic Harmonic Filters over HTTP. Upload a mesh (PLY, OBJ with its MTL and
textures in PNG, JPEG, TGA, BMP, TIFF or WebP, STL, OFF) or a point cloud (XYZ, PTS), or one
zip of them, and get back a binary PLY whose vertex `quality` is `R² = |r|²`, the strength of
the signal's variation at each vertex, plus the real and imaginary parts and the direction as
extra vertex properties (or an OBJ zip, or glTF binary). `/v1/filter` answers at once
for small meshes; `/v1/jobs` takes any size and keeps the result. Errors are
`application/problem+json` (RFC 9457).
"""


def package_version() -> str:
    try:
        return version("pymeshlab-mahf")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "0+unknown"


class RequestLimits:
    """Bodies over ``limit`` bytes get 413 (declared or, when chunked, as they arrive); a
    body that pauses for more than ``idle`` seconds gets 408."""

    def __init__(self, app: ASGIApp, limit: int, idle: float) -> None:
        self.app = app
        self.limit = limit
        self.idle = idle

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

        async def limited() -> Message:
            nonlocal seen
            try:
                message = await asyncio.wait_for(receive(), self.idle)
            except TimeoutError:
                raise UploadError(408, f"the request body stalled for more than "
                                       f"{self.idle:g} s") from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise UploadError(413, f"the request is larger than {self.limit} bytes")
            return message

        await self.app(scope, limited, send)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    store = JobStore(settings)
    runner = Runner(settings)
    on_cluster = None
    if settings.scheduler:
        from .cluster import ClusterRunner

        on_cluster = ClusterRunner(settings, store.progress_writer())
    # with a folder the workers see, jobs run here as the cluster's client (partitioned)
    dispatcher = Dispatcher(store, runner, None if partitioned(settings) else on_cluster)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        dispatcher.start()
        # upload checks in processes of their own, beside the API process's event loop
        app.state.checks = Checks(settings, runner.context)
        try:
            yield
        finally:
            dispatcher.stop()
            if on_cluster is not None:
                on_cluster.close()
            store.close()

    # /docs and /redoc from assets in the fastapi-offline package: no CDN
    app = FastAPIOffline(title="MAHF service", version=package_version(),
                         description=DESCRIPTION, lifespan=lifespan,
                         static_url="/static/docs", favicon_url="/static/page/favicon.svg")
    app.state.settings = settings
    app.state.store = store
    app.state.runner = runner
    app.state.dispatcher = dispatcher
    app.state.cluster = on_cluster
    problems.install(app)
    app.include_router(health.router)
    app.include_router(filter_router.router)
    app.include_router(jobs.router)
    app.include_router(page.router)
    app.mount("/static/page", StaticFiles(directory=page.STATIC), name="page")
    # multipart overhead on top of the files themselves
    app.add_middleware(RequestLimits, limit=settings.max_upload_bytes + (1 << 20),
                       idle=settings.body_timeout_s)
    if settings.cors_origins:
        from starlette.middleware.cors import CORSMiddleware

        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["GET", "POST", "DELETE"], allow_headers=["*"],
                           expose_headers=["Location", "X-MAHF-T", "X-MAHF-Sigma",
                                           "X-MAHF-Vertices", "X-MAHF-Seconds",
                                           "X-MAHF-Signal", "X-MAHF-Method",
                                           "X-MAHF-Cleaning", "X-MAHF-Warnings"])
    # outermost: a foreign Host or a cross-origin write is refused before its body is read
    app.add_middleware(BrowserGuard, hosts=settings.allowed_hosts or default_hosts(None),
                       origins=settings.cors_origins, page=page.STATIC / "index.html")
    return app
