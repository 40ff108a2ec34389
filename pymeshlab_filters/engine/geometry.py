"""Checks and measurements of vertex and face arrays shared by the engine's modules."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray


def as_vertices(vertices: ArrayLike, name: str = "vertices") -> NDArray[np.float64]:
    """Return ``vertices`` as a new C-contiguous ``(N, 3)`` float64 array.

    Raises
    ------
    ValueError
        If the shape is not ``(N, 3)`` with ``N >= 1`` or a coordinate is NaN or infinite.
    """
    return np.ascontiguousarray(checked_vertices(np.array(vertices, dtype=np.float64,
                                                          copy=True), name))


def checked_vertices(vertices: ArrayLike, name: str = "vertices") -> NDArray[np.float64]:
    """``vertices`` as an ``(N, 3)`` float64 array, not copied where it is one (for a
    measurement that keeps nothing); the errors of :func:`as_vertices`."""
    array = np.asarray(vertices, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] == 0:
        raise ValueError(f"{name} must have shape (N, 3) with N >= 1, got {array.shape}")
    bad = ~np.isfinite(array).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{name} has {int(bad.sum())} rows with NaN or infinite coordinates "
            f"(first at index {int(np.flatnonzero(bad)[0])})"
        )
    return array


def as_faces(faces: ArrayLike, n_vertices: int) -> NDArray[np.int64]:
    """Return ``faces`` as an ``(F, 3)`` int64 array of valid, non-repeating vertex indices.

    Raises
    ------
    ValueError
        If the shape is not ``(F, 3)`` with ``F >= 1``, an entry is not an integer, an index is
        outside ``[0, n_vertices)``, or a face repeats a vertex.
    """
    return checked_faces(faces, n_vertices).astype(np.int64)


def checked_faces(faces: ArrayLike, n_vertices: int) -> NDArray[np.integer]:
    """``faces`` checked as :func:`as_faces` checks them, in their own integer type where they
    have one (not copied: for a measurement that keeps nothing, or a holder that keeps them
    at 4 bytes an index)."""
    raw = np.asarray(faces)
    if raw.ndim != 2 or raw.shape[1] != 3 or raw.shape[0] == 0:
        raise ValueError(f"faces must have shape (F, 3) with F >= 1, got {raw.shape}")
    if raw.dtype.kind == "f":
        if not (np.isfinite(raw).all() and np.all(raw == np.round(raw))):
            raise ValueError("faces must hold integer vertex indices")
        raw = raw.astype(np.int64)
    elif raw.dtype.kind not in "iu":
        raise ValueError(f"faces must hold integer vertex indices, got dtype {raw.dtype}")
    out_of_range = (raw < 0) | (raw >= n_vertices)
    if out_of_range.any():
        row = int(np.flatnonzero(out_of_range.any(axis=1))[0])
        raise ValueError(
            f"faces index vertices outside [0, {n_vertices}): face {row} is {raw[row].tolist()}"
        )
    repeated = (
        (raw[:, 0] == raw[:, 1]) | (raw[:, 1] == raw[:, 2]) | (raw[:, 0] == raw[:, 2])
    )
    if repeated.any():
        row = int(np.flatnonzero(repeated)[0])
        raise ValueError(
            f"{int(repeated.sum())} faces repeat a vertex "
            f"(first: face {row} = {raw[row].tolist()})"
        )
    return raw


# edges compacted or measured at a time (a fraction of the memory of one pass on the 1.34M
# scan's 8M keys)
EDGE_BLOCK = 1 << 16


def unique_edges(faces: NDArray[np.int64]) -> NDArray[np.int64]:
    """Undirected edges of a triangle mesh, each once.

    Parameters
    ----------
    faces : (F, 3) int

    Returns
    -------
    edges : (E, 2) int, ``edges[:, 0] < edges[:, 1]``
    """
    keys, n = _edge_keys(faces)
    return np.stack([keys // n, keys % n], axis=1)


def _edge_keys(faces: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
    """Each undirected edge once as the key ``i * n + j`` (``i < j``), sorted, and ``n``.

    One int64 key a pair, lexicographic, deduplicated by a sort: np.unique(axis=0) took 8.3 s
    on the 1.34M scan's 8M pairs, and numpy 2.4's 1-D np.unique (hashing) still 5 s. The keys
    are made a column of faces at a time into one array, sorted and compacted in place a
    block at a time: one array of ``3 F`` keys is the whole memory (the first part of it is
    returned, a view).
    """
    count = len(faces)
    if not count:
        return np.zeros(0, np.int64), 1
    n = int(faces.max()) + 1
    if faces.dtype == np.uint64:   # (its sum with an int64 would be a float)
        faces = faces.astype(np.int64)
    keys = np.empty(3 * count, np.int64)
    for k in range(3):
        a, b = faces[:, k], faces[:, (k + 1) % 3]
        block = keys[k * count:(k + 1) * count]
        np.minimum(a, b, out=block)
        block *= n
        block += np.maximum(a, b)
    keys.sort()
    # each run of equal keys kept once; a block's survivors move down, never past a key
    # still to be read
    kept = 1
    for start in range(1, len(keys), EDGE_BLOCK):
        stop = min(start + EDGE_BLOCK, len(keys))
        survivors = keys[start:stop][keys[start:stop] != keys[start - 1:stop - 1]]
        keys[kept:kept + len(survivors)] = survivors
        kept += len(survivors)
    return keys[:kept], n


def mean_edge_length(vertices: ArrayLike, faces: ArrayLike | None = None) -> float:
    """Mean edge length ``h`` of a mesh, or mean nearest-neighbour distance of a point cloud.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
        None for a point cloud.

    Returns
    -------
    h : float
        On any mesh without long edges, the length that ``t_unit="edge"`` squares
        (see :func:`length_unit`).
    """
    points = checked_vertices(vertices)
    if faces is None:
        from scipy.spatial import cKDTree

        if len(points) < 2:
            raise ValueError("a point cloud needs at least 2 points to measure spacing")
        distances, _ = cKDTree(points).query(points, k=2)
        return float(distances[:, 1].mean())
    keys, n = _edge_keys(checked_faces(faces, len(points)))
    # the lengths a block of edges at a time (the same numbers as one pass, a fraction of
    # its memory on the 1.34M scan's 4M edges)
    lengths = np.empty(len(keys))
    for start in range(0, len(keys), EDGE_BLOCK):
        block = keys[start:start + EDGE_BLOCK]
        lengths[start:start + len(block)] = np.linalg.norm(points[block // n]
                                                          - points[block % n], axis=1)
    return float(lengths.mean())


# a mean edge over this many times the area's spacing is a mesh of long edges (fans, needles)
LONG_EDGES = 1.5


def lattice_spacing(vertices: ArrayLike, faces: ArrayLike) -> float:
    """The edge of the equilateral lattice that would give the mesh's vertices its area:
    ``sqrt(2 A / (sqrt(3) N))`` (``N`` the vertices the faces use). It depends on the surface
    and its sampling density, not on how the samples are joined into triangles.
    """
    points = as_vertices(vertices)
    faces = as_faces(faces, len(points))
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
    used = int(np.count_nonzero(np.bincount(faces.ravel(), minlength=len(points))))
    return math.sqrt(2.0 * area / (math.sqrt(3.0) * max(used, 1)))


def length_unit(vertices: ArrayLike, faces: ArrayLike | None = None) -> float:
    """The length ``h`` that ``t_unit="edge"`` squares: ``t_absolute = t * h**2``.

    The mean edge length (:func:`mean_edge_length`; for a point cloud its mean
    nearest-neighbour distance), unless long edges make it more than :data:`LONG_EDGES`
    times the :func:`lattice_spacing`; then that spacing. A plane cut into long fans has a mean
    edge 3-4 times its vertices' spacing, so ``t = 10 h²`` would mean a kernel 10 times
    wider in area than on the same samples well triangulated; with the spacing it means the
    same on both. On the bundled meshes and every poor mesh the tests make but the fans
    (slivers, obtuse, decimated, near-duplicates) the mean edge is within 1.1 times the spacing,
    so ``h`` is their mean edge.
    """
    return length_scales(vertices, faces)[0]


def length_scales(vertices: ArrayLike, faces: ArrayLike | None = None) -> tuple[float, float]:
    """``(length_unit, mean_edge_length)`` with the edges measured once."""
    edge = mean_edge_length(vertices, faces)
    if faces is None:
        return edge, edge
    spacing = lattice_spacing(vertices, faces)
    return (spacing if edge > LONG_EDGES * spacing else edge), edge


def stiffness_from_weights(rows: NDArray[np.int64], cols: NDArray[np.int64],
                           weights: NDArray[np.float64], n: int) -> sp.csr_matrix:
    """``D - W`` for symmetric edge weights given once per undirected pair (summed where
    repeated; a pair of a vertex with itself adds nothing).

    Parameters
    ----------
    rows, cols : (E,) int
    weights : (E,) float
    n : int, vertices

    Returns
    -------
    L : (n, n) scipy.sparse.csr_matrix, exactly symmetric, rows summing to zero
    """
    w = sp.coo_matrix((weights, (rows, cols)), shape=(n, n)).tocsr()
    w = w + w.T
    degree = np.asarray(w.sum(axis=1)).ravel()
    return (sp.diags(degree) - w).tocsr()

def corner_cotangents(
    vertices: NDArray[np.float64], faces: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Cotangent of each triangle's angle at each corner.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int, non-degenerate

    Returns
    -------
    cot : (F, 3) float, ``cot[f, c]`` is the cotangent at corner ``c`` of face ``f``, the angle
        opposite the edge between the two other corners.
    """
    cot = np.empty(faces.shape, dtype=np.float64)
    for corner in range(3):
        apex = vertices[faces[:, corner]]
        u = vertices[faces[:, (corner + 1) % 3]] - apex
        v = vertices[faces[:, (corner + 2) % 3]] - apex
        cot[:, corner] = np.einsum("ij,ij->i", u, v) / np.linalg.norm(np.cross(u, v), axis=1)
    return cot
