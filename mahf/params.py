"""The parameters of one MAHF run: one typed definition (pydantic), nothing heavier.

:class:`RunParams` is the contract: the ``mahf`` command line generates its options from its
fields (name, type, choices, default, help), the pipeline and the pymeshlab filters take it,
and the service takes :class:`ServiceParams` (the same plus the output ``format``), so the
OpenAPI document shows every field with its limits. To add a parameter, add a field here.
The engine keeps only its own numeric preconditions.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from .choices import (
    DEFAULT_T,
    DEFAULT_TOL,
    FEATURE_T,
    FILTERS,
    FORMATS,
    KINDS,
    LAPLACIANS,
    MAX_ORDER,
    MAX_TIMES,
    METHODS,
    SIGNALS,
    T_UNITS,
    VARIANTS,
)

__all__ = ["DEFAULT_T", "DEFAULT_TOL", "FEATURE_T", "FILTERS", "FORMATS", "KINDS", "LAPLACIANS",
           "MAX_ORDER", "MAX_TIMES", "METHODS", "SIGNALS", "T_UNITS", "VARIANTS", "RunParams",
           "ServiceParams"]


class RunParams(BaseModel):
    """What one run of the filter takes; ``signal=None`` means ``"fusion"`` when the mesh has
    a texture or vertex colours, else ``"normals"``."""

    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra={
        "examples": [{"signal": "luminance", "t": [5, 10], "k": 1},
                     {"signal": "normals", "t": 10, "laplacian": "robust"}]})

    signal: str | None = Field(
        None, pattern=r"^[A-Za-z_][A-Za-z0-9_]{0,63}$",
        description="normals, luminance, fusion, quality, or a per-vertex attribute / PLY "
                    "property name; default: fusion for textured or coloured meshes, else "
                    "normals")
    t: list[float] = Field(
        [DEFAULT_T], min_length=1, max_length=MAX_TIMES,
        description="heat time, or several (one set of attributes per scale); a number or a "
                    "list")
    t_unit: Literal[T_UNITS] = Field(  # type: ignore[valid-type]
        "edge", description="t in mean edge lengths squared, or in the mesh's units²")
    k: int = Field(1, ge=0, le=MAX_ORDER,
                   description="harmonic order (1 edges, 2 corners, 3 forks, 4 crosses)")
    beta: float = Field(1 / 3, ge=0, le=1000,
                        description="weight of R²_N in the fusion R²_L + beta R²_N")
    laplacian: Literal[LAPLACIANS] = Field(  # type: ignore[valid-type]
        "auto", description="Laplace–Beltrami discretization; auto: cotan, or robust (intrinsic "
                            "Delaunay) where cotan's spectrum is wide (fans, needles, slivers); "
                            "a point cloud's on its local Delaunay triangles")
    method: Literal[METHODS] = Field(  # type: ignore[valid-type]
        "auto", description="how the heat kernel is computed")
    variant: Literal[VARIANTS] = Field(  # type: ignore[valid-type]
        "paper", description="paper: heat kernel × exp(ikθ); laguerre: × (ρ/σ e^{iθ})^k "
                             "(σ = sqrt(2t): no length unit), linear time")
    filter: Literal[FILTERS] = Field(  # type: ignore[valid-type]
        "mahf", description="mahf, or mhw (the isotropic Mexican-hat baseline)")
    tol: float = Field(DEFAULT_TOL, ge=1e-8, le=0.1,
                       description="kernel truncation, relative to each row's maximum")
    centered: bool = Field(False, description="filter s_j - s_i: no response to constant "
                                              "signals at borders and thin parts")
    min_component_faces: int = Field(0, ge=0, le=10_000_000,
                                     description="drop connected components with fewer faces")
    repair_non_manifold: bool = Field(True, description="repair non-manifold edges and "
                                                        "vertices before filtering")
    colors: bool = Field(False, description="also store vertex colors from the quality in "
                                            "a PLY output")
    features: bool = Field(False, description="also label the sharp features (attribute "
                                              "mahf_feature, the vertex selection; t = 1 h²) "
                                              "and write their lines beside the result "
                                              "(<name>_lines.ply)")

    @field_validator("t", mode="before")
    @classmethod
    def number_or_list(cls, value: object) -> object:
        return [value] if isinstance(value, int | float) and not isinstance(value, bool) \
            else value

    @field_validator("t")
    @classmethod
    def positive_times(cls, values: list[float]) -> list[float]:
        for value in values:
            if not (math.isfinite(value) and 0 < value <= 1e12):
                raise ValueError("every t must be positive and finite")
        return values


class ServiceParams(RunParams):
    """The ``params`` of an upload: :class:`RunParams` and the format of the result."""

    format: Literal[FORMATS] = Field(  # type: ignore[valid-type]
        "ply", description="ply: binary PLY with quality and the attributes; obj: zip of OBJ + "
                           "MTL + texture; glb: glTF binary with colours, _R2 and the "
                           "attributes")

    def run_params(self) -> RunParams:
        return RunParams(**self.model_dump(exclude={"format"}))
