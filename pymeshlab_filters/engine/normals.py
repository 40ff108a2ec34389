"""Normals of a point cloud from its positions alone: multi-scale PCA, oriented consistently.

A point's normal is the least-variance axis of its nearest neighbours. One neighbourhood size
does not suit every point: few neighbours follow noise, many straddle creases. So each point
takes, of several sizes, the one whose neighbours lie flattest (the least *surface variation*
``λ0 / (λ0 + λ1 + λ2)``, Pauly et al. 2002): many neighbours on noisy flat parts, few beside a
crease. The signs are then made consistent as Hoppe et al. (1992) do: along a minimum spanning
tree of the neighbours' graph weighted by ``1 - |n_i · n_j|``, each normal takes its parent's
side. Pairs whose offset leaves the tangent plane steeply are not in that graph (the two faces
of a thin sheet are not neighbours for the signs). Each connected part starts from its point
farthest from the part's centroid, its normal pointing away from the centroid.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

# neighbourhood sizes (each point takes the flattest), the graph the signs travel on, and
# how far out of its tangent plane a neighbour may lie for the signs (sine of the angle)
SCALES = (10, 20, 40)
ORIENT_NEIGHBOURS = 10
TANGENT_SINE = 0.5
CHUNK = 20_000


def estimate_normals(points: ArrayLike, scales: tuple[int, ...] = SCALES
                     ) -> NDArray[np.float64]:
    """Unit normals of a point cloud, oriented consistently (see the module).

    Parameters
    ----------
    points : (N, 3) float, N >= 4
    scales : neighbourhood sizes (points, each at least 4) to choose from

    Returns
    -------
    normals : (N, 3) float, unit length
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4:
        raise ValueError(f"points must be (N, 3) with N >= 4, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points must be finite")
    sizes = sorted({min(int(k), len(p)) for k in scales})
    if sizes[0] < 4:
        raise ValueError(f"scales must be at least 4 points, got {scales}")
    tree = cKDTree(p)
    _, near = tree.query(p, k=max(sizes[-1], ORIENT_NEIGHBOURS + 1))
    normals = np.empty_like(p)
    for start in range(0, len(p), CHUNK):
        stop = min(start + CHUNK, len(p))
        best = np.full(stop - start, np.inf)
        for k in sizes:
            normal, variation = _pca(p, near[start:stop, :k])
            better = variation < best
            normals[start:stop][better] = normal[better]
            best[better] = variation[better]
    return orient(p, normals, near[:, 1:ORIENT_NEIGHBOURS + 1])


def _pca(p: NDArray, near: NDArray[np.int64]) -> tuple[NDArray, NDArray]:
    """Least-variance axes ``(M, 3)`` and surface variations ``(M,)`` of neighbourhoods."""
    offsets = p[near] - p[near].mean(axis=1, keepdims=True)
    covariance = np.einsum("mki,mkj->mij", offsets, offsets)
    values, vectors = np.linalg.eigh(covariance)
    total = values.sum(axis=1)
    variation = np.where(total > 0, values[:, 0] / np.where(total > 0, total, 1.0), 1.0)
    return vectors[:, :, 0], variation


def orient(points: NDArray, normals: NDArray, near: NDArray[np.int64]) -> NDArray[np.float64]:
    """``normals`` with signs made consistent along a minimum spanning tree of the neighbour
    pairs ``near`` ``(N, K)`` (the module says which pairs and how)."""
    n = len(points)
    rows = np.repeat(np.arange(n), near.shape[1])
    cols = near.ravel()
    offset = points[cols] - points[rows]
    length = np.linalg.norm(offset, axis=1)
    height = np.abs(np.einsum("ij,ij->i", offset, normals[rows]))
    flat = (rows != cols) & (height <= TANGENT_SINE * np.maximum(length, 1e-300))
    rows, cols = rows[flat], cols[flat]
    weight = 1.0 - np.abs(np.einsum("ij,ij->i", normals[rows], normals[cols])) + 1e-6
    graph = sp.csr_matrix((weight, (rows, cols)), shape=(n, n))
    tree = minimum_spanning_tree(graph.maximum(graph.T))
    tree = tree.maximum(tree.T)
    count, part = connected_components(tree, directed=False)
    sign = np.ones(n)
    for label in range(count):
        members = np.flatnonzero(part == label)
        centre = points[members].mean(axis=0)
        far = members[np.argmax(np.linalg.norm(points[members] - centre, axis=1))]
        order, parent = breadth_first_order(tree, far, directed=False)
        # each node's side relative to its parent's, then the products down the tree
        relative = np.sign(np.einsum("ij,ij->i", normals[order[1:]],
                                     normals[parent[order[1:]]])).tolist()
        signs = sign.tolist()
        signs[far] = 1.0 if np.dot(normals[far], points[far] - centre) >= 0 else -1.0
        for node, up, side in zip(order[1:].tolist(), parent[order[1:]].tolist(), relative,
                                  strict=True):
            signs[node] = signs[up] * (side or 1.0)
        sign = np.asarray(signs)
    out = normals * sign[:, None]
    return out / np.linalg.norm(out, axis=1, keepdims=True)
