"""``GET /healthz``."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from ..schemas import Cluster, Health
from .deps import StoreDep

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Liveness, queue depth and cluster",
            responses={503: {"model": Health, "description": "the job store cannot be "
                             "written (disk full, locked, read-only, database down)"}})
async def healthz(request: Request, store: StoreDep):
    try:   # in a thread: a database server that is down must not hold the event loop
        counts = await asyncio.wait_for(asyncio.to_thread(store.counts), 3.0)
    except Exception:   # TimeoutError, or the database's own error
        counts = None
    cluster = None
    scheduler = request.app.state.settings.scheduler
    if scheduler:  # jobs on a Dask cluster: ask it, off the event loop
        jobs = request.app.state.cluster
        try:
            threads = await asyncio.wait_for(asyncio.to_thread(jobs.capacity), 3.0)
            cluster = Cluster(scheduler=scheduler, reachable=True, threads=threads)
        except (TimeoutError, ValueError, OSError):
            cluster = Cluster(scheduler=scheduler, reachable=False, threads=0)
    try:   # a real write, in a thread: its lock wait is short, but not the loop's to take
        writable = await asyncio.wait_for(asyncio.to_thread(store.writable), 3.0)
    except TimeoutError:
        writable = "unreachable" if store.db.shared else "locked"
    if counts is None and writable == "ok":
        writable = "unreachable"
    health = Health(status="ok" if writable == "ok" else "degraded", store=writable,
                    database="postgresql" if store.db.shared else "sqlite",
                    version=request.app.version, queued=(counts or {}).get("queued", 0),
                    running=(counts or {}).get("running", 0), cluster=cluster)
    return JSONResponse(health.model_dump(), status_code=200 if writable == "ok" else 503)
