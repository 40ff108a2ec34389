"""One run of the product: load, clean, normals, filter, save — shared by the CLI and service."""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
# per operator entry, diffused column and Chebyshev step (one process: sparse products)
SECONDS_PER_DIFFUSION = 3e-9
# set-up (Laplacian, spectral bound, frames, tree), mostly serial; the whole-signal
# diffusions need the Laplacian and the bound only
SECONDS_PER_VERTEX = 3.6e-5
DIFFUSION_SETUP_PER_VERTEX = 9e-6
# robust-laplacian's point-cloud Laplacian (neighbours and local Delaunay), per point
CLOUD_SETUP_PER_POINT = 3.7e-5


@dataclass
class Estimate:
    """What a run will cost, from the mesh's size, the kernel's support, its method and
    Chebyshev degree, the times, orders and signal channels, before it runs."""

    vertices: int
    support: float
    seconds: float
    method: str = ""
    degree: int = 0
    # the kernel set up to estimate, which the filter then uses
    kernel: engine.HeatKernel | None = field(default=None, repr=False, compare=False)

    def describe(self) -> str:
        if not self.support:
            return f"{self.vertices} vertices by whole-signal diffusion: roughly " \
                   f"{self.seconds:.0f} s"
        text = (f"about {self.support:.0f} kernel entries per vertex over {self.vertices} "
                f"vertices ({self.method}): roughly {self.seconds:.0f} s")
        if self.seconds > 60:
            text += "; the Laguerre variant (--variant laguerre) or a smaller t is faster"
        return text


def _channels(mesh: pymeshlab.Mesh, signal: str, centered: bool) -> int:
    count = {"normals": 3, "fusion": 4}.get(signal, 1)
    return count + int(centered)


def estimate(ms: pymeshlab.MeshSet, params: RunParams, *, workers: int | None = None
             ) -> Estimate:
    """What a run will cost, from the kernel's own set-up (Laplacian, merged nodes, spectral
    bound), which the returned estimate keeps for the filter to use.

    Kernel rows: the support cut at ``tol`` (the nodes within the kernel's support radius
    at the mesh's mean density, per time), the method ``auto`` picks and its Chebyshev
    degree; then the harmonic products per entry, time, order and channel. Whole-signal
    diffusion (the Laguerre variant, MHW): the diffusion's degree times the operator's
    entries times the diffused columns (monomials up to ``k`` times channels).
    """
    mesh = ms.current_mesh()
    n = mesh.vertex_number()
    workers = workers or engine.default_workers()
    vertices = mesh.vertex_matrix()
    faces = mesh.face_matrix() if mesh.face_number() else None
    scale = engine.mean_edge_length(vertices, faces) ** 2 if params.t_unit == "edge" else 1.0
    kernel = engine.HeatKernel(vertices, faces, kind=params.laplacian, method=params.method,
                               tol=params.tol, workers=workers)
    times = np.asarray(params.t, dtype=float) * scale
    channels = _channels(mesh, params.signal or "normals", params.centered)
    cloud = CLOUD_SETUP_PER_POINT * n if faces is None else 0.0
    if params.filter == "mhw" or params.variant == "laguerre":
        order = 0 if params.filter == "mhw" else params.k
        fields = (order + 1) * (order + 2) * (order + 3) // 6
        steps = engine.chebyshev_degree(times, kernel.bound, 1e-12)
        seconds = SECONDS_PER_DIFFUSION * kernel.S.nnz * fields * channels * steps \
            + DIFFUSION_SETUP_PER_VERTEX * n + cloud
        return Estimate(n, 0.0, seconds, "diffusion", steps, kernel)
    area = float(kernel.node_mass.sum())
    radius2 = np.array([kernel.support_radius(float(t)) ** 2 for t in times])
    supports = np.minimum(float(n), np.pi * radius2 * n / max(area, 1e-300))
    degree = kernel.degree(times)
    method = kernel.choose_method(times)
    entries = n * float(supports.max())
    if method == "rational":
        rows = SECONDS_PER_RATIONAL * entries * len(times)
    else:
        rows = SECONDS_PER_STEP * entries * degree * (1 + 0.3 * (len(times) - 1))
    products = SECONDS_PER_PRODUCT * n * float(supports.sum()) * channels * (1 + params.k)
    seconds = (rows + products) / workers + SECONDS_PER_VERTEX * n + cloud
    return Estimate(n, float(supports.max()), seconds, method, degree, kernel)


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
    function = compute_scalar_by_mhw_per_vertex if params.filter == "mhw" else \
        compute_scalar_by_mahf_per_vertex
    accepted = inspect.signature(function).parameters
    # every parameter the filter takes, by the name it has in RunParams
    keywords = {name: value for name, value in params.model_dump().items() if name in accepted}
    keywords.update(signal=signal, progress=lambda done, total: report("filter", done / total))
    if "workers" in accepted:
        keywords["workers"] = workers
    keywords["kernel"] = cost.kernel  # set up once, for the estimate
    figures = function(ms, **keywords)
    report("save", 0.0)
    save_result(ms, output_path, figures["attributes"], colors=params.colors)
    report("save", 1.0)
    figures["cleaning"] = cleaning
    figures["estimate"] = {"support": cost.support, "seconds": cost.seconds}
    figures["faces"] = ms.current_mesh().face_number()
    figures["total_seconds"] = time.perf_counter() - started
    return ms, figures
