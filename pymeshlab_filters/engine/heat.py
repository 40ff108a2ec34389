"""The heat operator ``H_t = exp(-t M^-1 L)``: localized rows, and diffusion of whole signals.

A :class:`HeatKernel` is made once and then only read: its operator (chosen by
:mod:`.operators`), merged nodes, spectral bound, k-d tree, spatially numbered copy and, for
``"exact"``, its eigendecomposition are all built when it is made, so any sequence of queries
gives the same answers. The rows, patches and diffusions are functions of its data in
:mod:`.spectral`; the matrix functions they apply are in :mod:`.expm`.

Everything goes through the symmetric form ``S = M^-1/2 L M^-1/2``:
``H_t = M^-1/2 exp(-t S) M^1/2``, so ``H_t[i, j] = M_i^-1/2 exp(-tS)[j, i] M_j^1/2`` and a row
of ``H_t`` is a column of ``exp(-tS)`` rescaled. Methods:

``"exact"``
    Dense eigendecomposition of ``S``: the oracle, for meshes up to a few thousand vertices.
``"chebyshev"``
    Per patch (see :mod:`.patches`), the Chebyshev expansion of ``exp(-t x)`` on
    ``[0, lambda_max]`` applied to the patch's unit vectors. The coefficients are
    ``(2 - δ_m0) (-1)^m I_m(a) e^-a`` with ``a = t lambda_max / 2``; one recursion serves every
    ``t``. Its degree grows like ``sqrt(t lambda_max)``.
``"rational"``
    Per patch, ``exp(-tS) ≈ sum_l w_l (z_l + tS)^-1`` from the trapezoid rule on a hyperbolic
    contour around the spectrum (Weideman & Trefethen 2007), one sparse LU per node. Its cost
    does not depend on ``lambda_max``.
``"auto"``
    ``"exact"`` for tiny meshes, ``"chebyshev"`` when its degree is at most
    :data:`MAX_CHEBYSHEV_DEGREE`, else ``"rational"``.

Before any of them, edges whose two-vertex mode is far stiffer than the mesh's typical edge
(slivers, near-duplicate vertices, clusters of tiny triangles) have their ends merged
(:mod:`.coarsen`), so that the spectral bound, hence the cost, is set by the mesh's size and
``t / h²`` rather than by its worst triangles.

Accuracy: the kernel's rows are computed to ``accuracy`` (default 1e-4, the default ``tol``)
times their maximum, before the entries below ``tol`` times the maximum are dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from mahf.choices import DEFAULT_TOL, LAPLACIANS, METHODS

from .coarsen import STIFFNESS_LIMIT
from .expm import chebyshev_degree
from .geometry import as_vertices
from .operators import Operator, choose_operator
from .parallel import default_workers, is_client, map_patches
from .patches import Patch, spatial_clusters
from .spectral import (
    CLUSTER_SIZES,
    HALO_MARGIN,
    KernelBlock,
    PatchWork,
    diffuse_nodes,
    diffusion_method,
    eigendecomposition,
    exact_block,
    kernel_block,
    patch_block,
    patch_bounds_pay,
    patch_of,
    reach_masses,
    spatial_order,
    submatrix,
)

__all__ = ["ACCURACY", "AUTO_EXACT_VERTICES", "LAPLACIANS", "MAX_CHEBYSHEV_DEGREE", "METHODS",
           "HeatKernel", "KernelBlock", "PatchWork", "as_times", "heat_operator"]

MAX_CHEBYSHEV_DEGREE = 300
AUTO_EXACT_VERTICES = 400
# Accuracy of the localized rows, relative to each row's maximum: the default truncation.
ACCURACY = DEFAULT_TOL


def as_times(t: float | Sequence[float] | NDArray) -> NDArray[np.float64]:
    """Heat times as a 1-D array of positive finite floats: the engine's one check of ``t``,
    at its public entry points.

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


class HeatKernel:
    """Localized heat kernel of a mesh or point cloud: made once, then rows for many times.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
        None for a point cloud.
    kind : {"auto", "cotan", "robust", "knn", "graph"}
        See :func:`pymeshlab_filters.engine.laplacian`; ``"auto"`` (the default) is
        ``"cotan"`` unless its spectrum, stiff edges merged, is wide, then ``"robust"``
        (:func:`.operators.choose_operator`); :attr:`kind` is the one used. For ``"graph"``
        the operator is rescaled by its length scale, so that ``t`` is in length² as for the
        others.
    method : {"auto", "exact", "chebyshev", "rational"}
        See the module documentation.
    tol : float in [0, 1)
        Entries whose magnitude is below ``tol`` times their row's largest are dropped.
    accuracy : float in (0, 0.1]
        Error of the computed rows relative to their maximum (before ``tol`` drops entries).
    stiffness_limit : float > 1
        Edges stiffer than this many times the median edge have their ends merged
        (:func:`.coarsen.aggregate_stiff`); ``math.inf`` keeps every vertex.
    operator : (L, M), optional
        A precomputed Laplacian, instead of ``kind``.
    cluster_size : int, optional
        Rows computed together (one patch); by default 64 for ``"chebyshev"`` (sparse times
        dense blocks) and 128 for ``"rational"`` (whose cost is the factorizations).
    workers : int or distributed.Client, optional
        Processes for the patches (default: the cores this process may use), or a Dask
        cluster's client (see :mod:`.parallel`).
    rows : bool
        Whether the kernel serves rows and patches (the default): their k-d tree and the
        spatially numbered copy of ``S`` are built with it. ``False`` for a kernel that only
        diffuses whole signals (MHW, the Laguerre variant in one process): 1.2 s less on a
        655k-vertex sphere, and a query for rows is a ValueError.
    normals : (N, 3) float, optional, a point cloud's normals (any sign), for the test that
        keeps its Laplacian's neighbourhoods on one sheet of a thin part
        (:func:`.cloud.cloud_triangles`); without them (or with a zero one), the cloud's
        own principal axes. Meshes do not use them.

    Attributes
    ----------
    L, M : the vertices' stiffness and mass
    aggregation : :class:`.coarsen.Aggregation`, the nodes the kernel is computed on
    nodes, node_mass : (K, 3) and (K,) float, the nodes' centroids and masses
    S : the nodes' symmetric operator
    bound : float, an upper bound of the spectrum of ``S``
    length_scale : float, length² per unit of ``t`` of the given operator (1 for the metric
        kinds; the graph kind is rescaled by it)
    kind : str, the Laplacian used
    caps_dropped : int, a point cloud's local triangles ``auto`` left out as caps (0 for the
        others)
    tree : scipy.spatial.cKDTree of the nodes (None for ``rows=False``)
    spatial, rank : ``S`` numbered in spatial order and each node's number in it (None for
        ``rows=False``)
    degrees : (K,) int, the entries of each row of ``S``
    reach_mass : (K,) float, each node's largest mass among itself and its neighbours (what
        the halo check weighs a patch's outer layer by)
    eig : the eigendecomposition of ``S`` where ``"exact"`` is the method, else None
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike | None = None, *,
                 kind: str = "auto", method: str = "auto", tol: float = DEFAULT_TOL,
                 accuracy: float = ACCURACY, stiffness_limit: float = STIFFNESS_LIMIT,
                 operator: tuple[sp.spmatrix, NDArray] | None = None,
                 cluster_size: int | None = None,
                 workers: int | None = None, rows: bool = True,
                 normals: ArrayLike | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
        if not (0.0 <= float(tol) < 1.0):
            raise ValueError(f"tol must be in [0, 1), got {tol}")
        if not (0.0 < float(accuracy) <= 0.1):
            raise ValueError(f"accuracy must be in (0, 0.1], got {accuracy}")
        if kind not in LAPLACIANS:
            raise ValueError(f"kind must be one of {', '.join(LAPLACIANS)}; got {kind!r}")
        self.points = as_vertices(vertices)
        chosen = choose_operator(self.points, None if faces is None else faces, kind,
                                 stiffness_limit=stiffness_limit, operator=operator,
                                 workers=workers, normals=None if normals is None else
                                 np.asarray(normals, dtype=np.float64))
        self._adopt(chosen, tol=tol, accuracy=accuracy, method=method,
                    cluster_size=cluster_size, workers=workers, rows=rows)

    @classmethod
    def of_operator(cls, vertices: ArrayLike, chosen: Operator, *, tol: float = DEFAULT_TOL,
                    accuracy: float = ACCURACY, method: str = "auto",
                    cluster_size: int | None = None, rows: bool = True,
                    small_mass: float | None = None) -> HeatKernel:
        """A kernel of ``vertices`` ``(N, 3)`` on an operator already chosen (a partition's,
        :mod:`.regions`), in one process; ``small_mass``: the whole mesh's 5th percentile of
        node masses, where the nodes are a part of it."""
        kernel = cls.__new__(cls)
        kernel.points = as_vertices(vertices)
        kernel._adopt(chosen, tol=tol, accuracy=accuracy, method=method,
                      cluster_size=cluster_size, workers=1, rows=rows, small_mass=small_mass)
        return kernel

    def _adopt(self, chosen: Operator, *, tol: float, accuracy: float, method: str,
               cluster_size: int | None, workers: object, rows: bool,
               small_mass: float | None = None) -> None:
        """Everything a kernel holds, from its chosen operator."""
        self.kind = chosen.kind
        self.L, self.M = chosen.L, chosen.M
        self.length_scale = chosen.length_scale
        self.caps_dropped = chosen.caps_dropped
        self.aggregation = chosen.aggregation
        self.S, self.bound = chosen.S, chosen.bound
        self.nodes = self.aggregation.centroids(self.points)
        self.node_mass = self.aggregation.M
        # the smallest row peaks: the absolute accuracy per time is set by them
        self.small_mass = float(np.percentile(self.node_mass, 5)) if small_mass is None \
            else float(small_mass)
        self.tol = float(tol)
        self.accuracy = float(accuracy)
        self.method = method
        self.cluster_size = cluster_size
        self.workers = workers if is_client(workers) else (
            default_workers() if workers is None else int(workers))
        self.rows = bool(rows)
        self.tree: cKDTree | None = cKDTree(self.nodes) if rows else None
        self.spatial, self.rank = spatial_order(self.S, self.nodes) if rows else (None, None)
        self.degrees = np.diff(self.S.indptr)
        self.reach_mass = reach_masses(self.S, self.node_mass)
        exact = method == "exact" or (method == "auto" and self.n <= AUTO_EXACT_VERTICES)
        self.eig = eigendecomposition(self.S) if exact else None

    def __getstate__(self) -> dict:
        """Pickled (sent to a cluster's workers) without the cluster's client."""
        state = self.__dict__.copy()
        if is_client(state.get("workers")):
            state["workers"] = 1
        return state

    @property
    def n(self) -> int:
        """Number of vertices."""
        return len(self.points)

    @property
    def area(self) -> float:
        """The surface's area: the sum of the nodes' masses."""
        return float(self.node_mass.sum())

    @property
    def nnz(self) -> int:
        """Entries of the nodes' operator ``S``."""
        return int(self.S.nnz)

    def column_accuracy(self, times: NDArray) -> NDArray[np.float64]:
        """Absolute accuracy per time on unit columns of ``exp(-tS)``: :attr:`accuracy` times
        a low estimate of a row's peak, ``M / (4 pi t)`` (a Gaussian's on a surface), at most 1.
        """
        return self.accuracy * np.minimum(1.0, self.small_mass / (4 * math.pi * times))

    def degree(self, times: ArrayLike) -> int:
        """The Chebyshev degree the kernel rows need for these times."""
        times = np.asarray(times, dtype=np.float64)
        return chebyshev_degree(times, self.bound, self.column_accuracy(times))

    def choose_method(self, times: ArrayLike) -> str:
        """The method ``"auto"`` resolves to for these times (others are returned as given)."""
        if self.method != "auto":
            return self.method
        if self.n <= AUTO_EXACT_VERTICES:
            return "exact"
        return "chebyshev" if self.degree(times) <= MAX_CHEBYSHEV_DEGREE else "rational"

    def halo(self, t_max: float) -> float:
        """Radius around a cluster that the kept entries need, the zero boundary included.

        Entries are kept down to ``tol`` of the peak, at radius ``r = sqrt(4 t log(1/tol))``
        for a Gaussian; the zero boundary at ``D`` perturbs them by about its mirror image,
        ``exp(-(2D - r)^2 / 4t)``, held below :attr:`accuracy`.
        """
        spread = 4.0 * t_max * self.length_scale
        kept = self.support_radius(t_max)
        mirror = math.sqrt(spread * math.log(1.0 / self.accuracy))
        return 0.5 * (kept + mirror) * HALO_MARGIN

    def support_radius(self, t: float) -> float:
        """Radius of a row's kept entries: ``sqrt(4 t log(1/tol))`` (a Gaussian's)."""
        return math.sqrt(4.0 * t * self.length_scale * math.log(1.0 / max(self.tol, 1e-12)))

    def clusters(self, method: str = "chebyshev") -> list[NDArray[np.int64]]:
        """The units of work: clusters of nearby nodes, each computed over its own patch.

        Only the node indices are listed; a worker makes the patch (a ball query), so the list
        stays small however large the mesh.
        """
        return spatial_clusters(self.nodes, self.cluster_size or CLUSTER_SIZES.get(method, 64))

    def work(self, method: str, times: ArrayLike) -> list[PatchWork]:
        """The patches of one query, with whether they take their own spectral bound (decided
        on a sample, from this query's times alone: :func:`.spectral.patch_bounds_pay`)."""
        times = np.asarray(times, dtype=np.float64)
        self.need_rows()
        clusters = self.clusters(method)
        local = method == "chebyshev" and patch_bounds_pay(self, clusters, times)
        return [PatchWork(rows, times, method, local) for rows in clusters]

    def need_rows(self) -> None:
        """ValueError unless the kernel serves rows and patches (``rows=True``)."""
        if not self.rows:
            raise ValueError("this kernel was made with rows=False: it diffuses whole signals "
                             "only; make it with rows=True for kernel rows and patches")

    def submatrix(self, cols: NDArray[np.int64]) -> sp.csr_matrix:
        """``S[cols][:, cols]`` (see :func:`.spectral.submatrix`)."""
        self.need_rows()
        return submatrix(self, cols)

    def patch(self, rows: NDArray[np.int64], times: NDArray) -> Patch:
        """The patch (of nodes) the kernel of the nodes ``rows`` needs for these times."""
        self.need_rows()
        return patch_of(self, rows, times)

    # -- rows of H -------------------------------------------------------------------------

    def block(self, rows: ArrayLike, times: ArrayLike, method: str | None = None) -> KernelBlock:
        """Kernel rows for an arbitrary set of vertices (one patch around all of them)."""
        times = as_times(times)
        rows = np.asarray(rows, dtype=np.int64)
        method = method or self.choose_method(times)
        nodes = np.unique(self.aggregation.label[rows])
        if method == "exact":
            block = exact_block(self, nodes, times)
        else:
            self.need_rows()
            block = patch_block(self, PatchWork(nodes, times, method))
        where = {int(r): a for a, r in enumerate(block.rows)}
        pick = np.array([where[int(r)] for r in rows], dtype=np.int64)
        return KernelBlock(rows, block.cols, np.ascontiguousarray(block.values[:, pick]))

    def blocks(self, times: ArrayLike, *, method: str | None = None,
               ) -> Iterator[KernelBlock]:
        """All rows of ``H_t`` for every time, one :class:`KernelBlock` per cluster.

        The patches are spread over processes by :func:`.parallel.map_patches`.
        """
        times = as_times(times)
        method = method or self.choose_method(times)
        if method == "exact":
            # one decomposition for the query (the kernel's own where "exact" is its method)
            eig = self.eig or eigendecomposition(self.S)
            for cluster in spatial_clusters(self.nodes, CLUSTER_SIZES["exact"]):
                yield exact_block(self, cluster, times, eig)
            return
        yield from map_patches(kernel_block, self, self.work(method, times), self.workers)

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
        """How :meth:`diffuse` works for these times (see :func:`.spectral.diffusion_method`)."""
        return diffusion_method(self.bound, np.asarray(times, dtype=np.float64))

    def diffuse(self, signal: ArrayLike, times: ArrayLike, *, method: str | None = None,
                progress: Callable[[int, int], None] | None = None) -> NDArray[np.float64]:
        """``H_t u`` for every time, without forming ``H``, to about 1e-12 relative.

        Parameters
        ----------
        signal : (N,) or (N, C) float
        times : float or (T,) float
        method : {"chebyshev", "rational"}, default :meth:`diffusion_method`
        progress : callable(done, total), optional, told the steps (or factorizations) done

        Returns
        -------
        out : (T, N) or (T, N, C) float
        """
        times = as_times(times)
        u = np.asarray(signal, dtype=np.float64)
        columns = diffuse_nodes(self, self.aggregation.restrict(u.reshape(self.n, -1)), times,
                                method, progress)
        return self.aggregation.lift(columns, axis=1).reshape((len(times), *u.shape))

    def mexican_hat(self, signal: ArrayLike, times: ArrayLike, *,
                    progress: Callable[[int, int], None] | None = None
                    ) -> NDArray[np.float64]:
        """``t M^-1 L H_t u`` for every time (Kirgo et al.'s Mexican-hat wavelet).

        Returns
        -------
        out : (T,) + signal.shape float
        """
        times = as_times(times)
        u = np.asarray(signal, dtype=np.float64)
        smoothed = diffuse_nodes(self, self.aggregation.restrict(u.reshape(self.n, -1)),
                                 times, None, progress)
        rate = np.stack([times[s] * (self.aggregation.L @ smoothed[s]) / self.node_mass[:, None]
                         for s in range(len(times))])
        return self.aggregation.lift(rate, axis=1).reshape((len(times), *u.shape))


def heat_operator(vertices: ArrayLike, faces: ArrayLike | None, t: float, *, kind: str = "auto",
                  tol: float = DEFAULT_TOL, method: str = "auto") -> sp.csr_matrix:
    """Localized heat operator ``H_t = exp(-t M^-1 L)``.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    t : float, > 0, in the mesh's units (length²); the kernel's width is ``sigma = sqrt(2t)``
    kind : {"cotan", "robust", "knn", "graph"}
    tol : float, entries below ``tol`` times their row's largest magnitude are dropped
    method : {"auto", "exact", "chebyshev", "rational"}

    Returns
    -------
    H : (N, N) scipy.sparse.csr_matrix, ``H @ ones = ones`` and
        ``M @ (H @ u) = M @ u`` up to ``tol``
    """
    times = as_times(t)
    return HeatKernel(vertices, faces, kind=kind, tol=tol, method=method).operator(times[0])
