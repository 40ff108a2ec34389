"""Multiscale anisotropic harmonic filters (MAHF), their Laguerre–Gauss variant, and MHW.

The order-``k`` filter of a per-vertex signal ``s`` at vertex ``i`` is

    r_i = sum_j H_t[i, j] exp(1j k theta_ij) s_j          (variant="paper")
    r_i = sum_j H_t[i, j] (rho_ij / sigma exp(1j theta_ij))^k s_j  (variant="laguerre")

with ``theta_ij`` the azimuth of ``p_j`` in vertex ``i``'s tangent frame and ``rho_ij`` its
tangent-plane distance, ``sigma = sqrt(2 t)`` (so that the Laguerre profile has no length
unit). The pair ``j = i`` has no azimuth and contributes only for ``k = 0``.
``R² = |r|²`` (summed over channels) does not depend on the frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from math import comb, factorial
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from .expm import chebyshev_apply, chebyshev_degree, rational_apply
from .frames import planar_differences, tangent_frames, unit_normals
from .geometry import as_vertices
from .heat import (
    DIFFUSION_ACCURACY,
    DIFFUSION_NODES,
    HALO_GROWTH,
    HeatKernel,
    KernelBlock,
    as_times,
)
from .parallel import is_client, map_patches
from .patches import make_patch, spatial_clusters

VARIANTS = ("paper", "laguerre")
MAX_ORDER = 8
# the smallest cluster of nodes the patch-wise Laguerre variant diffuses over one patch
LAGUERRE_MIN_CLUSTER = 512
LAGUERRE_HALO_POWER = 2.0
# the largest share of a row's kernel mass (times tol) a patch may leave outside it
LAGUERRE_LEAK = 0.01


def check_order(k: int) -> int:
    """``k`` as an int in ``[0, MAX_ORDER]``, else ValueError."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k <= MAX_ORDER:
        raise ValueError(f"k must be an integer in [0, {MAX_ORDER}], got {k!r}")
    return int(k)


def check_signal(signal: ArrayLike, n: int, name: str = "signal") -> NDArray[np.float64]:
    """A finite ``(N,)`` or ``(N, C)`` float array (copied), else ValueError."""
    array = np.array(signal, dtype=np.float64, copy=True)
    if array.ndim not in (1, 2) or array.shape[0] != n:
        raise ValueError(f"{name} must have shape ({n},) or ({n}, C), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


def squared_modulus(response: NDArray[np.complex128]) -> NDArray[np.float64]:
    """``R² = |r|²``, summed over channels for a ``(N, C)`` response.

    Returns
    -------
    r2 : (N,) float
    """
    power = np.abs(response) ** 2
    return power if power.ndim == 1 else power.sum(axis=1)


def direction(response: NDArray[np.complex128], e1: NDArray, e2: NDArray, k: int
              ) -> NDArray[np.float64]:
    """The tangent direction of the variation, independent of the frame.

    For one channel, ``cos(phi/k) e1 + sin(phi/k) e2`` with ``phi = arg r`` (one of the ``k``
    symmetric directions). For several channels the phases are combined as a structure tensor:
    the axis at angle ``arg(sum_c r_c^2) / (2k)``, whose sign is arbitrary. Zero where the
    response vanishes (below 1e-9 of its maximum), where no direction exists.

    Parameters
    ----------
    response : (N,) or (N, C) complex
    e1, e2 : (N, 3) float, the frame the response was computed in
    k : int >= 1

    Returns
    -------
    direction : (N, 3) float, unit or zero rows
    """
    if k < 1:
        raise ValueError("direction needs an order k >= 1")
    if response.ndim == 1:
        angle = np.angle(response) / k
        magnitude = np.abs(response)
    else:
        tensor = (response**2).sum(axis=1)
        angle = np.angle(tensor) / (2 * k)
        magnitude = np.sqrt(np.abs(tensor))
    strong = magnitude > 1e-9 * (magnitude.max() if magnitude.size else 0.0)
    out = np.cos(angle)[:, None] * e1 + np.sin(angle)[:, None] * e2
    out[~strong] = 0.0
    return out


def _monomial_exponents(degree: int) -> list[tuple[int, int, int]]:
    return [(a, b, degree - a - b) for a in range(degree + 1) for b in range(degree + 1 - a)]


@dataclass(frozen=True)
class Responses(Mapping):
    """What one query of a :class:`MahfSolver` gives: a read-only mapping
    ``(name, t, k) -> complex response`` shaped like the signal, and how it was computed.

    Attributes
    ----------
    data : dict ``(name, t, k)`` -> (N,) or (N, C) complex
    method : str, how the kernel was applied (``"chebyshev"``, ``"rational"``, ``"exact"``,
        or the whole-signal diffusion of the Laguerre variant)
    mean_support : list of float, kernel entries per row per time (paper variant), else None
    seconds : float, the query's wall time
    """

    data: dict[tuple[str, float, int], NDArray[np.complex128]]
    method: str
    mean_support: list[float] | None
    seconds: float

    def __getitem__(self, key: tuple[str, float, int]) -> NDArray[np.complex128]:
        return self.data[key]

    def __iter__(self) -> Iterator[tuple[str, float, int]]:
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


class MahfSolver:
    """Set up once (Laplacian, kernel, frames), then filter many signals, orders and scales.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None (point cloud)
    normals : (N, 3) float, any non-zero length
    kind : {"auto", "cotan", "robust", "knn", "graph"}, see :class:`.heat.HeatKernel`
    tol : float, kernel entries below ``tol`` times the row maximum are dropped
    method : {"auto", "exact", "chebyshev", "rational"}, how kernel rows are computed
    frames : (N, 3) float, optional, projected on the tangent planes to give ``e1``
    operator : (L, M), optional, a precomputed Laplacian
    workers : int, optional, processes for the kernel patches
    kernel : :class:`.heat.HeatKernel`, optional, one already set up for these vertices
        (then ``kind``, ``tol``, ``method``, ``operator``, ``workers`` and ``options`` are its)
    **options : further :class:`.heat.HeatKernel` keywords (``accuracy``, ``stiffness_limit``)

    The Laplacian, spectral bound, frames and patches are built once and not changed by a
    query; each query computes the kernel rows patch by patch and applies them to every
    signal, order and time it was asked for before discarding them, so memory stays at a few
    patches whatever the mesh size.

    Examples
    --------
    >>> solver = MahfSolver(vertices, faces, normals)                # doctest: +SKIP
    >>> out = solver.responses({"n": normals}, t=[5.0, 10.0], k=[1, 2])  # doctest: +SKIP
    >>> r2 = squared_modulus(out["n", 10.0, 1])                      # doctest: +SKIP
    >>> out.method, out.mean_support                                 # doctest: +SKIP
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike | None, normals: ArrayLike, *,
                 kind: str = "auto", tol: float = 1e-4, method: str = "auto",
                 frames: ArrayLike | None = None,
                 operator: tuple[sp.spmatrix, NDArray] | None = None,
                 workers: int | None = None, kernel: HeatKernel | None = None,
                 **options: Any) -> None:
        started = time.perf_counter()
        self.points = as_vertices(vertices)
        self.normals = unit_normals(normals, len(self.points))
        if kernel is None:
            kernel = HeatKernel(self.points, faces, kind=kind, method=method, tol=tol,
                                operator=operator, workers=workers, **options)
        elif kernel.n != len(self.points):
            raise ValueError(f"kernel is set up for {kernel.n} vertices, not {len(self.points)}")
        self.kernel = kernel
        self.e1, self.e2 = tangent_frames(self.normals, frames)
        self.setup_seconds = time.perf_counter() - started

    @property
    def n(self) -> int:
        """Number of vertices."""
        return len(self.points)

    # -- filters -----------------------------------------------------------------------------

    def responses(self, signals: Mapping[str, ArrayLike], t: float | Sequence[float],
                  k: int | Sequence[int] = 1, *, variant: str = "paper",
                  centered: bool = False, progress: Callable[[int, int], None] | None = None
                  ) -> Responses:
        """Filter every signal at every time and order, with one pass over the kernel.

        Parameters
        ----------
        signals : mapping name -> (N,) or (N, C) float
        t : float or sequence of float, absolute heat times
        k : int or sequence of int in ``[0, 8]``
        variant : {"paper", "laguerre"}
        centered : bool
            Filter ``s_j - s_i`` instead of ``s_j`` (for ``k >= 1``), which makes the response
            to a constant signal exactly zero. The paper's definition (``False``) leaks where
            a vertex's neighbourhood is one-sided in its tangent plane (borders, thin parts
            such as ear tips), since ``sum_j H_ij exp(1j k theta_ij)`` is then not zero.
        progress : callable(done, total), optional, called as the kernel patches complete

        Returns
        -------
        :class:`Responses`, ``(name, t, k)`` -> complex array shaped like the signal
        """
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}; got {variant!r}")
        times = as_times(t)
        orders = [check_order(order) for order in np.atleast_1d(k).tolist()]
        if not signals:
            raise ValueError("signals must name at least one signal")
        arrays = {name: check_signal(value, self.n, name) for name, value in signals.items()}
        columns = [a.reshape(self.n, -1) for a in arrays.values()]
        if centered:  # the response to the constant 1, the last column
            columns.append(np.ones((self.n, 1)))
        stacked = np.concatenate(columns, axis=1)
        started = time.perf_counter()
        support = None
        if variant == "laguerre":
            result, method = self._laguerre(stacked, times, orders, progress)
            if progress is not None:
                progress(1, 1)
        else:
            result, method, support = self._paper(stacked, times, orders, progress)
        if centered:
            leak = result[..., -1:]
            result = result[..., :-1]
            for a, order in enumerate(orders):
                if order:
                    result[:, a] -= leak[:, a] * stacked[None, :, :-1]
        return Responses(self._unstack(arrays, times, orders, result), method, support,
                         time.perf_counter() - started)

    def response(self, signal: ArrayLike, t: float, *, k: int = 1, variant: str = "paper",
                 centered: bool = False) -> NDArray[np.complex128]:
        """The complex response of one signal at one time and order (see :meth:`responses`)."""
        out = self.responses({"signal": signal}, t, k, variant=variant, centered=centered)
        return out["signal", float(t), check_order(k)]

    def _paper(self, stacked: NDArray, times: NDArray, orders: list[int],
               progress: Callable[[int, int], None] | None = None
               ) -> tuple[NDArray, str, list[float]]:
        method = self.kernel.choose_method(times)
        result = np.zeros((len(times), len(orders), self.n, stacked.shape[1]), np.complex128)
        support = np.zeros(len(times))
        if method == "exact":
            blocks = list(self.kernel.blocks(times, method="exact"))
            total = len(blocks)
            parts = (_apply_block(self, block, stacked, orders) for block in blocks)
        else:
            work = [(rows, times, method) for rows in self.kernel.clusters(method, times)]
            total = len(work)
            parts = map_patches(_filter_patch, (self, stacked, orders), work,
                                self.kernel.workers)
        for done, (rows, values, count) in enumerate(parts, start=1):
            result[:, :, rows] = values
            support += count
            if progress is not None:
                progress(done, total)
        return result, method, (support / self.n).tolist()

    def _unstack(self, arrays: dict[str, NDArray], times: NDArray, orders: list[int],
                 result: NDArray) -> dict:
        out = {}
        start = 0
        for name, array in arrays.items():
            width = 1 if array.ndim == 1 else array.shape[1]
            for s, t in enumerate(times):
                for a, order in enumerate(orders):
                    piece = result[s, a, :, start:start + width]
                    out[name, float(t), order] = piece[:, 0].copy() if array.ndim == 1 else \
                        piece.copy()
            start += width
        return out

    def _laguerre(self, stacked: NDArray, times: NDArray, orders: list[int],
                  progress: Callable[[int, int], None] | None = None) -> tuple[NDArray, str]:
        # ((p_j - p_i)·a_i)^k with a_i = e1_i + 1j e2_i, expanded in monomials of p_j: each
        # monomial times the signal is diffused once, for all times, channels and orders.
        # Coordinates are centered and scaled to the unit box; the expansion still cancels
        # like (mesh radius / sigma)^k times the diffusion's 1e-12: measured on the 86k face
        # scan at t = 10 h², 5e-6 (k = 1), 1e-4 (k = 3), 1e-3 (k = 6), 3e-3 (k = 8); on
        # meshes a few sigma across, 3e-8 up to k = 8.
        # On a cluster, patch by patch (see _laguerre_patch): no worker holds the whole mesh's
        # diffusion, and the monomials are centred on each patch.
        method = self.kernel.diffusion_method(times)
        if method == "chebyshev":
            degree = chebyshev_degree(times, self.kernel.bound, DIFFUSION_ACCURACY)
            used = f"chebyshev diffusion (degree {degree})"
        else:
            used = "rational diffusion (24-node contour, sparse LU)"
        if is_client(self.kernel.workers):
            return self._laguerre_patches(stacked, times, orders, method, progress), \
                used + ", patch-wise"
        q, scale = _unit_box(self.points)
        exponents = _exponents(max(orders))
        fields = _monomial_fields(q, stacked, exponents)
        diffused = self.kernel.diffuse(fields.reshape(self.n, -1), times, method=method,
                                       progress=progress)
        diffused = diffused.reshape(len(times), self.n, len(exponents), stacked.shape[1])
        return _laguerre_combine(q, scale, self.e1 + 1j * self.e2, diffused, exponents,
                                 orders, times), used

    def _laguerre_patches(self, stacked: NDArray, times: NDArray, orders: list[int],
                          method: str, progress: Callable[[int, int], None] | None = None
                          ) -> NDArray:
        """The Laguerre responses computed patch-wise: each cluster of nodes diffuses its
        monomial fields over its patch (the cluster and a halo, zero beyond), as the paper
        variant's kernel rows are; the halo keeps what the zero boundary changes below the
        kernel's ``tol``. Clusters are wide (three halos across), so a patch is at most a few
        times its cluster's size."""
        kernel = self.kernel
        halo = laguerre_halo(kernel, float(times.max()))
        spacing = float(np.sqrt(kernel.node_mass.sum() / len(kernel.nodes)))
        size = int(np.clip(np.pi * (3.0 * halo / spacing) ** 2, LAGUERRE_MIN_CLUSTER,
                           len(kernel.nodes)))
        kernel.tree()
        kernel._spatial()
        work = [(rows, times, method, halo) for rows in spatial_clusters(kernel.nodes, size)]
        result = np.zeros((len(times), len(orders), self.n, stacked.shape[1]), np.complex128)
        parts = map_patches(_laguerre_patch, (self, stacked, orders), work, kernel.workers)
        for done, (vertices, values) in enumerate(parts, start=1):
            result[:, :, vertices] = values
            if progress is not None:
                progress(done, len(work))
        return result

    def mhw(self, signal: ArrayLike, t: float | Sequence[float]) -> NDArray[np.float64]:
        """Mexican-hat wavelet ``t M^-1 L H_t s`` (isotropic baseline).

        Returns
        -------
        out : (N,) or (N, C) float for one time; ``(T, ...)`` for a sequence of times
        """
        out = self.kernel.mexican_hat(check_signal(signal, self.n), as_times(t))
        return out[0] if np.ndim(t) == 0 else out


def _apply_block(solver: MahfSolver, block: KernelBlock, signal: NDArray, orders: list[int]
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """Responses of one block's rows: ``(rows, (T, K, C, channels) complex, support (T,))``.

    ``cos k theta`` and ``sin k theta`` by the angle-addition recurrence from ``cos theta``,
    ``sin theta``, in real arithmetic (a complex product would cost four times the flops).
    """
    x, y, roundoff = planar_differences(solver.points, block.rows, block.cols, solver.e1,
                                        solver.e2)
    # coincident pairs (p_j = p_i to round-off) have no azimuth: their cos and sin are 0
    distance = np.hypot(x, y)
    inverse = np.divide(1.0, distance, out=np.zeros_like(distance), where=distance > roundoff)
    cos1, sin1 = np.multiply(x, inverse, out=x), np.multiply(y, inverse, out=y)
    local_signal = signal[block.cols]
    times, rows = block.values.shape[0], len(block.rows)
    out = np.empty((times, len(orders), rows, signal.shape[1]), np.complex128)
    weighted = np.empty((2 * rows, len(block.cols)))
    cos_k, sin_k, k_now = cos1, sin1, 1
    for a, order in sorted(enumerate(orders), key=lambda pair: pair[1]):
        while k_now < order:
            cos_k, sin_k = cos_k * cos1 - sin_k * sin1, sin_k * cos1 + cos_k * sin1
            k_now += 1
        for s in range(times):
            if order == 0:
                out[s, a] = block.values[s] @ local_signal
                continue
            # real and imaginary parts in one real product
            np.multiply(block.values[s], cos_k, out=weighted[:rows])
            np.multiply(block.values[s], sin_k, out=weighted[rows:])
            both = weighted @ local_signal
            out[s, a].real = both[:rows]
            out[s, a].imag = both[rows:]
    return block.rows, out, (block.values > 0).sum(axis=(1, 2))


def laguerre_halo(kernel: HeatKernel, t: float) -> float:
    """The halo of the patch-wise Laguerre variant at time ``t``: where a Gaussian's tail
    falls to ``tol²`` (at least the kernel's own halo), so that what the zero boundary and the
    ``rho^k`` weighting of the far field change stays below ``tol`` of the response."""
    eps = max(kernel.tol, 1e-6) ** LAGUERRE_HALO_POWER
    radius = np.sqrt(4.0 * t * kernel.length_scale * np.log(1.0 / eps))
    return float(max(radius, kernel.halo(t)))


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


def _laguerre_combine(q: NDArray, scale: float, axis: NDArray, diffused: NDArray,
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


def _laguerre_patch(context: tuple[MahfSolver, NDArray, list[int]],
                    work: tuple[NDArray, NDArray, str, float]) -> tuple[NDArray, NDArray]:
    """The Laguerre responses of one cluster of nodes, from a diffusion over its patch only
    (runs on a cluster's worker): ``(vertices (V,), (T, K, V, C) complex)``.

    The halo is checked, not assumed: the constant 1 is diffused with the fields, and while
    a cluster node keeps less than ``1 - LAGUERRE_LEAK * tol`` of it (the rest is the kernel
    mass its row has beyond the patch: heat runs further than a Gaussian's tail where
    triangles are poor: long, obtuse, negative weights), the halo grows by half and the patch
    is diffused again.
    """
    solver, stacked, orders = context
    rows, times, method, halo = work
    kernel = solver.kernel
    while True:
        patch = make_patch(rows, kernel.nodes, kernel.tree(), halo, tight=True)
        vertices, at, columns, q, scale, exponents = _diffuse_patch(solver, stacked, orders,
                                                                    patch, times, method)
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
    return vertices[mine], _laguerre_combine(
        q[mine], scale, solver.e1[vertices[mine]] + 1j * solver.e2[vertices[mine]], diffused,
        exponents, orders, times)


def _diffuse_patch(solver: MahfSolver, stacked: NDArray, orders: list[int], patch: Any,
                   times: NDArray, method: str) -> tuple:
    """The monomial fields of a patch's vertices, and the constant 1 as the last column,
    diffused over the patch (zero beyond it): ``(vertices, node of each in the patch,
    (T, P, E*C + 1) node values, q, scale, exponents)``."""
    kernel = solver.kernel
    aggregation = kernel.aggregation
    vertices, at = aggregation.members(patch.cols)
    q, scale = _unit_box(solver.points[vertices])
    exponents = _exponents(max(orders))
    fields = _monomial_fields(q, stacked[vertices], exponents).reshape(len(vertices), -1)
    if aggregation.merged:  # the nodes' mass-weighted means
        weights = aggregation.vertex_mass[vertices, None]
        nodal = np.zeros((len(patch.cols), fields.shape[1]))
        np.add.at(nodal, at, weights * fields)
        fields = nodal / kernel.node_mass[patch.cols, None]
    root = np.sqrt(kernel.node_mass[patch.cols])[:, None]
    X = root * np.concatenate([fields, np.ones((len(patch.cols), 1))], axis=1)
    S = kernel.submatrix(patch.cols)
    if method == "chebyshev":
        columns = chebyshev_apply(S, X, times, kernel.bound, accuracy=DIFFUSION_ACCURACY)
    else:
        columns = rational_apply(S, X, times, DIFFUSION_NODES)
    columns /= root[None]
    return vertices, at, columns, q, scale, exponents


def _filter_patch(context: tuple[MahfSolver, NDArray, list[int]],
                  work: tuple[NDArray, NDArray, str]) -> tuple[NDArray, NDArray, NDArray]:
    """Kernel rows of one patch, applied and discarded (runs in a worker process)."""
    solver, signal, orders = context
    return _apply_block(solver, solver.kernel.patch_block(*work), signal, orders)


def mahf(vertices: ArrayLike, faces: ArrayLike | None, normals: ArrayLike, signal: ArrayLike,
         t: float, *, k: int = 1, kind: str = "auto", tol: float = 1e-4,
         frames: ArrayLike | None = None, variant: str = "paper", method: str = "auto",
         centered: bool = False) -> NDArray[np.complex128]:
    """Order-``k`` multiscale anisotropic harmonic filter of a per-vertex signal.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None (point cloud)
    normals : (N, 3) float, re-normalized; zero normals are an error
    signal : (N,) or (N, C) float
    t : float, > 0, absolute heat time (length²), ``sigma = sqrt(2t)``
    k : int in [0, 8]
    kind : {"auto", "cotan", "robust", "knn", "graph"}, see :class:`.heat.HeatKernel`
    tol : float, kernel truncation relative to each row's maximum
    frames : (N, 3) float, optional, whose tangent projection is ``e1``
    variant : {"paper", "laguerre"}
    method : {"auto", "exact", "chebyshev", "rational"}, for the paper variant's kernel rows
    centered : bool, filter ``s_j - s_i`` (zero response to constants; see
        :meth:`MahfSolver.responses`)

    Returns
    -------
    r : (N,) complex for an (N,) signal, (N, C) for (N, C); ``R² = |r|²``
    """
    solver = MahfSolver(vertices, faces, normals, kind=kind, tol=tol, method=method,
                        frames=frames)
    return solver.response(signal, t, k=k, variant=variant, centered=centered)


def mhw(vertices: ArrayLike, faces: ArrayLike | None, signal: ArrayLike, t: float, *,
        kind: str = "auto") -> NDArray[np.float64]:
    """Isotropic Mexican-hat wavelet ``t M^-1 L H_t s`` (``-t dH_t/dt s``), Kirgo et al.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    signal : (N,) or (N, C) float
    t : float, > 0, absolute heat time

    Returns
    -------
    w : real array shaped like ``signal``; aggregate as ``(w**2).sum(axis=1)``
    """
    kernel = HeatKernel(vertices, faces, kind=kind, tol=0.0)
    return kernel.mexican_hat(check_signal(signal, kernel.n), as_times(t))[0]
