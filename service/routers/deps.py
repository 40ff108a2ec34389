"""Shared pieces of the routes: parsing ``params`` and storing the uploaded files."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi import Request, UploadFile
from pydantic import ValidationError

from ..config import Settings
from ..jobs import JobStore
from ..schemas import FilterParams
from ..uploads import Upload, UploadError, store_files

PARAMS_HELP = ("JSON object with the command line's names: signal, t, t_unit, k, beta, "
               "laplacian, method, variant, filter, tol, centred, min_component_faces, "
               "repair_non_manifold, colours, format")


def parse_params(text: str) -> FilterParams:
    try:
        data = json.loads(text or "{}")
    except ValueError:
        raise UploadError(422, "params is not valid JSON") from None
    if not isinstance(data, dict):
        raise UploadError(422, "params must be a JSON object")
    try:
        return FilterParams.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "params"
        raise UploadError(422, f"params.{where}: {first.get('msg', 'invalid')}") from None


def settings_of(request: Request) -> Settings:
    return request.app.state.settings


def store_of(request: Request) -> JobStore:
    return request.app.state.store


def receive(files: list[UploadFile], folder: Path, settings: Settings) -> Upload:
    return store_files([(f.filename or "", f.file) for f in files], folder / "input", settings)
