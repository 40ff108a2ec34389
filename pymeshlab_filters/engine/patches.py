"""Spatial clusters of vertices and the patches around them over which heat kernels are local.

The heat kernel ``K_t(i, j)`` decays like ``exp(-d_ij^2 / 4t)``, so the rows of ``H_t`` for a
cluster of nearby vertices only need the vertices within a few ``sqrt(t)`` of it. A patch is
that neighbourhood; computing the kernel on the patch alone (zero outside) is exact up to
``exp(-halo^2 / 4t)`` — the halo is chosen for that, and checked afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree


class EscapedError(Exception):
    """A patch reaches beyond the part of a partition whose operator is the whole mesh's
    (:mod:`.regions`): its work must be done on a larger partition."""


@dataclass(frozen=True)
class Patch:
    """One unit of work: the rows ``rows`` of the kernel, computed over the vertices ``cols``.

    Attributes
    ----------
    rows : (C,) int
        The cluster: vertex indices whose kernel rows this patch yields.
    cols : (P,) int, sorted
        The patch: vertex indices the rows may reach, a superset of ``rows``.
    local_rows : (C,) int
        Position of each of ``rows`` inside ``cols``.
    """

    rows: NDArray[np.int64]
    cols: NDArray[np.int64]
    local_rows: NDArray[np.int64]


def spatial_clusters(points: NDArray[np.float64], size: int) -> list[NDArray[np.int64]]:
    """Split points into compact clusters of at most ``size`` by recursive median cuts.

    Parameters
    ----------
    points : (N, 3) float
    size : int, >= 1

    Returns
    -------
    clusters : list of (C,) int arrays partitioning ``range(N)``, in spatial order
    """
    if size < 1:
        raise ValueError(f"cluster size must be >= 1, got {size}")
    out: list[NDArray[np.int64]] = []
    stack = [np.arange(len(points))]
    while stack:
        index = stack.pop()
        if len(index) <= size:
            out.append(index)
            continue
        # the whole set read where it is (a memory-mapped one is not copied)
        coords = points if len(index) == len(points) else points[index]
        axis = int(np.argmax(np.ptp(coords, axis=0)))
        # Cut at a multiple of ``size`` near the middle, so that the leaves come out full.
        half = size * max(1, round(len(index) / size / 2))
        order = np.argpartition(coords[:, axis], half)
        # Right half pushed first so the left half is split first: spatial order is kept.
        stack.append(index[order[half:]])
        stack.append(index[order[:half]])
    return out


def make_patch(cluster: NDArray[np.int64], points: NDArray[np.float64], tree: cKDTree,
               halo: float, *, tight: bool = False) -> Patch:
    """The patch of all vertices within ``halo`` of some vertex of ``cluster``.

    Parameters
    ----------
    cluster : (C,) int
    points : (N, 3) float
    tree : cKDTree of ``points``
    halo : float, Euclidean radius (a lower bound of geodesic distance, so the ball holds the
        geodesic neighbourhood too)
    tight : bool
        Keep only the vertices within ``halo`` of the cluster itself (a query against the
        cluster's own tree). By default the patch is the ball around the cluster's centre
        that holds them, which costs nothing more for a small, round cluster but is several
        times too large for a long one.
    """
    centre = points[cluster].mean(axis=0)
    spread = float(np.sqrt(((points[cluster] - centre) ** 2).sum(axis=1).max()))
    cols = np.asarray(tree.query_ball_point(centre, spread + halo), dtype=np.int64)
    if tight:
        distance, _ = cKDTree(points[cluster]).query(points[cols], distance_upper_bound=halo)
        cols = cols[np.isfinite(distance)]
    cols.sort()
    local = np.searchsorted(cols, cluster)
    return Patch(rows=cluster, cols=cols, local_rows=local)


def hop_levels(S: sp.spmatrix, sources: NDArray[np.int64]) -> NDArray[np.int64]:
    """Hops from ``sources`` over the sparsity graph of ``S``; -1 where no path leads.

    Parameters
    ----------
    S : (P, P) scipy.sparse
    sources : (C,) int

    Returns
    -------
    levels : (P,) int
    """
    # unit weights: a multi-source breadth-first search (scipy's, one call)
    pattern = sp.csr_matrix((np.ones(S.nnz), S.indices, S.indptr), shape=S.shape) \
        if sp.isspmatrix_csr(S) else sp.csr_matrix(S != 0, dtype=np.float64)
    hops = dijkstra(pattern, directed=True, indices=np.asarray(sources), unweighted=True,
                    min_only=True)
    return np.where(np.isinf(hops), -1, hops).astype(np.int64)
