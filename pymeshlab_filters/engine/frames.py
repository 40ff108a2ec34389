"""Tangent frames at vertices and the azimuth of neighbours in them."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def unit_normals(normals: ArrayLike, n_vertices: int) -> NDArray[np.float64]:
    """Normals re-normalized to unit length.

    Parameters
    ----------
    normals : (N, 3) float
    n_vertices : int, the expected N

    Raises
    ------
    ValueError
        On a wrong shape, NaN/inf, or a zero normal.
    """
    array = np.array(normals, dtype=np.float64, copy=True)
    if array.shape != (n_vertices, 3):
        raise ValueError(f"normals must have shape ({n_vertices}, 3), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError("normals contain NaN or infinite values")
    length = np.linalg.norm(array, axis=1)
    zero = length <= 1e-12
    if zero.any():
        raise ValueError(f"{int(zero.sum())} normals have zero length (first: vertex "
                         f"{int(np.flatnonzero(zero)[0])}); compute vertex normals first")
    array /= length[:, None]   # in place: one (N, 3) array, the same numbers
    return array


# vertices framed at a time
FRAME_BLOCK = 1 << 16


def tangent_frames(normals: ArrayLike, reference: ArrayLike | None = None
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """An orthonormal tangent frame ``(e1, e2)`` at each vertex, ``e1 × e2 = n``.

    Parameters
    ----------
    normals : (N, 3) float, any non-zero length
    reference : (N, 3) float, optional
        ``e1`` is the normalized projection of ``reference`` on the tangent plane. Where it is
        missing (None), or nearly parallel to the normal, the coordinate axis least aligned with
        the normal is projected instead.

    Returns
    -------
    e1, e2 : (N, 3) float each
    """
    n = unit_normals(normals, np.shape(normals)[0])
    if reference is not None:
        reference = checked_reference(reference, len(n))
    e1, e2 = np.empty_like(n), np.empty_like(n)
    # a block of vertices at a time (each row's numbers are its own): the temporaries are
    # the block's, not seven arrays of the mesh's on a cluster's client
    for start in range(0, len(n), FRAME_BLOCK):
        rows = slice(start, start + FRAME_BLOCK)
        e1[rows], e2[rows] = _frames(n[rows], None if reference is None else reference[rows])
    return e1, e2


def checked_reference(reference: ArrayLike, n_vertices: int) -> NDArray[np.float64]:
    """A copy of :func:`tangent_frames`' ``reference`` directions ``(N, 3)``, checked.

    Raises
    ------
    ValueError
        On a wrong shape, or NaN/inf.
    """
    array = np.array(reference, dtype=np.float64, copy=True)
    if array.shape != (n_vertices, 3):
        raise ValueError(f"frames must have shape ({n_vertices}, 3), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError("frames contain NaN or infinite values")
    return array


def _frames(n: NDArray[np.float64], ref: NDArray[np.float64] | None
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`tangent_frames` of unit normals ``n`` ``(B, 3)`` and a checked ``ref``."""
    axes = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    if ref is None:
        ref = axes
    tangent = ref - np.einsum("ij,ij->i", ref, n)[:, None] * n
    length = np.linalg.norm(tangent, axis=1)
    weak = length <= 1e-9 * np.maximum(np.linalg.norm(ref, axis=1), 1e-300)
    if weak.any():
        fallback = axes[weak] - np.einsum("ij,ij->i", axes[weak], n[weak])[:, None] * n[weak]
        tangent[weak] = fallback
        length[weak] = np.linalg.norm(fallback, axis=1)
    e1 = tangent / length[:, None]
    return e1, np.cross(n, e1)


def tangent_coordinates(points: NDArray[np.float64], rows: NDArray[np.int64],
                        cols: NDArray[np.int64], e1: NDArray[np.float64],
                        e2: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """``x = (p_j - p_i)·e1_i`` and ``y = (p_j - p_i)·e2_i`` for ``i`` in rows, ``j`` in cols.

    Both are exactly 0 where ``p_j = p_i`` to round-off (``j = i`` among them).

    Returns
    -------
    x, y : (len(rows), len(cols)) float each
    """
    x, y, roundoff = planar_differences(points, rows, cols, e1, e2)
    # The difference of products leaves round-off where p_j = p_i: such pairs have no
    # azimuth and must be exactly zero.
    coincident = np.hypot(x, y) <= roundoff
    x[coincident] = 0.0
    y[coincident] = 0.0
    return x, y


def planar_differences(points: NDArray[np.float64], rows: NDArray[np.int64],
                       cols: NDArray[np.int64], e1: NDArray[np.float64] | None,
                       e2: NDArray[np.float64] | None, *,
                       frames: tuple[NDArray, NDArray] | None = None
                       ) -> tuple[NDArray, NDArray, float]:
    """:func:`tangent_coordinates` before coincident pairs are zeroed, and the round-off
    below which ``hypot(x, y)`` means ``p_j = p_i``: ``(x, y, roundoff)``, ``x``, ``y``
    ``(len(rows), len(cols))``. For callers that take the distance anyway. ``frames``, if
    given, are ``(e1[rows], e2[rows])`` (then ``e1`` and ``e2`` are not read).
    """
    # (p_j - p_i)·e = p_j·e - p_i·e, for e1 and e2 at once: one small product of the frames
    # and offsets (2C, 4) by the homogeneous points (4, P) instead of a (C, P, 3) array
    base, near = points[rows], points[cols]
    axes = np.concatenate(frames if frames is not None else (e1[rows], e2[rows]))
    offsets = np.einsum("ij,ij->i", axes, np.concatenate([base, base]))
    homogeneous = np.ones((4, len(cols)))
    homogeneous[:3] = near.T
    both = np.concatenate([axes, -offsets[:, None]], axis=1) @ homogeneous
    return (both[: len(rows)], both[len(rows):],
            1e-12 * max(float(np.abs(near).max()), float(np.abs(base).max())))


def tangent_offsets(points: NDArray[np.float64], rows: NDArray[np.int64],
                    cols: NDArray[np.int64], e1: NDArray[np.float64], e2: NDArray[np.float64]
                    ) -> NDArray[np.complex128]:
    """``x + 1j y`` of :func:`tangent_coordinates`: its argument is ``theta_ij``, its modulus
    the distance in the tangent plane.

    Returns
    -------
    offsets : (len(rows), len(cols)) complex
    """
    x, y = tangent_coordinates(points, rows, cols, e1, e2)
    return x + 1j * y


def azimuths(points: ArrayLike, normals: ArrayLike, rows: ArrayLike, cols: ArrayLike,
             frames: ArrayLike | None = None) -> NDArray[np.float64]:
    """``theta_ij = atan2((p_j - p_i)·e2_i, (p_j - p_i)·e1_i)`` for pairs ``(rows[m], cols[m])``.

    Parameters
    ----------
    points : (N, 3) float
    normals : (N, 3) float
    rows, cols : (K,) int
    frames : (N, 3) float, optional, see :func:`tangent_frames`

    Returns
    -------
    theta : (K,) float in ``(-pi, pi]``; 0 where ``p_j = p_i``
    """
    p = np.asarray(points, dtype=np.float64)
    e1, e2 = tangent_frames(normals, frames)
    i, j = np.asarray(rows), np.asarray(cols)
    delta = p[j] - p[i]
    return np.arctan2(np.einsum("ij,ij->i", delta, e2[i]), np.einsum("ij,ij->i", delta, e1[i]))
