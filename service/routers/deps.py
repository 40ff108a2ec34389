"""What the routes share: dependencies (settings, store, runner), the upload body and its
OpenAPI description, and turning a request into a checked upload folder."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, Request
from pydantic import ValidationError

from mahf.formats import INPUT_SUFFIXES, TEXTURE_NAMES
from mahf.params import ServiceParams

from ..config import Settings
from ..dispatcher import Dispatcher
from ..receive import parse_json_object, receive_body
from ..runner import Runner
from ..schemas import Problem
from ..store import JobStore
from ..uploads import Upload, UploadError


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> JobStore:
    return request.app.state.store


def get_runner(request: Request) -> Runner:
    return request.app.state.runner


def get_dispatcher(request: Request) -> Dispatcher:
    return request.app.state.dispatcher


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[JobStore, Depends(get_store)]
RunnerDep = Annotated[Runner, Depends(get_runner)]
DispatcherDep = Annotated[Dispatcher, Depends(get_dispatcher)]


def problems(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI entries for problem+json answers."""
    return {status: {"model": Problem, "content": {"application/problem+json": {}}}
            for status in statuses}


def upload_body() -> dict[str, Any]:
    """The multipart request body, with ``params`` described by :class:`ServiceParams`."""
    schema = ServiceParams.model_json_schema(ref_template="#/components/schemas/{model}")
    schema.pop("title", None)
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {
        "schema": {"type": "object", "required": ["files"], "properties": {
            "files": {"type": "array", "items": {"type": "string", "format": "binary"},
                      "description": "the mesh or point cloud ("
                                     + ", ".join(INPUT_SUFFIXES) + ") with its .mtl and "
                                     f"{TEXTURE_NAMES} textures, or one .zip of them"},
            "params": {**schema, "description": "the run's parameters, as a JSON object"}}},
        "encoding": {"params": {"contentType": "application/json"}}}}}}


def parse_params(text: str) -> ServiceParams:
    """``params`` as :class:`ServiceParams`, or UploadError(422) naming the first bad field."""
    data = parse_json_object(text)
    try:
        return ServiceParams.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "params"
        raise UploadError(422, f"params.{where}: {first.get('msg', 'invalid')}") from None


@dataclass
class Received:
    """A checked upload and its parameters."""

    upload: Upload
    params: ServiceParams


def check_room(store: JobStore, settings: Settings) -> None:
    """UploadError(507) when the jobs' disk is full (a new upload could not fit)."""
    if store.usage() + settings.max_upload_bytes > settings.max_data_bytes:
        raise UploadError(507, "the service's storage for jobs is full; retry later, or "
                               "delete finished jobs")


async def receive(request: Request, folder: Path, settings: Settings,
                  max_bytes: int | None = None) -> Received:
    """Stream the body into ``folder/input``, then check and rebuild it in a check process
    of its own (:mod:`service.checks`). ``max_bytes`` is the route's own limit on the upload,
    applied as the body arrives and to a zip's declared contents before they are inflated.
    ``folder`` is removed if anything fails."""
    try:
        body = await receive_body(request, folder / "input", settings, max_bytes)
        params = parse_params(body.params)
        upload = await request.app.state.checks.check(body.folder, body.size, body.zipped,
                                                      max_bytes)
        return Received(upload, params)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
