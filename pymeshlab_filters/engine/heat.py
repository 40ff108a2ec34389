"""The heat operator ``H_t = exp(-t M^-1 L)``: localized rows, and diffusion of whole signals.

The kernel owns the set-up (operator, stiff-mode aggregation, spectral bound, support radius,
patches); the matrix functions it applies are in :mod:`.expm`.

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
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .coarsen import STIFFNESS_LIMIT, Aggregation, aggregate_stiff
from .expm import (
    chebyshev_apply,
    chebyshev_columns,
    chebyshev_degree,
    largest_eigenvalue,
    rational_apply,
    rational_columns,
    symmetric_operator,
)
from .geometry import as_vertices, mean_edge_length
from .laplacian import KINDS, cloud_laplacian, cloud_triangles, laplacian, without_caps
from .parallel import default_workers, is_client, map_patches
from .patches import Patch, hop_levels, make_patch, spatial_clusters

METHODS = ("auto", "exact", "chebyshev", "rational")
MAX_CHEBYSHEV_DEGREE = 300
EXACT_MAX_VERTICES = 6000
AUTO_EXACT_VERTICES = 400
# Accuracy of the localized rows, relative to each row's maximum: the default truncation.
ACCURACY = 1e-4
HALO_MARGIN = 1.0
# A row may be worth this many times max(tol, accuracy) of its peak at its patch's edge (clean
# meshes: at most 2.5), else it is computed again with a halo HALO_GROWTH times larger.
HALO_EDGE = 4.0
HALO_GROWTH = 1.5
# ... and may miss this many times max(tol, accuracy) of its mass (clean meshes: up to 1.9).
HALO_LEAK = 3.0
# Relative accuracy of whole-signal diffusion (the Laguerre variant and MHW), the Chebyshev
# degree above which it switches to the rational method, and that method's nodes (24: 2e-12).
DIFFUSION_ACCURACY = 1e-12
MAX_DIFFUSION_DEGREE = 1500
DIFFUSION_NODES = 24
# Patches get their own spectral bound when a sample's median is below this share of the
# mesh's: sqrt(0.8) = 0.89 of the steps saved pays for a Lanczos estimate per patch.
LOCAL_BOUND_RATIO = 0.8
CLUSTER_SIZES = {"chebyshev": 64, "rational": 128, "exact": 256}
# The Laplacians a kernel takes: "auto" is cotan unless its merged spectrum's top passes
# AUTO_COTAN_BOUND / h² (clean meshes: 8.8 to 17.3; the bundled textured bunny 122, the cow
# 79, a plane in long fans 5,134), then robust; a point cloud the same, of the union of its
# local Delaunay triangulations (laplacian.cloud_laplacian), with cotan tried again without
# the triangles' caps before robust (the face scan's vertices: 27,208 -> 25.2).
LAPLACIANS = ("auto", *KINDS)
AUTO_COTAN_BOUND = 30.0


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


@dataclass(frozen=True)
class KernelBlock:
    """Rows of ``H_t`` for one cluster, zero below ``tol`` times each row's largest magnitude.

    Attributes
    ----------
    rows : (C,) int, vertices
    cols : (P,) int, vertices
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
    kind : {"auto", "cotan", "robust", "knn", "graph"}
        See :func:`pymeshlab_filters.engine.laplacian`; ``"auto"`` (the default) is
        ``"cotan"`` unless its spectrum, stiff edges merged, is wide (see
        :data:`AUTO_COTAN_BOUND`), then ``"robust"``; for a point cloud, both of the union of
        its local Delaunay triangulations (:func:`.laplacian.cloud_laplacian`), and between
        the two the cotangent weights of those triangles without their caps
        (:func:`.laplacian.without_caps`; :attr:`caps_dropped` says how many went).
        :attr:`kind` is the one used. For ``"graph"`` the operator is rescaled by its length
        scale, so that ``t`` is in length² as for the others.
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

    Attributes
    ----------
    L, M : the vertices' stiffness and mass
    aggregation : :class:`.coarsen.Aggregation`, the nodes the kernel is computed on
    S : the nodes' symmetric operator
    bound : float, an upper bound of the spectrum of ``S``
    length_scale : float, length² per unit of ``t`` of the given operator (1 for the metric
        kinds; the graph kind is rescaled by it)
    kind : str, the Laplacian used
    caps_dropped : int, a point cloud's local triangles ``auto`` left out as caps (0 for the
        others)
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike | None = None, *,
                 kind: str = "auto", method: str = "auto", tol: float = 1e-4,
                 accuracy: float = ACCURACY, stiffness_limit: float = STIFFNESS_LIMIT,
                 operator: tuple[sp.spmatrix, NDArray] | None = None,
                 cluster_size: int | None = None,
                 workers: int | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
        if not (0.0 <= float(tol) < 1.0):
            raise ValueError(f"tol must be in [0, 1), got {tol}")
        if not (0.0 < float(accuracy) <= 0.1):
            raise ValueError(f"accuracy must be in (0, 0.1], got {accuracy}")
        if kind not in LAPLACIANS:
            raise ValueError(f"kind must be one of {', '.join(LAPLACIANS)}; got {kind!r}")
        self.points = as_vertices(vertices)
        self.caps_dropped = 0
        if operator is not None:
            L, M = operator
            L = sp.csr_matrix(L, dtype=np.float64)
            M = np.asarray(M, dtype=np.float64)
            n = len(self.points)
            if L.shape != (n, n) or M.shape != (n,):
                raise ValueError(f"operator must be (L, M) of shapes ({n}, {n}) and ({n},), got "
                                 f"{L.shape} and {M.shape}")
            self._set_operator("given", L, M, stiffness_limit)
        elif kind == "auto":
            # a point cloud as the union of its local Delaunay triangulations; then cotangent
            # weights where they are sound (the paper's operator, cheap), for a cloud then
            # without the flat caps where it ends (a range grid's border rows), and intrinsic
            # Delaunay ones where even merged they leave the spectrum wide (fans, needles,
            # points in near-coincident pairs)
            cloud = faces is None
            if cloud:
                triangles = cloud_triangles(self.points, workers=workers)
                faces = triangles[0]

                def build(kind: str) -> tuple[sp.csr_matrix, NDArray]:
                    return cloud_laplacian(self.points, triangles, kind)
            else:
                def build(kind: str) -> tuple[sp.csr_matrix, NDArray]:
                    return laplacian(self.points, faces, kind=kind)
            h = mean_edge_length(self.points, faces)
            limit = AUTO_COTAN_BOUND / (h * h)
            nodes, cotan = _cotan_within(lambda: build("cotan"), self.points, stiffness_limit,
                                         limit)
            if nodes is None and cloud:
                # the caps along a cloud's border or crease: cotan without them, if it holds
                capless = without_caps(self.points, triangles)
                if len(capless[0]) < len(faces):
                    nodes, cotan = _cotan_within(
                        lambda: cloud_laplacian(self.points, capless, "cotan"), self.points,
                        stiffness_limit, limit)
                    if nodes is not None:
                        self.caps_dropped = len(faces) - len(capless[0])
            if nodes is not None:
                self._set_operator("cotan", *cotan, stiffness_limit, nodes)
            else:
                self._set_operator("robust", *build("robust"), stiffness_limit)
        else:
            self._set_operator(kind, *laplacian(self.points, faces, kind=kind,
                                                workers=workers), stiffness_limit)
        self.tol = float(tol)
        self.accuracy = float(accuracy)
        self.method = method
        self.cluster_size = cluster_size
        self.workers = workers if is_client(workers) else (
            default_workers() if workers is None else int(workers))
        self._tree: cKDTree | None = None
        self._local_bounds: bool | None = None
        self._lookup: NDArray[np.int64] | None = None
        self._renumbered: tuple[sp.csr_matrix, NDArray[np.int64]] | None = None
        self._eig: tuple[NDArray, NDArray] | None = None
        self._degree: NDArray[np.int64] | None = None


    def __getstate__(self) -> dict:
        """Pickled (sent to a cluster's workers) without the cluster's client."""
        state = self.__dict__.copy()
        if is_client(state.get("workers")):
            state["workers"] = 1
        return state

    def _set_operator(self, kind: str, L: sp.spmatrix, M: NDArray, stiffness_limit: float,
                      nodes: tuple[Aggregation, sp.csr_matrix, float] | None = None) -> None:
        """The operator, its merged nodes, symmetric form and spectral bound (``nodes``:
        those three, where already found)."""
        self.kind = kind
        self.length_scale = _length_scale(self.points, L, M)
        if kind == "graph":
            # hops to length²: t means the same as for the metric kinds
            L = L / self.length_scale
            self.length_scale = 1.0
        self.L, self.M = L, M
        if nodes is None:
            aggregation, S = _merged(L, M, self.points, stiffness_limit)
            nodes = aggregation, S, largest_eigenvalue(S)
        self.aggregation: Aggregation = nodes[0]
        self.S, self.bound = nodes[1], nodes[2]
        self.nodes = self.aggregation.centroids(self.points)
        self.node_mass = self.aggregation.M
        # the smallest row peaks: the absolute accuracy per time is set by them
        self._small_mass = float(np.percentile(self.node_mass, 5))

    @property
    def n(self) -> int:
        """Number of vertices."""
        return len(self.points)

    def column_accuracy(self, times: NDArray) -> NDArray[np.float64]:
        """Absolute accuracy per time on unit columns of ``exp(-tS)``: :attr:`accuracy` times
        a low estimate of a row's peak, ``M / (4 pi t)`` (a Gaussian's on a surface), at most 1.
        """
        return self.accuracy * np.minimum(1.0, self._small_mass / (4 * math.pi * times))

    def degree(self, times: ArrayLike) -> int:
        """The Chebyshev degree the kernel rows need for these times."""
        times = as_times(times)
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

    def clusters(self, method: str = "chebyshev", times: ArrayLike | None = None
                 ) -> list[NDArray[np.int64]]:
        """The units of work: clusters of nearby nodes, each computed over its own patch.

        Only the node indices are listed; a worker makes the patch (a ball query), so the list
        stays small however large the mesh. Decided here, before any worker is forked: the
        k-d tree, and whether patches get their own spectral bound.
        """
        self.tree()
        self._spatial()
        clusters = spatial_clusters(self.nodes, self.cluster_size or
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
        """The k-d tree of the nodes (built on first use)."""
        if self._tree is None:
            self._tree = cKDTree(self.nodes)
        return self._tree

    def submatrix(self, cols: NDArray[np.int64]) -> sp.csr_matrix:
        """``S[cols][:, cols]`` in time proportional to its rows' entries.

        scipy's column indexing costs a pass over all N columns, which on a million-vertex
        mesh is more than the patch's own work: the columns go through a lookup table instead.
        """
        spatial, rank = self._spatial()
        if self._lookup is None:
            self._lookup = np.full(len(self.nodes), -1, dtype=np.int64)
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
        """``S`` renumbered in spatial order (k-d leaves), and each node's new number."""
        if self._renumbered is None:
            order = np.concatenate(spatial_clusters(self.nodes, 64))
            rank = np.empty(len(self.nodes), np.int64)
            rank[order] = np.arange(len(self.nodes))
            self._renumbered = (self.S[order][:, order].tocsr(), rank)
        return self._renumbered

    def patch(self, rows: NDArray[np.int64], times: NDArray) -> Patch:
        """The patch (of nodes) the kernel of the nodes ``rows`` needs for these times."""
        return make_patch(rows, self.nodes, self.tree(), self.halo(float(times.max())))

    # -- rows of H -------------------------------------------------------------------------

    def block(self, rows: ArrayLike, times: ArrayLike, method: str | None = None) -> KernelBlock:
        """Kernel rows for an arbitrary set of vertices (one patch around all of them)."""
        times = as_times(times)
        rows = np.asarray(rows, dtype=np.int64)
        method = method or self.choose_method(times)
        nodes = np.unique(self.aggregation.label[rows])
        if method == "exact":
            block = self._exact_block(nodes, times)
        else:
            block = self.patch_block(nodes, times, method)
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
            for cluster in spatial_clusters(self.nodes, CLUSTER_SIZES["exact"]):
                yield self._exact_block(cluster, times)
            return
        work = [(rows, times, method) for rows in self.clusters(method, times)]
        yield from map_patches(_kernel_block, self, work, self.workers)

    def _finish(self, rows: NDArray, cols: NDArray, columns: NDArray) -> KernelBlock:
        """From columns of ``exp(-tS)`` ``(T, P, C)`` at nodes to the block of thresholded rows
        of ``H`` at vertices, without the columns that no row reaches."""
        mass = self.node_mass
        values = np.swapaxes(columns, 1, 2).astype(np.float64)
        values *= (1.0 / np.sqrt(mass[rows]))[None, :, None]
        values *= np.sqrt(mass[cols])[None, None, :]
        if self.aggregation.merged:
            # a node's row is its vertices' row; a node's column is shared by mass
            row_vertices, row_at = self.aggregation.members(rows)
            col_vertices, col_at = self.aggregation.members(cols)
            share = self.M[col_vertices] / mass[cols[col_at]]
            values = values[:, row_at][:, :, col_at] * share[None, None, :]
            rows, cols = row_vertices, col_vertices
        if self.tol > 0:
            magnitude = np.abs(values)
            values[magnitude < self.tol * magnitude.max(axis=2, keepdims=True)] = 0.0
            reached = values.any(axis=(0, 1))
            if not reached.all():
                return KernelBlock(rows, cols[reached], np.ascontiguousarray(
                    values[:, :, reached]))
        return KernelBlock(rows, cols, values)

    def _exact_block(self, rows: NDArray[np.int64], times: NDArray) -> KernelBlock:
        if len(self.nodes) > EXACT_MAX_VERTICES:
            raise ValueError(f"method='exact' is for meshes of at most {EXACT_MAX_VERTICES} "
                             f"vertices, got {len(self.nodes)}; use 'chebyshev' or "
                             f"'rational'")
        if self._eig is None:
            lam, vec = scipy.linalg.eigh(self.S.toarray(), driver="evd")
            self._eig = (np.maximum(lam, 0.0), vec)
        lam, vec = self._eig
        cols = np.arange(len(self.nodes))
        # exp(-tS)[:, rows] = V diag(exp(-t lam)) V[rows].T
        columns = np.stack([(vec * np.exp(-t * lam)) @ vec[rows].T for t in times])
        return self._finish(rows, cols, columns)

    def patch_block(self, rows: NDArray[np.int64], times: NDArray, method: str) -> KernelBlock:
        """Kernel rows of a cluster of nodes, over its patch, by ``"chebyshev"`` or
        ``"rational"``.

        The halo is checked, not assumed (:meth:`_held`): the rows worth too much at the
        patch's edge, or missing too much of their mass (heat runs further than a Gaussian's
        tail beside long, obtuse triangles), are computed again over a patch whose halo is
        ``HALO_GROWTH`` times larger, until every row is held.
        """
        halo = self.halo(float(times.max()))
        blocks = []
        while True:
            patch = make_patch(rows, self.nodes, self.tree(), halo)
            cols, columns, outer = self._patch_columns(patch, times, method)
            held = self._held(rows, outer, cols, columns, times)
            if held.any():
                blocks.append(self._finish(rows[held], cols, columns[:, :, held]))
            if held.all():
                return blocks[0] if len(blocks) == 1 else _stacked(blocks)
            # only the rows the patch did not hold are computed again
            rows, halo = rows[~held], halo * HALO_GROWTH

    def _patch_columns(self, patch: Patch, times: NDArray, method: str
                       ) -> tuple[NDArray[np.int64], NDArray, NDArray[np.bool_]]:
        """Columns ``patch.rows`` of ``exp(-tS)`` on the patch: ``(nodes (P,), (T, P, C),
        outer (P,))``, ``outer`` marking the nodes with a neighbour outside the patch."""
        S = self.submatrix(patch.cols)
        if self._degree is None:
            self._degree = np.diff(self.S.indptr)
        outer = np.diff(S.indptr) < self._degree[patch.cols]
        accuracy = self.column_accuracy(times)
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
                                        bound, accuracy, levels[order])
            return patch.cols[order], columns, outer[order]
        if method == "rational":
            # the contour rule's error is about 3.2^-nodes
            nodes = 2 * math.ceil(math.log(1.0 / float(accuracy.min())) / math.log(3.2) / 2)
            return patch.cols, rational_columns(S, patch.local_rows, times, nodes), outer
        raise ValueError(f"unknown method {method!r}")

    def _held(self, rows: NDArray[np.int64], outer: NDArray[np.bool_], cols: NDArray[np.int64],
              columns: NDArray, times: NDArray) -> NDArray[np.bool_]:
        """Which of the nodes ``rows`` the patch holds, at the largest time: those at most
        ``HALO_EDGE * max(tol, accuracy)`` of their peak on the patch's outer layer ``outer``
        (its nodes with a neighbour outside it) and whose sum misses at most
        ``HALO_LEAK * max(tol, accuracy)`` of one. ``columns`` are ``(T, P, C)`` of
        ``exp(-tS)`` over the patch's nodes ``cols``; returns ``(C,)`` bool.

        Beyond the patch the rows are zero, so an entry's error is bounded by what the row
        is worth at the patch's edge (the maximum principle), and the halo is made for that
        to be about ``tol`` of the peak. Measured at ``t = 10 h²``: on the clean 28k bunny
        the edge is at most 2.5 times ``tol``; beside the face scan's border slivers up to
        111 times, and those rows were off by up to 38 times ``accuracy`` of their peak.
        The computed edge can understate the true one where the last edges are long, so the
        mass the row misses is checked too: clean meshes' rows miss up to 1.9 times what a
        Gaussian misses at the halo (``tol``); one row of the 1.34M scan missed 5.8e-4 with a
        quiet edge, and was off by 6.6e-4 of its peak.
        """
        if not outer.any():
            return np.ones(columns.shape[2], bool)
        # H's row i times sqrt(M_i), over the patch
        values = columns[int(np.argmax(times))] * np.sqrt(self.node_mass[cols])[:, None]
        magnitude = np.abs(values)
        limit = max(self.tol, self.accuracy)
        edge = magnitude[outer].max(axis=0) <= HALO_EDGE * limit * magnitude.max(axis=0)
        # the row's kernel mass beyond the patch: what its sum misses of one
        sums = values.sum(axis=0, dtype=np.float64) / np.sqrt(self.node_mass[rows])
        return edge & (np.abs(sums - 1.0) <= HALO_LEAK * limit)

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
        (a wide spectrum), then ``"rational"`` (one sparse LU per quadrature node, whatever
        the spectrum)."""
        degree = chebyshev_degree(as_times(times), self.bound, DIFFUSION_ACCURACY)
        return "chebyshev" if degree <= MAX_DIFFUSION_DEGREE else "rational"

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
        columns = self._diffuse_nodes(self.aggregation.restrict(u.reshape(self.n, -1)), times,
                                      method, progress)
        return self.aggregation.lift(columns, axis=1).reshape((len(times), *u.shape))

    def _diffuse_nodes(self, flat: NDArray, times: NDArray, method: str | None,
                       progress: Callable[[int, int], None] | None = None) -> NDArray:
        """``(T, C, K)``: the nodes' values ``(C, K)`` diffused for every time."""
        method = method or self.diffusion_method(times)
        root = np.sqrt(self.node_mass)[:, None]
        if method == "chebyshev":
            columns = chebyshev_apply(self.S, root * flat, times, self.bound,
                                      accuracy=DIFFUSION_ACCURACY, progress=progress)
        elif method == "rational":
            columns = rational_apply(self.S, root * flat, times, DIFFUSION_NODES, progress)
        else:
            raise ValueError(f"method must be chebyshev or rational, got {method!r}")
        return columns / root[None]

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
        smoothed = self._diffuse_nodes(self.aggregation.restrict(u.reshape(self.n, -1)),
                                       times, None, progress)
        rate = np.stack([times[s] * (self.aggregation.L @ smoothed[s]) / self.node_mass[:, None]
                         for s in range(len(times))])
        return self.aggregation.lift(rate, axis=1).reshape((len(times), *u.shape))


def _merged(L: sp.spmatrix, M: NDArray, points: NDArray, stiffness_limit: float
            ) -> tuple[Aggregation, sp.csr_matrix]:
    """``(L, M)``'s stiff edges merged, and the nodes' symmetric operator."""
    aggregation = aggregate_stiff(L, M, points, stiffness_limit)
    return aggregation, symmetric_operator(aggregation.L, aggregation.M)


def _cotan_within(build: Callable[[], tuple[sp.csr_matrix, NDArray]], points: NDArray,
                  stiffness_limit: float, limit: float
                  ) -> tuple[tuple[Aggregation, sp.csr_matrix, float] | None,
                             tuple[sp.csr_matrix, NDArray] | None]:
    """``auto``'s trial: the cotangent operator ``build()`` gives and, if its merged spectrum
    is within ``limit`` (:func:`_within`), its nodes; None for both where it has a face of no
    area (cotangents are undefined there, the intrinsic Delaunay Laplacian is not)."""
    try:
        cotan = build()
    except ValueError:
        return None, None
    return _within(*cotan, points, stiffness_limit, limit), cotan


def _within(L: sp.spmatrix, M: NDArray, points: NDArray, stiffness_limit: float, limit: float
            ) -> tuple[Aggregation, sp.csr_matrix, float] | None:
    """The merged nodes, symmetric operator and spectral bound of ``(L, M)`` if the bound is
    at most ``limit``, else None; a diagonal entry of the symmetric operator (a Rayleigh
    quotient) over ``limit`` settles it without Lanczos."""
    aggregation, S = _merged(L, M, points, stiffness_limit)
    if S.diagonal().max() > limit:
        return None
    bound = largest_eigenvalue(S)
    return (aggregation, S, bound) if bound <= limit else None


def _length_scale(points: NDArray, L: sp.spmatrix, M: NDArray) -> float:
    """Median of ``(1/4) sum_j w_ij |p_i - p_j|^2 / M_i``: the squared length one unit of
    ``t`` diffuses over (1 for a consistent Laplacian, about ``1.5 h²`` for ``"graph"``)."""
    n = len(points)
    W = -sp.triu(L, k=1).tocoo()
    d2 = ((points[W.row] - points[W.col]) ** 2).sum(axis=1)
    moment = np.bincount(W.row, W.data * d2, n) + np.bincount(W.col, W.data * d2, n)
    ratio = 0.25 * moment / M
    return float(np.median(ratio[ratio > 0])) if (ratio > 0).any() else 1.0


def _stacked(blocks: list[KernelBlock]) -> KernelBlock:
    """One block of the rows of several, over the union of their columns."""
    cols = np.unique(np.concatenate([block.cols for block in blocks]))
    values = np.zeros((blocks[0].values.shape[0], sum(len(b.rows) for b in blocks), len(cols)))
    start = 0
    for block in blocks:
        values[:, start:start + len(block.rows), np.searchsorted(cols, block.cols)] = \
            block.values
        start += len(block.rows)
    return KernelBlock(np.concatenate([block.rows for block in blocks]), cols, values)


def _kernel_block(kernel: HeatKernel, work: tuple[NDArray, NDArray, str]) -> KernelBlock:
    return kernel.patch_block(*work)


def heat_operator(vertices: ArrayLike, faces: ArrayLike | None, t: float, *, kind: str = "auto",
                  tol: float = 1e-4, method: str = "auto") -> sp.csr_matrix:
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
    return HeatKernel(vertices, faces, kind=kind, tol=tol, method=method).operator(t)
