"""What one run gives back: a frozen, typed result, the contract between the layers.

:func:`pymeshlab_filters.pipeline.run` returns a :class:`RunResult`; the command line prints
it (``--json``: its JSON), the service stores it as a job's ``figures`` and its OpenAPI
document shows this schema. It imports neither numpy nor pymeshlab.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from .choices import FILTERS


class CleaningStep(BaseModel):
    """One step of the cleaning before the filter, and what it removed (or added)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    step: str
    removed_vertices: int = 0
    removed_faces: int = 0
    added_vertices: int | None = None


class RunCost(BaseModel):
    """The estimate the run was checked against before the filter ran."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    support: float = Field(description="kernel entries per vertex (0: whole-signal diffusion)")
    seconds: float = Field(description="the seconds expected")
    cpu_share: float = Field(1.0, description="the share of a core the set-up got")


class RunResult(BaseModel):
    """The figures of one run of the filter: its scales, how it was computed, the cleaning,
    the estimate, the warnings and what was written.

    Times are per scale: ``t`` absolute (the mesh's units²), ``sigma = sqrt(2 t)`` and
    ``t_edge = t / h²``."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    filter: Literal[FILTERS]  # type: ignore[valid-type]
    signal: str
    k: int | None = Field(None, description="the harmonic order (mahf)")
    variant: str | None = Field(None, description="paper or laguerre (mahf)")
    centered: bool | None = Field(None, description="whether s_j - s_i was filtered (mahf)")
    t: list[float] = Field(description="heat times in the mesh's units²")
    sigma: list[float] = Field(description="the kernels' widths, sqrt(2 t)")
    t_edge: list[float] = Field(description="t / h²")
    h: float = Field(description="the length t_unit='edge' squares")
    mean_edge_length: float
    mean_support: list[float] | None = Field(
        None, description="kernel entries per row, per scale (the paper variant)")
    method: str | None = Field(None, description="how the kernel was applied (mahf)")
    laplacian: str = Field(description="the Laplacian used")
    vertices: int
    faces: int = 0
    seconds: float = Field(description="the filter's seconds")
    total_seconds: float = Field(0.0, description="load, clean, filter and save")
    attributes: list[str] = Field(description="the per-vertex attributes written")
    cleaning: list[CleaningStep] = Field(default_factory=list)
    estimate: RunCost | None = None
    warnings: list[str] = Field(default_factory=list)
    textures: list[str] = Field(default_factory=list, description="the textures written")
    features: int | None = Field(None, description="vertices on sharp features (features)")
    feature_lines: int | None = Field(None, description="feature lines traced (features)")
    lines_file: str | None = Field(None, description="the file of the feature lines")
    decided_by: str | None = Field(None, description="how the features were decided: by the "
                                                     "mesh's dihedral angles or the response")
    features_png: str | None = Field(None, description="the picture of the features")
    lines: list[list[int]] | None = Field(
        None, exclude=True, description="the feature lines, vertex indices in order (in the "
                                        "lines file; not in the JSON)")

    def report(self) -> dict:
        """The JSON of the result without its empty fields, as the CLI prints it."""
        return self.model_dump(mode="json", exclude_none=True)
