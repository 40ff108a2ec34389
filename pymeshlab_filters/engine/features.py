"""Sharp features from the filter's response: which vertices lie on a crease, and the crease
lines, as Canny's detector finds edges in images, then located on the surfaces that meet there.

1. Strength: ``R²`` of the normal field (centered: no answer to constant normals, at borders
   either), per scale ``t``; several scales are made comparable by dividing each by its own
   high threshold, and a vertex takes the scale where it is strongest, with that scale's
   direction of change.
2. Non-maximum suppression across the crease: a vertex survives if no neighbour lying along
   the direction of change (the cosine of the angle to it over :data:`CONE`) is stronger.
3. Hysteresis: the high threshold is Otsu's on ``log R²`` (scale-free: it splits the two
   populations, flat and crease, whatever the units), but at least the ``R²`` of a crease of
   :data:`CLEAR_ANGLE` degrees (:func:`crease_r2`); survivors above ``high / RATIO`` that
   connect, through neighbours within :data:`CONNECT` spacings, to one above ``high`` form
   ridges; ridges of fewer than :data:`MIN_POINTS` points are dropped.
4. Location (:func:`.location.locate_creases`): ``R²`` is flat across a crease over about
   ``±2`` spacings at ``t = h²``, so the ridge wanders within that band. Each vertex above the
   low threshold fits two planes to its nearest neighbours (split first by their normals,
   then each point to the nearer plane, as k-planes clustering does); it is on the crease
   where the planes meet at :data:`CLEAR_ANGLE` or more, close to it, each holding enough of
   the neighbours and fitting them better than one quadric. That is one row of points along
   each crease, the benchmarks' convention. Shallower creases, down to ``min_angle``, and
   the vertices above the low threshold of a floor at ``min_angle``'s ``R²``, are labelled
   where a height field whose slope may jump at the planes' intersection jumps there by
   ``min_angle`` or more, significantly for the noise of its own fit: on clean clouds a 16°
   ridge is found and the line where a fillet meets a face is not; with noise neither is.
5. Labels: the located vertices. Lines: their minimum spanning tree (neighbours within
   :data:`CONNECT` spacings) cut into chains at its ends and forks; chains shorter than
   ``min_length`` spacings are dropped.
6. Corners (given the normals): ridge points where the crease tangents around them span two
   directions.

The constants of steps 1–5 were fitted on the 7 point clouds of the PCEDNet benchmark sample
and on generated CAD parts (``benchmarks/features.py``), and on nothing else; the benchmark
has no corner labels, so the corner constants come from a generated cube (corners 0.71,
elsewhere under 0.04 at the 99th percentile).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from .location import locate_creases

NEIGHBOURS = 40   # the neighbourhood of the suppression and of the ridges' links
CONE = 0.9        # cosine: a neighbour within ~26° of the direction of change is "across"
RATIO = 1.5       # low threshold = high / RATIO
CONNECT = 3.0     # ridge points link within this many spacings
MIN_POINTS = 5    # fewer ridge points is noise, not a crease
MIN_LENGTH = 4.0  # lines shorter than this many spacings are fragments
CORNER_RADIUS = 4.0  # spacings: the ridge neighbourhood whose crease directions are compared
CORNER_RATIO = 0.25  # second over first eigenvalue of the crease tangents' tensor at a corner
FLOOR = 1e-12     # R² below this fraction of the largest is no response at all
CHUNK = 65536     # points whose neighbourhoods are held at once
MIN_ANGLE = 12.0  # degrees: a shallower crease is not a sharp feature
# degrees: a crease this sharp is told from a smooth surface by its planes; a shallower one
# must also show a kink out of the noise (location.locate_creases' shallow test). A CAD
# tessellation's edges (mesh_creases) are sharp from this angle.
CLEAR_ANGLE = 20.0
# R² of a straight 90° crease at its vertices (k = 1, centered, any t): the median over the
# crease of a scanned cube (0.101) and of a subdivided box mesh (0.128)
CREASE_90 = 0.115


@dataclass
class Features:
    """What :func:`sharp_features` found, for ``N`` vertices.

    ``label (N,) bool``: on a sharp feature, one row of points along each crease located by
    the planes that meet there (:func:`locate_creases`); ``ridge (N,) bool``: the ridge of the
    response, before location (within about two spacings of the crease);
    ``corner (N,) bool``: ridge points where creases of different directions meet (all False
    without normals);
    ``strength (N,)``: the scale-normalised ``R²`` (1 at the high threshold); ``scale (N,)
    int``: the index of the scale each vertex took; ``lines``: polylines, each an array of
    vertex indices in order; ``spacing``: the median distance to the nearest neighbour.
    """

    label: NDArray[np.bool_]
    ridge: NDArray[np.bool_]
    corner: NDArray[np.bool_]
    strength: NDArray[np.float64]
    scale: NDArray[np.int64]
    spacing: float
    lines: list[NDArray[np.int64]] = field(default_factory=list)


def otsu(values: NDArray[np.float64]) -> float:
    """Otsu's threshold of a sample: the split that maximises the between-class variance,
    sought above the median (sharp features are the minority of a surface)."""
    x = np.sort(values[np.isfinite(values)])
    n = x.size
    if n < 8 or x[-1] == x[0]:
        return float(x[-1]) if n else 0.0
    split = np.arange(n // 2, n - 4)
    if split.size == 0:  # 8 or 9 values: no split above the median leaves 4 above it
        return float(x[-1])
    total = np.cumsum(x)
    w0 = (split + 1) / n
    m0 = total[split] / (split + 1)
    m1 = (total[-1] - total[split]) / (n - split - 1)
    return float(x[split[np.argmax(w0 * (1 - w0) * (m0 - m1) ** 2)]])


def crease_r2(angle: float) -> float:
    """``R²`` of the normal field (k = 1, centered) on a straight crease of dihedral ``angle``
    degrees: :data:`CREASE_90` scaled by the squared change of the normal,
    ``(2 sin(angle / 2))²``."""
    return CREASE_90 * (np.sin(np.radians(angle) / 2) / np.sin(np.radians(45.0))) ** 2


def sharp_features(points: ArrayLike, r2: ArrayLike, directions: ArrayLike, *,
                   normals: ArrayLike | None = None, min_length: float = MIN_LENGTH,
                   min_angle: float = MIN_ANGLE, neighbours: int = NEIGHBOURS) -> Features:
    """Label the vertices on sharp features and trace the crease lines.

    Parameters
    ----------
    points : (N, 3) float, vertices or points
    r2 : (T, N) or (N,) float, ``R²`` of the normal field at each scale (k = 1)
    directions : (T, N, 3) or (N, 3) float, the direction of change at each scale (see
        :func:`pymeshlab_filters.engine.direction`)
    normals : (N, 3) float, optional, unit normals: with them, corners are labelled where
        the crease tangents ``normal × direction`` of the ridge points within
        :data:`CORNER_RADIUS` spacings span two directions (the second eigenvalue of their
        tensor over the first at least :data:`CORNER_RATIO`; 0 along a straight crease)
    min_length : float, lines shorter than this many spacings are dropped
    min_angle : float, degrees: creases shallower than this are not features (a faceted
        cylinder's 6° creases stay out). The high threshold is at least the ``R²`` of a
        crease of ``max(min_angle, CLEAR_ANGLE)``. Under :data:`CLEAR_ANGLE`, the points
        that only a floor at ``min_angle``'s ``R²`` makes candidates, and those whose planes
        meet at under :data:`CLEAR_ANGLE`, are labelled only where their kink stands out of
        the noise around them (``locate_creases``' ``kink_angle``): on clean clouds a 16°
        ridge, not the line where a fillet meets a face
    neighbours : int, the neighbourhood of the suppression and of the links

    Returns
    -------
    Features
    """
    points = np.asarray(points, dtype=np.float64)
    r2 = np.atleast_2d(np.asarray(r2, dtype=np.float64))
    directions = np.asarray(directions, dtype=np.float64)
    if directions.ndim == 2:
        directions = directions[None]
    n = len(points)
    if r2.shape[1] != n or directions.shape[:2] != r2.shape or directions.shape[2] != 3:
        raise ValueError(f"r2 must be (T, {n}) and directions (T, {n}, 3); got {r2.shape} and "
                         f"{directions.shape}")
    if n < 3:
        raise ValueError(f"sharp features need at least 3 points, got {n}")
    # below FLOOR of the strongest answer is no answer (exact normals on a plane give 1e-30)
    logs = np.log(np.maximum(r2, FLOOR * r2.max(axis=1, keepdims=True) + 1e-300))
    # Otsu's split, but never below the answer of a crease of CLEAR_ANGLE (R² of unit normals is
    # dimensionless: this floor is free of the mesh's scale and of t for a straight crease)
    clear = max(min_angle, CLEAR_ANGLE)
    splits = np.array([otsu(row) for row in logs])
    highs = np.maximum(splits, np.log(crease_r2(clear)))
    normalised = logs - highs[:, None]
    scale = np.argmax(normalised, axis=0)
    strength = normalised[scale, np.arange(n)]
    direction = directions[scale, np.arange(n)]

    tree = cKDTree(points)
    k = min(neighbours, n - 1)
    survivor = np.empty(n, bool)
    nearest = np.empty(n)
    for start in range(0, n, CHUNK):  # memory: CHUNK x k neighbours at a time
        block = slice(start, min(n, start + CHUNK))
        distance, index = tree.query(points[block], k=k + 1)
        distance, index = distance[:, 1:], index[:, 1:]
        nearest[block] = distance[:, 0]
        offset = points[index] - points[block, None]
        offset /= np.maximum(np.linalg.norm(offset, axis=2, keepdims=True), 1e-300)
        across = np.abs(np.einsum("ikj,ij->ik", offset, direction[block])) > CONE
        strongest_across = np.where(across, strength[index], -np.inf).max(axis=1)
        survivor[block] = strength[block] >= strongest_across
    spacing = float(np.median(nearest)) or 1.0

    # ridges: the candidates linked within CONNECT spacings, among themselves only
    candidate = np.flatnonzero(survivor & (strength >= -np.log(RATIO)))
    pairs = cKDTree(points[candidate]).query_pairs(CONNECT * spacing, output_type="ndarray") \
        if candidate.size > 1 else np.zeros((0, 2), np.int64)
    rows, cols = candidate[pairs[:, 0]], candidate[pairs[:, 1]]
    lengths = np.linalg.norm(points[rows] - points[cols], axis=1)
    graph = coo_matrix((np.maximum(lengths, 1e-300), (rows, cols)), shape=(n, n))
    count, component = connected_components(graph, directed=False)
    is_candidate = np.zeros(n, bool)
    is_candidate[candidate] = True
    strong = np.zeros(count, bool)
    np.logical_or.at(strong, component[is_candidate & (strength >= 0)], True)
    size = np.bincount(component[is_candidate], minlength=count)
    ridge = is_candidate & strong[component] & (size[component] >= MIN_POINTS)

    above = strength >= -np.log(RATIO)   # not only the suppression's survivors
    more, chosen = np.zeros(n, bool), direction
    if min_angle < clear:
        # shallower creases: the points above a lower floor's low threshold too, at their own
        # strongest scale, labelled where their kink stands out of their noise
        lowered = logs - np.maximum(splits, np.log(crease_r2(min_angle)))[:, None]
        best = np.argmax(lowered, axis=0)
        more = (lowered[best, np.arange(n)] >= -np.log(RATIO)) & ~above
        chosen = np.where(more[:, None], directions[best, np.arange(n)], direction)
    candidates = np.flatnonzero(above | more)
    located = np.zeros(n, bool)
    located[candidates] = locate_creases(
        points, candidates, chosen[candidates], spacing, normals=normals, min_angle=clear,
        kink_angle=min_angle if min_angle < clear else None, clear=above[candidates])
    label = located
    pairs = cKDTree(points[label]).query_pairs(CONNECT * spacing, output_type="ndarray") \
        if label.sum() > 1 else np.zeros((0, 2), np.int64)
    keep = np.flatnonzero(label)
    rows, cols = keep[pairs[:, 0]], keep[pairs[:, 1]]
    lengths = np.linalg.norm(points[rows] - points[cols], axis=1)
    links = coo_matrix((np.maximum(lengths, 1e-300), (rows, cols)), shape=(n, n)).tocsr()
    lines = _lines(points, links, label, min_length * spacing)
    corner = np.zeros(n, bool)
    if normals is not None and ridge.any():
        corner[_corners(points, np.asarray(normals, dtype=np.float64), direction, ridge,
                        spacing)] = True
    return Features(label, ridge, corner, np.exp(strength), scale, spacing, lines)


def _corners(points: NDArray, normals: NDArray, direction: NDArray, ridge: NDArray[np.bool_],
             spacing: float) -> NDArray[np.int64]:
    """The ridge points whose neighbourhood of ridge points holds creases of two directions."""
    keep = np.flatnonzero(ridge)
    tangent = np.cross(normals[keep], direction[keep])
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    found = []
    near = cKDTree(points[keep]).query_ball_point(points[keep], CORNER_RADIUS * spacing)
    for i, members in enumerate(near):
        if len(members) < 4:
            continue
        t = tangent[members]
        values = np.linalg.eigvalsh(t.T @ t)
        if values[1] >= CORNER_RATIO * max(values[2], 1e-300):
            found.append(keep[i])
    return np.asarray(found, dtype=np.int64)


def _lines(points: NDArray, graph, ridge: NDArray[np.bool_], min_length: float
           ) -> list[NDArray[np.int64]]:
    """Chains of ridge points: each ridge's minimum spanning tree cut at ends and forks."""
    keep = np.flatnonzero(ridge)
    if keep.size < 2:
        return []
    sub = graph[keep][:, keep]
    sub = sub.maximum(sub.T)
    tree = minimum_spanning_tree(sub).tocoo()
    edges = np.stack([tree.row, tree.col], axis=1).astype(np.int64)
    degree = np.bincount(edges.ravel(), minlength=len(keep))
    lines = []
    for chain in _edge_chains(edges, degree):
        line = keep[chain]
        if np.linalg.norm(np.diff(points[line], axis=0), axis=1).sum() >= min_length:
            lines.append(line)
    return lines


# -- a mesh's creases: its dihedral angles ---------------------------------------------------

RELATIVE = 2.0     # a crease is this many times sharper than its faces' other edges (median)
CORNER_TURN = 40.0  # degrees: a crease line turning this much at a vertex makes a corner
# a CAD-like tessellation: at least this share of its edges flat (coplanar faces: planar
# faces cut into triangles), or dihedral angles as regular as a smooth shape's (the 99th
# percentile within this factor of the median); scans and sculpted meshes are neither
# (measured: CAD parts 0.48-0.95 flat; bundled scans and models 0.025-0.19, p99 4.4-16 times
# the median; a sphere's and a capsule's tessellations 1.1-1.9 times)
CAD_FLAT = 0.3
CAD_REGULAR = 2.5


@dataclass
class Creases:
    """What :func:`mesh_creases` found on a mesh of ``N`` vertices: ``edges (E, 2)`` the
    crease edges, ``angle (E,)`` their dihedral angles in degrees, ``vertex (N,) bool`` the
    vertices on a crease, ``corner (N,) bool`` where creases meet or turn, ``lines`` the
    crease edges chained between corners and ends."""

    edges: NDArray[np.int64]
    angle: NDArray[np.float64]
    vertex: NDArray[np.bool_]
    corner: NDArray[np.bool_]
    lines: list[NDArray[np.int64]] = field(default_factory=list)


def dihedral_angles(vertices: ArrayLike, faces: ArrayLike
                    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """The edges shared by exactly two faces of non-zero area, ``(E, 2)`` sorted vertex pairs,
    their two faces ``(E, 2)``, and the angle between those faces' normals in degrees
    ``(E,)``: 0 where the surface is flat across the edge, 90 along a box's edge."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    cross = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                     vertices[faces[:, 2]] - vertices[faces[:, 0]])
    area = np.linalg.norm(cross, axis=1)
    good = area > 1e-12 * max(float(area.max()), 1e-300) if len(area) else area > 0
    normal = cross / np.maximum(area, 1e-300)[:, None]
    corners = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    owner = np.tile(np.arange(len(faces)), 3)
    keep = good[owner]
    corners, owner = np.sort(corners[keep], axis=1), owner[keep]
    key = corners[:, 0] * (len(vertices) + 1) + corners[:, 1]
    order = np.argsort(key, kind="stable")
    key, corners, owner = key[order], corners[order], owner[order]
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    count = np.diff(np.r_[start, len(key)])
    two = start[count == 2]
    edges = corners[two]
    pair = np.stack([owner[two], owner[two + 1]], axis=1)
    cosine = np.clip((normal[pair[:, 0]] * normal[pair[:, 1]]).sum(axis=1), -1.0, 1.0)
    return edges, pair, np.degrees(np.arccos(cosine))


def cad_like(angles: ArrayLike) -> bool:
    """Whether a mesh's dihedral angles ``(E,)`` (degrees) are a CAD tessellation's: many
    flat edges (:data:`CAD_FLAT`), or as regular as a smooth shape's (:data:`CAD_REGULAR`).
    There the creases are its sharp edges (:func:`mesh_creases`); on a scan or a sculpted
    mesh, whose every edge turns a little, the filter's response decides."""
    angles = np.asarray(angles, dtype=np.float64)
    if not angles.size:
        return False
    if float((angles < 0.5).mean()) >= CAD_FLAT:
        return True
    return float(np.percentile(angles, 99)) <= CAD_REGULAR * max(float(np.median(angles)),
                                                                  1e-12)


def mesh_creases(vertices: ArrayLike, faces: ArrayLike, *, min_angle: float = CLEAR_ANGLE,
                 dihedrals: tuple[NDArray, NDArray, NDArray] | None = None) -> Creases:
    """A mesh's sharp edges, as a CAD user means them: the edges whose dihedral angle is at
    least ``min_angle`` degrees and :data:`RELATIVE` times the median of the other edges of
    their two faces (a faceted cylinder's facets, a coarse capsule's rings, fillets split
    into several edges are not creases: their neighbours turn as much). Unlike the response
    of a filter, they do not depend on the triangles' shapes: a long-triangle STL's box edges
    are found as its rims are.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int
    min_angle : float, degrees
    dihedrals : what :func:`dihedral_angles` returned for this mesh, if the caller has it

    Returns
    -------
    Creases
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(vertices)
    edges, pair, angle = dihedrals if dihedrals is not None else \
        dihedral_angles(vertices, faces)
    # each face's shared edges, at most three (-1: a border or non-manifold edge, angle 0)
    face_edges = np.full((len(faces), 3), -1, np.int64)
    owner = np.r_[pair[:, 0], pair[:, 1]]
    edge_of = np.r_[np.arange(len(edges)), np.arange(len(edges))]
    order = np.argsort(owner, kind="stable")
    owner, edge_of = owner[order], edge_of[order]
    first = np.searchsorted(owner, owner, side="left")
    face_edges[owner, np.arange(len(owner)) - first] = edge_of
    padded = np.r_[angle, 0.0]
    neighbours = np.concatenate([padded[face_edges[pair[:, 0]]],
                                 padded[face_edges[pair[:, 1]]]], axis=1)   # (E, 6)
    # the other edges: drop the edge itself from each face's three
    own = np.concatenate([face_edges[pair[:, 0]], face_edges[pair[:, 1]]], axis=1) == \
        np.arange(len(edges))[:, None]
    others = np.where(own, np.nan, neighbours)
    median = np.nanmedian(others, axis=1) if len(edges) else np.zeros(0)
    sharp = (angle >= min_angle) & (angle >= RELATIVE * np.nan_to_num(median))
    crease = edges[sharp]
    vertex = np.zeros(n, bool)
    vertex[crease.ravel()] = True
    degree = np.bincount(crease.ravel(), minlength=n)
    lines = _edge_chains(crease, degree)
    corner = degree >= 3
    for line in lines:   # a line that turns sharply at one of its vertices has a corner there
        if len(line) < 3:
            continue
        a = vertices[line[1:-1]] - vertices[line[:-2]]
        b = vertices[line[2:]] - vertices[line[1:-1]]
        cosine = (a * b).sum(axis=1) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        corner[line[1:-1][cosine < np.cos(np.radians(CORNER_TURN))]] = True
    return Creases(crease, angle[sharp], vertex, corner, lines)


def _edge_chains(edges: NDArray[np.int64], degree: NDArray[np.int64]) -> list[NDArray[np.int64]]:
    """Edges chained into polylines between vertices whose degree is not 2 (ends, forks);
    closed loops (every vertex of degree 2) are chains that start and end at one vertex."""
    if not len(edges):
        return []
    n = len(degree)
    graph = coo_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]],
                                                  np.r_[edges[:, 1], edges[:, 0]])),
                       shape=(n, n)).tocsr()
    used: set[tuple[int, int]] = set()
    lines = []

    def walk(start: int, first: int) -> NDArray[np.int64]:
        chain = [start, first]
        used.add((min(start, first), max(start, first)))
        while degree[chain[-1]] == 2 and chain[-1] != start:
            a, b = graph.indices[graph.indptr[chain[-1]]:graph.indptr[chain[-1] + 1]]
            following = b if a == chain[-2] else a
            edge = (min(chain[-1], following), max(chain[-1], following))
            if edge in used:
                break
            used.add(edge)
            chain.append(following)
        return np.asarray(chain, dtype=np.int64)

    for start in np.flatnonzero((degree > 0) & (degree != 2)):
        for first in graph.indices[graph.indptr[start]:graph.indptr[start + 1]]:
            if (min(start, first), max(start, first)) not in used:
                lines.append(walk(int(start), int(first)))
    for a, b in edges:   # loops: no end or fork on them
        if (min(a, b), max(a, b)) not in used:
            lines.append(walk(int(a), int(b)))
    return lines
