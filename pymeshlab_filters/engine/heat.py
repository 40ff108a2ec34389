"""The heat operator ``H_t = exp(-t M^-1 L)``: localized rows, and diffusion of whole signals.

Everything goes through the symmetric form ``S = M^-1/2 L M^-1/2``:
``H_t = M^-1/2 exp(-t S) M^1/2``, so ``H_t[i, j] = M_i^-1/2 exp(-tS)[j, i] M_j^1/2`` and a row
of ``H_t`` is a column of ``exp(-tS)`` rescaled. Methods:

``"exact"``
    Dense eigendecomposition of ``S``: the oracle, for meshes up to a few thousand vertices.
``"chebyshev"``
    Per patch (see :mod:`.patches`), the Chebyshev expansion of ``exp(-t x)`` on
    ``[0, lambda_max]`` applied to the patch's unit vectors. The coefficients are
    ``(2 - δ_m0) (-1)^m I_m(a) e^-a`` with ``a = t lambda_max / 2``; one recursion serves every
    ``t``. Its degree grows like ``sqrt(t lambda_max)``: fast on good meshes.
``"rational"``
    Per patch, ``exp(-tS) ≈ sum_l w_l (z_l + tS)^-1`` from the trapezoid rule on a hyperbolic
    contour around the spectrum (Weideman & Trefethen 2007), one sparse LU per node. Its cost
    does not depend on ``lambda_max``: the choice for meshes with bad triangles.
``"auto"``
    ``"exact"`` for tiny meshes, ``"chebyshev"`` when its degree is at most
    :data:`MAX_CHEBYSHEV_DEGREE`, else ``"rational"``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.special import ive

from .geometry import as_vertices
from .laplacian import laplacian
from .parallel import default_workers, map_patches
from .patches import Patch, hop_levels, make_patch, spatial_clusters

METHODS = ("auto", "exact", "chebyshev", "rational")
MAX_CHEBYSHEV_DEGREE = 300
EXACT_MAX_VERTICES = 6000
AUTO_EXACT_VERTICES = 400
# Relative accuracy the localized methods aim at (row error / row maximum).
ACCURACY = 1e-5
RATIONAL_NODES = 12
HALO_MARGIN = 1.0
# Relative accuracy of whole-signal diffusion (the Laguerre variant and MHW), the Chebyshev
# degree above which it switches to the rational method, and that method's nodes (24: 2e-12).
DIFFUSION_ACCURACY = 1e-12
MAX_DIFFUSION_DEGREE = 1500
DIFFUSION_NODES = 24
# Patches get their own spectral bound when a sample's median is below this share of the
# mesh's: sqrt(0.8) = 0.89 of the steps saved pays for a Lanczos estimate per patch.
LOCAL_BOUND_RATIO = 0.8
CLUSTER_SIZES = {"chebyshev": 64, "rational": 128, "exact": 256}


def as_times(t: float | Sequence[float] | NDArray) -> NDArray[np.float64]:
    """Heat times as a 1-D array of positive finite floats.

    Raises
    ------
    ValueError
        If a time is not positive and finite, or none is given.
    """
    times = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"t must be a positive number or a 1-D sequence of them, got shape "
                         f"{times.shape}")
    if not (np.isfinite(times).all() and (times > 0).all()):
        raise ValueError(f"t must be positive and finite, got {times.tolist()}")
    return times


def symmetric_operator(L: sp.spmatrix, M: NDArray[np.float64]) -> sp.csr_matrix:
    """``S = M^-1/2 L M^-1/2``, symmetric PSD with the spectrum of ``M^-1 L``.

    Parameters
    ----------
    L : (N, N) scipy.sparse
    M : (N,) float, positive

    Returns
    -------
    S : (N, N) scipy.sparse.csr_matrix
    """
    scale = sp.diags(1.0 / np.sqrt(M))
    return (scale @ L @ scale).tocsr()


def largest_eigenvalue(S: sp.spmatrix) -> float:
    """An upper bound of the largest eigenvalue of symmetric PSD ``S`` (Lanczos, plus margin)."""
    n = S.shape[0]
    gershgorin = float(abs(S).sum(axis=1).max())
    if n <= 200:
        return float(np.linalg.eigvalsh(S.toarray())[-1]) * 1.001 + 1e-12
    try:
        # The Ritz value is within tol (relative) of the top eigenvalue; the margin is 20
        # times that, since a bound below the spectrum makes the Chebyshev terms grow.
        value = spla.eigsh(S, k=1, which="LA", tol=1e-3, return_eigenvectors=False,
                           v0=np.ones(n), maxiter=max(1000, n))[0]
    except spla.ArpackNoConvergence:
        return gershgorin
    return min(float(value) * 1.02, gershgorin)


def chebyshev_coefficients(times: NDArray[np.float64], bound: float,
                           accuracy: float | None = None) -> NDArray[np.float64]:
    """Chebyshev coefficients of ``exp(-t x)`` on ``x in [0, bound]``, one row per time.

    Returns
    -------
    coefficients : (T, d + 1) float, truncated where the tail falls below ``accuracy``
    """
    accuracy = ACCURACY if accuracy is None else accuracy
    a = times * bound / 2.0
    # |c_m| ~ exp(-m^2 / 2a) / sqrt(2 pi a) while m < a, faster after: this degree is enough.
    top = int(math.sqrt(2.0 * float(a.max()) * math.log(1.0 / accuracy + 1.0))) + 12
    top = min(top, int(float(a.max())) + 60)
    m = np.arange(top + 1)
    coeffs = 2.0 * ive(m[None, :], a[:, None]) * np.where(m % 2 == 0, 1.0, -1.0)
    coeffs[:, 0] /= 2.0
    # Keep the shortest expansion whose dropped tail is below the accuracy for every time.
    tail = np.cumsum(np.abs(coeffs[:, ::-1]), axis=1)[:, ::-1].max(axis=0)
    below = np.flatnonzero(tail < accuracy)
    degree = max(1, int(below[0]) - 1) if below.size else top
    return coeffs[:, : degree + 1]


def chebyshev_degree(times: NDArray[np.float64], bound: float,
                     accuracy: float | None = None) -> int:
    """Degree the Chebyshev method needs for ``times`` with spectral bound ``bound``."""
    return chebyshev_coefficients(times, bound, accuracy).shape[1] - 1


def contour_nodes(n: int = RATIONAL_NODES) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
    """Nodes ``z_l`` and weights ``w_l`` with ``exp(-x) ≈ Re sum_l w_l / (z_l + x)``, ``x >= 0``.

    Trapezoid rule with ``n`` points on the hyperbola ``z(θ) = μ (1 + sin(iθ - α))`` of
    Weideman & Trefethen (2007), in the half ``Im z >= 0`` (the other half is the conjugate):
    error about ``3.2^-n``.
    """
    alpha, h = 1.1721, 1.0818 / (n / 2.0)
    mu = 4.4920 * (n / 2.0)
    # Bromwich: exp(-x) = 1/(2πi) ∫ e^z / (z + x) dz on a contour left of -x; midpoint nodes
    # at θ = ±(l + 1/2) h, the lower half being the conjugates of the upper.
    theta = (np.arange(n // 2) + 0.5) * h
    z = mu * (1.0 + np.sin(1j * theta - alpha))
    dz = mu * 1j * np.cos(1j * theta - alpha)
    weights = 2.0 * h / (2j * np.pi) * np.exp(z) * dz
    return z, weights


@dataclass(frozen=True)
class KernelBlock:
    """Rows of ``H_t`` for one cluster, zero below ``tol`` times each row's maximum.

    Attributes
    ----------
    rows : (C,) int
    cols : (P,) int
    values : (T, C, P) float, ``values[s, a, b] = H_{t_s}[rows[a], cols[b]]``
    """

    rows: NDArray[np.int64]
    cols: NDArray[np.int64]
    values: NDArray[np.float64]


class HeatKernel:
    """Localized heat kernel of a mesh or point cloud: set up once, rows for many times.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
        None for a point cloud.
    kind : {"cotan", "robust", "knn", "graph"}
        See :func:`pymeshlab_filters.engine.laplacian`.
    method : {"auto", "exact", "chebyshev", "rational"}
        See the module documentation.
    tol : float in [0, 1)
        Entries below ``tol`` times their row's maximum are dropped.
    operator : (L, M), optional
        A precomputed Laplacian, instead of ``kind``.
    cluster_size : int, optional
        Rows computed together (one patch); by default 64 for ``"chebyshev"`` (sparse times
        dense blocks) and 512 for ``"rational"`` (whose cost is the factorizations).
    workers : int or None
        Processes for the patches (default: :func:`.parallel.default_workers`).

    Attributes
    ----------
    L, M, S : the stiffness, mass and symmetric operator
    bound : float, an upper bound of the spectrum of ``M^-1 L``
    length_scale : float, length² per unit of ``t`` (1 for the metric kinds)
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike | None = None, *,
                 kind: str = "cotan", method: str = "auto", tol: float = 1e-4,
                 operator: tuple[sp.spmatrix, NDArray] | None = None,
                 cluster_size: int | None = None,
                 workers: int | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
        if not (0.0 <= float(tol) < 1.0):
            raise ValueError(f"tol must be in [0, 1), got {tol}")
        self.points = as_vertices(vertices)
        self.kind = kind if operator is None else "given"
        if operator is None:
            L, M = laplacian(self.points, faces, kind=kind)
        else:
            L, M = operator
            L = sp.csr_matrix(L, dtype=np.float64)
            M = np.asarray(M, dtype=np.float64)
            n = len(self.points)
            if L.shape != (n, n) or M.shape != (n,):
                raise ValueError(f"operator must be (L, M) of shapes ({n}, {n}) and ({n},), got "
                                 f"{L.shape} and {M.shape}")
        self.L, self.M = L, M
        self.S = symmetric_operator(L, M)
        self.tol = float(tol)
        self.method = method
        self.cluster_size = cluster_size
        self.workers = default_workers() if workers is None else int(workers)
        self.bound = largest_eigenvalue(self.S)
        self.length_scale = self._length_scale()
        self._tree: cKDTree | None = None
        self._local_bounds: bool | None = None
        self._lookup: NDArray[np.int64] | None = None
        self._renumbered: tuple[sp.csr_matrix, NDArray[np.int64]] | None = None
        self._eig: tuple[NDArray, NDArray] | None = None

    @property
    def n(self) -> int:
        return len(self.points)

    def _length_scale(self) -> float:
        """Median of ``(1/4) sum_j w_ij |p_i - p_j|^2 / M_i``: the squared length one unit of
        ``t`` diffuses over (1 for a consistent Laplacian, about ``1.5 h²`` for ``"graph"``)."""
        W = -sp.triu(self.L, k=1).tocoo()
        d2 = ((self.points[W.row] - self.points[W.col]) ** 2).sum(axis=1)
        moment = np.bincount(W.row, W.data * d2, self.n) + np.bincount(W.col, W.data * d2, self.n)
        ratio = 0.25 * moment / self.M
        return float(np.median(ratio[ratio > 0])) if (ratio > 0).any() else 1.0

    def choose_method(self, times: ArrayLike) -> str:
        """The method ``"auto"`` resolves to for these times (others are returned as given)."""
        if self.method != "auto":
            return self.method
        if self.n <= AUTO_EXACT_VERTICES:
            return "exact"
        if chebyshev_degree(as_times(times), self.bound) <= MAX_CHEBYSHEV_DEGREE:
            return "chebyshev"
        return "rational"

    def halo(self, t_max: float) -> float:
        """Radius around a cluster that the kept entries need, the zero boundary included.

        Entries are kept down to ``tol`` of the peak, at radius ``r = sqrt(4 t log(1/tol))``
        for a Gaussian; the zero boundary at ``D`` perturbs them by about its mirror image,
        ``exp(-(2D - r)^2 / 4t)``, held below :data:`ACCURACY`.
        """
        spread = 4.0 * t_max * self.length_scale
        kept = math.sqrt(spread * math.log(1.0 / max(self.tol, 1e-12)))
        mirror = math.sqrt(spread * math.log(1.0 / ACCURACY))
        return 0.5 * (kept + mirror) * HALO_MARGIN

    def clusters(self, method: str = "chebyshev", times: ArrayLike | None = None
                 ) -> list[NDArray[np.int64]]:
        """The units of work: clusters of nearby rows, each computed over its own patch.

        Only the row indices are listed; a worker makes the patch (a ball query), so the list
        stays small however large the mesh. Decided here, before any worker is forked: the
        k-d tree, and whether patches get their own spectral bound.
        """
        self.tree()
        self._spatial()
        clusters = spatial_clusters(self.points, self.cluster_size or
                                    CLUSTER_SIZES.get(method, 64))
        if method == "chebyshev" and times is not None and self._local_bounds is None:
            self._local_bounds = self._patch_bounds_pay(clusters, as_times(times))
        return clusters

    def _patch_bounds_pay(self, clusters: list[NDArray], times: NDArray) -> bool:
        """Whether patches' own top eigenvalues are low enough (on a sample) to save more
        Chebyshev steps than their Lanczos estimates cost: the case of meshes whose worst
        triangles are in a few places."""
        sample = clusters[:: max(1, len(clusters) // 8)][:8]
        if len(clusters) < 16:
            return False
        ratios = []
        for rows in sample:
            patch = self.patch(rows, times)
            ratios.append(largest_eigenvalue(self.submatrix(patch.cols)) / self.bound)
        return float(np.median(ratios)) < LOCAL_BOUND_RATIO

    def tree(self) -> cKDTree:
        """The k-d tree of the vertices (built on first use)."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def submatrix(self, cols: NDArray[np.int64]) -> sp.csr_matrix:
        """``S[cols][:, cols]`` in time proportional to its rows' entries.

        scipy's column indexing costs a pass over all N columns, which on a million-vertex
        mesh is more than the patch's own work: the columns go through a lookup table instead.
        """
        spatial, rank = self._spatial()
        if self._lookup is None:
            self._lookup = np.full(self.n, -1, dtype=np.int64)
        # rows of a spatially numbered copy: a patch's rows lie close together in memory
        ids = rank[cols]
        rows = spatial[ids]
        self._lookup[ids] = np.arange(len(cols))
        local = self._lookup[rows.indices]
        self._lookup[ids] = -1
        keep = local >= 0
        # kept entries before each row's start: the new row pointer
        indptr = np.concatenate([[0], np.cumsum(keep)])[rows.indptr]
        out = sp.csr_matrix((rows.data[keep], local[keep], indptr), shape=(len(cols), len(cols)))
        out.sort_indices()
        return out

    def _spatial(self) -> tuple[sp.csr_matrix, NDArray[np.int64]]:
        """``S`` renumbered in spatial order (k-d leaves), and each vertex's new number."""
        if self._renumbered is None:
            order = np.concatenate(spatial_clusters(self.points, 64))
            rank = np.empty(self.n, np.int64)
            rank[order] = np.arange(self.n)
            self._renumbered = (self.S[order][:, order].tocsr(), rank)
        return self._renumbered

    def patch(self, rows: NDArray[np.int64], times: NDArray) -> Patch:
        """The patch the rows' kernel needs for these times."""
        return make_patch(rows, self.points, self.tree(), self.halo(float(times.max())))

    # -- rows of H -------------------------------------------------------------------------

    def block(self, rows: ArrayLike, times: ArrayLike, method: str | None = None) -> KernelBlock:
        """Kernel rows for an arbitrary set of vertices (one patch around all of them)."""
        times = as_times(times)
        rows = np.asarray(rows, dtype=np.int64)
        method = method or self.choose_method(times)
        if method == "exact":
            return self._exact_block(rows, times)
        return self.patch_block(rows, times, method)

    def blocks(self, times: ArrayLike, *, method: str | None = None,
               ) -> Iterator[KernelBlock]:
        """All rows of ``H_t`` for every time, one :class:`KernelBlock` per cluster.

        The patches are spread over processes by :func:`.parallel.map_patches`.
        """
        times = as_times(times)
        method = method or self.choose_method(times)
        if method == "exact":
            for cluster in spatial_clusters(self.points, CLUSTER_SIZES["exact"]):
                yield self._exact_block(cluster, times)
            return
        work = [(rows, times, method) for rows in self.clusters(method, times)]
        yield from map_patches(_kernel_block, self, work, self.workers)

    def _finish(self, rows: NDArray, cols: NDArray, columns: NDArray) -> KernelBlock:
        """From columns of ``exp(-tS)`` ``(T, P, C)`` to the block of thresholded rows of ``H``,
        without the patch's columns that no row reaches."""
        values = np.swapaxes(columns, 1, 2).astype(np.float64)
        values *= (1.0 / np.sqrt(self.M[rows]))[None, :, None]
        values *= np.sqrt(self.M[cols])[None, None, :]
        peak = values.max(axis=2, keepdims=True)
        if self.tol > 0:
            values[values < self.tol * peak] = 0.0
            reached = values.any(axis=(0, 1))
            if not reached.all():
                return KernelBlock(rows, cols[reached], np.ascontiguousarray(
                    values[:, :, reached]))
        return KernelBlock(rows, cols, values)

    def _exact_block(self, rows: NDArray[np.int64], times: NDArray) -> KernelBlock:
        if self.n > EXACT_MAX_VERTICES:
            raise ValueError(f"method='exact' is for meshes of at most {EXACT_MAX_VERTICES} "
                             f"vertices, got {self.n}; use 'chebyshev' or 'rational'")
        if self._eig is None:
            lam, vec = scipy.linalg.eigh(self.S.toarray(), driver="evd")
            self._eig = (np.maximum(lam, 0.0), vec)
        lam, vec = self._eig
        cols = np.arange(self.n)
        # exp(-tS)[:, rows] = V diag(exp(-t lam)) V[rows].T
        columns = np.stack([(vec * np.exp(-t * lam)) @ vec[rows].T for t in times])
        return self._finish(rows, cols, columns)

    def patch_block(self, rows: NDArray[np.int64], times: NDArray, method: str) -> KernelBlock:
        """Kernel rows of a cluster, over its patch, by ``"chebyshev"`` or ``"rational"``."""
        patch = self.patch(rows, times)
        S = self.submatrix(patch.cols)
        if method == "chebyshev":
            # The patch's spectrum lies inside the mesh's (Cauchy interlacing) and is often
            # narrower away from the worst triangles: a tighter bound is a lower degree.
            bound = min(self.bound, largest_eigenvalue(S)) if self._local_bounds else self.bound
            # Order the patch by hops from the cluster; what no path reaches stays zero.
            levels = hop_levels(S, patch.local_rows)
            reached = np.flatnonzero(levels >= 0)
            order = reached[np.argsort(levels[reached], kind="stable")]
            position = np.empty(len(levels), np.int64)
            position[order] = np.arange(len(order))
            columns = chebyshev_columns(S[order][:, order], position[patch.local_rows], times,
                                        bound, levels[order])
            return self._finish(patch.rows, patch.cols[order], columns)
        elif method == "rational":
            columns = rational_columns(S, patch.local_rows, times)
        else:
            raise ValueError(f"unknown method {method!r}")
        return self._finish(patch.rows, patch.cols, columns)

    def operator(self, t: float, *, method: str | None = None) -> sp.csr_matrix:
        """``H_t`` as a sparse matrix (entries below ``tol`` times the row maximum dropped).

        Returns
        -------
        H : (N, N) scipy.sparse.csr_matrix
        """
        return self.operators([t], method=method)[0]

    def operators(self, times: ArrayLike, *, method: str | None = None) -> list[sp.csr_matrix]:
        """``H_t`` for several times in one pass."""
        times = as_times(times)
        parts: list[list[tuple]] = [[] for _ in times]
        for block in self.blocks(times, method=method):
            for s in range(len(times)):
                a, b = np.nonzero(block.values[s])
                parts[s].append((block.rows[a], block.cols[b], block.values[s][a, b]))
        out = []
        for triplets in parts:
            r = np.concatenate([p[0] for p in triplets])
            c = np.concatenate([p[1] for p in triplets])
            v = np.concatenate([p[2] for p in triplets])
            out.append(sp.csr_matrix((v, (r, c)), shape=(self.n, self.n)))
        return out

    # -- diffusion of whole signals --------------------------------------------------------

    def diffusion_method(self, times: ArrayLike) -> str:
        """How :meth:`diffuse` works for these times: ``"chebyshev"`` (one recursion shared
        by every column and time) unless its degree passes :data:`MAX_DIFFUSION_DEGREE`
        (skinny triangles, a wide spectrum), then ``"rational"`` (one sparse LU per
        quadrature node, whatever the spectrum)."""
        degree = chebyshev_degree(as_times(times), self.bound, DIFFUSION_ACCURACY)
        return "chebyshev" if degree <= MAX_DIFFUSION_DEGREE else "rational"

    def diffuse(self, signal: ArrayLike, times: ArrayLike, *, method: str | None = None
                ) -> NDArray[np.float64]:
        """``H_t u`` for every time, without forming ``H``, to about 1e-12 relative.

        Parameters
        ----------
        signal : (N,) or (N, C) float
        times : float or (T,) float
        method : {"chebyshev", "rational"}, default :meth:`diffusion_method`

        Returns
        -------
        out : (T, N) or (T, N, C) float
        """
        times = as_times(times)
        method = method or self.diffusion_method(times)
        u = np.asarray(signal, dtype=np.float64)
        flat = u.reshape(self.n, -1)
        root = np.sqrt(self.M)[:, None]
        if method == "chebyshev":
            columns = chebyshev_apply(self.S, root * flat, times, self.bound,
                                      accuracy=DIFFUSION_ACCURACY)
        elif method == "rational":
            columns = rational_apply(self.S, root * flat, times, DIFFUSION_NODES)
        else:
            raise ValueError(f"method must be chebyshev or rational, got {method!r}")
        return (columns / root[None]).reshape((len(times), *u.shape))


def chebyshev_apply(S: sp.spmatrix, X: NDArray, times: NDArray, bound: float,
                    accuracy: float | None = None) -> NDArray:
    """``exp(-t S) X`` for each time by the Chebyshev recursion on ``[0, bound]``.

    Parameters
    ----------
    S : (P, P) scipy.sparse, symmetric with spectrum in ``[0, bound]``
    X : (P, C) float
    times : (T,) float
    accuracy : absolute accuracy aimed at, for unit columns of ``X``

    Returns
    -------
    out : (T, P, C), of the dtype of ``X``
    """
    coeffs = chebyshev_coefficients(times, bound, accuracy).astype(X.dtype)
    # y = (2/bound) x - 1 maps the spectrum to [-1, 1]; A = 2 Y folds the recursion's factor 2.
    A = ((4.0 / bound) * S - 2.0 * sp.identity(S.shape[0])).astype(X.dtype).tocsr()
    degree = coeffs.shape[1] - 1
    prev = X
    cur = 0.5 * (A @ X)
    out = coeffs[:, 0, None, None] * prev[None] + coeffs[:, 1, None, None] * cur[None]
    for m in range(2, degree + 1):
        nxt = A @ cur
        nxt -= prev
        prev, cur = cur, nxt
        for s in range(len(times)):
            out[s] += coeffs[s, m] * cur
    return out


def _row_prefix(A: sp.csr_matrix, rows: int) -> sp.csr_matrix:
    """The first ``rows`` rows of a CSR matrix, sharing its arrays (no copy)."""
    end = A.indptr[rows]
    return sp.csr_matrix((A.data[:end], A.indices[:end], A.indptr[: rows + 1]),
                         shape=(rows, A.shape[1]))


def chebyshev_columns(S: sp.spmatrix, local: NDArray[np.int64], times: NDArray,
                      bound: float, levels: NDArray[np.int64] | None = None
                      ) -> NDArray[np.float32]:
    """Columns ``local`` of ``exp(-t S)`` on a patch, ``(T, P, C)`` (single precision).

    ``levels``, when given, are the patch vertices' hop distances from ``local``, sorted
    (the patch ordered by them): a degree-``m`` term of a unit column reaches ``m`` hops, so
    each step multiplies only the rows it can reach — exact, and the early steps are cheap.
    For one time, Clenshaw's recurrence ``b_k = c_k E + A b_{k+1} - b_{k+2}`` (``A = 2Y``,
    ``E`` the unit columns): a step is one sparse product and one subtraction.
    """
    P, width = S.shape[0], len(local)
    columns = np.arange(width)
    coeffs = chebyshev_coefficients(times, bound).astype(np.float32)
    degree = coeffs.shape[1] - 1
    A = ((4.0 / bound) * S - 2.0 * sp.identity(P)).astype(np.float32).tocsr()
    if levels is None:
        reach = np.full(degree + 2, P)
    else:
        reach = np.searchsorted(levels, np.arange(degree + 2), side="right")
    if len(times) > 1:  # the forward recursion, shared by every time
        prev = np.zeros((P, width), np.float32)
        prev[local, columns] = 1.0
        cur = np.zeros_like(prev)
        cur[: reach[1]] = 0.5 * (_row_prefix(A, reach[1]) @ prev)
        out = coeffs[:, 0, None, None] * prev[None] + coeffs[:, 1, None, None] * cur[None]
        for m in range(2, degree + 1):
            rows = reach[m]
            # prev's buffer (m - 2 hops) becomes T_m: rows beyond `rows` are still zero
            np.subtract(_row_prefix(A, rows) @ cur, prev[:rows], out=prev[:rows])
            prev, cur = cur, prev
            for s in range(len(times)):
                out[s, :rows] += coeffs[s, m] * cur[:rows]
        return out
    c = coeffs[0]
    later = np.zeros((P, width), np.float32)    # b_{k+2}
    current = np.zeros_like(later)              # b_{k+1}
    for step, k in enumerate(range(degree, 0, -1)):
        rows = reach[step]
        # later's buffer (step - 2 hops) becomes b_k
        np.subtract(_row_prefix(A, rows) @ current, later[:rows], out=later[:rows])
        later[local, columns] += c[k]
        later, current = current, later
    out = 0.5 * (A @ current)
    out -= later
    out[local, columns] += c[0]
    return out[None]


def rational_apply(S: sp.spmatrix, X: NDArray, times: NDArray, nodes: int = RATIONAL_NODES
                   ) -> NDArray[np.float64]:
    """``exp(-t S) X`` for each time by contour quadrature: ``Re sum_l w_l (z_l + tS)^-1 X``.

    Returns
    -------
    out : (T, P, C) float
    """
    points, weights = contour_nodes(nodes)
    identity = sp.identity(S.shape[0], format="csc")
    S = sp.csc_matrix(S)
    rhs = np.asarray(X, dtype=np.complex128)
    out = np.zeros((len(times), *X.shape))
    for s, t in enumerate(times):
        for z, w in zip(points, weights, strict=True):
            lu = spla.splu((t * S + z * identity).astype(np.complex128))
            out[s] += (w * lu.solve(rhs)).real
    return out


def rational_columns(S: sp.spmatrix, local: NDArray[np.int64], times: NDArray
                     ) -> NDArray[np.float64]:
    """Columns ``local`` of ``exp(-t S)`` on a patch by contour quadrature, ``(T, P, C)``."""
    unit = np.zeros((S.shape[0], len(local)))
    unit[local, np.arange(len(local))] = 1.0
    return rational_apply(S, unit, times)


def _kernel_block(kernel: HeatKernel, work: tuple[NDArray, NDArray, str]) -> KernelBlock:
    return kernel.patch_block(*work)


def heat_operator(vertices: ArrayLike, faces: ArrayLike | None, t: float, *, kind: str = "cotan",
                  tol: float = 1e-4, method: str = "auto") -> sp.csr_matrix:
    """Localized heat operator ``H_t = exp(-t M^-1 L)``.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    t : float, > 0, in the mesh's units (length²); the kernel's width is ``sigma = sqrt(2t)``
    kind : {"cotan", "robust", "knn", "graph"}
    tol : float, entries below ``tol`` times their row's maximum are dropped
    method : {"auto", "exact", "chebyshev", "rational"}

    Returns
    -------
    H : (N, N) scipy.sparse.csr_matrix, ``H @ ones = ones`` and
        ``M @ (H @ u) = M @ u`` up to ``tol``
    """
    return HeatKernel(vertices, faces, kind=kind, tol=tol, method=method).operator(t)
