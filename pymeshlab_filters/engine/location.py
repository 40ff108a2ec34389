"""Creases located on the surfaces that meet there (step 4 of :mod:`.features`): two planes
fitted to a point's nearest neighbours, k-planes style, and where they meet.

The constants were fitted with the rest of the detector's (see :mod:`.features`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

LOCAL = 20        # the neighbours two planes are fitted to
NARROW = 14       # fitted again to this many where LOCAL's fit fails (faces under 3 spacings)
ALIGNED = 0.7     # the second fit's planes: their points' normals within 45° of theirs (mean)
ROW = 0.8         # labelled within this many spacings of the planes' intersection
SIDE = 0.3        # each plane holds at least this share of the neighbours
ITERATIONS = 3    # rounds of k-planes (each point to the nearer plane)
KINK = 1.3        # a crease's points fit two planes this much better than a quadric
BATCH = 65536     # candidates whose neighbourhoods are held at once


def locate_creases(points: ArrayLike, candidates: ArrayLike, directions: ArrayLike,
                   spacing: float, *, normals: ArrayLike | None = None,
                   min_angle: float, neighbours: int = LOCAL,
                   narrow: int = NARROW) -> NDArray[np.bool_]:
    """Which candidate points lie on a crease: two planes fitted to each one's ``neighbours``
    nearest points meet within :data:`ROW` spacings of it, at ``min_angle`` degrees or more,
    each plane holding at least :data:`SIDE` of the neighbours, and the two planes fit the
    points :data:`KINK` times better (root mean square distance) than one smooth quadric
    height field does. The last test keeps fillets and cylinders out: two planes meet at
    20° or more on any 20 points of a fillet of 8 spacings' radius, but a quadric fits them
    to the noise (measured on generated parts: residual ratio under 1.34 at the 90th
    percentile on fillets, over 1.75 at the 10th on creases, noise 10% of the spacing).

    The neighbours are split first by their normals (towards the normal of the farthest
    neighbour on one side of the direction of change or the other; without normals, by the
    side itself), then, :data:`ITERATIONS` times, each to the plane it is nearer to, and the
    planes fitted again (least squares: centroid and smallest principal axis).

    A candidate that fails is tried again on its ``narrow`` nearest points. On a face
    narrower than 3 spacings (a thin plate's rim, a rib's top) the 20 nearest hold the next
    face too, three planes that two fit badly; the 14 nearest hold two. That second fit also
    asks each plane's points' normals to lie within 45° of the plane's on average
    (:data:`ALIGNED`): near a 19° blade's edge, where it is about 2 spacings thick and the
    14 nearest of a face's point hold 3 of the other face's, the second fit alone labelled
    such points 5–6 spacings from the edge, and with this test none. On the generated parts
    and the PCEDNet default set it lifted both sets' median MCC when clean; with noise, over
    draws of the noise, it is up on average (one draw's median fell by 0.009, within the
    draws' spread of 0.012), and a plate 2.3 spacings thick went from 0.149 to 0.389 (fitted
    on those sets: 12 or 16 neighbours, or no alignment test, gave less on one set or
    another).

    Parameters
    ----------
    points : (N, 3) float
    candidates : (M,) int, the points to decide
    directions : (M, 3) float, their direction of change (across the crease)
    spacing : float, the point spacing
    normals : (N, 3) float, optional, unit normals of all the points
    min_angle : float, degrees: planes meeting at less are one surface
    neighbours : int, the neighbourhood of the fit
    narrow : int, the neighbourhood of the second fit (no second fit if not under
        ``neighbours``)

    Returns
    -------
    on_crease : (M,) bool
    """
    points = np.asarray(points, dtype=np.float64)
    candidates = np.asarray(candidates, dtype=np.int64)
    directions = np.asarray(directions, dtype=np.float64)
    normals = None if normals is None else np.asarray(normals, dtype=np.float64)
    k = min(neighbours, len(points))
    if k < 4 or not candidates.size:
        return np.zeros(len(candidates), bool)
    tree = cKDTree(points)
    found = _located(points, tree, candidates, directions, spacing, normals, min_angle, k)
    if 4 <= narrow < k:
        failed = np.flatnonzero(~found)
        found[failed] = _located(points, tree, candidates[failed], directions[failed],
                                 spacing, normals, min_angle, narrow, ALIGNED)
    return found


def _located(points: NDArray, tree: cKDTree, candidates: NDArray[np.int64],
             directions: NDArray, spacing: float, normals: NDArray | None, min_angle: float,
             k: int, aligned: float = 0.0) -> NDArray[np.bool_]:
    """:func:`locate_creases`'s test on the ``k`` nearest points of each candidate; with
    ``normals``, each plane's points' normals must also lie within ``arccos(aligned)`` of
    the plane's, on average (``|cos|``)."""
    found = np.zeros(len(candidates), bool)
    minimum = np.ceil(SIDE * k)
    cosine = np.cos(np.radians(min_angle))
    for start in range(0, len(candidates), BATCH):
        block = slice(start, start + BATCH)
        at = points[candidates[block]]
        index = tree.query(at, k=k)[1]
        near = points[index]                                           # (B, k, 3)
        offset = np.einsum("bkj,bj->bk", near - at[:, None], directions[block])
        if normals is None:
            first = offset > 0
        else:
            normal = normals[index]
            rows = np.arange(len(at))
            apart = normal[rows, offset.argmax(axis=1)] - normal[rows, offset.argmin(axis=1)]
            first = np.einsum("bkj,bj->bk", normal, apart) > 0
        for _ in range(ITERATIONS + 1):
            center_a, normal_a = _planes(near, first)
            center_b, normal_b = _planes(near, ~first)
            if _ == ITERATIONS:
                break
            first = np.abs(np.einsum("bkj,bj->bk", near - center_a[:, None], normal_a)) < \
                np.abs(np.einsum("bkj,bj->bk", near - center_b[:, None], normal_b))
        # the point of both planes nearest the candidate: at + alpha n_a + beta n_b
        ab = np.einsum("bj,bj->b", normal_a, normal_b)
        to_a = np.einsum("bj,bj->b", normal_a, center_a - at)
        to_b = np.einsum("bj,bj->b", normal_b, center_b - at)
        det = np.maximum(1.0 - ab * ab, 1e-12)
        alpha, beta = (to_a - ab * to_b) / det, (to_b - ab * to_a) / det
        gap = np.linalg.norm(alpha[:, None] * normal_a + beta[:, None] * normal_b, axis=1)
        count = first.sum(axis=1)
        two = np.minimum(np.abs(np.einsum("bkj,bj->bk", near - center_a[:, None], normal_a)),
                         np.abs(np.einsum("bkj,bj->bk", near - center_b[:, None], normal_b)))
        found[block] = (np.abs(ab) <= cosine) & (gap <= ROW * spacing) & \
            (np.minimum(count, k - count) >= minimum) & \
            (_quadric_residual(near) >= KINK * np.sqrt(np.mean(two**2, axis=1)))
        if normals is not None and aligned > 0:
            cos_a = np.abs(np.einsum("bkj,bj->bk", normal, normal_a))
            cos_b = np.abs(np.einsum("bkj,bj->bk", normal, normal_b))
            found[block] &= (np.minimum(np.sum(cos_a * first, axis=1) / np.maximum(count, 1),
                                        np.sum(cos_b * ~first, axis=1) /
                                        np.maximum(k - count, 1)) >= aligned)
    return found


def _quadric_residual(points: NDArray) -> NDArray:
    """Root mean square residual ``(B,)`` of the least-squares quadric height field over
    each batch's own plane, for ``points (B, k, 3)``."""
    center, normal = _planes(points, np.ones(points.shape[:2], bool))
    helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(normal, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normal, u)
    spread = points - center[:, None]
    a, b, z = (np.einsum("bkj,bj->bk", spread, axis) for axis in (u, v, normal))
    design = np.stack([a * a, a * b, b * b, a, b, np.ones_like(a)], axis=2)     # (B, k, 6)
    gram = np.einsum("bki,bkj->bij", design, design)
    gram += 1e-12 * np.trace(gram, axis1=1, axis2=2)[:, None, None] * np.eye(6)
    coefficients = np.linalg.solve(gram, np.einsum("bki,bk->bi", design, z)[..., None])
    return np.sqrt(np.mean((z - (design @ coefficients)[..., 0]) ** 2, axis=1))


def _planes(points: NDArray, member: NDArray[np.bool_]) -> tuple[NDArray, NDArray]:
    """Least-squares planes of batches: ``points (B, k, 3)``, ``member (B, k)`` which points
    belong; the centroids ``(B, 3)`` and unit normals ``(B, 3)``."""
    weight = member.astype(np.float64)
    total = np.maximum(weight.sum(axis=1, keepdims=True), 1e-300)
    center = np.einsum("bk,bkj->bj", weight, points) / total
    spread = points - center[:, None]
    covariance = np.einsum("bk,bki,bkj->bij", weight, spread, spread)
    return center, np.linalg.eigh(covariance)[1][:, :, 0]
