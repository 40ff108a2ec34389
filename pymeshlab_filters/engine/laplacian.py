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

from mahf.choices import KINDS

from .cloud import cloud_triangles
from .geometry import (
    as_faces,
    as_vertices,
    corner_cotangents,
    stiffness_from_weights,
    unique_edges,
)
from .intrinsic import tufted_laplacian

# Off-diagonal weights at most this share of their diagonal are round-off (see
# without_round_off): on the fans 19,000 are below 1e-14, 388 between 1e-14 and 1e-12.
ROUND_OFF = 1e-12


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
    workers: int | None = 1, normals: ArrayLike | None = None, epsilon: float | None = None,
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
    normals : (N, 3) float, optional, a point cloud's normals (see :func:`laplacian`)
    epsilon : float, optional, a mesh's mollification given (a partition's is the whole
        mesh's, :func:`.intrinsic.mollification`); it needs edges of at most two faces

    Returns
    -------
    L : (N, N) scipy.sparse.csr_matrix
    M : (N,) float
    """
    if faces is None:
        return cloud_laplacian(*_cloud(vertices, workers, normals), "robust",
                               mollify_factor=mollify_factor)
    points = as_vertices(vertices)
    return _robust(points, as_faces(faces, len(points)), mollify_factor, epsilon=epsilon)


def _cloud(vertices: ArrayLike, workers: int | None, normals: ArrayLike | None = None
           ) -> tuple[NDArray[np.float64], tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """A point cloud's points (N, 3) and its local triangles (:func:`cloud_triangles`)."""
    points = as_vertices(vertices)
    return points, cloud_triangles(points, workers=workers, normals=usable_normals(normals,
                                                                                  len(points)))


def usable_normals(normals: ArrayLike | None, n: int) -> NDArray[np.float64] | None:
    """Normals ``(n, 3)`` (any length) for a cloud's sheet test, or None (the cloud's own)
    where none are given or some vanish."""
    if normals is None:
        return None
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != (n, 3) or not np.isfinite(normals).all() or \
            not (np.linalg.norm(normals, axis=1) > 1e-12).all():
        return None
    return normals


def _robust(points: NDArray[np.float64], tris: NDArray[np.int64], mollify_factor: float,
            share: float = 1.0, epsilon: float | None = None
            ) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """robust-laplacian's Laplacian of ``tris`` (a soup: repeated triangles stack), times
    ``share``; symmetrized exactly, rows summing to zero. A mesh whose edges have at most two
    faces gets it from :func:`.intrinsic.tufted_laplacian` (the same matrices, to round-off,
    in a third of the time on 24k vertices); any other from robust-laplacian itself."""
    # a point cloud's stack (share 1/3) repeats triangles: edges of three or more faces,
    # which tufted_laplacian leaves to robust-laplacian after sorting every edge
    found = tufted_laplacian(points, tris, mollify_factor, epsilon) if share == 1.0 else None
    if found is None and epsilon is not None:
        raise ValueError("a given mollification needs a mesh whose edges have at most two "
                         "faces")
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
    workers: int | None = 1, normals: ArrayLike | None = None,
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
    normals : (N, 3) float, optional, a point cloud's normals (any sign), for
        :func:`cloud_triangles`' test of thin sheets; without them, its own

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
            cloud_laplacian(*_cloud(vertices, workers, normals), "cotan")
    elif kind == "robust":
        L, M = robust_laplacian_of(vertices, faces, workers=workers, normals=normals)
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
    # only the rows that lost an entry get their diagonal again (a row's answer: the same in
    # a partition of the mesh as in the whole)
    touched = np.bincount(row[negligible], minlength=L.shape[0]) > 0
    return (L - sp.diags(np.asarray(L.sum(axis=1)).ravel() * touched)).tocsr()
