"""The Laguerre–Gauss variant: ``H_t[i, j] (rho_ij / sigma e^{i theta_ij})^k``, in linear time.

``((p_j - p_i)·a_i)^k`` with ``a_i = e1_i + 1j e2_i`` is expanded in monomials of ``p_j``:
each monomial times the signal is diffused once (:meth:`.heat.HeatKernel.diffuse`), for all
times, channels and orders, and the responses are their combination at each vertex
(:func:`combine`). Coordinates are centered and scaled to the unit box; the expansion still
cancels like (mesh radius / sigma)^k times the diffusion's 1e-12: measured on the 86k face
scan at t = 10 h², 5e-6 (k = 1), 1e-4 (k = 3), 1e-3 (k = 6), 3e-3 (k = 8); on meshes a few
sigma across, 3e-8 up to k = 8. On a cluster, patch by patch (:func:`patchwise`): no worker
holds the whole mesh's diffusion, and the monomials are centred on each patch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from math import comb, factorial

import numpy as np
from numpy.typing import NDArray

from .expm import chebyshev_apply, chebyshev_degree, rational_apply
from .heat import HeatKernel
from .parallel import is_client, map_patches
from .patches import Patch, make_patch, spatial_clusters
from .spectral import DIFFUSION_ACCURACY, DIFFUSION_NODES, HALO_GROWTH, submatrix

# the smallest cluster of nodes the patch-wise Laguerre variant diffuses over one patch
LAGUERRE_MIN_CLUSTER = 512
LAGUERRE_HALO_POWER = 2.0
# the largest share of a row's kernel mass (times tol) a patch may leave outside it
LAGUERRE_LEAK = 0.01


@dataclass(frozen=True)
class Context:
    """What every patch of one query reads: the kernel, the vertices ``(N, 3)``, their frames
    ``e1, e2`` ``(N, 3)``, the stacked signal ``(N, C)`` and the orders."""

    kernel: HeatKernel
    points: NDArray[np.float64]
    e1: NDArray[np.float64]
    e2: NDArray[np.float64]
    stacked: NDArray[np.float64]
    orders: list[int]


def responses(context: Context, times: NDArray, progress: Callable[[int, int], None] | None
              = None) -> tuple[NDArray, str]:
    """The responses ``(T, K, N, C)`` of every order and time, and how they were diffused."""
    kernel, stacked, orders = context.kernel, context.stacked, context.orders
    method = kernel.diffusion_method(times)
    if method == "chebyshev":
        degree = chebyshev_degree(times, kernel.bound, DIFFUSION_ACCURACY)
        used = f"chebyshev diffusion (degree {degree})"
    else:
        used = "rational diffusion (24-node contour, sparse LU)"
    if is_client(kernel.workers):
        return patchwise(context, times, method, progress), used + ", patch-wise"
    n = len(context.points)
    q, scale = _unit_box(context.points)
    exponents = _exponents(max(orders))
    fields = _monomial_fields(q, stacked, exponents)
    diffused = kernel.diffuse(fields.reshape(n, -1), times, method=method, progress=progress)
    diffused = diffused.reshape(len(times), n, len(exponents), stacked.shape[1])
    return combine(q, scale, context.e1 + 1j * context.e2, diffused, exponents, orders,
                   times), used


def patchwise(context: Context, times: NDArray, method: str,
              progress: Callable[[int, int], None] | None = None) -> NDArray:
    """The Laguerre responses computed patch-wise: each cluster of nodes diffuses its
    monomial fields over its patch (the cluster and a halo, zero beyond), as the paper
    variant's kernel rows are; the halo keeps what the zero boundary changes below the
    kernel's ``tol``. Clusters are wide (three halos across), so a patch is at most a few
    times its cluster's size."""
    kernel = context.kernel
    kernel.need_rows()
    halo = laguerre_halo(kernel, float(times.max()))
    spacing = float(np.sqrt(kernel.node_mass.sum() / len(kernel.nodes)))
    size = int(np.clip(np.pi * (3.0 * halo / spacing) ** 2, LAGUERRE_MIN_CLUSTER,
                       len(kernel.nodes)))
    work = [(rows, times, method, halo) for rows in spatial_clusters(kernel.nodes, size)]
    result = np.zeros((len(times), len(context.orders), len(context.points),
                       context.stacked.shape[1]), np.complex128)
    parts = map_patches(_laguerre_patch, context, work, kernel.workers)
    for done, (vertices, values) in enumerate(parts, start=1):
        result[:, :, vertices] = values
        if progress is not None:
            progress(done, len(work))
    return result


def laguerre_halo(kernel: HeatKernel, t: float) -> float:
    """The halo of the patch-wise Laguerre variant at time ``t``: where a Gaussian's tail
    falls to ``tol²`` (at least the kernel's own halo), so that what the zero boundary and the
    ``rho^k`` weighting of the far field change stays below ``tol`` of the response."""
    eps = max(kernel.tol, 1e-6) ** LAGUERRE_HALO_POWER
    radius = np.sqrt(4.0 * t * kernel.length_scale * np.log(1.0 / eps))
    return float(max(radius, kernel.halo(t)))


def _monomial_exponents(degree: int) -> list[tuple[int, int, int]]:
    return [(a, b, degree - a - b) for a in range(degree + 1) for b in range(degree + 1 - a)]


def _unit_box(points: NDArray) -> tuple[NDArray, float]:
    """Points centred and scaled into the unit box, and the scale: ``(N, 3)``, float."""
    centre = points.mean(axis=0)
    scale = float(np.abs(points - centre).max()) or 1.0
    return (points - centre) / scale, scale


def _exponents(top: int) -> list[tuple[int, int, int]]:
    """The monomials' exponents of every degree up to ``top``."""
    return [e for m in range(top + 1) for e in _monomial_exponents(m)]


def _monomial_fields(q: NDArray, stacked: NDArray, exponents: list) -> NDArray:
    """Each monomial of ``q`` times the signal: ``(N, E, C)``."""
    return np.stack([np.prod(q ** np.array(e), axis=1)[:, None] * stacked
                     for e in exponents], axis=1)


def combine(q: NDArray, scale: float, axis: NDArray, diffused: NDArray,
                      exponents: list, orders: list[int], t_values: NDArray) -> NDArray:
    """The responses ``(T, K, N, C)`` from the diffused monomial fields ``(T, N, E, C)``:
    ``((p_j - p_i)·a_i / sigma)^k`` expanded with ``a_i = e1_i + 1j e2_i``, ``sigma =
    sqrt(2 t)`` per time: the profile carries no length unit (a mesh in millimetres or in
    metres has the same R²)."""
    index = {e: i for i, e in enumerate(exponents)}
    c = (q * axis).sum(axis=1)  # q_i · a_i
    times, n, _, channels = diffused.shape
    result = np.zeros((times, len(orders), n, channels), np.complex128)
    for a, order in enumerate(orders):
        for m in range(order + 1):
            outer = comb(order, m) * (-c) ** (order - m) * scale**order
            for e in _monomial_exponents(m):
                coef = factorial(m) / (factorial(e[0]) * factorial(e[1]) * factorial(e[2]))
                weight = outer * coef * np.prod(axis ** np.array(e), axis=1)
                result[:, a] += weight[None, :, None] * diffused[:, :, index[e], :]
        result[:, a] *= ((2.0 * np.asarray(t_values, dtype=np.float64)) ** (-order / 2.0)
                         )[:, None, None]
    return result


def _laguerre_patch(context: Context, work: tuple[NDArray, NDArray, str, float]
                    ) -> tuple[NDArray, NDArray]:
    """The Laguerre responses of one cluster of nodes, from a diffusion over its patch only
    (runs on a cluster's worker): ``(vertices (V,), (T, K, V, C) complex)``.

    The halo is checked, not assumed: the constant 1 is diffused with the fields, and while
    a cluster node keeps less than ``1 - LAGUERRE_LEAK * tol`` of it (the rest is the kernel
    mass its row has beyond the patch: heat runs further than a Gaussian's tail where
    triangles are poor: long, obtuse, negative weights), the halo grows by half and the patch
    is diffused again.
    """
    rows, times, method, halo = work
    kernel, orders = context.kernel, context.orders
    while True:
        patch = make_patch(rows, kernel.nodes, kernel.tree, halo, tight=True)
        vertices, at, columns, q, scale, exponents = _diffuse_patch(context, patch, times,
                                                                    method)
        whole = len(patch.cols) == len(kernel.nodes)
        lost = float(np.abs(1.0 - columns[:, patch.local_rows, -1]).max())
        if whole or lost <= LAGUERRE_LEAK * kernel.tol:
            break
        halo *= HALO_GROWTH
    # the cluster's own vertices: where their nodes sit in the patch
    inside = np.zeros(len(patch.cols), bool)
    inside[patch.local_rows] = True
    keep = inside[at]
    diffused = columns[:, at[keep], :-1].reshape(len(times), int(keep.sum()), len(exponents),
                                                  -1)
    mine = np.flatnonzero(keep)
    return vertices[mine], combine(
        q[mine], scale, context.e1[vertices[mine]] + 1j * context.e2[vertices[mine]], diffused,
        exponents, orders, times)


def _diffuse_patch(context: Context, patch: Patch, times: NDArray, method: str) -> tuple:
    """The monomial fields of a patch's vertices, and the constant 1 as the last column,
    diffused over the patch (zero beyond it): ``(vertices, node of each in the patch,
    (T, P, E*C + 1) node values, q, scale, exponents)``."""
    kernel, stacked, orders = context.kernel, context.stacked, context.orders
    aggregation = kernel.aggregation
    vertices, at = aggregation.members(patch.cols)
    q, scale = _unit_box(context.points[vertices])
    exponents = _exponents(max(orders))
    fields = _monomial_fields(q, stacked[vertices], exponents).reshape(len(vertices), -1)
    if aggregation.merged:  # the nodes' mass-weighted means
        weights = aggregation.vertex_mass[vertices, None]
        nodal = np.zeros((len(patch.cols), fields.shape[1]))
        np.add.at(nodal, at, weights * fields)
        fields = nodal / kernel.node_mass[patch.cols, None]
    root = np.sqrt(kernel.node_mass[patch.cols])[:, None]
    X = root * np.concatenate([fields, np.ones((len(patch.cols), 1))], axis=1)
    S = submatrix(kernel, patch.cols)
    if method == "chebyshev":
        columns = chebyshev_apply(S, X, times, kernel.bound, accuracy=DIFFUSION_ACCURACY)
    else:
        columns = rational_apply(S, X, times, DIFFUSION_NODES)
    columns /= root[None]
    return vertices, at, columns, q, scale, exponents
