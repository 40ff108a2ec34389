"""Discrete Laplace–Beltrami operators as a stiffness matrix ``L`` and a lumped mass ``M``.

Every kind returns ``L`` symmetric positive semi-definite with rows summing to zero and ``M`` a
1-D array of positive vertex masses, so that ``M^-1 L`` approximates ``-Δ`` and the heat
equation reads ``M du/dt = -L u``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .geometry import as_faces, as_vertices, unique_edges
from .parallel import can_fork, default_workers, is_client, map_patches

KINDS = ("cotan", "robust", "knn", "graph")
# Off-diagonal weights at most this share of their diagonal are round-off (see
# without_round_off): on the fans 19,000 are below 1e-14, 388 between 1e-14 and 1e-12.
ROUND_OFF = 1e-12
# The point-cloud Laplacian's neighbours (robust-laplacian's default).
CLOUD_NEIGHBORS = 30
# Clouds of at least this many points per process have their Laplacian built in slabs, one
# process each (see cloud_slabs): robust-laplacian's build is single-threaded, 30 µs a point.
# Two slabs of the 28k bunny's vertices took no less than one build (0.76 against 0.70 s).
CLOUD_SLAB_POINTS = 20_000
# A point's reach, in the largest CLOUD_NEIGHBORS-th neighbour distance among it and its
# neighbours: a row depends on its neighbours' neighbourhoods and the flips beside them. Two
# slabs' rows were those of one build at 2.0 and 2.5 on the 28k bunny's vertices (clean and
# noisy) and the 70k density-stepped cloud; at 1.5, 10 to 52 rows were off by 2 to 10%.
CLOUD_SLAB_MARGIN = 2.5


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


def _stiffness_from_weights(
    rows: NDArray[np.int64], cols: NDArray[np.int64], weights: NDArray[np.float64], n: int
) -> sp.csr_matrix:
    """``D - W`` for symmetric edge weights given once per undirected pair (summed if repeated)."""
    w = sp.coo_matrix((weights, (rows, cols)), shape=(n, n)).tocsr()
    w = w + w.T
    degree = np.asarray(w.sum(axis=1)).ravel()
    return (sp.diags(degree) - w).tocsr()


def cotan_laplacian(
    vertices: ArrayLike, faces: ArrayLike
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Cotangent stiffness and lumped (barycentric) mass of a triangle mesh.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int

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
    mass = np.bincount(tris.ravel(), weights=np.repeat(areas / 3.0, 3), minlength=len(points))
    isolated = mass == 0
    if isolated.any():
        raise ValueError(
            f"{int(isolated.sum())} vertices belong to no face (first: vertex "
            f"{int(np.flatnonzero(isolated)[0])}); remove unreferenced vertices"
        )
    cot = corner_cotangents(points, tris)
    # The corner c weights the opposite edge (c+1, c+2).
    rows = np.concatenate([tris[:, 1], tris[:, 2], tris[:, 0]])
    cols = np.concatenate([tris[:, 2], tris[:, 0], tris[:, 1]])
    weights = 0.5 * np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2]])
    return _stiffness_from_weights(rows, cols, weights, len(points)), mass


def robust_laplacian_of(
    vertices: ArrayLike, faces: ArrayLike | None, *, mollify_factor: float = 1e-5,
    workers: int | None = 1,
) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Intrinsic-Delaunay Laplacian (mesh) or tufted point-cloud Laplacian (``faces=None``).

    Uses the ``robust-laplacian`` package (Sharp & Crane 2020). A point cloud of at least
    ``CLOUD_SLAB_POINTS`` points per process is built in overlapping slabs, one process each
    (:func:`cloud_slabs`); each point's row comes from the slab that owns it, and is the one
    a single build gives (the slabs hold every point the row depends on). Where local
    triangles are degenerate the mollification lengthens every edge by an amount set by the
    whole build's mean edge, which a slab's differs from: on the face scan's vertices as a
    cloud rows then differ by up to 1.2e-4 of their diagonal (median 1e-8); with no
    mollification they are identical there too.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    mollify_factor : float
        Intrinsic mollification, relative to the mean edge length.
    workers : int or None
        Processes for a point cloud's slabs (None: the cores this process may use).

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
    M : (N,) float
    """
    import robust_laplacian

    points = as_vertices(vertices)
    if faces is None:
        if len(points) < 4:
            raise ValueError(f"a point cloud Laplacian needs at least 4 points, got {len(points)}")
        slabs = cloud_slabs(points, cloud_slab_count(len(points), workers))
        if len(slabs) > 1:
            stiffness, masses = _slabbed(points, slabs, mollify_factor)
        else:
            stiffness, mass = robust_laplacian.point_cloud_laplacian(
                points, mollify_factor=mollify_factor,
                n_neighbors=min(CLOUD_NEIGHBORS, len(points) - 1))
            masses = np.asarray(mass.diagonal(), dtype=np.float64)
    else:
        tris = as_faces(faces, len(points))
        stiffness, mass = robust_laplacian.mesh_laplacian(
            points, tris, mollify_factor=mollify_factor
        )
        masses = np.asarray(mass.diagonal(), dtype=np.float64)
    isolated = masses <= 0
    if isolated.any():
        raise ValueError(
            f"{int(isolated.sum())} vertices have no area (first: vertex "
            f"{int(np.flatnonzero(isolated)[0])}); remove unreferenced vertices"
        )
    stiffness = sp.csr_matrix(stiffness, dtype=np.float64)
    # Symmetrize exactly and make rows sum to zero to round-off.
    stiffness = 0.5 * (stiffness + stiffness.T)
    stiffness = stiffness - sp.diags(np.asarray(stiffness.sum(axis=1)).ravel())
    return stiffness.tocsr(), masses


def cloud_slab_count(points: int, workers: int | None) -> int:
    """The slabs a cloud of ``points`` points is asked to be built in over ``workers``
    (None or a cluster client: this machine's cores): one per ``CLOUD_SLAB_POINTS`` points, at
    most one a process, one where workers cannot be forked (slabs one after the other would
    cost more than one build: their overlap). :func:`cloud_slabs` may make fewer."""
    processes = default_workers() if workers is None or is_client(workers) else int(workers)
    return max(1, min(processes if can_fork() else 1, points // CLOUD_SLAB_POINTS))


def cloud_slabs(points: NDArray[np.float64], parts: int
                ) -> list[tuple[NDArray[np.int64], NDArray[np.bool_]]]:
    """Overlapping slabs of a point cloud across its longest principal axis, for building its
    Laplacian in pieces.

    The cuts are at quantiles, so the slabs own about as many points each. A point's reach is
    ``CLOUD_SLAB_MARGIN`` times the largest ``CLOUD_NEIGHBORS``-th neighbour distance among it
    and its neighbours; a slab holds the points it owns and every point within the reach of
    one of them. Fewer slabs than ``parts`` are made when a reach is over half a slab.

    Parameters
    ----------
    points : (N, 3) float
    parts : int, the slabs wanted

    Returns
    -------
    slabs : list of ``(held, owned)``: ``held`` (H,) int, sorted indices of the slab's points;
        ``owned`` (H,) bool, which of them the slab owns. Every point is owned once. One slab
        (all points, all owned) when ``parts <= 1``.
    """
    n = len(points)
    whole = [(np.arange(n), np.ones(n, dtype=bool))]
    if parts <= 1 or n <= CLOUD_NEIGHBORS * 4 * parts:
        return whole
    centered = points - points.mean(axis=0)
    axes = np.linalg.svd(centered[:: max(1, n // 5000)], full_matrices=False)[2]
    x, plane = centered @ axes[0], axes[1:]
    width = float(np.ptp(x)) / parts
    cuts = np.quantile(x, np.arange(1, parts) / parts)
    to_cut = np.abs(x[:, None] - cuts[None, :]).min(axis=1)
    owner = np.searchsorted(cuts, x, side="right")
    tree = cKDTree(points)
    # Reaches are computed for the points near a cut only, in a band widened until it holds
    # every point whose reach crosses one.
    radius = np.full(n, np.nan)
    reach = np.zeros(n)
    band = width / 16
    while True:
        near = np.flatnonzero((to_cut <= band) & (reach == 0))
        if len(near):
            _, neighbours = tree.query(points[near], k=CLOUD_NEIGHBORS + 1, workers=-1)
            unknown = np.unique(neighbours[np.isnan(radius[neighbours])])
            if len(unknown):
                radius[unknown] = tree.query(points[unknown], k=CLOUD_NEIGHBORS + 1,
                                             workers=-1)[0][:, -1]
            reach[near] = CLOUD_SLAB_MARGIN * radius[neighbours].max(axis=1)
        widest = float(reach.max())
        if widest > width / 2:
            return cloud_slabs(points, parts - 1)
        if widest <= band:
            break
        band = widest
    return [(held, owner[held] == part) for part, held in
            enumerate(_reached(points, x, to_cut, centered @ plane.T, owner, cuts, reach,
                               tree))]


def _reached(points: NDArray[np.float64], x: NDArray[np.float64], to_cut: NDArray[np.float64],
             across: NDArray[np.float64], owner: NDArray[np.int64], cuts: NDArray[np.float64],
             reach: NDArray[np.float64], tree: cKDTree) -> list[NDArray[np.int64]]:
    """Each slab's points: those it owns and those within the reach of one of them.

    A point owned by another slab is taken when its distance along ``x`` to the slab is
    within the largest reach of the slab's points in the 3 x 3 cells around it on the cut's
    plane (``across``, (N, 2); ``to_cut``, (N,), is each point's distance along ``x`` to the
    nearest cut): cells as wide as twice the median reach, the few wider
    reaches found by ball queries. Any point within a reach is taken (and a few more).
    """
    crossing = np.flatnonzero(to_cut < reach)
    # no point near a cut reaches over it (a gap in the cloud there): any cell will do
    cell = 2.0 * float(np.median(reach[crossing])) if len(crossing) else 1.0
    cell = max(cell, 1e-12 * float(np.ptp(across)) + 1e-300)
    low = across.min(axis=0)
    shape = np.minimum(np.floor((across.max(axis=0) - low) / cell).astype(np.int64) + 1, 1024)
    cell = max(cell, float(((across.max(axis=0) - low) / shape).max()) * (1 + 1e-9))
    at = np.minimum(np.floor((across - low) / cell).astype(np.int64), shape - 1)
    edges = np.concatenate([[-np.inf], cuts, [np.inf]])
    candidates = np.flatnonzero(to_cut <= float(reach.max()))
    slabs = []
    for part in range(len(cuts) + 1):
        mine = crossing[owner[crossing] == part]
        small = mine[reach[mine] <= cell]
        grid = np.zeros(shape + 2)  # padded: the 3 x 3 dilation below
        np.maximum.at(grid, (at[small, 0] + 1, at[small, 1] + 1), reach[small])
        near = np.max([grid[1 + du:shape[0] + 1 + du, 1 + dv:shape[1] + 1 + dv]
                       for du in (-1, 0, 1) for dv in (-1, 0, 1)], axis=0)
        others = candidates[owner[candidates] != part]
        distance = np.maximum(edges[part] - x[others], x[others] - edges[part + 1])
        taken = [others[distance <= near[at[others, 0], at[others, 1]]]]
        big = mine[reach[mine] > cell]
        if len(big):
            balls = tree.query_ball_point(points[big], reach[big], return_sorted=False)
            taken += [np.asarray(ball, dtype=np.int64) for ball in balls]
        slabs.append(np.unique(np.concatenate([np.flatnonzero(owner == part), *taken])))
    return slabs


def _slab_laplacian(context: tuple[NDArray[np.float64], float], held: NDArray[np.int64]
                    ) -> tuple[sp.coo_matrix, NDArray[np.float64]]:
    """robust-laplacian's point-cloud Laplacian of the points ``held`` (a worker's task)."""
    import robust_laplacian

    points, mollify_factor = context
    stiffness, mass = robust_laplacian.point_cloud_laplacian(
        points[held], mollify_factor=mollify_factor, n_neighbors=CLOUD_NEIGHBORS)
    return sp.coo_matrix(stiffness), np.asarray(mass.diagonal(), dtype=np.float64)


def _slabbed(points: NDArray[np.float64], slabs: list, mollify_factor: float
             ) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """The point-cloud Laplacian from its slabs, one process each: each point's row and mass
    from its owner. Returns ``L`` (N, N) and ``M`` (N,)."""
    rows, cols, values = [], [], []
    mass = np.zeros(len(points))
    built = map_patches(_slab_laplacian, (points, mollify_factor), [held for held, _ in slabs],
                        len(slabs), min_per_worker=1)
    for (held, owned), (stiffness, masses) in zip(slabs, built, strict=True):
        keep = owned[stiffness.row]
        rows.append(held[stiffness.row[keep]])
        cols.append(held[stiffness.col[keep]])
        values.append(stiffness.data[keep])
        mass[held[owned]] = masses[owned]
    stiffness = sp.csr_matrix((np.concatenate(values), (np.concatenate(rows),
                                                         np.concatenate(cols))),
                              shape=(len(points), len(points)))
    return stiffness, mass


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
    stiffness = _stiffness_from_weights(rows, cols, weights, len(points))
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
    stiffness = _stiffness_from_weights(rows, cols, np.ones(len(rows)), len(points))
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
        ``"cotan"``: cotangent weights, barycentric mass (meshes only). ``"robust"``: intrinsic
        Delaunay cotangent Laplacian for meshes, tufted Laplacian for point clouds (the
        ``robust-laplacian`` package). ``"knn"``: Gaussian k-nearest-neighbour weights (point
        clouds, or a mesh's vertices). ``"graph"``: ``D - W`` with unit weights and unit mass.
        ``faces=None`` with ``kind="cotan"`` uses ``"robust"``.
    workers : int or None
        Processes a large point cloud's robust Laplacian is built on (in slabs, identical
        rows; see :func:`robust_laplacian_of`); None: the cores this process may use.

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
        L, M = robust_laplacian_of(vertices, None, workers=workers) if faces is None else \
            cotan_laplacian(vertices, faces)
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
