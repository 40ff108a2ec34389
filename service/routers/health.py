"""``GET /healthz``."""

from __future__ import annotations

from fastapi import APIRouter, Request

from ..schemas import Health
from .deps import StoreDep

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Liveness and queue depth")
async def healthz(request: Request, store: StoreDep) -> Health:
    # one indexed read on the event loop's own connection: no thread pool in the way
    counts = store.counts()
    return Health(version=request.app.version, queued=counts.get("queued", 0),
                  running=counts.get("running", 0))
