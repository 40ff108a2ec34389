"""One run of the product: load, clean, normals, filter, save — shared by the CLI and service."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymeshlab

from mahf.params import RunParams

from . import engine
from .filters import compute_scalar_by_mahf_per_vertex, compute_scalar_by_mhw_per_vertex
from .io import load_mesh, save_result
from .preprocess import preprocess

STAGES = ("load", "clean", "filter", "save")


def default_signal(mesh: pymeshlab.Mesh) -> str:
    """``"fusion"`` for a mesh with a texture or vertex colours, else ``"normals"``."""
    colours = mesh.vertex_color_matrix() if mesh.has_vertex_color() else np.zeros((1, 4))
    coloured = bool(mesh.textures()) or np.ptp(colours[:, :3], axis=0).max() > 0
    return "fusion" if coloured and mesh.face_number() > 0 else "normals"


Stage = Callable[[str, float], None]
# Seconds, on one core of this project's machines, per kernel entry and Chebyshev step
# (chebyshev), per kernel entry and time (rational: its LUs), and per kernel entry, time,
# order and signal channel (the harmonic products); then the set-up per vertex. Fitted on
# the bundled meshes with ``python benchmarks/estimate.py`` (the README shows the table).
SECONDS_PER_STEP = 4.3e-9
SECONDS_PER_RATIONAL = 1.8e-6
SECONDS_PER_PRODUCT = 1.2e-9
SECONDS_PER_DIFFUSION = 1e-5
# set-up (Laplacian, spectral bound, frames, tree), mostly serial
SECONDS_PER_VERTEX = 3.6e-5


@dataclass
class Estimate:
    """What a run will cost, from the mesh's size, the kernel's support, its method and
    Chebyshev degree, the times, orders and signal channels, before it runs."""

    vertices: int
    support: float
    seconds: float
    method: str = ""
    degree: int = 0

    def describe(self) -> str:
        if not self.support:
            return f"{self.vertices} vertices by whole-signal diffusion: roughly " \
                   f"{self.seconds:.0f} s"
        return (f"about {self.support:.0f} kernel entries per vertex over {self.vertices} "
                f"vertices ({self.method}): roughly {self.seconds:.0f} s")


def _channels(mesh: pymeshlab.Mesh, signal: str, centered: bool) -> int:
    count = {"normals": 3, "fusion": 4}.get(signal, 1)
    return count + int(centered)


def estimate(ms: pymeshlab.MeshSet, params: RunParams, *, workers: int | None = None
             ) -> Estimate:
    """The support of a kernel row cut at ``tol`` (the vertices within
    ``sqrt(4 t log(1/tol))`` at the mesh's mean density, per time), the method ``auto``
    picks and its Chebyshev degree (from a Lanczos estimate of the spectrum's top), and the
    time from these, the times, the orders and the signal's channels."""
    from .engine.heat import (
        AUTO_EXACT_VERTICES,
        MAX_CHEBYSHEV_DEGREE,
        chebyshev_degree,
        largest_eigenvalue,
        symmetric_operator,
    )
    from .engine.laplacian import face_areas
    from .engine.parallel import default_workers

    mesh = ms.current_mesh()
    n = mesh.vertex_number()
    times = np.asarray(params.t, dtype=float)
    if mesh.face_number() == 0 or params.filter == "mhw" or params.variant == "laguerre":
        return Estimate(n, 0.0, SECONDS_PER_DIFFUSION * n * len(times), "diffusion")
    workers = workers or default_workers()
    vertices, faces = mesh.vertex_matrix(), mesh.face_matrix()
    area = float(face_areas(vertices, faces).sum())
    scale = engine.mean_edge_length(vertices, faces) ** 2 if params.t_unit == "edge" else 1.0
    radius2 = 4.0 * times * scale * np.log(1.0 / max(params.tol, 1e-12))
    supports = np.minimum(float(n), np.pi * radius2 * n / max(area, 1e-300))
    L, M = engine.laplacian(vertices, faces, kind=params.laplacian)
    bound = largest_eigenvalue(symmetric_operator(L, M))
    degree = chebyshev_degree(times * scale, bound)
    method = params.method
    if method == "auto":
        method = "exact" if n <= AUTO_EXACT_VERTICES else \
            "chebyshev" if degree <= MAX_CHEBYSHEV_DEGREE else "rational"
    entries = n * float(supports.max())
    if method == "rational":
        kernel = SECONDS_PER_RATIONAL * entries * len(times)
    else:
        kernel = SECONDS_PER_STEP * entries * degree * (1 + 0.3 * (len(times) - 1))
    signal = params.signal or "normals"
    products = SECONDS_PER_PRODUCT * n * float(supports.sum()) * _channels(
        mesh, signal, params.centered) * (1 + params.k)
    seconds = (kernel + products) / workers + SECONDS_PER_VERTEX * n
    return Estimate(n, float(supports.max()), seconds, method, degree)


def run(input_path: str | Path, output_path: str | Path, params: RunParams, *,
        stage: Stage | None = None, budget: Callable[[Estimate], None] | None = None,
        workers: int | None = None) -> tuple[pymeshlab.MeshSet, dict[str, Any]]:
    """Load, clean, compute normals, filter and save; returns the MeshSet and the figures.

    ``stage(name, fraction)`` is told the progress: a stage name from :data:`STAGES` and the
    fraction of it done. ``budget(estimate)`` is shown the :class:`Estimate` before the
    filter runs, and may refuse it by raising. ``workers``: processes for the kernel's
    patches (default: the cores this process may use).
    """
    report = stage or (lambda name, fraction: None)
    started = time.perf_counter()
    report("load", 0.0)
    ms = load_mesh(input_path)
    report("clean", 0.0)
    cleaning = preprocess(ms, min_component_faces=params.min_component_faces,
                          repair_non_manifold=params.repair_non_manifold)
    signal = params.signal or default_signal(ms.current_mesh())
    cost = estimate(ms, params.model_copy(update={"signal": signal}), workers=workers)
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
            tol=params.tol, centered=params.centered, workers=workers,
            progress=lambda done, total: report("filter", done / total))
    report("save", 0.0)
    save_result(ms, output_path, figures["attributes"], colors=params.colors)
    report("save", 1.0)
    figures["cleaning"] = cleaning
    figures["estimate"] = {"support": cost.support, "seconds": cost.seconds}
    figures["faces"] = ms.current_mesh().face_number()
    figures["total_seconds"] = time.perf_counter() - started
    return ms, figures
