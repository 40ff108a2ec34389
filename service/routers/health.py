"""``GET /healthz``."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Request

from ..schemas import Cluster, Health
from .deps import StoreDep

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Liveness, queue depth and cluster")
async def healthz(request: Request, store: StoreDep) -> Health:
    # one indexed read on the event loop's own connection: no thread pool in the way
    counts = store.counts()
    cluster = None
    scheduler = request.app.state.settings.scheduler
    if scheduler:  # jobs on a Dask cluster: ask it, off the event loop
        jobs = request.app.state.dispatcher.jobs
        try:
            threads = await asyncio.wait_for(asyncio.to_thread(jobs.capacity), 3.0)
            cluster = Cluster(scheduler=scheduler, reachable=True, threads=threads)
        except (TimeoutError, ValueError, OSError):
            cluster = Cluster(scheduler=scheduler, reachable=False, threads=0)
    return Health(version=request.app.version, queued=counts.get("queued", 0),
                  running=counts.get("running", 0), cluster=cluster)
