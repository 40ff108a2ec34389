"""``POST /v1/filter``: small meshes, answered at once."""

from __future__ import annotations

import json
import shutil

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from ..problems import problem
from ..schemas import Estimate
from ..uploads import UploadError
from ..worker import ESTIMATE
from .deps import RunnerDep, SettingsDep, StoreDep, problems, receive, upload_body

router = APIRouter(prefix="/v1", tags=["filter"])


def figure_headers(figures: dict) -> dict[str, str]:
    """The run's figures as response headers."""
    return {
        "X-MAHF-T": ",".join(f"{t:.6g}" for t in figures["t"]),
        "X-MAHF-Sigma": ",".join(f"{s:.6g}" for s in figures["sigma"]),
        "X-MAHF-Vertices": str(figures["vertices"]),
        "X-MAHF-Seconds": f"{figures['total_seconds']:.3f}",
        "X-MAHF-Signal": figures["signal"],
        "X-MAHF-Method": str(figures.get("method") or ""),
        "X-MAHF-Cleaning": json.dumps(
            [[c["step"], c["removed_vertices"], c["removed_faces"]]
             for c in figures["cleaning"]], separators=(",", ":")),
        # what a user should know (a kernel as wide as the mesh), JSON in ASCII
        "X-MAHF-Warnings": json.dumps(figures.get("warnings", []), separators=(",", ":")),
    }


def result_file(folder, result: str, mesh_name: str, output_format: str, figures: dict,
                background: BackgroundTask | None = None) -> FileResponse:
    """A result as a download named after the uploaded mesh."""
    stem = mesh_name.rsplit(".", 1)[0]
    suffix, media = {"obj": ("zip", "application/zip"),
                     "glb": ("glb", "model/gltf-binary"),
                     "lines": ("ply", "application/octet-stream")}.get(
        output_format, ("ply", "application/octet-stream"))
    name = f"{stem}_mahf_lines.ply" if output_format == "lines" else f"{stem}_mahf.{suffix}"
    return FileResponse(folder / result, filename=name, media_type=media,
                        headers=figure_headers(figures), background=background)


@router.post(
    "/filter", summary="Filter a small mesh and return the result",
    response_class=FileResponse, openapi_extra=upload_body(), responses={
        200: {"content": {"application/octet-stream": {}, "application/zip": {},
                          "model/gltf-binary": {}},
              "description": "binary PLY with vertex quality = R² (or a zip of OBJ + MTL + "
                             "texture for format=obj, glTF binary for format=glb); the "
                             "run's figures in X-MAHF-* headers"},
        **problems(400, 408, 413, 415, 422, 503, 507),
        504: {**problems(504)[504], "description": "the computation took longer than a "
              "synchronous request may (MAHF_SYNC_TIME_LIMIT_S): POST it to /v1/jobs"}})
async def filter_mesh(request: Request, settings: SettingsDep, store: StoreDep,
                      runner: RunnerDep):
    """The mesh, with its MTL and textures or as one zip, filtered while the client waits.

    Meshes over ``MAHF_SYNC_MAX_VERTICES`` or ``MAHF_SYNC_MAX_BYTES`` are refused with 413,
    and a computation estimated or found to take longer than ``MAHF_SYNC_TIME_LIMIT_S`` with
    413 (before) or 504 (after): use ``/v1/jobs``.
    """
    folder = store.scratch()
    received = await receive(request, folder, settings, settings.sync_max_bytes)
    try:
        upload, options = received.upload, received.params
        if upload.size > settings.sync_max_bytes or upload.vertices > settings.sync_max_vertices:
            raise UploadError(413, f"this mesh ({upload.vertices} vertices, {upload.size} bytes) "
                                   "is above what /v1/filter takes at once; POST it to /v1/jobs")
        outcome = await runner.run(folder, upload.mesh.name,
                                   options.run_params().model_dump(), options.format,
                                   settings.sync_time_limit_s)
        if not outcome.ok:
            shutil.rmtree(folder, ignore_errors=True)
            return problem(outcome.status, outcome.detail)
        return result_file(folder, outcome.result, upload.mesh.name, options.format,
                           outcome.figures, BackgroundTask(shutil.rmtree, folder, True))
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


@router.post(
    "/estimate", summary="What a run would cost, without running it",
    response_model=Estimate, openapi_extra=upload_body(),
    responses={**problems(400, 408, 413, 415, 422, 503, 504, 507)})
async def estimate_mesh(request: Request, settings: SettingsDep, store: StoreDep,
                        runner: RunnerDep) -> Estimate:
    """The upload and ``params`` of ``/v1/jobs``, read and cleaned, and the kernel set up (its
    Laplacian and spectral bound), then stopped: the vertices, the kernel entries per row, the
    method and its degree, the expected seconds and what ``/v1/jobs`` would refuse. Takes
    about as long as loading the mesh; the upload is not kept."""
    folder = store.scratch()
    try:
        received = await receive(request, folder, settings)
        outcome = await runner.run(folder, received.upload.mesh.name,
                                   received.params.run_params().model_dump(), ESTIMATE,
                                   settings.sync_time_limit_s)
        if not outcome.ok or outcome.estimate is None:
            return problem(outcome.status, outcome.detail)
        return Estimate(**outcome.estimate)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
