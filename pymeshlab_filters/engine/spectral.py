"""Rows of ``H_t`` and diffusion of whole signals, as functions of a kernel's data.

Everything here reads a :class:`KernelData` (what :class:`.heat.HeatKernel` holds once it is
made) and changes nothing in it: one partition's task (a cluster of nodes and its patch) needs
only the kernel and the work item, which is what a process pool or a Dask worker is sent.

Kernel rows (:func:`patch_block`) are columns of ``exp(-tS)`` over a patch around a cluster,
by Chebyshev or by the rational contour rule (:mod:`.expm`), rescaled to rows of ``H`` at
vertices (:func:`finish`); the halo is checked (:func:`held`) and grown where heat runs
further than a Gaussian's tail. :func:`exact_block` is the dense oracle. Whole signals are
diffused by :func:`diffuse_nodes`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from .coarsen import Aggregation
from .expm import (
    chebyshev_apply,
    chebyshev_columns,
    chebyshev_degree,
    largest_eigenvalue,
    rational_apply,
    rational_columns,
)
from .patches import EscapedError, Patch, hop_levels, make_patch, spatial_clusters

EXACT_MAX_VERTICES = 6000
HALO_MARGIN = 1.0
# A row may be worth this many times max(tol, accuracy) of its peak at its patch's edge,
# weighed by the largest mass next to it (clean meshes: at most 2.5), else it is computed again
# with a halo HALO_GROWTH times larger. Unweighed at 4, rows beside the 1.34M scan's border
# were off by up to 8.4e-4 of their peak beyond their patch; weighed at 3, by 4.6e-4.
HALO_EDGE = 3.0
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
# The k-d leaves a kernel's operator is renumbered by (its spatially ordered copy)
SPATIAL_LEAF = 64
# A patch's columns are found through a table over the span of its spatial numbers when the
# span is at most this many times the patch (else by a sorted search)
LOOKUP_SPAN = 64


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


@dataclass(frozen=True)
class PatchWork:
    """One unit of work: the kernel rows of the nodes ``rows`` for ``times`` by ``method``;
    ``local_bound``: the patch's own top eigenvalue bounds its Chebyshev expansion."""

    rows: NDArray[np.int64]
    times: NDArray[np.float64]
    method: str
    local_bound: bool = False


class KernelData(Protocol):
    """What the routines here read of a kernel (:class:`.heat.HeatKernel` has it all)."""

    M: NDArray[np.float64]
    aggregation: Aggregation
    S: sp.csr_matrix
    bound: float
    nodes: NDArray[np.float64]
    node_mass: NDArray[np.float64]
    tree: cKDTree | None
    spatial: sp.csr_matrix | None
    rank: NDArray[np.int64] | None
    degrees: NDArray[np.int64]
    reach_mass: NDArray[np.float64]
    eig: tuple[NDArray, NDArray] | None
    tol: float
    accuracy: float

    def halo(self, t_max: float) -> float: ...

    def column_accuracy(self, times: NDArray) -> NDArray[np.float64]: ...


def spatial_order(S: sp.csr_matrix, nodes: NDArray[np.float64]
                  ) -> tuple[sp.csr_matrix, NDArray[np.int64]]:
    """``S`` renumbered in spatial order (k-d leaves), and each node's new number."""
    order = np.concatenate(spatial_clusters(nodes, SPATIAL_LEAF))
    rank = np.empty(len(nodes), np.int64)
    rank[order] = np.arange(len(nodes))
    return S[order][:, order].tocsr(), rank


def eigendecomposition(S: sp.csr_matrix) -> tuple[NDArray, NDArray]:
    """The dense eigendecomposition of ``S`` (eigenvalues clipped at 0), for ``"exact"``."""
    if S.shape[0] > EXACT_MAX_VERTICES:
        raise ValueError(f"method='exact' is for meshes of at most {EXACT_MAX_VERTICES} "
                         f"vertices, got {S.shape[0]}; use 'chebyshev' or 'rational'")
    lam, vec = scipy.linalg.eigh(S.toarray(), driver="evd")
    return np.maximum(lam, 0.0), vec


def submatrix(kernel: KernelData, cols: NDArray[np.int64]) -> sp.csr_matrix:
    """``S[cols][:, cols]`` in time proportional to its rows' entries.

    scipy's column indexing costs a pass over all N columns, which on a million-vertex mesh
    is more than the patch's own work: the rows are taken from the spatially numbered copy
    (a patch's rows lie close together in memory) and their columns found through a table
    over the span of the patch's numbers (or a sorted search where the span is wide). Nothing
    is kept between calls.
    """
    ids = kernel.rank[cols]
    rows = kernel.spatial[ids]
    indices = rows.indices
    low, high = int(ids.min()), int(ids.max())
    if high - low < LOOKUP_SPAN * len(ids):
        # a patch's spatial numbers are close together: a table over their span
        table = np.full(high - low + 1, -1, np.int64)
        table[ids - low] = np.arange(len(ids))
        inside = (indices >= low) & (indices <= high)
        local = np.where(inside, table[np.clip(indices - low, 0, high - low)], -1)
        keep = local >= 0
    else:
        order = np.argsort(ids, kind="stable")
        sorted_ids = ids[order]
        at = np.minimum(np.searchsorted(sorted_ids, indices), len(ids) - 1)
        keep = sorted_ids[at] == indices
        local = order[at]
    # kept entries before each row's start: the new row pointer
    indptr = np.concatenate([[0], np.cumsum(keep)])[rows.indptr]
    out = sp.csr_matrix((rows.data[keep], local[keep], indptr), shape=(len(cols), len(cols)))
    out.sort_indices()
    return out


def patch_of(kernel: KernelData, rows: NDArray[np.int64], times: NDArray) -> Patch:
    """The patch (of nodes) the kernel rows of the nodes ``rows`` need for these times."""
    return make_patch(rows, kernel.nodes, kernel.tree, kernel.halo(float(times.max())))


def patch_bounds_pay(kernel: KernelData, clusters: list[NDArray], times: NDArray) -> bool:
    """Whether patches' own top eigenvalues are low enough (on a sample) to save more
    Chebyshev steps than their Lanczos estimates cost: the case of meshes whose worst
    triangles are in a few places. A function of the kernel and the times only."""
    if len(clusters) < 16:
        return False
    sample = clusters[:: max(1, len(clusters) // 8)][:8]
    ratios = [largest_eigenvalue(submatrix(kernel, patch_of(kernel, rows, times).cols))
              / kernel.bound for rows in sample]
    return float(np.median(ratios)) < LOCAL_BOUND_RATIO


def reach_masses(S: sp.csr_matrix, mass: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each node's largest mass among itself and its neighbours in ``S``, ``(K,)``: what a
    node just outside a patch may weigh, next to the patch's outer node."""
    S = sp.csr_matrix(S)
    out = np.array(mass, dtype=np.float64)
    filled = np.flatnonzero(np.diff(S.indptr) > 0)
    if len(filled):
        out[filled] = np.maximum(out[filled],
                                 np.maximum.reduceat(out[S.indices], S.indptr[filled]))
    return out


def finish(kernel: KernelData, rows: NDArray, cols: NDArray, columns: NDArray) -> KernelBlock:
    """From columns of ``exp(-tS)`` ``(T, P, C)`` at nodes to the block of thresholded rows
    of ``H`` at vertices, without the columns that no row reaches."""
    mass = kernel.node_mass
    aggregation = kernel.aggregation
    if aggregation.merged:
        # a node's row is its vertices' row; a node's column is shared by mass: the columns
        # (single precision) are taken at the vertices first, then scaled in one pass
        row_vertices, row_at = aggregation.members(rows)
        col_vertices, col_at = aggregation.members(cols)
        col_nodes = cols[col_at]
        columns = columns[:, col_at][:, :, row_at]
        column_scale = np.sqrt(mass[col_nodes]) * (kernel.M[col_vertices] / mass[col_nodes])
        row_root = np.sqrt(mass[rows[row_at]])
        rows, cols = row_vertices, col_vertices
    else:
        column_scale, row_root = np.sqrt(mass[cols]), np.sqrt(mass[rows])
    # H[i, j] = exp(-tS)[j, i] sqrt(M_j / M_i): one pass, from the columns to float64 rows
    scale = column_scale[None, :] / row_root[:, None]
    values = np.multiply(np.swapaxes(columns, 1, 2), scale[None], dtype=np.float64)
    if kernel.tol > 0:
        magnitude = np.abs(values)
        np.multiply(values, magnitude >= kernel.tol * magnitude.max(axis=2, keepdims=True),
                    out=values)
        reached = values.any(axis=(0, 1))
        if not reached.all():
            return KernelBlock(rows, cols[reached], np.compress(reached, values, axis=2))
    return KernelBlock(rows, cols, values)


def exact_block(kernel: KernelData, rows: NDArray[np.int64], times: NDArray,
                eig: tuple[NDArray, NDArray] | None = None) -> KernelBlock:
    """Kernel rows of the nodes ``rows`` from the dense eigendecomposition (the oracle):
    ``eig``, else the kernel's, else made for this call."""
    lam, vec = eig or kernel.eig or eigendecomposition(kernel.S)
    cols = np.arange(len(kernel.nodes))
    # exp(-tS)[:, rows] = V diag(exp(-t lam)) V[rows].T
    columns = np.stack([(vec * np.exp(-t * lam)) @ vec[rows].T for t in times])
    return finish(kernel, rows, cols, columns)


def patch_block(kernel: KernelData, work: PatchWork,
                admit: Callable[[Patch, float], bool] | None = None) -> KernelBlock:
    """Kernel rows of a cluster of nodes, over its patch, by ``"chebyshev"`` or
    ``"rational"``; ``admit(patch, halo)``, if given, may refuse a patch (one that leaves a
    partition's exact part, :mod:`.regions`), which raises :class:`.patches.EscapedError`.

    The halo is checked, not assumed (:func:`held`): the rows worth too much at the patch's
    edge, or missing too much of their mass (heat runs further than a Gaussian's tail beside
    long, obtuse triangles), are computed again over a patch whose halo is ``HALO_GROWTH``
    times larger, until every row is held.
    """
    rows, times = work.rows, work.times
    halo = kernel.halo(float(times.max()))
    blocks = []
    while True:
        patch = make_patch(rows, kernel.nodes, kernel.tree, halo)
        if admit is not None and not admit(patch, halo):
            raise EscapedError(f"the patch of {len(rows)} rows at halo {halo:.4g} leaves the "
                          "partition")
        cols, columns, outer = patch_columns(kernel, patch, times, work.method,
                                             work.local_bound)
        kept = held(kernel, rows, outer, cols, columns, times)
        if kept.any():
            blocks.append(finish(kernel, rows[kept], cols, columns[:, :, kept]))
        if kept.all():
            return blocks[0] if len(blocks) == 1 else stacked(blocks)
        # only the rows the patch did not hold are computed again
        rows, halo = rows[~kept], halo * HALO_GROWTH


def patch_columns(kernel: KernelData, patch: Patch, times: NDArray, method: str,
                  local_bound: bool = False
                  ) -> tuple[NDArray[np.int64], NDArray, NDArray[np.bool_]]:
    """Columns ``patch.rows`` of ``exp(-tS)`` on the patch: ``(nodes (P,), (T, P, C),
    outer (P,))``, ``outer`` marking the nodes with a neighbour outside the patch."""
    S = submatrix(kernel, patch.cols)
    outer = np.diff(S.indptr) < kernel.degrees[patch.cols]
    accuracy = kernel.column_accuracy(times)
    if method == "chebyshev":
        # The patch's spectrum lies inside the mesh's (Cauchy interlacing) and is often
        # narrower away from the worst triangles: a tighter bound is a lower degree.
        bound = min(kernel.bound, largest_eigenvalue(S)) if local_bound else kernel.bound
        # Order the patch by hops from the cluster; what no path reaches stays zero.
        levels = hop_levels(S, patch.local_rows)
        reached = np.flatnonzero(levels >= 0)
        order = reached[np.argsort(levels[reached], kind="stable")]
        position = np.empty(len(levels), np.int64)
        position[order] = np.arange(len(order))
        columns = chebyshev_columns(_reordered(S, order, position),
                                    position[patch.local_rows], times, bound, accuracy,
                                    levels[order])
        return patch.cols[order], columns, outer[order]
    if method == "rational":
        # the contour rule's error is about 3.2^-nodes
        nodes = 2 * math.ceil(math.log(1.0 / float(accuracy.min())) / math.log(3.2) / 2)
        return patch.cols, rational_columns(S, patch.local_rows, times, nodes), outer
    raise ValueError(f"unknown method {method!r}")


def _reordered(S: sp.csr_matrix, order: NDArray[np.int64], position: NDArray[np.int64]
               ) -> sp.csr_matrix:
    """``S[order][:, order]`` in canonical form, for ``order`` closed under ``S``'s
    neighbours (the nodes a breadth-first search reached), ``position[order] = 0, 1, ...``:
    its rows taken, their columns renumbered and sorted (no pass over columns)."""
    rows = S[order]
    out = sp.csr_matrix((rows.data, position[rows.indices].astype(rows.indices.dtype),
                         rows.indptr), shape=(len(order), len(order)))
    out.sort_indices()
    return out


def held(kernel: KernelData, rows: NDArray[np.int64], outer: NDArray[np.bool_],
         cols: NDArray[np.int64], columns: NDArray, times: NDArray) -> NDArray[np.bool_]:
    """Which of the nodes ``rows`` the patch holds, at the largest time: those at most
    ``HALO_EDGE * max(tol, accuracy)`` of their peak on the patch's outer layer ``outer``
    (its nodes with a neighbour outside it), each outer entry weighed by the largest mass next
    to its node over its own (``reach_mass``: beyond the patch an entry is the heat density
    times the mass there, and beside a scan's border slivers the next nodes are several times
    heavier), and whose sum misses at most
    ``HALO_LEAK * max(tol, accuracy)`` of one. ``columns`` are ``(T, P, C)`` of
    ``exp(-tS)`` over the patch's nodes ``cols``; returns ``(C,)`` bool.

    Beyond the patch the rows are zero, so an entry's error is bounded by what the row is
    worth at the patch's edge (the maximum principle), and the halo is made for that to be
    about ``tol`` of the peak. Measured at ``t = 10 h²``: on the clean 28k bunny the edge is
    at most 2.5 times ``tol``; beside the face scan's border slivers up to 111 times, and
    those rows were off by up to 38 times ``accuracy`` of their peak. The computed edge can
    understate the true one where the last edges are long, so the mass the row misses is
    checked too: clean meshes' rows miss up to 1.9 times what a Gaussian misses at the halo
    (``tol``); one row of the 1.34M scan missed 5.8e-4 with a quiet edge, and was off by
    6.6e-4 of its peak.
    """
    if not outer.any():
        return np.ones(columns.shape[2], bool)
    # H's row i times sqrt(M_i), over the patch
    values = columns[int(np.argmax(times))] * np.sqrt(kernel.node_mass[cols])[:, None]
    # the largest magnitudes by two reductions (no array of magnitudes)
    peak = np.maximum(values.max(axis=0), -values.min(axis=0))
    limit = max(kernel.tol, kernel.accuracy)
    # Beyond the patch a row's entry is its heat density there times the node's mass: at most
    # the outer layer's density times the largest mass next to it, which beside a scan's
    # border slivers is several times the outer node's own.
    edge_nodes = cols[outer]
    beyond = np.abs(values[outer]) * (kernel.reach_mass[edge_nodes]
                                      / kernel.node_mass[edge_nodes])[:, None]
    edge = beyond.max(axis=0) <= HALO_EDGE * limit * peak
    # the row's kernel mass beyond the patch: what its sum misses of one
    sums = values.sum(axis=0, dtype=np.float64) / np.sqrt(kernel.node_mass[rows])
    return edge & (np.abs(sums - 1.0) <= HALO_LEAK * limit)


def stacked(blocks: list[KernelBlock]) -> KernelBlock:
    """One block of the rows of several, over the union of their columns."""
    cols = np.unique(np.concatenate([block.cols for block in blocks]))
    values = np.zeros((blocks[0].values.shape[0], sum(len(b.rows) for b in blocks), len(cols)))
    start = 0
    for block in blocks:
        values[:, start:start + len(block.rows), np.searchsorted(cols, block.cols)] = \
            block.values
        start += len(block.rows)
    return KernelBlock(np.concatenate([block.rows for block in blocks]), cols, values)


def diffusion_method(bound: float, times: NDArray) -> str:
    """How whole signals are diffused for these times: ``"chebyshev"`` (one recursion shared
    by every column and time) unless its degree passes :data:`MAX_DIFFUSION_DEGREE` (a wide
    spectrum), then ``"rational"`` (one sparse LU per quadrature node, whatever the
    spectrum)."""
    degree = chebyshev_degree(times, bound, DIFFUSION_ACCURACY)
    return "chebyshev" if degree <= MAX_DIFFUSION_DEGREE else "rational"


def diffuse_nodes(kernel: KernelData, flat: NDArray, times: NDArray, method: str | None,
                  progress: Callable[[int, int], None] | None = None) -> NDArray:
    """``(T, K, C)``: the nodes' values ``(K, C)`` diffused for every time."""
    method = method or diffusion_method(kernel.bound, times)
    root = np.sqrt(kernel.node_mass)[:, None]
    if method == "chebyshev":
        columns = chebyshev_apply(kernel.S, root * flat, times, kernel.bound,
                                  accuracy=DIFFUSION_ACCURACY, progress=progress)
    elif method == "rational":
        columns = rational_apply(kernel.S, root * flat, times, DIFFUSION_NODES, progress)
    else:
        raise ValueError(f"method must be chebyshev or rational, got {method!r}")
    return columns / root[None]


def kernel_block(kernel: KernelData, work: PatchWork) -> KernelBlock:
    """:func:`patch_block` as a pool's task (``map_patches``' signature)."""
    return patch_block(kernel, work)
