"""``GET /healthz``."""

from __future__ import annotations

from fastapi import APIRouter, Request

import pymeshlab_filters

from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Liveness and queue depth")
def healthz(request: Request) -> Health:
    counts = request.app.state.store.counts()
    return Health(version=pymeshlab_filters.__version__, queued=counts.get("queued", 0),
                  running=counts.get("running", 0))
