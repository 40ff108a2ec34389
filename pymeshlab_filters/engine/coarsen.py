"""Stiff-mode aggregation: the same surface's operator without the modes a sliver adds.

A sliver, a pair of nearly coincident vertices or a cluster of tiny triangles makes an edge
whose two-vertex mode ``w_ij (1/M_i + 1/M_j)`` is far above the rest of the spectrum of
``M^-1 L``. Those modes decay within ``1/λ``, long before any heat time the filter uses, but
they set the spectral bound, and with it the Chebyshev degree (``sqrt(t λmax)``): on the
bundled textured bunny ``λmax h²`` is 2,887 with cotangent weights and 57 with intrinsic
Delaunay ones, against 21.6 on the clean 28k bunny.

Merging the two ends of every such edge into one node (mass ``M_i + M_j``, Galerkin operator
``Pᵀ L P`` with ``P`` the piecewise-constant prolongation) removes the fast mode and keeps the
slow ones: a node's value is what its vertices share once the fast mode has decayed. Galerkin's
weights alone are too stiff where merges line up: a chain merged in pairs keeps its weight
``w`` over twice the length, so heat runs twice as fast along it (a CAD export's long strips,
whose every short edge is stiff: R² 0.093 off the remesh instead of 0.009 on a torus in
strips, ``tests/test_poor_meshes.py``). A weight out of a node merged in a round is therefore
put in series with half the merged edge's resistance ``1 / w_ij`` at each end, in the share
``cos²`` of the angle between the two edges (an edge across the merged one keeps its length
and its weight): the chain's ``w/2``, and variance ``2t`` along a squeezed lattice to 5%
(Galerkin's: 2.4 times; ``tests/test_heat.py``). Rows still sum to zero. Rounds
of greedy pairwise matching, stiffest edges first, run until no edge that may merge (short,
or with an end of small mass: see :func:`aggregate_stiff`) is stiffer than ``limit`` times
the median edge. Measured with intrinsic Delaunay weights: the stiffest edge
of clean meshes is 2.9 (bone) to 7.9 (the 28k bunny) times the median, and 8 of the bunny's
28,088 vertices merge, one of the airplane's 5,400, none of the bone's, 57 of the face scan's
85,182 (slivers on its border: 4% of the median mass, its top mode, λmax h² 73 to 18); on
the textured bunny 708 of 5,051 merge, ``λmax h²`` falls from 57 to 19 and ``R²`` (exact
kernels, normals, k = 1, t = 10 h²) moves by 3.5% (relative L2); on the bunny decimated
without quality constraints, whose R² differs from the good bunny's by 3.1%, merging made
that 3.2% (measured with a small mass of 0.25 of the median; 0.35 since, see
:data:`SMALL_MASS`).

A row of the kernel at vertex ``i`` is then its node's row, shared among the node's vertices
by mass: ``H[i, j] = Hc[a(i), a(j)] M_j / Mc[a(j)]``. Rows still sum to one and the heat
still conserves ``Σ M u``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

# Edges stiffer than this many times the median edge are merged (see the module's figures).
STIFFNESS_LIMIT = 4.0
# ... if they are shorter than this share of the spacing, sqrt(median vertex mass).
SHORT_EDGE = 0.7
# ... or if one end's mass is under this share of the median. A height field cut in long
# fans has its top modes (λmax h² 47) at vertices of 0.24 to 0.27 of the median mass beside
# ones of 6 to 7 times: at 0.35 (instead of 0.25) 19 of its 14,400 vertices merge, λmax h²
# is 30 and its Chebyshev degree 62 instead of 78; the clean bunny and the face scan merge
# what they did (10 and none), the textured bunny 708 instead of 701.
SMALL_MASS = 0.35
MAX_ROUNDS = 16


@dataclass(frozen=True)
class Aggregation:
    """Vertices grouped into nodes, and the operator on the nodes.

    Attributes
    ----------
    label : (N,) int, the node of each vertex
    L : (C, C) scipy.sparse.csr_matrix, ``Pᵀ L P``
    M : (C,) float, the nodes' masses
    vertex_mass : (N,) float, the vertices' masses
    """

    label: NDArray[np.int64]
    L: sp.csr_matrix
    M: NDArray[np.float64]
    vertex_mass: NDArray[np.float64]

    @property
    def merged(self) -> bool:
        """Whether any vertices were merged (else the nodes are the vertices)."""
        return len(self.M) < len(self.label)

    def restrict(self, u: NDArray) -> NDArray:
        """Mass-weighted mean of ``(N, ...)`` values over each node: ``(C, ...)``."""
        if not self.merged:
            return u
        weights = self.vertex_mass.reshape((-1,) + (1,) * (u.ndim - 1))
        total = np.zeros((len(self.M), *u.shape[1:]), dtype=np.result_type(u, np.float64))
        np.add.at(total, self.label, weights * u)
        return total / self.M.reshape((-1,) + (1,) * (u.ndim - 1))

    def lift(self, values: NDArray, axis: int = 0) -> NDArray:
        """Node values ``(..., C, ...)`` given to the vertices: ``(..., N, ...)``."""
        return values if not self.merged else np.take(values, self.label, axis=axis)

    def centroids(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """The nodes' mass-weighted centroids, ``(C, 3)``."""
        return self.restrict(points)

    def members(self, nodes: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The vertices of ``nodes``, and for each the position of its node in ``nodes``.

        Returns
        -------
        vertices : (V,) int
        position : (V,) int, ``label[vertices] == nodes[position]``
        """
        if not self.merged:
            return nodes, np.arange(len(nodes))
        order, starts = self._by_node
        counts = starts[nodes + 1] - starts[nodes]
        position = np.repeat(np.arange(len(nodes)), counts)
        offset = np.arange(len(position)) - np.repeat(np.cumsum(counts) - counts, counts)
        return order[starts[nodes][position] + offset], position

    def first_members(self) -> NDArray[np.int64]:
        """Each node's smallest vertex, ``(C,)``: its name whatever the nodes' numbering."""
        if not self.merged:
            return np.arange(len(self.M))
        first = np.full(len(self.M), len(self.label), np.int64)
        np.minimum.at(first, self.label, np.arange(len(self.label)))
        return first

    def start_vector(self) -> NDArray[np.float64]:
        """Lanczos's seeded start vector on the nodes, ``(C,)``, keyed by each node's first
        vertex: the same values on a partition's nodes as on the whole mesh's."""
        return np.random.default_rng(0).uniform(0.5, 1.5, len(self.label))[
            self.first_members()]

    @cached_property
    def _by_node(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The vertices sorted by node, and where each node's run starts."""
        order = np.argsort(self.label, kind="stable")
        starts = np.concatenate([[0], np.cumsum(np.bincount(self.label, minlength=len(self.M)))])
        return order, starts


def aggregate_stiff(L: sp.spmatrix, M: NDArray[np.float64], points: NDArray[np.float64],
                    limit: float = STIFFNESS_LIMIT, *,
                    medians: tuple[float, float] | None = None,
                    soften: bool | None = None) -> Aggregation:
    """Merge the ends of every stiff edge (``limit`` times the median edge) that is short or
    has an end of small mass.

    Short: under :data:`SHORT_EDGE` times the spacing ``sqrt(median M)`` (a regular grid's;
    long spokes of fans do not change it). Small mass: under :data:`SMALL_MASS` times the
    median (a vertex whose only faces are slivers, as on scan borders). A stiff edge of
    ordinary length between ordinary vertices gets its weight from a tiny angle (a needle or
    a fan of the cotangent Laplacian), not from two points that heat equalizes at once, and
    merging it would coarsen the surface.

    The nodes' operator ``Pᵀ L P`` is carried through the rounds on a list of edges and the
    diagonal: a round relabels the edges, folds those inside a node into its diagonal and
    sums the ones that now join the same two nodes, only at nodes that grew (2.2 to 3.1 times
    faster than a sparse triple product per round on the bundled and poor meshes, the same
    nodes).

    Parameters
    ----------
    L : (N, N) scipy.sparse, symmetric, rows summing to zero
    M : (N,) float, positive
    points : (N, 3) float
    limit : float > 1; ``inf`` merges nothing
    medians : (median edge stiffness, median mass), optional: the whole mesh's, for a
        partition of it (:mod:`.regions`); by default ``L``'s and ``M``'s own
    soften : bool, optional, whether merged nodes' weights are softened (the whole mesh's
        answer, for a partition); by default, where no weight of ``L`` is negative

    Returns
    -------
    Aggregation
    """
    if not limit > 1:
        raise ValueError(f"limit must be greater than 1, got {limit}")
    L = sp.csr_matrix(L, dtype=np.float64)
    M = np.asarray(M, dtype=np.float64)
    label = np.arange(len(M))
    W = -sp.triu(L, k=1).tocoo()
    i, j, weight = W.row.astype(np.int64), W.col.astype(np.int64), W.data
    stiffness = weight * (1 / M[i] + 1 / M[j])
    positive = stiffness[stiffness > 0]
    if positive.size == 0 or not np.isfinite(limit):
        return Aggregation(label, L, M, M)
    median_stiffness, typical = medians or (float(np.median(positive)), float(np.median(M)))
    threshold = limit * median_stiffness
    short = SHORT_EDGE * math.sqrt(typical)
    # the nodes' graph as edges i < j with weights w = -L_ij, and the diagonal: Pᵀ L P is
    # carried on them, an edge's weight summed where merged edges meet
    diagonal = L.diagonal()
    # softening keeps a Laplacian of positive weights positive semi-definite; one with
    # negative weights (cotan's on obtuse triangles) is merged as Galerkin merges it
    soften = bool((weight >= 0).all()) if soften is None else soften
    Mc, centers, merged = M, points, False
    for _ in range(MAX_ROUNDS):
        stiff = np.flatnonzero(stiffness > threshold)
        stiff = stiff[(np.linalg.norm(centers[i[stiff]] - centers[j[stiff]], axis=1) < short)
                      | (np.minimum(Mc[i[stiff]], Mc[j[stiff]]) < SMALL_MASS * typical)]
        if stiff.size == 0:
            break
        # stiffest first; ties in the order of the rows (as a sparse matrix lists them)
        stiff = stiff[np.lexsort((j[stiff], i[stiff], -stiffness[stiff]))]
        node, inner = _match(i, j, weight, stiff, len(Mc))
        if soften:
            weight, diagonal = _softened(i, j, weight, diagonal, node, inner, centers)
        count = int(node.max()) + 1
        mass = np.bincount(node, weights=Mc, minlength=count)
        centers = np.stack([np.bincount(node, weights=Mc * centers[:, k], minlength=count)
                            for k in range(3)], axis=1) / mass[:, None]
        i, j = node[i], node[j]
        inside = i == j
        diagonal = np.bincount(node, weights=diagonal, minlength=count) - 2 * np.bincount(
            i[inside], weights=weight[inside], minlength=count)
        keep = ~inside
        i, j, weight = i[keep], j[keep], weight[keep]
        # only edges at a merged node can now be repeated: those are summed
        size = np.bincount(node, minlength=count)
        grown = size[i] + size[j] > 2
        if grown.any():
            a, b = np.minimum(i[grown], j[grown]), np.maximum(i[grown], j[grown])
            pairs, where = np.unique(a * count + b, return_inverse=True)
            summed = np.bincount(where.ravel(), weights=weight[grown])
            i = np.concatenate([i[~grown], pairs // count])
            j = np.concatenate([j[~grown], pairs % count])
            weight = np.concatenate([weight[~grown], summed])
        Mc = mass
        label = node[label]
        merged = True
        stiffness = weight * (1 / Mc[i] + 1 / Mc[j])
    if merged:
        n = len(Mc)
        L = sp.csr_matrix((np.concatenate([-weight, -weight, diagonal]),
                           (np.concatenate([i, j, np.arange(n)]),
                            np.concatenate([j, i, np.arange(n)]))), shape=(n, n))
        L.eliminate_zeros()
    return Aggregation(label, L, Mc, M)


def _softened(i: NDArray[np.int64], j: NDArray[np.int64], weight: NDArray[np.float64],
              diagonal: NDArray[np.float64], node: NDArray[np.int64],
              inner: NDArray[np.float64], centers: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The edges' weights after a round's matching (``node``, each vertex's matched edge's
    weight ``inner``), softened in series with the merged edges, and the diagonal that keeps
    the rows' sums."""
    n = len(diagonal)
    # an edge out of a node made in this round runs in series with half the merged
    # edge's resistance at each end, in the share of it along the merged edge (a chain
    # merged in pairs: w/2 over twice the length, not Galerkin's w, which would diffuse
    # twice as fast along it; an edge across the merged one keeps its length, and w)
    partner = _partner(node, n)
    along = centers[partner] - centers
    span = np.linalg.norm(along, axis=1)
    along = along / np.where(span > 0, span, 1.0)[:, None]
    resistance = np.where(inner > 0, 1.0 / np.where(inner > 0, inner, 1.0), 0.0)
    direction = centers[j] - centers[i]
    direction /= np.maximum(np.linalg.norm(direction, axis=1), 1e-300)[:, None]
    series = 0.5 * (resistance[i] * np.einsum("ij,ij->i", direction, along[i]) ** 2
                    + resistance[j] * np.einsum("ij,ij->i", direction, along[j]) ** 2)
    softened = weight / (1.0 + weight * series)  # weights are not negative here
    diagonal = diagonal - (np.bincount(i, weight - softened, n)
                           + np.bincount(j, weight - softened, n))
    return softened, diagonal


def _partner(node: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """Each of ``n`` vertices' partner in its new node of two (itself if alone)."""
    order = np.argsort(node, kind="stable")
    partner = np.arange(n)
    first, second = order[:-1], order[1:]
    pair = node[first] == node[second]
    partner[first[pair]] = second[pair]
    partner[second[pair]] = first[pair]
    return partner


def _match(i: NDArray[np.int64], j: NDArray[np.int64], weight: NDArray[np.float64],
           edges: NDArray[np.int64], n: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Greedy matching over ``edges`` in the given order: each vertex's new node number, and
    each vertex's matched edge's weight (0 if unmatched)."""
    partner = np.arange(n)
    taken = np.zeros(n, bool)
    inner = np.zeros(n)
    for a, b, w in zip(i[edges].tolist(), j[edges].tolist(), weight[edges].tolist(),
                       strict=True):
        if not (taken[a] or taken[b]):
            taken[a] = taken[b] = True
            partner[b] = a
            inner[a] = inner[b] = w
    return np.unique(partner, return_inverse=True)[1].astype(np.int64), inner
