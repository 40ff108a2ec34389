"""``GET /``: the page for a browser, shipped in the package (its assets under
``/static/page``, three.js among them with its licence; nothing from a CDN)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

STATIC = Path(__file__).resolve().parent.parent / "static"
router = APIRouter(include_in_schema=False)


@router.get("/")
def index() -> FileResponse:
    """The single page: upload, parameters from the OpenAPI schema, jobs, the 3-D view."""
    return FileResponse(STATIC / "index.html", media_type="text/html",
                        headers={"Cache-Control": "no-cache"})
