"""One run of the product: load, clean, normals, filter, save — shared by the CLI and service."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pymeshlab

from . import engine
from .filters import T_UNITS, compute_scalar_by_mahf_per_vertex, compute_scalar_by_mhw_per_vertex
from .io import load_mesh, save_result
from .preprocess import preprocess
from .signals import SIGNALS

STAGES = ("load", "clean", "filter", "save")
FILTERS = ("mahf", "mhw")


@dataclass
class Params:
    """Parameters of a run, with the command line's names and defaults.

    ``signal=None`` means ``"fusion"`` when the mesh has a texture or vertex colours, else
    ``"normals"``.
    """

    signal: str | None = None
    t: list[float] = field(default_factory=lambda: [10.0])
    t_unit: str = "edge"
    k: int = 1
    beta: float = 1 / 3
    laplacian: str = "cotan"
    method: str = "auto"
    variant: str = "paper"
    tol: float = 1e-4
    centred: bool = False
    filter: str = "mahf"
    min_component_faces: int = 0
    repair_non_manifold: bool = True
    colours: bool = False

    def check(self) -> None:
        """Raise ValueError naming the first bad parameter."""
        if self.signal is not None and self.signal not in SIGNALS and \
                not self.signal.isidentifier():
            raise ValueError(f"unknown signal {self.signal!r}")
        engine.heat.as_times(self.t)
        if self.t_unit not in T_UNITS:
            raise ValueError(f"t_unit must be one of {', '.join(T_UNITS)}; got {self.t_unit!r}")
        engine.filters.check_order(self.k)
        if self.laplacian not in engine.KINDS:
            raise ValueError(f"laplacian must be one of {', '.join(engine.KINDS)}; got "
                             f"{self.laplacian!r}")
        if self.method not in engine.METHODS:
            raise ValueError(f"method must be one of {', '.join(engine.METHODS)}; got "
                             f"{self.method!r}")
        if self.variant not in engine.VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(engine.VARIANTS)}; got "
                             f"{self.variant!r}")
        if self.filter not in FILTERS:
            raise ValueError(f"filter must be one of {', '.join(FILTERS)}; got {self.filter!r}")
        if not 0 <= self.tol < 1:
            raise ValueError(f"tol must be in [0, 1), got {self.tol}")
        if not (self.beta >= 0 and self.beta < float("inf")):
            raise ValueError(f"beta must be a finite number >= 0, got {self.beta}")
        if self.min_component_faces < 0:
            raise ValueError(f"min_component_faces must be >= 0, got "
                             f"{self.min_component_faces}")


def default_signal(mesh: pymeshlab.Mesh) -> str:
    """``"fusion"`` for a mesh with a texture or vertex colours, else ``"normals"``."""
    colours = mesh.vertex_color_matrix() if mesh.has_vertex_color() else np.zeros((1, 4))
    coloured = bool(mesh.textures()) or np.ptp(colours[:, :3], axis=0).max() > 0
    return "fusion" if coloured and mesh.face_number() > 0 else "normals"


Stage = Callable[[str, float], None]
# Seconds per kernel entry of the paper variant on one core of this project's machines
# (measured: 28k bunny and 86k face scan at t = 10 h², Chebyshev method); an order of
# magnitude for meshes the rational method needs, which cost a few times more.
SECONDS_PER_ENTRY = 2.5e-7


@dataclass
class Estimate:
    """What a run will cost, from the mesh's size and the kernel's support, before it runs."""

    vertices: int
    support: float
    seconds: float

    def describe(self) -> str:
        return (f"about {self.support:.0f} kernel entries per vertex over {self.vertices} "
                f"vertices: roughly {self.seconds:.0f} s")


def estimate(ms: pymeshlab.MeshSet, params: Params) -> Estimate:
    """The support of a kernel row cut at ``tol``: the vertices within
    ``sqrt(4 t log(1/tol))`` at the mesh's mean density; the time, from the entries to compute
    (the Laguerre variant and MHW cost a few diffusions: a second or so per million)."""
    from .engine.laplacian import face_areas
    from .engine.parallel import default_workers

    mesh = ms.current_mesh()
    n = mesh.vertex_number()
    if mesh.face_number() == 0 or params.filter == "mhw" or params.variant == "laguerre":
        return Estimate(n, 0.0, 1e-5 * n * len(params.t))
    vertices, faces = mesh.vertex_matrix(), mesh.face_matrix()
    area = float(face_areas(vertices, faces).sum())
    scale = engine.mean_edge_length(vertices, faces) ** 2 if params.t_unit == "edge" else 1.0
    radius2 = 4.0 * max(params.t) * scale * np.log(1.0 / max(params.tol, 1e-12))
    support = min(float(n), np.pi * radius2 * n / max(area, 1e-300))
    return Estimate(n, support, SECONDS_PER_ENTRY * n * support / default_workers())


def run(input_path: str | Path, output_path: str | Path, params: Params, *,
        stage: Stage | None = None, budget: Callable[[Estimate], None] | None = None
        ) -> tuple[pymeshlab.MeshSet, dict[str, Any]]:
    """Load, clean, compute normals, filter and save; returns the MeshSet and the figures.

    ``stage(name, fraction)`` is told the progress: a stage name from :data:`STAGES` and the
    fraction of it done. ``budget(estimate)`` is shown the :class:`Estimate` before the
    filter runs, and may refuse it by raising.
    """
    params.check()
    report = stage or (lambda name, fraction: None)
    started = time.perf_counter()
    report("load", 0.0)
    ms = load_mesh(input_path)
    report("clean", 0.0)
    cleaning = preprocess(ms, min_component_faces=params.min_component_faces,
                          repair_non_manifold=params.repair_non_manifold)
    signal = params.signal or default_signal(ms.current_mesh())
    cost = estimate(ms, params)
    if budget is not None:
        budget(cost)
    report("filter", 0.0)
    if params.filter == "mhw":
        figures = compute_scalar_by_mhw_per_vertex(
            ms, signal=signal, t=params.t, t_unit=params.t_unit, beta=params.beta,
            laplacian=params.laplacian)
    else:
        figures = compute_scalar_by_mahf_per_vertex(
            ms, signal=signal, t=params.t, t_unit=params.t_unit, k=params.k, beta=params.beta,
            laplacian=params.laplacian, method=params.method, variant=params.variant,
            tol=params.tol, centred=params.centred,
            progress=lambda done, total: report("filter", done / total))
    report("save", 0.0)
    save_result(ms, output_path, figures["attributes"], colours=params.colours)
    report("save", 1.0)
    figures["cleaning"] = cleaning
    figures["estimate"] = {"support": cost.support, "seconds": cost.seconds}
    figures["faces"] = ms.current_mesh().face_number()
    figures["total_seconds"] = time.perf_counter() - started
    return ms, figures
