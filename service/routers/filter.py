"""``POST /v1/filter``: small meshes, answered at once."""

from __future__ import annotations

import json
import shutil
from typing import Annotated

from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from ..problems import problem
from ..schemas import Problem
from ..uploads import UploadError
from .deps import PARAMS_HELP, parse_params, receive, settings_of, store_of

router = APIRouter(prefix="/v1", tags=["filter"])
ERRORS = {status: {"model": Problem, "content": {"application/problem+json": {}}}
          for status in (400, 413, 415, 422, 503)}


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
    }


@router.post(
    "/filter", summary="Filter a small mesh and return the result",
    response_class=FileResponse, responses={
        200: {"description": "binary PLY with vertex quality = R² (or a zip with OBJ, MTL and "
                             "texture for format=obj); figures in X-MAHF-* headers",
              "content": {"application/octet-stream": {}, "application/zip": {}}},
        **ERRORS})
def filter_mesh(
    request: Request,
    files: Annotated[list[UploadFile], File(description="the mesh with its .mtl and textures, "
                                                        "or one .zip of them")],
    params: Annotated[str, Form(description=PARAMS_HELP, examples=['{"signal": "luminance", '
                                                                    '"t": [10]}'])] = "{}",
):
    settings = settings_of(request)
    options = parse_params(params)
    store = store_of(request)
    folder = store.scratch()
    try:
        upload = receive(files, folder, settings)
        if upload.size > settings.sync_max_bytes or upload.vertices > settings.sync_max_vertices:
            raise UploadError(413, f"this mesh ({upload.vertices} vertices, {upload.size} bytes) "
                                   "is above what /v1/filter takes at once; POST it to /v1/jobs")
        outcome = request.app.state.runner.run(folder, upload.mesh.name,
                                               options.pipeline_params().__dict__,
                                               options.format, settings.sync_time_limit_s)
        if not outcome.ok:
            shutil.rmtree(folder, ignore_errors=True)
            return problem(outcome.status, outcome.detail)
        stem = upload.mesh.stem
        name = f"{stem}_mahf.zip" if options.format == "obj" else f"{stem}_mahf.ply"
        media = "application/zip" if options.format == "obj" else "application/octet-stream"
        return FileResponse(folder / outcome.result, media_type=media, filename=name,
                            headers=figure_headers(outcome.figures),
                            background=BackgroundTask(shutil.rmtree, folder, True))
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
