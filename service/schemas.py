"""Request and response models (pydantic), with limits, descriptions and examples."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from pymeshlab_filters.pipeline import Params


class FilterParams(BaseModel):
    """The ``params`` field of an upload: the command line's names and defaults."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"signal": "luminance", "t": [5, 10], "k": 1},
                     {"signal": "normals", "t": [10], "laplacian": "robust"}]})

    signal: str | None = Field(
        None, pattern=r"^[A-Za-z_][A-Za-z0-9_]{0,63}$",
        description="normals, luminance, fusion, quality, or a per-vertex PLY property; "
                    "default: fusion for textured or coloured meshes, else normals")
    t: list[float] = Field([10.0], min_length=1, max_length=8,
                           description="heat time(s); several give one attribute per scale")
    t_unit: Literal["edge", "absolute"] = Field(
        "edge", description="t in mean edge lengths squared, or in the mesh's units²")
    k: int = Field(1, ge=0, le=8, description="harmonic order")
    beta: float = Field(1 / 3, ge=0, le=1000, description="weight of R²_N in the fusion")
    laplacian: Literal["cotan", "robust", "knn", "graph"] = "cotan"
    method: Literal["auto", "exact", "chebyshev", "rational"] = "auto"
    variant: Literal["paper", "laguerre"] = "paper"
    filter: Literal["mahf", "mhw"] = "mahf"
    tol: float = Field(1e-4, ge=1e-8, le=0.1, description="kernel truncation")
    centred: bool = Field(False, description="filter s_j - s_i (no response to constants)")
    min_component_faces: int = Field(0, ge=0, le=10_000_000,
                                     description="drop smaller connected components")
    repair_non_manifold: bool = True
    colours: bool = Field(False, description="vertex colours from the quality in the PLY")
    format: Literal["ply", "obj"] = Field(
        "ply", description="ply: binary PLY with quality; obj: zip of OBJ + MTL + texture")

    @field_validator("t")
    @classmethod
    def positive_times(cls, values: list[float]) -> list[float]:
        for value in values:
            if not (0 < value <= 1e12):
                raise ValueError("every t must be positive and finite")
        return values

    def pipeline_params(self) -> Params:
        data = self.model_dump(exclude={"format"})
        return Params(**data)


JobState = Literal["queued", "running", "done", "failed", "cancelled"]


class JobStatus(BaseModel):
    """A job's state; ``figures`` once done, ``error`` once failed."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "job_id": "3f2c9a8e0d1b4c5e8f7a6b5c4d3e2f10", "state": "running", "stage": "filter",
        "progress": 0.42, "created": "2026-12-12T14:00:00Z", "updated": "2026-12-12T14:00:09Z",
        "attempts": 1, "figures": None, "error": None, "result": None}]})

    job_id: str
    state: JobState
    stage: str | None = Field(None, description="load, clean, filter or save")
    progress: float = Field(0.0, ge=0, le=1)
    created: str
    updated: str
    attempts: int = 0
    figures: dict[str, Any] | None = None
    error: str | None = None
    result: str | None = Field(None, description="URL of the result once done")


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    queued: int
    running: int


class Problem(BaseModel):
    """RFC 9457 problem details."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "type": "about:blank", "title": "Unprocessable Content", "status": 422,
        "detail": "signal 'luminance' needs a texture or vertex colours that vary"}]})

    type: str = "about:blank"
    title: str
    status: int
    detail: str
