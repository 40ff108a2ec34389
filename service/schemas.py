"""Response models (pydantic), with limits, descriptions and examples. The request's
``params`` model is :class:`mahf.params.ServiceParams`, the run's one definition."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from mahf.results import RunResult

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
    figures: RunResult | None = Field(None, description="the run's figures, once done")
    error: str | None = None
    result: str | None = Field(None, description="URL of the result once done (relative to "
                                                 "the service unless MAHF_PUBLIC_URL is set)")
    format: str | None = Field(None, description="the result's format (ply, obj or glb); the "
                                                 "PLY is kept too (result?format=ply)")


class Cluster(BaseModel):
    """The Dask cluster jobs run on (``MAHF_SCHEDULER``)."""

    scheduler: str
    reachable: bool = Field(description="whether the scheduler answered within 3 s")
    threads: int = Field(description="its worker threads: jobs it runs at once")


class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field("ok", description="degraded (with 503) while "
                                               "the job store cannot be written")
    store: Literal["ok", "full", "locked", "unreachable", "unwritable"] = Field(
        "ok", description="whether a job's row can be written now: its disk full (under "
        "MAHF_MIN_FREE_BYTES free), its lock held by another process, its database server "
        "not answering, or not writable")
    database: Literal["sqlite", "postgresql"] = Field(
        "sqlite", description="where the jobs are kept: SQLite in the data folder (one "
        "process), or the PostgreSQL server replicas share")
    version: str
    queued: int
    running: int
    cluster: Cluster | None = Field(None, description="set when jobs run on a Dask cluster")


class Problem(BaseModel):
    """RFC 9457 problem details."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "type": "about:blank", "title": "Unprocessable Content", "status": 422,
        "detail": "signal 'luminance' needs a texture or vertex colours that vary"}]})

    type: str = "about:blank"
    title: str
    status: int
    detail: str


class Estimate(BaseModel):
    """What a run would cost (``POST /v1/estimate``)."""

    vertices: int
    faces: int
    support: float = Field(description="kernel entries per vertex (0: whole-signal diffusion)")
    seconds: float = Field(description="expected seconds of computing on this service, at the "
                                       "share of a core it gets now")
    cpu_share: float = Field(1.0, description="the share of a core the computation got while "
                                              "it loaded the mesh (under 1: a loaded machine; "
                                              "seconds allow for it)")
    method: str = Field(description="how the kernel rows are computed: chebyshev, rational, "
                                    "exact, or diffusion")
    degree: int = Field(description="Chebyshev degree (steps) the spectrum needs")
    coverage: float = Field(description="fraction of the surface in the 2σ disc of the "
                                        "largest t; over 0.5 the run warns")
    summary: str = Field(description="the estimate in words, with a suggestion when long")
    warnings: list[str] = Field(default_factory=list)
    refusal: str | None = Field(None, description="why /v1/jobs would refuse this run, if it "
                                                  "would")
