"""``/v1/jobs``: any size, durable, with progress."""

from __future__ import annotations

import json
import re
import shutil
import time
from datetime import datetime, timezone
from typing import Annotated

from fastapi import APIRouter, File, Form, HTTPException, Request, Response, UploadFile
from fastapi.responses import FileResponse, JSONResponse

from ..schemas import JobStatus, Problem
from .deps import PARAMS_HELP, parse_params, receive, settings_of, store_of
from .filter import figure_headers

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])
_ID = re.compile(r"^[0-9a-f]{32}$")
ERRORS = {status: {"model": Problem, "content": {"application/problem+json": {}}}
          for status in (400, 404, 409, 413, 415, 422, 503)}


def _when(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def status_of(request: Request, row) -> JobStatus:
    done = row["state"] == "done"
    return JobStatus(
        job_id=row["id"], state=row["state"], stage=row["stage"], progress=row["progress"],
        created=_when(row["created"]), updated=_when(row["updated"]), attempts=row["attempts"],
        figures=json.loads(row["figures"]) if row["figures"] else None, error=row["error"],
        result=str(request.url_for("job_result", job_id=row["id"])) if done else None)


def _row(request: Request, job_id: str):
    row = store_of(request).get(job_id) if _ID.match(job_id) else None
    if row is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return row


@router.post("", status_code=202, response_model=JobStatus, summary="Queue a mesh for filtering",
             responses={202: {"description": "queued; poll the Location"}, **ERRORS})
def create_job(
    request: Request,
    files: Annotated[list[UploadFile], File(description="the mesh with its .mtl and textures, "
                                                        "or one .zip of them")],
    params: Annotated[str, Form(description=PARAMS_HELP)] = "{}",
):
    options = parse_params(params)
    store = store_of(request)
    job_id = store.new_id()
    folder = store.folder(job_id)
    try:
        upload = receive(files, folder, settings_of(request))
        store.create(job_id, upload.mesh.name, options.pipeline_params().__dict__,
                     options.format)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    status = status_of(request, store.get(job_id))
    location = str(request.url_for("job_status", job_id=job_id))
    return JSONResponse(status.model_dump(), status_code=202, headers={"Location": location})


@router.get("/{job_id}", response_model=JobStatus, summary="A job's state and progress",
            responses={404: ERRORS[404]})
def job_status(request: Request, job_id: str) -> JobStatus:
    return status_of(request, _row(request, job_id))


@router.get("/{job_id}/result", summary="Download a finished job's result",
            response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}, "application/zip": {}},
                             "description": "the PLY (or zip for format=obj)"},
                       404: ERRORS[404], 409: ERRORS[409]})
def job_result(request: Request, job_id: str):
    row = _row(request, job_id)
    if row["state"] != "done":
        detail = f"job {job_id} is {row['state']}"
        if row["error"]:
            detail += f": {row['error']}"
        raise HTTPException(409, detail)
    path = store_of(request).folder(job_id) / row["result"]
    if not path.is_file():
        raise HTTPException(404, f"the result of job {job_id} has expired")
    figures = json.loads(row["figures"])
    stem = row["mesh"].rsplit(".", 1)[0]
    zipped = row["format"] == "obj"
    return FileResponse(path, filename=f"{stem}_mahf.{'zip' if zipped else 'ply'}",
                        media_type="application/zip" if zipped else "application/octet-stream",
                        headers=figure_headers(figures))


@router.delete("/{job_id}", summary="Cancel a queued or running job, or remove a finished one",
               responses={200: {"model": JobStatus, "description": "cancelled"},
                          204: {"description": "removed"}, 404: ERRORS[404]})
def delete_job(request: Request, job_id: str):
    row = _row(request, job_id)
    store = store_of(request)
    if row["state"] in ("queued", "running"):
        request.app.state.dispatcher.cancel(job_id)
        store.update(job_id, state="cancelled", finished=time.time())
        shutil.rmtree(store.folder(job_id) / "input", ignore_errors=True)
        return status_of(request, store.get(job_id))
    store.delete(job_id)
    return Response(status_code=204)
