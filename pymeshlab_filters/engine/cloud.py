"""A point cloud's local Delaunay triangles (Sharp & Crane 2020, §5.7): each point's nearest
neighbours projected to its tangent plane and triangulated there, and the union of those
triangulations; :func:`without_caps` drops the flat triangles where a cloud ends. The
Laplacians of the union are :func:`.laplacian.cloud_laplacian`'s."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from .geometry import corner_cotangents
from .parallel import default_workers, is_client

# The point-cloud Laplacian's neighbours (robust-laplacian's default).
CLOUD_NEIGHBORS = 30
# Points a task of a cloud's local triangulations takes
CLOUD_CHUNK = 5000
# The nearest neighbours a point's local triangulation is tried on first (see _local_delaunay)
CLOUD_HULL_FIRST = 16
# A cloud's local triangle with an angle over this (degrees) is a cap (see without_caps): the
# face scan's vertices have 1,554 of 174,085, every one with a corner on the scan's border
CLOUD_CAP_ANGLE = 150.0
# A neighbour is across a thin sheet (not a neighbour) where its normal is within this many
# degrees of the point's, up to sign, and it lies off the point's tangent plane by at least
# CLOUD_SHEET_GAP of the point's spacing and by more than CLOUD_SHEET_SLOPE of its distance
# along the plane (see _other_sheet)
CLOUD_SHEET_ANGLE = 30.0
CLOUD_SHEET_GAP = 1.0
CLOUD_SHEET_SLOPE = 0.5
CLOUD_SHEET_FEW = 10   # the normals of the sheet test: of this many nearest, and of all


def cloud_triangles(points: NDArray[np.float64], n_neighbors: int = CLOUD_NEIGHBORS,
                    workers: int | None = 1, normals: NDArray[np.float64] | None = None
                    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The union of a point cloud's local Delaunay triangulations (Sharp & Crane 2020, §5.7).

    Each point's ``n_neighbors`` nearest neighbours are projected to its tangent plane (the
    least-squares plane through the point, as robust-laplacian fits it), and the triangles at
    the point of the Delaunay triangulation of the point and its projected neighbours are
    kept. They are found exactly, all points at once: under inversion about the point a
    circle through it becomes a line, so its Delaunay triangles are the edges of the convex
    hull of the inverted neighbours that do not pass through it.

    Neighbours on the other sheet of a thin part (a plate or a blade thinner than a few
    spacings) are passed over for the next nearest (:func:`_other_sheet`): projected to the
    tangent plane they would lie among the point's own, and heat would cross the part (a
    plate 2.8 spacings thick mixed its faces by ``t = 10 h²``).

    Parameters
    ----------
    points : (N, 3) float, finite (see :func:`.geometry.as_vertices`)
    n_neighbors : int
    workers : int or None
        Threads the points are shared over (None, or a cluster client: the cores this
        process may use).
    normals : (N, 3) float, optional, the points' normals (signs do not matter) for the
        sheet test (the filters pass the cloud's, given or estimated); default: the least
        principal axes of each point's nearest :data:`CLOUD_SHEET_FEW` and of all its
        neighbours (both are tried)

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
    tree = cKDTree(points)

    def run(task):   # the chunks' results, in order
        if threads <= 1 or len(chunks) == 1:
            return [task(chunk) for chunk in chunks]
        with ThreadPoolExecutor(min(threads, len(chunks))) as pool:
            return list(pool.map(task, chunks))

    near, distance, normal = (np.concatenate(part) for part in zip(
        *run(partial(_neighbourhoods, (points, tree, n_neighbors, normals is None))),
        strict=True))
    if normals is not None:   # any length, any sign
        normal = np.asarray(normals, dtype=np.float64)
        normal = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    found = run(partial(_local_delaunay, (points, tree, n_neighbors, normal, near, distance)))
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
    points, tree, k, normals, near, distance = context
    n = len(centers)
    near, distance = near[centers], distance[centers]
    across = _other_sheet(points, normals, centers, near, distance)
    wide = min(2 * k + 1, len(points))
    again = np.flatnonzero(across.any(axis=1))
    if len(again) and wide > k + 1:
        # the other sheet's points passed over for the next nearest (those, if too few)
        distance, further = tree.query(points[centers[again]], k=wide)
        order = np.argsort(_other_sheet(points, normals, centers[again], further, distance),
                           axis=1, kind="stable")[:, :k + 1]
        near[again] = np.take_along_axis(further, order, axis=1)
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


def _neighbourhoods(context: tuple[NDArray[np.float64], cKDTree, int, bool],
                    centers: NDArray[np.int64]
                    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Each center's ``k + 1`` nearest points (itself among them) ``(n, k+1)``, their
    distances, and, if asked, two normals ``(n, 2, 3)`` (else ``(n, 0, 3)``): the least
    principal axes of the nearest :data:`CLOUD_SHEET_FEW` and of all (a thread's task). The
    few follow a plate of 3 spacings where all straddle it; all hold a plate of 2 where the
    few straddle it."""
    points, tree, k, axes_too = context
    distance, near = tree.query(points[centers], k=k + 1)
    if not axes_too:
        return near, distance, np.zeros((len(centers), 0, 3))
    axes = []
    for size in (min(CLOUD_SHEET_FEW, k + 1), k + 1):
        group = points[near[:, :size]]
        offsets = group - group.mean(axis=1, keepdims=True)
        axes.append(np.linalg.eigh(np.einsum("nki,nkj->nij", offsets, offsets))[1][:, :, 0])
    return near, distance, np.stack(axes, axis=1)


def _other_sheet(points: NDArray[np.float64], normals: NDArray[np.float64],
                 centers: NDArray[np.int64], near: NDArray[np.int64],
                 distance: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which neighbours ``near`` ``(n, K)`` of ``centers`` (each first among its own, at
    ``distance``) lie on another sheet, by any of the normals ``(N, 3)`` or ``(N, S, 3)``:
    a normal parallel to the center's up to sign (within :data:`CLOUD_SHEET_ANGLE`: signs are
    not trusted, orientation crosses thin sheets too), off the center's tangent plane by at
    least :data:`CLOUD_SHEET_GAP` of its spacing (the median distance to its 4 nearest) and
    by more than :data:`CLOUD_SHEET_SLOPE` of the distance along the plane. Across a crease
    the normals differ; along a curved surface a point that far off the plane is about a
    radian away, where they differ too."""
    normals = normals.reshape(len(normals), -1, 3)
    offset = points[near] - points[centers][:, None, :]
    squared = np.einsum("nkj,nkj->nk", offset, offset)
    spacing = np.median(distance[:, 1:5], axis=1, keepdims=True)
    across = np.zeros(near.shape, bool)
    slope = CLOUD_SHEET_SLOPE**2
    for which in range(normals.shape[1]):
        normal = normals[centers, which]
        height = np.einsum("nkj,nj->nk", offset, normal) ** 2
        # off the plane by more than the slope of the distance along it, in squares
        steep = (height >= (CLOUD_SHEET_GAP * spacing) ** 2) & \
            (height * (1 + slope) > slope * squared)
        rows, cols = np.nonzero(steep)
        parallel = np.abs(np.einsum("ij,ij->i", normals[near[rows, cols], which],
                                    normal[rows])) >= np.cos(np.radians(CLOUD_SHEET_ANGLE))
        across[rows[parallel], cols[parallel]] = True
    return across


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
