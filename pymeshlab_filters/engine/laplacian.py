"""Discrete Laplace–Beltrami operators as a stiffness matrix ``L`` and a lumped mass ``M``.

Every kind returns ``L`` symmetric positive semi-definite with rows summing to zero and ``M`` a
1-D array of positive vertex masses, so that ``M^-1 L`` approximates ``-Δ`` and the heat
equation reads ``M du/dt = -L u``.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .geometry import as_faces, as_vertices, stiffness_from_weights, unique_edges
from .intrinsic import tufted_laplacian
from .parallel import default_workers, is_client

KINDS = ("cotan", "robust", "knn", "graph")
# Off-diagonal weights at most this share of their diagonal are round-off (see
# without_round_off): on the fans 19,000 are below 1e-14, 388 between 1e-14 and 1e-12.
ROUND_OFF = 1e-12
# The point-cloud Laplacian's neighbours (robust-laplacian's default).
CLOUD_NEIGHBORS = 30
# Points a task of a cloud's local triangulations takes
CLOUD_CHUNK = 5000
# The nearest neighbours a point's local triangulation is tried on first (see _local_delaunay)
CLOUD_HULL_FIRST = 16
# A cloud's local triangle with an angle over this (degrees) is a cap (see without_caps): the
# face scan's vertices have 1,554 of 174,085, every one with a corner on the scan's border
CLOUD_CAP_ANGLE = 150.0


def face_areas(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """Triangle areas.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int

    Returns
    -------
    areas : (F,) float
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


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


def cotan_laplacian(
    vertices: ArrayLike, faces: ArrayLike, weights: ArrayLike | None = None
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Cotangent stiffness and lumped (barycentric) mass of a triangle mesh.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int
    weights : (F,) float or None
        Each face's share of the sums (a point cloud's local triangles: see
        :func:`cloud_laplacian`); None: 1.

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
        ``L[i, j] = -(cot a_ij + cot b_ij) / 2`` for an edge, diagonal making rows sum to zero.
    M : (N,) float
        One third of the areas of the triangles around each vertex.

    Raises
    ------
    ValueError
        For bad shapes, NaN/inf coordinates, bad or zero-area faces, isolated vertices.
    """
    points = as_vertices(vertices)
    tris = as_faces(faces, len(points))
    areas = face_areas(points, tris)
    scale = max(float(np.ptp(points, axis=0).max()), np.finfo(float).tiny)
    degenerate = areas <= 1e-14 * scale**2
    if degenerate.any():
        row = int(np.flatnonzero(degenerate)[0])
        raise ValueError(
            f"{int(degenerate.sum())} faces have zero area (first: face {row} = "
            f"{tris[row].tolist()}); clean the mesh or use kind='robust'"
        )
    share = np.ones(len(tris)) if weights is None else np.asarray(weights, dtype=np.float64)
    mass = np.bincount(tris.ravel(), weights=np.repeat(share * areas / 3.0, 3),
                       minlength=len(points))
    isolated = mass == 0
    if isolated.any():
        raise ValueError(
            f"{int(isolated.sum())} vertices belong to no face (first: vertex "
            f"{int(np.flatnonzero(isolated)[0])}); remove unreferenced vertices"
        )
    cot = corner_cotangents(points, tris) * share[:, None]
    # The corner c weights the opposite edge (c+1, c+2).
    rows = np.concatenate([tris[:, 1], tris[:, 2], tris[:, 0]])
    cols = np.concatenate([tris[:, 2], tris[:, 0], tris[:, 1]])
    edge_weights = 0.5 * np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2]])
    return stiffness_from_weights(rows, cols, edge_weights, len(points)), mass


def robust_laplacian_of(
    vertices: ArrayLike, faces: ArrayLike | None, *, mollify_factor: float = 1e-5,
    workers: int | None = 1,
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Intrinsic-Delaunay Laplacian of a mesh, or of a point cloud's local triangles
    (``faces=None``, see :func:`cloud_laplacian`): Sharp & Crane's (2020), the
    ``robust-laplacian`` package's. A mesh whose edges have at most two faces gets it from
    :func:`.intrinsic.tufted_laplacian` (the same matrices, flipped in rounds); any other
    mesh, and the stacked triangles of a point cloud, from the package.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    mollify_factor : float
        Intrinsic mollification, relative to the mean edge length.
    workers : int or None
        Threads a point cloud's local triangulations are shared over (None: the cores this
        process may use).

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
    M : (N,) float
    """
    if faces is None:
        return cloud_laplacian(*_cloud(vertices, workers), "robust",
                               mollify_factor=mollify_factor)
    points = as_vertices(vertices)
    return _robust(points, as_faces(faces, len(points)), mollify_factor)


def _cloud(vertices: ArrayLike, workers: int | None
           ) -> tuple[NDArray[np.float64], tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """A point cloud's points (N, 3) and its local triangles (:func:`cloud_triangles`)."""
    points = as_vertices(vertices)
    return points, cloud_triangles(points, workers=workers)


def _robust(points: NDArray[np.float64], tris: NDArray[np.int64], mollify_factor: float,
            share: float = 1.0) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """robust-laplacian's Laplacian of ``tris`` (a soup: repeated triangles stack), times
    ``share``; symmetrized exactly, rows summing to zero. A mesh whose edges have at most two
    faces gets it from :func:`.intrinsic.tufted_laplacian` (the same matrices, to round-off,
    in a third of the time on 24k vertices); any other from robust-laplacian itself."""
    # a point cloud's stack (share 1/3) repeats triangles: edges of three or more faces,
    # which tufted_laplacian leaves to robust-laplacian after sorting every edge
    found = tufted_laplacian(points, tris, mollify_factor) if share == 1.0 else None
    if found is None:
        import robust_laplacian

        stiffness, mass = robust_laplacian.mesh_laplacian(points, tris,
                                                          mollify_factor=mollify_factor)
        mass = mass.diagonal()
    else:
        stiffness, mass = found
    masses = share * np.asarray(mass, dtype=np.float64)
    isolated = masses <= 0
    if isolated.any():
        raise ValueError(
            f"{int(isolated.sum())} vertices have no area (first: vertex "
            f"{int(np.flatnonzero(isolated)[0])}); remove unreferenced vertices"
        )
    stiffness = share * sp.csr_matrix(stiffness, dtype=np.float64)
    if found is None:
        # Symmetrize exactly and make rows sum to zero to round-off.
        stiffness = 0.5 * (stiffness + stiffness.T)
        stiffness = stiffness - sp.diags(np.asarray(stiffness.sum(axis=1)).ravel())
    return stiffness.tocsr(), masses


def cloud_triangles(points: NDArray[np.float64], n_neighbors: int = CLOUD_NEIGHBORS,
                    workers: int | None = 1) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The union of a point cloud's local Delaunay triangulations (Sharp & Crane 2020, §5.7).

    Each point's ``n_neighbors`` nearest neighbours are projected to its tangent plane (the
    least-squares plane through the point, as robust-laplacian fits it), and the triangles at
    the point of the Delaunay triangulation of the point and its projected neighbours are
    kept. They are found exactly, all points at once: under inversion about the point a
    circle through it becomes a line, so its Delaunay triangles are the edges of the convex
    hull of the inverted neighbours that do not pass through it.

    Parameters
    ----------
    points : (N, 3) float, finite (see :func:`.geometry.as_vertices`)
    n_neighbors : int
    workers : int or None
        Threads the points are shared over (None, or a cluster client: the cores this
        process may use).

    Returns
    -------
    faces : (T, 3) int, each triangle once, corners in increasing order
    counts : (T,) int, in how many of its corners' triangulations it is (1 to 3)
    """
    n = len(points)
    if n < 4:
        raise ValueError(f"a point cloud Laplacian needs at least 4 points, got {n}")
    n_neighbors = min(n_neighbors, n - 1)
    # In chunks, on threads (scipy's tree and numpy let go of the lock). On the 70k
    # density-stepped cloud, neighbour queries apart, one chunk took 0.69-1.0 s and fourteen
    # 0.51-0.53 s; on two threads, queries included, the whole takes 0.45-0.52 s.
    chunks = np.array_split(np.arange(n), max(1, n // CLOUD_CHUNK))
    threads = default_workers() if workers is None or is_client(workers) else int(workers)
    task = partial(_local_delaunay, (points, cKDTree(points), n_neighbors))
    if threads <= 1 or len(chunks) == 1:
        found = [task(chunk) for chunk in chunks]
    else:
        with ThreadPoolExecutor(min(threads, len(chunks))) as pool:
            found = list(pool.map(task, chunks))
    found = np.concatenate(found)
    low, high = found.min(axis=1), found.max(axis=1)
    faces = np.stack([low, found.sum(axis=1) - low - high, high], axis=1)
    if n >= 2**21:  # a key of three corners would overflow
        faces, counts = np.unique(faces, axis=0, return_counts=True)
    else:
        _, first, counts = np.unique((low * n + faces[:, 1]) * n + high, return_index=True,
                                     return_counts=True)
        faces = faces[first]
    bare = np.bincount(faces.ravel(), minlength=n) == 0
    if bare.any():
        raise ValueError(
            f"{int(bare.sum())} points have no local triangle (first: point "
            f"{int(np.flatnonzero(bare)[0])}): their neighbours are on one line")
    return faces, counts


def without_caps(points: NDArray[np.float64],
                 triangles: tuple[NDArray[np.int64], NDArray[np.int64]],
                 max_angle: float = CLOUD_CAP_ANGLE
                 ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """A cloud's local triangles (:func:`cloud_triangles`) without its caps: those with an
    angle over ``max_angle`` degrees, but for any a point would otherwise be left without.

    A point's local Delaunay triangulation ends at the hull of its neighbours. Where the
    cloud ends (a scan's border, a crease's other side), nearly collinear neighbours along
    the hull make flat triangles that no surface mesh of the samples would hold, with
    cotangent weights that blow up (two angles under ``180 - max_angle`` degrees). Their
    area is small, so dropping them leaves the operator consistent where the surface is
    sampled.

    Parameters
    ----------
    points : (N, 3) float
    triangles : ``(faces, counts)``, (T, 3) int and (T,) int
    max_angle : float, degrees

    Returns
    -------
    faces : (T', 3) int, counts : (T',) int, a subset of ``triangles`` in their order
    """
    faces, counts = triangles
    with np.errstate(invalid="ignore", divide="ignore"):
        cot = corner_cotangents(points, faces)
    # an angle over max_angle is a cotangent under its; no area (NaN, -inf) is a cap too
    cap = ~(cot.min(axis=1) >= 1.0 / np.tan(np.radians(max_angle)))
    bare = np.bincount(faces[~cap].ravel(), minlength=len(points)) == 0
    keep = ~cap | bare[faces].any(axis=1)
    return faces[keep], counts[keep]


def _local_delaunay(context: tuple[NDArray[np.float64], cKDTree, int],
                    centers: NDArray[np.int64]) -> NDArray[np.int64]:
    """The triangles ``(center, a, b)`` (T, 3) of each center's local Delaunay triangulation
    (:func:`cloud_triangles`; a thread's task)."""
    points, tree, k = context
    n = len(centers)
    near = tree.query(points[centers], k=k + 1)[1]
    # the point itself out (robust-laplacian's rule: where a duplicate displaced it, the last)
    own = near == centers[:, None]
    own[~own.any(axis=1), -1] = True
    near = near[~own].reshape(n, k)
    offsets = points[near] - points[centers][:, None, :]
    # the normal: the smallest principal axis of the offsets (not centred, as in
    # robust-laplacian)
    normal = np.linalg.eigh(np.matmul(offsets.transpose(0, 2, 1), offsets))[1][:, :, 0]
    helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    plane = np.matmul(offsets, np.stack([u, np.cross(normal, u)], axis=2))
    x, y = plane[..., 0], plane[..., 1]
    r2 = x * x + y * y
    # a neighbour on the point itself is moved off it, as robust-laplacian does
    tiny = r2 < 1e-12 * r2[:, -1:]
    if tiny.any():
        x = np.where(tiny, x + 1e-6 * np.sqrt(r2[:, -1:]), x)
        r2 = x * x + y * y
    # the neighbours inverted about the point
    qx, qy = x / r2, y / r2
    # The nearest CLOUD_HULL_FIRST first: their hull is all the neighbours' where every
    # further one is inside the largest disc about the point that the hull holds.
    first = min(k, CLOUD_HULL_FIRST)
    rows, a, b, inradius = _fan(qx[:, :first], qy[:, :first])
    if first < k:
        further = np.sqrt((qx[:, first:] ** 2 + qy[:, first:] ** 2).max(axis=1))
        redo = np.flatnonzero(further >= inradius)
        if len(redo):
            keep = np.ones(n, dtype=bool)
            keep[redo] = False
            kept = keep[rows]
            again, a2, b2, _ = _fan(qx[redo], qy[redo])
            rows = np.concatenate([rows[kept], redo[again]])
            a, b = np.concatenate([a[kept], a2]), np.concatenate([b[kept], b2])
    return np.stack([centers[rows], near[rows, a], near[rows, b]], axis=1)


def _fan(qx: NDArray[np.float64], qy: NDArray[np.float64]
         ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """The Delaunay triangles at the origin of the origin and each row's points, given
    inverted about it (``qx, qy``, (N, K)): the edges of the hull of the inverted points
    (and the origin) that do not pass through the origin.

    Returns
    -------
    rows, a, b : (T,) int, a triangle ``(origin, a, b)`` of row ``rows`` (columns of ``qx``)
    inradius : (N,) float, the distance from the origin to the nearest of its row's edges
        (0 where the origin is on the hull)
    """
    n, k = qx.shape
    angle = np.arctan2(qy, qx)
    order = np.argsort(angle, axis=1)
    angle = np.take_along_axis(angle, order, axis=1)
    gaps = np.diff(angle, axis=1, append=angle[:, :1] + 2 * np.pi)
    # start after the widest gap; a gap of pi or more puts the origin on the hull
    start = np.argmax(gaps, axis=1) + 1
    order = np.take_along_axis(order, (start[:, None] + np.arange(k)) % k, axis=1)
    # in angular order, the origin last
    sx, sy = np.zeros((n, k + 1)), np.zeros((n, k + 1))
    sx[:, :k] = np.take_along_axis(qx, order, axis=1)
    sy[:, :k] = np.take_along_axis(qy, order, axis=1)
    boundary = gaps.max(axis=1) >= np.pi
    scan = _hull_scan(sx, sy, boundary)
    head, tail = scan[:-1], scan[1:]
    rows, step = np.nonzero(((head < k) & (tail < k)).T)
    i, j = head[step, rows], tail[step, rows]
    ax, ay, bx, by = sx[rows, i], sy[rows, i], sx[rows, j], sy[rows, j]
    distance = (ax * by - ay * bx) / np.hypot(bx - ax, by - ay)
    inradius = np.full(n, np.inf)
    np.minimum.at(inradius, rows, distance)
    inradius[boundary] = 0.0
    return rows, order[rows, i], order[rows, j], inradius


def _hull_scan(qx: NDArray[np.float64], qy: NDArray[np.float64], boundary: NDArray[np.bool_]
               ) -> NDArray[np.int64]:
    """Graham's scan of each row's points, all rows at once.

    ``qx, qy`` (N, K+1): K points in counter-clockwise order about the origin, which is
    column K. ``boundary`` (N,): the origin is on the row's hull (the points span at most
    half a turn from column 0), and the scan starts there; elsewhere it starts at the point
    farthest from the origin, which is on the hull. Points where the boundary turns right or
    goes straight on are dropped.

    Returns
    -------
    hull : (K+3, N) int, each row's hull vertices as columns of ``qx`` in order, from the
        start round to the start again, then padded with K+1 (no column).
    """
    n, m = qx.shape
    k = m - 1
    sequence = np.empty((n, k + 2), dtype=np.int64)
    sequence[boundary] = np.r_[k, np.arange(k), k]
    inner = ~boundary
    start = np.argmax(qx[inner, :k] ** 2 + qy[inner, :k] ** 2, axis=1)[:, None]
    sequence[inner, :k + 1] = (start + np.arange(k + 1)) % k
    sequence[inner, k + 1] = start[:, 0]
    # coordinates in scan order, one contiguous row per step
    sx = np.ascontiguousarray(np.take_along_axis(qx, sequence, axis=1).T)
    sy = np.ascontiguousarray(np.take_along_axis(qy, sequence, axis=1).T)
    stack = np.full((k + 3, n), k + 2, dtype=np.int64)  # steps of the scan; k + 2: none
    stack[0], stack[1] = 0, 1
    flat, sxf, syf = stack.ravel(), sx.ravel(), sy.ravel()
    rows = np.arange(n)
    size = np.full(n, 2)
    # the top of each stack and the vertex below it
    tx, ty, ux, uy = sx[1].copy(), sy[1].copy(), sx[0].copy(), sy[0].copy()
    for step in range(2, k + 2):
        cx, cy = sx[step], sy[step]
        popping = np.flatnonzero((tx - ux) * (cy - ty) - (ty - uy) * (cx - tx) <= 0)
        while len(popping):
            size[popping] -= 1
            tx[popping], ty[popping] = ux[popping], uy[popping]
            popping = popping[size[popping] >= 2]
            below = flat[(size[popping] - 2) * n + popping] * n + popping
            ux[popping], uy[popping] = sxf[below], syf[below]
            p = popping
            popping = p[(tx[p] - ux[p]) * (cy[p] - ty[p]) - (ty[p] - uy[p]) * (cx[p] - tx[p])
                        <= 0]
        flat[size * n + rows] = step
        # a stack of one (its start) keeps the start below the new top
        deep = size >= 2
        ux, uy = np.where(deep, tx, ux), np.where(deep, ty, uy)
        tx, ty = cx.copy(), cy.copy()
        size += 1
    stack[np.arange(k + 3)[:, None] >= size] = k + 2  # what was popped
    padded = np.concatenate([sequence, np.full((n, 1), k + 1)], axis=1)
    return np.take_along_axis(padded, stack.T, axis=1).T


def cloud_laplacian(points: NDArray[np.float64],
                    triangles: tuple[NDArray[np.int64], NDArray[np.int64]], kind: str, *,
                    mollify_factor: float = 1e-5) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """A point cloud's Laplacian from the union of its local Delaunay triangulations (Sharp &
    Crane 2020, §5.7): each triangle counted once for each of its corners' triangulations
    that holds it, and the sums divided by three, so that where the triangulations agree it
    is a mesh's.

    Parameters
    ----------
    points : (N, 3) float
    triangles : ``(faces, counts)`` of :func:`cloud_triangles`
    kind : ``"cotan"`` (cotangent weights, barycentric mass) or ``"robust"`` (robust-laplacian's
        intrinsic Delaunay Laplacian of the triangles, each repeated ``counts`` times)
    mollify_factor : float, for ``"robust"``

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
    M : (N,) float
    """
    faces, counts = triangles
    if kind == "cotan":
        return cotan_laplacian(points, faces, counts / 3.0)
    if kind == "robust":
        return _robust(points, np.repeat(faces, counts, axis=0), mollify_factor, 1.0 / 3.0)
    raise ValueError(f"kind must be cotan or robust; got {kind!r}")


def _neighbour_pairs(points: NDArray[np.float64], n_neighbors: int) -> tuple[NDArray, NDArray]:
    """Symmetrized k-nearest-neighbour pairs ``(i, j)``, ``i < j``, each once."""
    if len(points) <= n_neighbors:
        raise ValueError(
            f"n_neighbors={n_neighbors} needs more than {n_neighbors} points, got {len(points)}"
        )
    _, index = cKDTree(points).query(points, k=n_neighbors + 1)
    rows = np.repeat(np.arange(len(points)), n_neighbors)
    cols = index[:, 1:].ravel()
    pairs = np.sort(np.stack([rows, cols], axis=1), axis=1)
    pairs = np.unique(pairs, axis=0)
    return pairs[:, 0], pairs[:, 1]


def knn_laplacian(
    vertices: ArrayLike, *, n_neighbors: int = 10
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Point-cloud Laplacian with Gaussian weights of the distance between k nearest neighbours.

    ``w_ij = exp(-|p_i - p_j|^2 / (4 eps))`` with ``eps`` the mean squared distance to the
    nearest neighbour, ``L = D - W``. The mass is chosen so that ``M^-1 L`` approximates
    ``-Δ`` (and ``t`` keeps its meaning in length²): a second-order Taylor expansion of
    ``sum_j w_ij (f_i - f_j)`` on a surface gives ``-(1/4) sum_j w_ij |p_i - p_j|^2 Δf``, so
    ``M_i = (1/4) sum_j w_ij |p_i - p_j|^2``.

    Parameters
    ----------
    vertices : (N, 3) float
    n_neighbors : int
        Neighbours per point before symmetrization.

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
    M : (N,) float
    """
    points = as_vertices(vertices)
    if n_neighbors < 3:
        raise ValueError(f"n_neighbors must be at least 3, got {n_neighbors}")
    rows, cols = _neighbour_pairs(points, n_neighbors)
    d2 = np.einsum("ij,ij->i", points[rows] - points[cols], points[rows] - points[cols])
    if np.any(d2 == 0):
        raise ValueError("the point cloud has duplicate points; remove them first")
    nearest2, _ = cKDTree(points).query(points, k=2)
    eps = float(np.mean(nearest2[:, 1] ** 2))
    weights = np.exp(-d2 / (4.0 * eps))
    stiffness = stiffness_from_weights(rows, cols, weights, len(points))
    moment = np.bincount(rows, weights * d2, len(points)) + np.bincount(
        cols, weights * d2, len(points)
    )
    return stiffness, 0.25 * moment


def graph_laplacian(
    vertices: ArrayLike, faces: ArrayLike | None, *, n_neighbors: int = 10
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Combinatorial graph Laplacian ``D - W`` with unit weights and unit mass.

    The mesh's edges, or the symmetrized k-nearest-neighbour graph of a point cloud. For
    comparison with the paper's generic GSP form only: ``t`` is then in hops², not length².

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
    M : (N,) float, all ones
    """
    points = as_vertices(vertices)
    if faces is None:
        rows, cols = _neighbour_pairs(points, n_neighbors)
    else:
        edges = unique_edges(as_faces(faces, len(points)))
        rows, cols = edges[:, 0], edges[:, 1]
    stiffness = stiffness_from_weights(rows, cols, np.ones(len(rows)), len(points))
    isolated = stiffness.diagonal() == 0
    if isolated.any():
        raise ValueError(
            f"{int(isolated.sum())} vertices have no edge (first: vertex "
            f"{int(np.flatnonzero(isolated)[0])}); remove unreferenced vertices"
        )
    return stiffness, np.ones(len(points))


def laplacian(
    vertices: ArrayLike, faces: ArrayLike | None = None, *, kind: str = "cotan",
    workers: int | None = 1,
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Stiffness ``L`` and lumped mass ``M`` of a mesh or point cloud.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
        None for a point cloud.
    kind : {"cotan", "robust", "knn", "graph"}
        ``"cotan"``: cotangent weights, barycentric mass. ``"robust"``: Sharp & Crane's
        intrinsic Delaunay cotangent Laplacian (:func:`robust_laplacian_of`). A point
        cloud's are those of its local Delaunay triangles (:func:`cloud_laplacian`).
        ``"knn"``: Gaussian k-nearest-neighbour weights (point clouds, or a mesh's
        vertices). ``"graph"``: ``D - W`` with unit weights and unit mass.
    workers : int or None
        Threads a point cloud's local triangulations are shared over (see
        :func:`cloud_triangles`); None: the cores this process may use.

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix, symmetric PSD, rows summing to 0
    M : (N,) float, positive

    Raises
    ------
    ValueError
        Unknown kind, bad shapes, NaN/inf coordinates, bad or degenerate faces, isolated vertices.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}; got {kind!r}")
    if kind == "cotan":
        L, M = cotan_laplacian(vertices, faces) if faces is not None else \
            cloud_laplacian(*_cloud(vertices, workers), "cotan")
    elif kind == "robust":
        L, M = robust_laplacian_of(vertices, faces, workers=workers)
    elif kind == "knn":
        L, M = knn_laplacian(vertices)
    else:
        L, M = graph_laplacian(vertices, faces)
    return without_round_off(L), M


def without_round_off(L: sp.csr_matrix, rtol: float = ROUND_OFF) -> sp.csr_matrix:
    """``L`` without the weights that are zero but for round-off: ``|L_ij|`` at most ``rtol``
    times ``max(L_ii, L_jj)``, the diagonal restored so that rows still sum to zero.

    A right angle on both sides of an edge (a square grid's diagonals, the intrinsic
    Delaunay triangulation of one) gives it a weight ``cot 90° + cot 90°`` of 1e-17 rather
    than 0. Such entries cost a sparse product as much as real ones, and in single precision
    their products with a kernel's small values fall to subnormal numbers, which run many
    times slower: on a height field cut in long fans 19,000 of 99,000 entries were below
    1e-14 of their diagonal, and the kernel's Chebyshev steps took 2.7 times the bunny's.

    Parameters
    ----------
    L : (N, N) scipy.sparse, symmetric, rows summing to zero
    rtol : float

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
    """
    L = sp.csr_matrix(L)
    diagonal = np.abs(L.diagonal())
    row = np.repeat(np.arange(L.shape[0]), np.diff(L.indptr))
    negligible = (row != L.indices) & (
        np.abs(L.data) <= rtol * np.maximum(diagonal[row], diagonal[L.indices]))
    if not negligible.any():
        return L
    L = L.copy()
    L.data[negligible] = 0.0
    L.eliminate_zeros()
    return (L - sp.diags(np.asarray(L.sum(axis=1)).ravel())).tocsr()
