"""``/v1/jobs``: any size, durable, with progress."""

from __future__ import annotations

import asyncio
import json
import os
import re
import shutil
from datetime import datetime, timezone
from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.responses import FileResponse, JSONResponse

from ..schemas import JobStatus
from ..store import ACTIVE
from .deps import DispatcherDep, SettingsDep, StoreDep, check_room, problems, receive, upload_body
from .filter import result_file

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])
_ID = re.compile(r"^[0-9a-f]{32}$")


def _when(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def link(settings, path: str) -> str:
    """A link to ``path``: relative to the service's root, never built from the request's
    Host header, or under ``MAHF_PUBLIC_URL`` when that is set."""
    return (settings.public_url.rstrip("/") + path) if settings.public_url else path


def status_of(settings, row) -> JobStatus:
    done = row["state"] == "done"
    return JobStatus(
        job_id=row["id"], state=row["state"], stage=row["stage"], progress=row["progress"],
        created=_when(row["created"]), updated=_when(row["updated"]), attempts=row["attempts"],
        figures=json.loads(row["figures"]) if row["figures"] else None, error=row["error"],
        result=link(settings, f"/v1/jobs/{row['id']}/result") if done else None,
        format=row["format"])


def adopt(scratch, folder) -> None:
    """The checked upload becomes the job's folder, its time set to now: the sweep of
    folders without a row (older than a minute) must not take it before its row is written,
    however long its upload took."""
    scratch.rename(folder)
    os.utime(folder)


def _row(store, job_id: str):
    row = store.get(job_id) if _ID.match(job_id) else None
    if row is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return row


@router.post("", status_code=202, response_model=JobStatus, summary="Queue a mesh for filtering",
             openapi_extra=upload_body(),
             responses={202: {"description": "queued; poll the Location"},
                        **problems(400, 408, 413, 415, 422, 507)})
async def create_job(request: Request, settings: SettingsDep, store: StoreDep):
    """Store and check the upload, queue it, and answer 202 with the job's status."""
    await asyncio.to_thread(check_room, store, settings)
    job_id = store.new_id()
    # received and checked in a scratch folder, which becomes the job's once it has its row:
    # no job folder exists without a row but for a crash in between, which recovery sweeps
    scratch = store.scratch()
    received = await receive(request, scratch, settings)
    folder = store.folder(job_id)
    try:
        upload = received.upload
        await asyncio.to_thread(adopt, scratch, folder)
        # writes wait for the store's lock: in a thread, never on the event loop
        await asyncio.to_thread(store.create, job_id, upload.mesh.name,
                                received.params.run_params().model_dump(),
                                received.params.format, upload.size)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        shutil.rmtree(folder, ignore_errors=True)
        raise
    status = status_of(settings, await asyncio.to_thread(store.get, job_id))
    return JSONResponse(status.model_dump(), status_code=202,
                        headers={"Location": link(settings, f"/v1/jobs/{job_id}")})


@router.get("", response_model=list[JobStatus], summary="Several jobs' states at once",
            responses=problems(422))
def list_jobs(settings: SettingsDep, store: StoreDep,
              ids: str = Query(..., max_length=33 * 100, pattern=r"^[0-9a-f]{32}(,[0-9a-f]{32})*$",
                               description="comma-separated job ids (at most 100)")
              ) -> list[JobStatus]:
    """The states of the jobs named (the ones a client kept), newest first; unknown ids are
    left out."""
    return [status_of(settings, row) for row in store.recent(ids.split(","))]


@router.get("/{job_id}", response_model=JobStatus, summary="A job's state and progress",
            responses=problems(404))
def job_status(settings: SettingsDep, store: StoreDep, job_id: str) -> JobStatus:
    return status_of(settings, _row(store, job_id))


@router.get("/{job_id}/result", summary="Download a finished job's result",
            response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}, "application/zip": {},
                                         "model/gltf-binary": {}},
                             "description": "the PLY (zip for format=obj, glTF binary for "
                                            "format=glb; ?format=ply: the PLY always)"},
                       **problems(404, 409)})
def job_result(store: StoreDep, job_id: str,
               format: Literal["ply", "lines"] | None = Query(
                   None, description="ply: the binary PLY, which every job keeps beside the "
                                     "format it asked for (the page views it); lines: the "
                                     "feature lines of a job run with features (a PLY with "
                                     "edges)")):
    row = _row(store, job_id)
    if row["state"] != "done":
        detail = f"job {job_id} is {row['state']}"
        if row["error"]:
            detail += f": {row['error']}"
        raise HTTPException(409, detail)
    folder = store.folder(job_id)
    figures = json.loads(row["figures"])
    if format == "lines":
        if not figures.get("lines_file"):
            raise HTTPException(404, f"job {job_id} was not run with features: it has no "
                                     "feature lines")
        name, kind = figures["lines_file"], "lines"
    else:
        name, kind = ("result.ply", "ply") if format == "ply" else (row["result"], row["format"])
    if not (folder / name).is_file():
        raise HTTPException(404, f"the result of job {job_id} has expired")
    return result_file(folder, name, row["mesh"], kind, figures)


@router.delete("/{job_id}", summary="Cancel a queued or running job, or remove a finished one",
               responses={200: {"model": JobStatus, "description": "cancelled"},
                          204: {"description": "removed"}, **problems(404)})
def delete_job(settings: SettingsDep, store: StoreDep, dispatcher: DispatcherDep,
               job_id: str):
    row = _row(store, job_id)
    if row["state"] in ACTIVE and dispatcher.cancel(job_id):
        cancelled = store.get(job_id)
        # a concurrent DELETE may have removed it once cancelled: this request still did
        if cancelled is None:
            cancelled = {**dict(row), "state": "cancelled", "result": None}
        return status_of(settings, cancelled)
    if store.delete_finished(job_id):
        return Response(status_code=204)
    row = store.get(job_id)   # another request changed it meanwhile
    if row is None:
        raise HTTPException(404, f"no job {job_id!r}")
    return status_of(settings, row)
