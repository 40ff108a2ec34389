"""Errors as RFC 9457 problem details (``application/problem+json``), never a traceback."""

from __future__ import annotations

import errno
import logging
import sqlite3
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from .uploads import UploadError

log = logging.getLogger("mahf.service")
MEDIA = "application/problem+json"


def problem(status: int, detail: str, headers: dict[str, str] | None = None) -> JSONResponse:
    title = HTTPStatus(status).phrase if status in HTTPStatus._value2member_map_ else "Error"
    return JSONResponse({"type": "about:blank", "title": title, "status": status,
                         "detail": detail}, status_code=status, media_type=MEDIA,
                        headers=headers)


def _validation_detail(error: RequestValidationError) -> str:
    parts = []
    for item in error.errors():
        where = ".".join(str(p) for p in item.get("loc", ()) if p not in ("body",))
        parts.append(f"{where}: {item.get('msg', 'invalid')}" if where else
                     item.get("msg", "invalid"))
    return "; ".join(parts) or "invalid request"


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into a problem document."""

    @app.exception_handler(UploadError)
    async def upload_error(request: Request, error: UploadError) -> JSONResponse:
        return problem(error.status, error.detail)

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, error: RequestValidationError) -> JSONResponse:
        return problem(422, _validation_detail(error))

    @app.exception_handler(HTTPException)
    async def http_error(request: Request, error: HTTPException) -> JSONResponse:
        return problem(error.status_code, str(error.detail), getattr(error, "headers", None))

    @app.exception_handler(OSError)
    async def storage(request: Request, error: OSError) -> JSONResponse:
        if error.errno in (errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EDQUOT, errno.EPERM):
            log.error("storage error: %s", error)
            return problem(503, "the service cannot store files right now (its disk is full "
                                "or read-only); retry later", {"Retry-After": "60"})
        log.exception("unexpected OS error")
        return problem(500, "internal error")

    @app.exception_handler(sqlite3.Error)
    async def store_error(request: Request, error: sqlite3.Error) -> JSONResponse:
        # locked by another process past the store's timeout, or its disk full
        log.error("job store error: %s", error)
        return problem(503, "the job store cannot be written right now (it is locked or its "
                            "disk is full); retry later", {"Retry-After": "30"})

    if app.state.settings.database_url is not None:   # PostgreSQL: psycopg is there
        from psycopg import Error as DatabaseError  # the pool's timeout is one too

        @app.exception_handler(DatabaseError)
        async def database_error(request: Request, error: Exception) -> JSONResponse:
            log.error("job database error: %s", error)
            return problem(503, "the job database cannot be reached right now; retry later",
                           {"Retry-After": "10"})

    @app.exception_handler(Exception)
    async def internal(request: Request, error: Exception) -> JSONResponse:
        log.exception("unhandled error")
        return problem(500, "internal error")
