"""A run's parameters resolved once, with its mesh, into a :class:`Plan`.

:func:`resolve` takes :class:`~mahf.params.RunParams` (checked at the boundary by pydantic)
and the cleaned mesh, and makes, in one place: the absolute times, ``h`` and the mean edge
(:class:`~pymeshlab_filters.filters.Scales`), the heat kernel (Laplacian, merged nodes,
spectral bound) and the :class:`Estimate` of the run's cost. The command line, the pymeshlab
filters' shared implementation, the service's jobs and ``/v1/estimate`` all take it; the
kernel is made once per run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymeshlab

from mahf.params import RunParams

from . import engine
from .engine.kernels import make_kernel
from .engine.parallel import Workers, is_client, worker_count
from .engine.partitions import PartitionedKernel
from .filters import Scales, scales_of
from .signals import tangent_normals

# Seconds, on one core of this project's machines, per kernel entry and Chebyshev step
# (chebyshev), per kernel entry and time (rational: its LUs), and per kernel entry, time,
# order and signal channel (the harmonic products); then the set-up per vertex. Fitted on
# the bundled meshes with ``python benchmarks/estimate.py`` (the README shows the table).
SECONDS_PER_STEP = 4.3e-9
SECONDS_PER_RATIONAL = 1.8e-6
SECONDS_PER_PRODUCT = 1.2e-9
# per operator entry, diffused column and Chebyshev step (one process: sparse products)
SECONDS_PER_DIFFUSION = 8e-10
# set-up (Laplacian, spectral bound, frames, tree), mostly serial; the whole-signal
# diffusions need the Laplacian and the bound only, and on a mesh whose operator is
# intrinsic Delaunay, that Laplacian after the cotangent one (fitted on the Laguerre
# columns of ``python benchmarks/poor.py``)
SECONDS_PER_VERTEX = 3.6e-5
DIFFUSION_SETUP_PER_VERTEX = 5e-6
ROBUST_SETUP_PER_VERTEX = 5e-6
# a point cloud's local Delaunay triangulations, per point (the 70k density-stepped cloud's
# on two threads: 0.45-0.56 s); and robust-laplacian's Laplacian of their triangles, three
# times a mesh's (each triangle in three triangulations: the face scan's 85k vertices as a
# cloud 1.4 s)
CLOUD_SETUP_PER_POINT = 7e-6
CLOUD_ROBUST_PER_POINT = 1.6e-5


# below this share of a core the estimate says the machine is loaded; the share is measured
# only over set-ups this long (shorter ones are too noisy to tell)
LOADED_SHARE = 0.8
SHARE_MIN_SECONDS = 0.3
MIN_SHARE = 0.02


def cpu_share(cpu_seconds: float, wall_seconds: float) -> float:
    """The share of a core a single-threaded stretch of work got: its CPU time over its wall
    time, in ``[MIN_SHARE, 1]``; 1 for stretches under :data:`SHARE_MIN_SECONDS`."""
    if wall_seconds < SHARE_MIN_SECONDS:
        return 1.0
    return float(min(1.0, max(MIN_SHARE, cpu_seconds / wall_seconds)))


@dataclass(frozen=True)
class Estimate:
    """What a run will cost, from the mesh's size, the kernel's support, its method and
    Chebyshev degree, the times, orders and signal channels, before it runs."""

    vertices: int
    support: float
    seconds: float
    method: str = ""
    degree: int = 0
    # the fraction of the surface in the 2σ disc of the largest time (95% of the kernel)
    coverage: float = 0.0
    # the length t_unit="edge" squares (engine.length_unit), and the mean edge length
    h: float = 0.0
    mean_edge: float = 0.0
    # the share of a core this process got while it loaded and set up (CPU time over wall
    # time): ``seconds`` is divided by it, so a loaded machine's estimate is a loaded one
    cpu_share: float = 1.0

    def describe(self) -> str:
        loaded = f" (this process gets {100 * self.cpu_share:.0f}% of a core now)" \
            if self.cpu_share < LOADED_SHARE else ""
        if not self.support:
            return f"{self.vertices} vertices by whole-signal diffusion: roughly " \
                   f"{self.seconds:.0f} s{loaded}"
        text = (f"about {self.support:.0f} kernel entries per vertex over {self.vertices} "
                f"vertices ({self.method}): roughly {self.seconds:.0f} s{loaded}")
        if self.seconds > 60:
            text += "; the Laguerre variant or a smaller t is faster"
        return text


def _channels(mesh: pymeshlab.Mesh, signal: str, centered: bool) -> int:
    count = {"normals": 3, "fusion": 4}.get(signal, 1)
    return count + int(centered)

@dataclass(frozen=True)
class Plan:
    """One run, resolved: the parameters (``signal`` chosen), the scales, the kernel and the
    estimate. Frozen; the kernel is immutable too."""

    params: RunParams
    scales: Scales
    kernel: engine.HeatKernel | PartitionedKernel
    cost: Estimate


def resolve(ms: pymeshlab.MeshSet, params: RunParams, *, workers: Workers = None) -> Plan:
    """The run's plan: ``params`` (``signal`` resolved) and the current mesh made into
    absolute times, ``h``, the mean edge, the kernel and the estimate of the run's cost,
    from the kernel's own set-up (Laplacian, merged nodes, spectral bound).

    Kernel rows: the support cut at ``tol`` (the nodes within the kernel's support radius
    at the mesh's mean density, per time), the method ``auto`` picks and its Chebyshev
    degree; then the harmonic products per entry, time, order and channel. Whole-signal
    diffusion (the Laguerre variant, MHW): the diffusion's degree times the operator's
    entries times the diffused columns (monomials up to ``k`` times channels).
    """
    mesh = ms.current_mesh()
    n = mesh.vertex_number()
    workers = workers or engine.default_workers()
    processes = worker_count(workers)
    vertices = mesh.vertex_matrix()
    faces = mesh.face_matrix() if mesh.face_number() else None
    scales = scales_of(params.t, params.t_unit, vertices, faces)
    times = scales.absolute
    # rows and patches where the run needs them: the paper variant, the features, the
    # Laguerre variant on a cluster; whole-signal diffusion only else
    rows = params.features or (params.filter == "mahf" and (params.variant == "paper"
                                                            or is_client(workers)))
    diffusion = params.filter == "mhw" or params.variant == "laguerre"
    kernel = make_kernel(vertices, faces, kind=params.laplacian, method=params.method,
                         tol=params.tol, workers=workers, rows=rows,
                         normals=None if faces is not None else tangent_normals(mesh),
                         t_max=float(times.max()),
                         serves=("both" if params.features else "diffusion") if diffusion
                         else "rows")
    channels = _channels(mesh, params.signal or "normals", params.centered)
    area = kernel.area
    # the disc of radius 2σ = 2 sqrt(2 t) holds 95% of a Gaussian kernel's weight
    coverage = float(min(1.0, 8 * np.pi * times.max() * kernel.length_scale / max(area, 1e-300)))
    cloud = CLOUD_SETUP_PER_POINT * n if faces is None else 0.0
    if params.filter == "mhw" or params.variant == "laguerre":
        order = 0 if params.filter == "mhw" else params.k
        fields = (order + 1) * (order + 2) * (order + 3) // 6
        steps = engine.chebyshev_degree(times, kernel.bound, 1e-12)
        robust = 0.0 if kernel.kind != "robust" else \
            (ROBUST_SETUP_PER_VERTEX if faces is not None else CLOUD_ROBUST_PER_POINT) * n
        seconds = SECONDS_PER_DIFFUSION * kernel.nnz * fields * channels * steps \
            + DIFFUSION_SETUP_PER_VERTEX * n + robust + cloud
        return Plan(params, scales, kernel, Estimate(n, 0.0, seconds, "diffusion", steps,
                                                     coverage, scales.h, scales.mean_edge))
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
    seconds = (rows + products) / processes + SECONDS_PER_VERTEX * n + cloud
    return Plan(params, scales, kernel, Estimate(n, float(supports.max()), seconds, method,
                                                 degree, coverage, scales.h, scales.mean_edge))


def estimate(ms: pymeshlab.MeshSet, params: RunParams, *, workers: Workers = None
             ) -> Estimate:
    """What a run of ``params`` on the current mesh will cost: :func:`resolve`'s estimate."""
    return resolve(ms, params, workers=workers).cost
