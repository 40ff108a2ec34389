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
SIGNIFICANCE = 6.0  # a shallow crease's kink: this many of its standard errors
TIGHT = 10        # fitted again to this many where NARROW's fit fails too (plates' rims)...
TIGHT_KINK = 2.0  # ... fitting two planes this much better than a quadric,
TIGHT_SIGNIFICANCE = 10.0  # ... meeting at a kink of this many standard errors
BATCH = 65536     # candidates whose neighbourhoods are held at once


def locate_creases(points: ArrayLike, candidates: ArrayLike, directions: ArrayLike,
                   spacing: float, *, normals: ArrayLike | None = None,
                   min_angle: float, neighbours: int = LOCAL,
                   narrow: int = NARROW, tight: int = TIGHT, kink_angle: float | None = None,
                   clear: ArrayLike | None = None) -> NDArray[np.bool_]:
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

    With ``normals``, a candidate whose planes still fail is tried a third time on its
    ``tight`` nearest points, where the planes must hold aligned normals too, fit the points
    :data:`TIGHT_KINK` times better than a quadric, and meet at a kink of
    :data:`TIGHT_SIGNIFICANCE` standard errors or more (two planes meeting on their line,
    as one height field over their mean, each point on its side of the line: on 10 points,
    noise of 10% of the spacing fits two planes as well as a crease does, and the kink's
    significance is what tells them apart). On a plate 2.3 spacings thick even the 14
    nearest points of a rim point hold its three faces; the 10 nearest hold two.

    With ``kink_angle``, creases from ``kink_angle`` up to ``min_angle`` are labelled too,
    and so are the candidates not ``clear`` at any angle from ``kink_angle``, where the kink
    stands out of the noise around it (:func:`_kinks`). The neighbours are fitted as one
    height field over the planes' intersection, with a slope that may jump there and a
    curvature on either side: its slope must jump by ``kink_angle`` or more, at least
    :data:`SIGNIFICANCE` standard errors of the fit. A fillet or a bore's wall meeting a flat
    face has two planes meeting at 13–18° on its 20 nearest points, and a quadric fits them
    worse than the planes do, but the slope does not jump: 5–8° at 3–6.5 standard errors
    (the generated rounded block, clean). A 16° ridge and the 18° edges of a flat on a round
    shaft jump by 12–19°, at 8 standard errors or more. Noise of 10% of the spacing leaves
    both under 4 standard errors: there a crease under ``min_angle`` is not told from a
    fillet, and is not labelled.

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
    tight : int, the neighbourhood of the third fit (none if not under ``narrow``, or
        without ``normals``)
    kink_angle : float, optional, degrees: creases from this angle up to ``min_angle`` are
        labelled where their kink is significant
    clear : (M,) bool, optional, the candidates that may be labelled on their planes alone
        (default: all); the others need a significant kink of ``kink_angle`` or more

    Returns
    -------
    on_crease : (M,) bool
    """
    points = np.asarray(points, dtype=np.float64)
    candidates = np.asarray(candidates, dtype=np.int64)
    directions = np.asarray(directions, dtype=np.float64)
    normals = None if normals is None else np.asarray(normals, dtype=np.float64)
    clear = np.ones(len(candidates), bool) if clear is None else np.asarray(clear, bool)
    k = min(neighbours, len(points))
    if k < 4 or not candidates.size:
        return np.zeros(len(candidates), bool)
    tree = cKDTree(points)
    angles = (min_angle, kink_angle)
    found = _located(points, tree, candidates, directions, spacing, normals, angles, clear, k)
    if 4 <= narrow < k:
        failed = np.flatnonzero(~found)
        found[failed] = _located(points, tree, candidates[failed], directions[failed],
                                 spacing, normals, angles, clear[failed], narrow, ALIGNED)
        if normals is not None and 4 <= tight < narrow:
            failed = np.flatnonzero(~found & clear)
            found[failed] = _located(points, tree, candidates[failed], directions[failed],
                                     spacing, normals, (min_angle, None), clear[failed], tight,
                                     ALIGNED, (TIGHT_KINK, TIGHT_SIGNIFICANCE))
    return found


def _located(points: NDArray, tree: cKDTree, candidates: NDArray[np.int64],
             directions: NDArray, spacing: float, normals: NDArray | None,
             angles: tuple[float, float | None], clear: NDArray[np.bool_], k: int,
             aligned: float = 0.0, tight: tuple[float, float] | None = None
             ) -> NDArray[np.bool_]:
    """:func:`locate_creases`'s test on the ``k`` nearest points of each candidate, its
    ``(min_angle, kink_angle)``; with ``normals``, each plane's points' normals must also lie
    within ``arccos(aligned)`` of the plane's, on average (``|cos|``); ``tight``, the third
    fit's ``(kink, significance)``: the quadric's residual over the planes' at least
    ``kink`` (instead of :data:`KINK`), and the planes' hinge significant (needs normals)."""
    found = np.zeros(len(candidates), bool)
    minimum = np.ceil(SIDE * k)
    min_angle, kink_angle = angles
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
        to_crossing = alpha[:, None] * normal_a + beta[:, None] * normal_b
        gap = np.linalg.norm(to_crossing, axis=1)
        count = first.sum(axis=1)
        two = np.minimum(np.abs(np.einsum("bkj,bj->bk", near - center_a[:, None], normal_a)),
                         np.abs(np.einsum("bkj,bj->bk", near - center_b[:, None], normal_b)))
        ratio = KINK if tight is None else tight[0]
        fits = (gap <= ROW * spacing) & (np.minimum(count, k - count) >= minimum) & \
            (_quadric_residual(near) >= ratio * np.sqrt(np.mean(two**2, axis=1)))
        if normals is not None and aligned > 0:
            cos_a = np.abs(np.einsum("bkj,bj->bk", normal, normal_a))
            cos_b = np.abs(np.einsum("bkj,bj->bk", normal, normal_b))
            fits &= (np.minimum(np.sum(cos_a * first, axis=1) / np.maximum(count, 1),
                                np.sum(cos_b * ~first, axis=1) /
                                np.maximum(k - count, 1)) >= aligned)
        passed = fits & (np.abs(ab) <= cosine) & clear[block]
        if tight is not None and normals is not None:
            need = np.flatnonzero(passed)
            # each plane's normal the way its points' normals point
            side = first[need, :, None]
            facing_a = np.sign(np.einsum("bj,bj->b", normal_a[need],
                                         np.sum(normal[need] * side, axis=1)) + 1e-300)
            facing_b = np.sign(np.einsum("bj,bj->b", normal_b[need],
                                         np.sum(normal[need] * ~side, axis=1)) + 1e-300)
            _, significance = _kinks(near[need], at[need] + to_crossing[need],
                                     facing_a[:, None] * normal_a[need],
                                     facing_b[:, None] * normal_b[need], curved=False)
            passed[need] = significance >= tight[1]
        if kink_angle is not None:
            need = np.flatnonzero(fits & ~passed &
                                  (np.abs(ab) <= np.cos(np.radians(kink_angle))))
            # the normals the same way (under 90° apart)
            facing = np.sign(np.einsum("bj,bj->b", normal_a[need], normal_b[need]) + 1e-300)
            kink, significance = _kinks(near[need], at[need] + to_crossing[need],
                                        normal_a[need], facing[:, None] * normal_b[need])
            passed[need] = (kink >= kink_angle) & (significance >= SIGNIFICANCE)
        found[block] = passed
    return found


def _kinks(points: NDArray, crossing: NDArray, normal_a: NDArray, normal_b: NDArray,
           curved: bool = True) -> tuple[NDArray, NDArray]:
    """The kink of each batch's surface at its two planes' intersection: for ``points (B,
    k, 3)``, the planes' unit normals ``(B, 3)``, pointing the same side of the surface, and
    a point of their intersection ``(B, 3)``, the least-squares height field ``z = a + b u +
    d |u| + c u² + e u |u| + f v + g v² + m u v`` over the planes' mean (``u`` across the
    intersection, ``v`` along it): its slope jumps from ``b - d`` to ``b + d`` across the
    line, with a curvature of its own on either side (without ``curved``, ``z = a + b u +
    d |u| + f v``: two planes meeting on the line, each point on its side). Returns the jump,
    degrees ``(B,)``, and ``|d|`` over its standard error ``(B,)`` (from the fit's
    residuals: the noise there, whatever the cloud's)."""
    mean = normal_a + normal_b
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    along = np.cross(normal_a, normal_b)
    along /= np.maximum(np.linalg.norm(along, axis=1, keepdims=True), 1e-300)
    spread = points - crossing[:, None]
    u, v, z = (np.einsum("bkj,bj->bk", spread, axis)
               for axis in (np.cross(mean, along), along, mean))
    w = np.abs(u)
    terms = [np.ones_like(u), u, w, v]
    if curved:
        terms += [u * u, u * w, v * v, u * v]
    design = np.stack(terms, axis=2)
    gram = np.einsum("bki,bkj->bij", design, design)
    gram += 1e-12 * np.trace(gram, axis1=1, axis2=2)[:, None, None] * np.eye(design.shape[2])
    inverse = np.linalg.inv(gram)
    coefficients = np.einsum("bij,bkj,bk->bi", inverse, design, z)
    residual = z - np.einsum("bki,bi->bk", design, coefficients)
    freedom = max(design.shape[1] - design.shape[2], 1)
    variance = np.sum(residual**2, axis=1) / freedom * inverse[:, 2, 2]
    slope, jump = coefficients[:, 1], coefficients[:, 2]
    kink = np.degrees(np.abs(np.arctan(slope + jump) - np.arctan(slope - jump)))
    return kink, np.abs(jump) / np.sqrt(np.maximum(variance, 1e-300))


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
