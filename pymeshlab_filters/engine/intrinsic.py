"""The intrinsic Delaunay Laplacian of a mesh's tufted cover, by rounds of simultaneous flips.

This is the Laplacian of Sharp & Crane, "A Laplacian for Nonmanifold Triangle Meshes" (SGP
2020), as robust-laplacian builds it (geometry-central's ``buildTuftedLaplacian``): edge
lengths mollified (every length grows by the least ``ε`` that gives each triangle a margin of
``mollify_factor`` times the mean edge in its triangle inequalities), the cover made of two
copies of every face, front and back, glued along the mesh's edges (an edge of one face
joins its own two copies; an edge of two faces oriented alike joins the two fronts and the
two backs, of two faces oriented against each other each front to the other's back), its edges
flipped until every one is Delaunay (``cot α + cot β ≥ -2e-6``), then the cotangent weights
and a third of the face areas of the cover, halved.

robust-laplacian flips one edge at a time from a queue, in C++: 193 ms on the 24k-vertex
bunny decimated without quality constraints, 480 ms on the 85k face scan. Here each round
flips, at once, every non-Delaunay edge that is the most negative of the edges to flip in
both its faces (no two flips share a face), and the next round checks the edges around the
flipped ones: 61 and 226 ms (``python benchmarks/intrinsic.py``). The intrinsic Delaunay
triangulation is unique but where four points are cocircular; there either diagonal is
Delaunay, with the same weights (the diagonal's is zero), and only the lumped masses of the
four corners depend on the one taken (a height field's grid cut in fans: half a vertex's
mass at most). A mesh with an edge of more than two faces is left to robust-laplacian,
which orders the faces around it by angle.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .geometry import stiffness_from_weights

# geometry-central's flipToDelaunay tolerance: an edge is flipped when its cotangent weight,
# (cot α + cot β) / 2, is below -DELAUNAY_EPS.
DELAUNAY_EPS = 1e-6
# Rounds before the flips give up (measured: 2 to 7 on the bundled and poor meshes, 15 on
# a height field cut in long fans).
MAX_ROUNDS = 10_000


def tufted_laplacian(points: NDArray[np.float64], tris: NDArray[np.int64],
                     mollify_factor: float = 1e-5, epsilon: float | None = None
                     ) -> tuple[sp.csr_matrix, NDArray[np.float64]] | None:
    """The intrinsic Delaunay Laplacian of a mesh's tufted cover (see the module).

    Parameters
    ----------
    points : (N, 3) float
    tris : (F, 3) int, no repeated vertex in a face
    mollify_factor : float >= 0, relative to the mean edge length
    epsilon : float, optional, the length every edge grows by, given (a partition's: the
        whole mesh's :func:`mollification`) instead of found from ``tris``

    Returns
    -------
    (L, M) : (N, N) scipy.sparse.csr_matrix and (N,) float, as
        ``robust_laplacian.mesh_laplacian`` gives them, L exactly symmetric; or None where
        an edge has more than two faces
    """
    n = len(points)
    cover = _Cover(points, tris, mollify_factor, epsilon)
    if cover.nonmanifold:
        return None
    try:
        cover.flip_to_delaunay()
    except RuntimeError:  # never seen; robust-laplacian's queue then has the last word
        return None
    vertex, length = cover.vertex, cover.length.reshape(-1, 3)
    area = _area(length)
    weight = _half_weights(length, area).ravel()
    # the cover's weights, halved: each halfedge's half of its edge's weight, over two
    stiffness = stiffness_from_weights(vertex.ravel(), np.roll(vertex, -1, axis=1).ravel(),
                                       0.5 * weight, n)
    mass = np.bincount(vertex.ravel(), weights=np.repeat(area / 6.0, 3), minlength=n)
    return stiffness, mass


def mollification(lengths: NDArray[np.float64], edges: NDArray[np.float64],
                  mollify_factor: float) -> float:
    """geometry-central's ``mollifyIntrinsic``: the length ``ε`` added to every edge so that
    each face's triangle inequalities hold with a margin of ``mollify_factor`` times the mean
    edge; from the faces' lengths ``(F, 3)`` and every edge's once ``(E,)``."""
    delta = mollify_factor * float(edges.mean())
    return max(0.0, float((2 * lengths.max(axis=1) - lengths.sum(axis=1)).max()) + delta)


class NonManifoldError(ValueError):
    """A mesh has an edge of more than two faces, which a partition's intrinsic Delaunay
    Laplacian cannot be made for (:func:`whole_mollification`)."""


def whole_mollification(points: NDArray[np.float64], faces: NDArray[np.int64],
                        mollify_factor: float = 1e-5) -> float:
    """:func:`mollification` of a whole mesh (``(N, 3)``, ``(F, 3)``), as
    :func:`tufted_laplacian` finds it, for its partitions (:mod:`.partitions`).

    Raises NonManifoldError where an edge has more than two faces (the tufted cover is then
    not the one used).
    """
    faces = np.asarray(faces, dtype=np.int64)   # the edges' keys below are i * N + j
    step = points[np.roll(faces, -1, axis=1)] - points[faces]
    lengths = np.sqrt(np.einsum("fkd,fkd->fk", step, step))
    edges = np.sort(np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2),
                    axis=1)
    keys, count = np.unique(edges[:, 0] * len(points) + edges[:, 1], return_counts=True)
    if (count > 2).any():
        raise NonManifoldError("a partitioned robust Laplacian needs a mesh whose edges have "
                               f"at most two faces; {int((count > 2).sum())} have more")
    along = points[keys % len(points)] - points[keys // len(points)]
    return mollification(lengths, np.sqrt(np.einsum("ij,ij->i", along, along)),
                         mollify_factor)


def _half_weights(length: NDArray[np.float64], area: NDArray[np.float64]
                  ) -> NDArray[np.float64]:
    """``(F, 3)``: each halfedge's cot of its opposite corner, over two, from the faces'
    lengths ``(F, 3)`` (halfedge ``k`` first) and areas ``(F,)``."""
    return _half_weight(length, np.roll(length, -1, axis=1), np.roll(length, -2, axis=1),
                        area[:, None])


def _half_weight(own: NDArray[np.float64], following: NDArray[np.float64],
                 opposite: NDArray[np.float64], area: NDArray[np.float64]
                 ) -> NDArray[np.float64]:
    """Half the cotangent of the corner opposite a halfedge of length ``own``, from its
    face's two other lengths (the next halfedge's first) and area; any matching shapes."""
    return (following**2 + opposite**2 - own**2) / (8.0 * area)


def _area(length: NDArray[np.float64]) -> NDArray[np.float64]:
    """Heron's formula on each row's three lengths (geometry-central's ``triangleArea``)."""
    s = 0.5 * length.sum(axis=1)
    return np.sqrt(np.maximum(0.0, s * (s - length[:, 0]) * (s - length[:, 1])
                              * (s - length[:, 2])))


class _Cover:
    """The tufted cover as halfedges: face ``f`` holds halfedges ``3f, 3f+1, 3f+2``, halfedge
    ``3f+k`` runs from ``vertex[f, k]`` to ``vertex[f, k+1]``; faces ``F + f`` are the backs."""

    def __init__(self, points: NDArray[np.float64], tris: NDArray[np.int64],
                 mollify_factor: float, epsilon: float | None = None) -> None:
        count = len(tris)
        tail = tris.ravel()
        head = np.roll(tris, -1, axis=1).ravel()
        key = np.minimum(tail, head) * len(points) + np.maximum(tail, head)
        order = np.argsort(key, kind="stable")
        sorted_key = key[order]
        starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
        faces_at = np.diff(np.r_[starts, len(key)])
        self.nonmanifold = bool((faces_at > 2).any())
        if self.nonmanifold:
            return
        step = points[head] - points[tail]
        front = np.sqrt(np.einsum("ij,ij->i", step, step))
        if epsilon is None:
            epsilon = mollification(front.reshape(-1, 3), front[order[starts]], mollify_factor)
        front = front + epsilon
        # the back of face f is (v0, v2, v1): its halfedge 2 - k runs along front k, reversed
        halfedges = np.arange(3 * count)
        back = 3 * count + 3 * (halfedges // 3) + 2 - halfedges % 3
        twin = np.empty(6 * count, np.int64)
        one = order[starts[faces_at == 1]]
        twin[one], twin[back[one]] = back[one], one
        pair = starts[faces_at == 2]
        first, second = order[pair], order[pair + 1]
        # faces oriented alike run along their edge in opposite directions: front joins front
        # and back joins back; else each front joins the other's back
        agree = tail[first] == head[second]
        for a, b in ((first[agree], second[agree]), (back[first[agree]], back[second[agree]]),
                     (first[~agree], back[second[~agree]]),
                     (back[first[~agree]], second[~agree])):
            twin[a], twin[b] = b, a
        self.twin = twin
        self.vertex = np.concatenate([tris, tris[:, [0, 2, 1]]]).astype(np.int64)
        self.length = np.empty(6 * count)
        self.length[:3 * count] = front
        self.length[back] = front
        # a map of halfedges, the identity between uses (where _flip moves them; the first
        # entry of each edge in flip_to_delaunay's next check)
        self._where = np.arange(6 * count)

    def _weights(self, h: NDArray[np.int64]) -> NDArray[np.float64]:
        """``(cot α + cot β) / 2`` of the edges of halfedges ``h``."""
        total = np.zeros(len(h))
        for side in (h, self.twin[h]):
            base = side - side % 3
            own = self.length[side]
            following = self.length[base + (side + 1) % 3]
            opposite = self.length[base + (side + 2) % 3]
            total += _half_weight(own, following, opposite,
                                  _area(np.stack([own, following, opposite], axis=1)))
        return total

    def flip_to_delaunay(self) -> int:
        """Flip edges until all are Delaunay; returns the rounds taken."""
        everything = np.arange(len(self.twin))
        check = everything[everything < self.twin]
        length = self.length.reshape(-1, 3)
        half = _half_weights(length, _area(length)).ravel()
        weight = half[check] + half[self.twin[check]]
        best = np.full(len(self.vertex), -1, np.int64)
        for rounds in range(MAX_ROUNDS):
            if rounds:
                weight = self._weights(check)
            bad = (weight < -DELAUNAY_EPS) & (check // 3 != self.twin[check] // 3)
            h, weight = check[bad], weight[bad]
            if not h.size:
                return rounds + 1
            # the most negative edge of each face flips; no two flips share a face
            priority = np.empty(len(h), np.int64)
            priority[np.argsort(weight, kind="stable")] = np.arange(len(h))[::-1]
            f, g = h // 3, self.twin[h] // 3
            np.maximum.at(best, f, priority)
            np.maximum.at(best, g, priority)
            chosen = (best[f] == priority) & (best[g] == priority)
            best[f] = best[g] = -1
            waiting = h[~chosen]
            moved = self._flip(h[chosen])
            check = np.concatenate([waiting, moved])
            check = np.minimum(check, self.twin[check])
            # each edge once: the first of its entries
            order = np.arange(len(check))
            self._where[check] = order
            check = check[self._where[check] == order]
            self._where[check] = check
            if not check.size:
                return rounds + 1
        raise RuntimeError(f"intrinsic Delaunay flips did not end in {MAX_ROUNDS} rounds")

    def _flip(self, h: NDArray[np.int64]) -> NDArray[np.int64]:
        """Flip the edges of halfedges ``h`` (no two in one face); returns the halfedges of
        the flipped quads' sides, where they now are."""
        t = self.twin[h]
        f, g = h // 3, t // 3
        hn, hp = 3 * f + (h + 1) % 3, 3 * f + (h + 2) % 3
        tn, tp = 3 * g + (t + 1) % 3, 3 * g + (t + 2) % 3
        ab, bc, ca = self.length[h], self.length[hn], self.length[hp]
        ad, db = self.length[tn], self.length[tp]
        # the quad laid out with a at the origin and b on the x axis, c above and d below
        x_c = (ab**2 + ca**2 - bc**2) / (2 * ab)
        x_d = (ab**2 + ad**2 - db**2) / (2 * ab)
        y_c = 2 * _area(np.stack([ab, bc, ca], axis=1)) / ab
        y_d = -2 * _area(np.stack([ab, db, ad], axis=1)) / ab
        diagonal = np.hypot(x_c - x_d, y_c - y_d)
        finite = np.isfinite(diagonal)
        if not finite.all():  # geometry-central leaves such an edge as it is
            h, t, f, g, hn, hp, tn, tp, diagonal = (
                a[finite] for a in (h, t, f, g, hn, hp, tn, tp, diagonal))
        a, b = self.vertex[f, h % 3], self.vertex[f, (h + 1) % 3]
        c, d = self.vertex[f, (h + 2) % 3], self.vertex[g, (t + 2) % 3]
        # f becomes (d, c, a): d→c, c→a (was hp), a→d (was tn); g becomes (c, d, b): c→d,
        # d→b (was tp), b→c (was hn)
        old = np.concatenate([hp, tn, tp, hn])
        new = np.concatenate([3 * f + 1, 3 * f + 2, 3 * g + 1, 3 * g + 2])
        lengths = self.length[old]
        partner = self.twin[old]
        self._where[old] = new
        partner = self._where[partner]
        self._where[old] = old
        self.twin[new] = partner
        self.twin[partner] = new
        self.twin[3 * f], self.twin[3 * g] = 3 * g, 3 * f
        self.length[new] = lengths
        self.length[3 * f] = self.length[3 * g] = diagonal
        self.vertex[f] = np.stack([d, c, a], axis=1)
        self.vertex[g] = np.stack([c, d, b], axis=1)
        return new
