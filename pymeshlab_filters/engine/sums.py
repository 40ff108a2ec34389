"""The paper variant's weighted sums over one block of kernel rows (a patch's), the same
wherever the block was computed: in this process, a pool's worker or a partition."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .frames import planar_differences
from .spectral import KernelBlock


def harmonic_sums(points: NDArray, e1: NDArray | None, e2: NDArray | None,
                  block: KernelBlock, signal: NDArray, orders: list[int], *,
                  frames: tuple[NDArray, NDArray] | None = None
                  ) -> tuple[NDArray, NDArray, NDArray]:
    """The paper variant's responses of one block's rows, ``sum_j H_ij e^{ik theta_ij} s_j``
    in the frames ``e1, e2`` at ``points`` (``(N, 3)`` each), of ``signal`` ``(N, C)``:
    ``(rows, (T, K, R, C) complex, support (T,))``. ``frames``, if given, are the frames
    at the block's rows only (``(R, 3)`` each), in place of ``e1, e2``.

    ``cos k theta`` and ``sin k theta`` by the angle-addition recurrence from ``cos theta``,
    ``sin theta``, in real arithmetic (a complex product would cost four times the flops).
    """
    x, y, roundoff = planar_differences(points, block.rows, block.cols, e1, e2,
                                        frames=frames)
    # the distance as sqrt(x² + y²), not hypot (whose care against overflow costs several
    # times as much); coincident pairs (p_j = p_i to round-off) have no azimuth: cos, sin 0
    distance = np.multiply(x, x)
    distance += y * y
    np.sqrt(distance, out=distance)
    distance[distance <= roundoff] = np.inf
    inverse = np.reciprocal(distance, out=distance)
    cos1, sin1 = np.multiply(x, inverse, out=x), np.multiply(y, inverse, out=y)
    local_signal = signal[block.cols]
    times, rows = block.values.shape[0], len(block.rows)
    out = np.empty((times, len(orders), rows, signal.shape[1]), np.complex128)
    weighted = np.empty((2 * rows, len(block.cols)))
    cos_k, sin_k, k_now = cos1, sin1, 1
    for a, order in sorted(enumerate(orders), key=lambda pair: pair[1]):
        while k_now < order:
            cos_k, sin_k = cos_k * cos1 - sin_k * sin1, sin_k * cos1 + cos_k * sin1
            k_now += 1
        for s in range(times):
            if order == 0:
                out[s, a] = block.values[s] @ local_signal
                continue
            # real and imaginary parts in one real product
            np.multiply(block.values[s], cos_k, out=weighted[:rows])
            np.multiply(block.values[s], sin_k, out=weighted[rows:])
            both = weighted @ local_signal
            out[s, a].real = both[:rows]
            out[s, a].imag = both[rows:]
    return block.rows, out, (block.values > 0).sum(axis=(1, 2))
