"""Which Laplacian a heat kernel is built on, and its merged nodes and spectral bound.

:func:`choose_operator` is the whole ``auto`` policy: cotan where its spectrum, stiff edges
merged, is within :data:`AUTO_COTAN_BOUND` / h²; for a point cloud, cotan of its local
Delaunay triangles, then the same without the flat caps where it ends; else robust (intrinsic
Delaunay). The result is an :class:`Operator`, frozen: what a kernel is computed from.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .cloud import cloud_triangles, without_caps
from .coarsen import Aggregation, aggregate_stiff
from .expm import largest_eigenvalue, symmetric_operator
from .geometry import mean_edge_length
from .laplacian import cloud_laplacian, laplacian, usable_normals

# The Laplacians a kernel takes: "auto" is cotan unless its merged spectrum's top passes
# AUTO_COTAN_BOUND / h² (clean meshes: 8.8 to 17.3; the bundled textured bunny 122, the cow
# 79, a plane in long fans 5,134), then robust; a point cloud the same, of the union of its
# local Delaunay triangulations (laplacian.cloud_laplacian), with cotan tried again without
# the triangles' caps before robust (the face scan's vertices: 27,208 -> 25.2).
AUTO_COTAN_BOUND = 30.0

Nodes = tuple[Aggregation, sp.csr_matrix, float]


@dataclass(frozen=True)
class Operator:
    """A Laplacian and what a heat kernel needs of it.

    Attributes
    ----------
    kind : str, the Laplacian used (``"given"`` for one passed in)
    L : (N, N) csr, stiffness; M : (N,) float, lumped mass
    length_scale : float, length² per unit of ``t`` (1 for the metric kinds; the graph kind
        is rescaled by it)
    aggregation : :class:`.coarsen.Aggregation`, the nodes (stiff edges' ends merged)
    S : (K, K) csr, the nodes' symmetric operator ``M^-1/2 L M^-1/2``
    bound : float, an upper bound of the spectrum of ``S``
    caps_dropped : int, a point cloud's local triangles ``auto`` left out as caps
    """

    kind: str
    L: sp.csr_matrix
    M: NDArray[np.float64]
    length_scale: float
    aggregation: Aggregation
    S: sp.csr_matrix
    bound: float
    caps_dropped: int = 0


def choose_operator(points: NDArray[np.float64], faces: NDArray | None, kind: str, *,
                    stiffness_limit: float,
                    operator: tuple[sp.spmatrix, NDArray] | None = None,
                    workers: object = None, normals: NDArray | None = None) -> Operator:
    """The operator of ``points`` (``(N, 3)``) and ``faces`` (``(F, 3)``, None for a point
    cloud) for ``kind`` (one of :data:`LAPLACIANS`), or the given ``(L, M)``; a cloud's
    ``normals`` ``(N, 3)``, if given, serve its test of thin sheets (:func:`.cloud.
    cloud_triangles`)."""
    if operator is not None:
        L, M = operator
        L = sp.csr_matrix(L, dtype=np.float64)
        M = np.asarray(M, dtype=np.float64)
        n = len(points)
        if L.shape != (n, n) or M.shape != (n,):
            raise ValueError(f"operator must be (L, M) of shapes ({n}, {n}) and ({n},), got "
                             f"{L.shape} and {M.shape}")
        return _operator("given", L, M, points, stiffness_limit)
    if kind != "auto":
        return _operator(kind, *laplacian(points, faces, kind=kind, workers=workers,
                                          normals=normals), points, stiffness_limit)
    # a point cloud as the union of its local Delaunay triangulations; then cotangent weights
    # where they are sound (the paper's operator, cheap), for a cloud then without the flat
    # caps where it ends (a range grid's border rows), and intrinsic Delaunay ones where even
    # merged they leave the spectrum wide (fans, needles, points in near-coincident pairs)
    cloud = faces is None
    if cloud:
        triangles = cloud_triangles(points, workers=workers,
                                    normals=usable_normals(normals, len(points)))
        faces = triangles[0]

        def build(kind: str) -> tuple[sp.csr_matrix, NDArray]:
            return cloud_laplacian(points, triangles, kind)
    else:
        def build(kind: str) -> tuple[sp.csr_matrix, NDArray]:
            return laplacian(points, faces, kind=kind)
    h = mean_edge_length(points, faces)
    limit = AUTO_COTAN_BOUND / (h * h)
    nodes, cotan = _cotan_within(lambda: build("cotan"), points, stiffness_limit, limit)
    caps = 0
    if nodes is None and cloud:
        # the caps along a cloud's border or crease: cotan without them, if it holds
        capless = without_caps(points, triangles)
        if len(capless[0]) < len(faces):
            nodes, cotan = _cotan_within(lambda: cloud_laplacian(points, capless, "cotan"),
                                         points, stiffness_limit, limit)
            if nodes is not None:
                caps = len(faces) - len(capless[0])
    if nodes is not None:
        assert cotan is not None
        return _operator("cotan", *cotan, points, stiffness_limit, nodes, caps)
    return _operator("robust", *build("robust"), points, stiffness_limit)


def _operator(kind: str, L: sp.spmatrix, M: NDArray, points: NDArray, stiffness_limit: float,
              nodes: Nodes | None = None, caps: int = 0) -> Operator:
    """The operator, its merged nodes, symmetric form and spectral bound (``nodes``: those
    three, where already found)."""
    length_scale = _length_scale(points, L, M)
    if kind == "graph":
        # hops to length²: t means the same as for the metric kinds
        L = L / length_scale
        length_scale = 1.0
    if nodes is None:
        aggregation, S = _merged(L, M, points, stiffness_limit)
        nodes = aggregation, S, largest_eigenvalue(S, aggregation.start_vector())
    return Operator(kind, sp.csr_matrix(L), M, length_scale, nodes[0], nodes[1],
                    float(nodes[2]), caps)


def _merged(L: sp.spmatrix, M: NDArray, points: NDArray, stiffness_limit: float
            ) -> tuple[Aggregation, sp.csr_matrix]:
    """``(L, M)``'s stiff edges merged, and the nodes' symmetric operator."""
    aggregation = aggregate_stiff(L, M, points, stiffness_limit)
    return aggregation, symmetric_operator(aggregation.L, aggregation.M)


def _cotan_within(build: Callable[[], tuple[sp.csr_matrix, NDArray]], points: NDArray,
                  stiffness_limit: float, limit: float
                  ) -> tuple[Nodes | None, tuple[sp.csr_matrix, NDArray] | None]:
    """``auto``'s trial: the cotangent operator ``build()`` gives and, if its merged spectrum
    is within ``limit`` (:func:`_within`), its nodes; None for both where it has a face of no
    area (cotangents are undefined there, the intrinsic Delaunay Laplacian is not)."""
    try:
        cotan = build()
    except ValueError:
        return None, None
    return _within(*cotan, points, stiffness_limit, limit), cotan


def _within(L: sp.spmatrix, M: NDArray, points: NDArray, stiffness_limit: float, limit: float
            ) -> Nodes | None:
    """The merged nodes, symmetric operator and spectral bound of ``(L, M)`` if the bound is
    at most ``limit``, else None; a diagonal entry of the symmetric operator (a Rayleigh
    quotient) over ``limit`` settles it without Lanczos."""
    aggregation, S = _merged(L, M, points, stiffness_limit)
    if S.diagonal().max() > limit:
        return None
    bound = largest_eigenvalue(S, aggregation.start_vector())
    return (aggregation, S, bound) if bound <= limit else None


def _length_scale(points: NDArray, L: sp.spmatrix, M: NDArray) -> float:
    """Median of :func:`length_ratios` (its positive ones): the squared length one unit of
    ``t`` diffuses over (1 for a consistent Laplacian, about ``1.5 h²`` for ``"graph"``)."""
    ratio = length_ratios(points, L, M)
    return float(np.median(ratio[ratio > 0])) if (ratio > 0).any() else 1.0


def length_ratios(points: NDArray, L: sp.spmatrix, M: NDArray) -> NDArray[np.float64]:
    """``(1/4) sum_j w_ij |p_i - p_j|^2 / M_i`` at each vertex, ``(N,)``: a vertex's figure
    of the length scale (a row's, so that a partition's complete vertices have the whole
    mesh's)."""
    n = len(points)
    W = -sp.triu(L, k=1).tocoo()
    d2 = ((points[W.row] - points[W.col]) ** 2).sum(axis=1)
    moment = np.bincount(W.row, W.data * d2, n) + np.bincount(W.col, W.data * d2, n)
    return 0.25 * moment / M
