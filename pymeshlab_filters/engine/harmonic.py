"""Multiscale anisotropic harmonic filters (MAHF), their Laguerre–Gauss variant, and MHW.

The order-``k`` filter of a per-vertex signal ``s`` at vertex ``i`` is

    r_i = sum_j H_t[i, j] exp(1j k theta_ij) s_j          (variant="paper")
    r_i = sum_j H_t[i, j] (rho_ij / sigma exp(1j theta_ij))^k s_j  (variant="laguerre")

with ``theta_ij`` the azimuth of ``p_j`` in vertex ``i``'s tangent frame and ``rho_ij`` its
tangent-plane distance, ``sigma = sqrt(2 t)`` (so that the Laguerre profile has no length
unit). The pair ``j = i`` has no azimuth and contributes only for ``k = 0``.
``R² = |r|²`` (summed over channels) does not depend on the frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from mahf.choices import DEFAULT_TOL, MAX_ORDER, VARIANTS

from . import laguerre
from .frames import checked_reference, tangent_frames, unit_normals
from .geometry import as_vertices, checked_vertices
from .heat import HeatKernel, as_times
from .kernels import make_kernel
from .parallel import map_patches
from .partitioned import keep_input
from .partitions import PartitionedKernel
from .spectral import PatchWork, patch_block
from .sums import harmonic_sums


def check_order(k: int) -> int:
    """``k`` as an int in ``[0, MAX_ORDER]``, else ValueError."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k <= MAX_ORDER:
        raise ValueError(f"k must be an integer in [0, {MAX_ORDER}], got {k!r}")
    return int(k)


def check_signal(signal: ArrayLike, n: int, name: str = "signal", *, copy: bool = True
                 ) -> NDArray[np.float64]:
    """A finite ``(N,)`` or ``(N, C)`` float array (copied, or with ``copy=False`` the
    signal itself where it is one already), else ValueError."""
    array = np.array(signal, dtype=np.float64, copy=copy or None)
    if array.ndim not in (1, 2) or array.shape[0] != n:
        raise ValueError(f"{name} must have shape ({n},) or ({n}, C), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


def squared_modulus(response: NDArray[np.complex128]) -> NDArray[np.float64]:
    """``R² = |r|²``, summed over channels for a ``(N, C)`` response.

    Returns
    -------
    r2 : (N,) float
    """
    response = np.asarray(response)
    # re² + im² over the channels, from the complex numbers' floats: no (N, C) temporaries
    parts = response.reshape(len(response), -1).view(np.float64) \
        if response.dtype == np.complex128 and response.flags.c_contiguous \
        else np.ascontiguousarray(response, np.complex128).reshape(len(response), -1).view(
            np.float64)
    return np.einsum("ij,ij->i", parts, parts)


def direction(response: NDArray[np.complex128], e1: NDArray, e2: NDArray, k: int
              ) -> NDArray[np.float64]:
    """The tangent direction of the variation, independent of the frame.

    For one channel, ``cos(phi/k) e1 + sin(phi/k) e2`` with ``phi = arg r`` (one of the ``k``
    symmetric directions). For several channels the phases are combined as a structure tensor:
    the axis at angle ``arg(sum_c r_c^2) / (2k)``, whose sign is arbitrary. Zero where the
    response vanishes (below 1e-9 of its maximum), where no direction exists.

    Parameters
    ----------
    response : (N,) or (N, C) complex
    e1, e2 : (N, 3) float, the frame the response was computed in
    k : int >= 1

    Returns
    -------
    direction : (N, 3) float, unit or zero rows
    """
    if k < 1:
        raise ValueError("direction needs an order k >= 1")
    if response.ndim == 1:
        angle = np.angle(response) / k
        magnitude = np.abs(response)
    else:
        tensor = (response**2).sum(axis=1)
        angle = np.angle(tensor) / (2 * k)
        magnitude = np.sqrt(np.abs(tensor))
    strong = magnitude > 1e-9 * (magnitude.max() if magnitude.size else 0.0)
    out = np.cos(angle)[:, None] * e1 + np.sin(angle)[:, None] * e2
    out[~strong] = 0.0
    return out


@dataclass(frozen=True)
class Responses(Mapping):
    """What one query of a :class:`MahfSolver` gives: a read-only mapping
    ``(name, t, k) -> complex response`` shaped like the signal, and how it was computed.

    Attributes
    ----------
    data : dict ``(name, t, k)`` -> (N,) or (N, C) complex
    method : str, how the kernel was applied (``"chebyshev"``, ``"rational"``, ``"exact"``,
        or the whole-signal diffusion of the Laguerre variant)
    mean_support : list of float, kernel entries per row per time (paper variant), else None
    seconds : float, the query's wall time
    """

    data: dict[tuple[str, float, int], NDArray[np.complex128]]
    method: str
    mean_support: list[float] | None
    seconds: float

    def __getitem__(self, key: tuple[str, float, int]) -> NDArray[np.complex128]:
        return self.data[key]

    def __iter__(self) -> Iterator[tuple[str, float, int]]:
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


class MahfSolver:
    """Set up once (Laplacian, kernel, frames), then filter many signals, orders and scales.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None (point cloud)
    normals : (N, 3) float, any non-zero length
    kind : {"auto", "cotan", "robust", "knn", "graph"}, see :class:`.heat.HeatKernel`
    tol : float, kernel entries below ``tol`` times the row maximum are dropped
    method : {"auto", "exact", "chebyshev", "rational"}, how kernel rows are computed
    frames : (N, 3) float, optional, projected on the tangent planes to give ``e1``
    operator : (L, M), optional, a precomputed Laplacian
    workers : int, optional, processes for the kernel patches
    kernel : :class:`.heat.HeatKernel`, optional, one already set up for these vertices
        (then ``kind``, ``tol``, ``method``, ``operator``, ``workers`` and ``options`` are its)
    **options : further :class:`.heat.HeatKernel` keywords (``accuracy``, ``stiffness_limit``)

    The Laplacian, spectral bound, frames and patches are built once and not changed by a
    query; each query computes the kernel rows patch by patch and applies them to every
    signal, order and time it was asked for before discarding them, so memory stays at a few
    patches whatever the mesh size.

    Examples
    --------
    >>> solver = MahfSolver(vertices, faces, normals)                # doctest: +SKIP
    >>> out = solver.responses({"n": normals}, t=[5.0, 10.0], k=[1, 2])  # doctest: +SKIP
    >>> r2 = squared_modulus(out["n", 10.0, 1])                      # doctest: +SKIP
    >>> out.method, out.mean_support                                 # doctest: +SKIP
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike | None, normals: ArrayLike, *,
                 kind: str = "auto", tol: float = DEFAULT_TOL, method: str = "auto",
                 frames: ArrayLike | None = None,
                 operator: tuple[sp.spmatrix, NDArray] | None = None,
                 workers: int | None = None, kernel: HeatKernel | None = None,
                 **options: Any) -> None:
        started = time.perf_counter()
        # checked here, copied once: by the kernel made for them, else here (a partitioned
        # kernel's are its folder's file)
        self.points = (checked_vertices(vertices) if kernel is None
                       or isinstance(kernel, PartitionedKernel) else as_vertices(vertices))
        self.normals = unit_normals(normals, len(self.points))
        reference = None if frames is None else checked_reference(frames, self.n)
        made = kernel is None
        if made:
            kernel = make_kernel(self.points, faces, kind=kind, method=method, tol=tol,
                                 operator=operator, workers=workers, normals=self.normals,
                                 **options)
        elif kernel.n != len(self.points):
            raise ValueError(f"kernel is set up for {kernel.n} vertices, not {len(self.points)}")
        self.kernel = kernel
        partitioned = isinstance(kernel, PartitionedKernel)
        if made or partitioned:   # the kernel's copy of these same numbers: one, not two
            self.points = kernel.points
        # a partitioned kernel's frames are made where its partitions are, and here only
        # when asked for: the client holds no (N, 3) frames, and its normals and reference
        # directions are files of the kernel's folder, mapped (:func:`.partitioned.keep_input`)
        if partitioned:
            self.normals = keep_input(kernel, self.normals, self)
            reference = None if reference is None else keep_input(kernel, reference, self)
        self._reference = reference if partitioned else None
        self._frames = None if partitioned else tangent_frames(self.normals, reference)
        self.setup_seconds = time.perf_counter() - started

    @property
    def frames(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The tangent frames ``(e1, e2)``, ``(N, 3)`` each (:func:`.frames.tangent_frames`;
        made on each call where the kernel is partitioned)."""
        return self._frames or tangent_frames(self.normals, self._reference)

    @property
    def e1(self) -> NDArray[np.float64]:
        """The frames' first axis ``(N, 3)``, the azimuth's zero (:attr:`frames`)."""
        return self.frames[0]

    @property
    def e2(self) -> NDArray[np.float64]:
        """The frames' second axis ``(N, 3)``, ``n × e1`` (:attr:`frames`)."""
        return self.frames[1]

    @property
    def n(self) -> int:
        """Number of vertices."""
        return len(self.points)

    # -- filters -----------------------------------------------------------------------------

    def responses(self, signals: Mapping[str, ArrayLike], t: float | Sequence[float],
                  k: int | Sequence[int] = 1, *, variant: str = "paper",
                  centered: bool = False, progress: Callable[[int, int], None] | None = None
                  ) -> Responses:
        """Filter every signal at every time and order, with one pass over the kernel.

        Parameters
        ----------
        signals : mapping name -> (N,) or (N, C) float
        t : float or sequence of float, absolute heat times
        k : int or sequence of int in ``[0, 8]``
        variant : {"paper", "laguerre"}
        centered : bool
            Filter ``s_j - s_i`` instead of ``s_j`` (for ``k >= 1``), which makes the response
            to a constant signal exactly zero. The paper's definition (``False``) leaks where
            a vertex's neighbourhood is one-sided in its tangent plane (borders, thin parts
            such as ear tips), since ``sum_j H_ij exp(1j k theta_ij)`` is then not zero.
        progress : callable(done, total), optional, called as the kernel patches complete

        Returns
        -------
        :class:`Responses`, ``(name, t, k)`` -> complex array shaped like the signal
        """
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}; got {variant!r}")
        times = as_times(t)
        orders = [check_order(order) for order in np.atleast_1d(k).tolist()]
        if not signals:
            raise ValueError("signals must name at least one signal")
        # read, never written: a float64 signal is used as it is, not copied
        arrays = {name: check_signal(value, self.n, name, copy=False)
                  for name, value in signals.items()}
        columns = [a.reshape(self.n, -1) for a in arrays.values()]
        if centered:  # the response to the constant 1, the last column
            columns.append(np.ones((self.n, 1)))
        # one signal is its own stack, not a copy of it
        stacked = columns[0] if len(columns) == 1 else np.concatenate(columns, axis=1)
        started = time.perf_counter()
        support = None
        if isinstance(self.kernel, PartitionedKernel):
            if variant == "laguerre":
                result, method = self.kernel.laguerre(stacked, times, orders, self.normals,
                                                      self._reference)
            else:
                result, method, support = self.kernel.paper(stacked, times, orders,
                                                            self.normals, self._reference,
                                                            progress)
        elif variant == "laguerre":
            result, method = laguerre.responses(laguerre.Context(
                self.kernel, self.points, self.e1, self.e2, stacked, orders), times, progress)
            if progress is not None:
                progress(1, 1)
        else:
            result, method, support = self._paper(stacked, times, orders, progress)
        if centered:
            leak = result[..., -1:]
            result = result[..., :-1]
            for a, order in enumerate(orders):
                if order:
                    result[:, a] -= leak[:, a] * stacked[None, :, :-1]
        return Responses(self._unstack(arrays, times, orders, result), method, support,
                         time.perf_counter() - started)

    def response(self, signal: ArrayLike, t: float, *, k: int = 1, variant: str = "paper",
                 centered: bool = False) -> NDArray[np.complex128]:
        """The complex response of one signal at one time and order (see :meth:`responses`)."""
        out = self.responses({"signal": signal}, t, k, variant=variant, centered=centered)
        return out["signal", float(t), check_order(k)]

    def _paper(self, stacked: NDArray, times: NDArray, orders: list[int],
               progress: Callable[[int, int], None] | None = None
               ) -> tuple[NDArray, str, list[float]]:
        method = self.kernel.choose_method(times)
        result = np.zeros((len(times), len(orders), self.n, stacked.shape[1]), np.complex128)
        support = np.zeros(len(times))
        if method == "exact":
            blocks = list(self.kernel.blocks(times, method="exact"))
            total = len(blocks)
            parts = (harmonic_sums(self.points, self.e1, self.e2, block, stacked, orders)
                     for block in blocks)
        else:
            work = self.kernel.work(method, times)
            total = len(work)
            parts = map_patches(_filter_patch, (self, stacked, orders), work,
                                self.kernel.workers)
        for done, (rows, values, count) in enumerate(parts, start=1):
            result[:, :, rows] = values
            support += count
            if progress is not None:
                progress(done, total)
        return result, method, (support / self.n).tolist()

    def _unstack(self, arrays: dict[str, NDArray], times: NDArray, orders: list[int],
                 result: NDArray) -> dict:
        out = {}
        start = 0
        for name, array in arrays.items():
            width = 1 if array.ndim == 1 else array.shape[1]
            for s, t in enumerate(times):
                for a, order in enumerate(orders):
                    piece = result[s, a, :, start:start + width]
                    # a contiguous piece (one signal) is a view of result, whose other
                    # pieces are returned too; the rest are copies of their own
                    out[name, float(t), order] = np.ascontiguousarray(
                        piece[:, 0] if array.ndim == 1 else piece)
            start += width
        return out

    def mhw(self, signal: ArrayLike, t: float | Sequence[float]) -> NDArray[np.float64]:
        """Mexican-hat wavelet ``t M^-1 L H_t s`` (isotropic baseline).

        Returns
        -------
        out : (N,) or (N, C) float for one time; ``(T, ...)`` for a sequence of times
        """
        out = self.kernel.mexican_hat(check_signal(signal, self.n), as_times(t))
        return out[0] if np.ndim(t) == 0 else out


def _filter_patch(context: tuple[MahfSolver, NDArray, list[int]], work: PatchWork
                  ) -> tuple[NDArray, NDArray, NDArray]:
    """Kernel rows of one patch, applied and discarded (runs in a worker process)."""
    solver, signal, orders = context
    return harmonic_sums(solver.points, solver.e1, solver.e2, patch_block(solver.kernel, work),
                         signal, orders)


def mahf(vertices: ArrayLike, faces: ArrayLike | None, normals: ArrayLike, signal: ArrayLike,
         t: float, *, k: int = 1, kind: str = "auto", tol: float = DEFAULT_TOL,
         frames: ArrayLike | None = None, variant: str = "paper", method: str = "auto",
         centered: bool = False) -> NDArray[np.complex128]:
    """Order-``k`` multiscale anisotropic harmonic filter of a per-vertex signal.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None (point cloud)
    normals : (N, 3) float, re-normalized; zero normals are an error
    signal : (N,) or (N, C) float
    t : float, > 0, absolute heat time (length²), ``sigma = sqrt(2t)``
    k : int in [0, 8]
    kind : {"auto", "cotan", "robust", "knn", "graph"}, see :class:`.heat.HeatKernel`
    tol : float, kernel truncation relative to each row's maximum
    frames : (N, 3) float, optional, whose tangent projection is ``e1``
    variant : {"paper", "laguerre"}
    method : {"auto", "exact", "chebyshev", "rational"}, for the paper variant's kernel rows
    centered : bool, filter ``s_j - s_i`` (zero response to constants; see
        :meth:`MahfSolver.responses`)

    Returns
    -------
    r : (N,) complex for an (N,) signal, (N, C) for (N, C); ``R² = |r|²``
    """
    solver = MahfSolver(vertices, faces, normals, kind=kind, tol=tol, method=method,
                        frames=frames)
    return solver.response(signal, t, k=k, variant=variant, centered=centered)


def mhw(vertices: ArrayLike, faces: ArrayLike | None, signal: ArrayLike, t: float, *,
        kind: str = "auto") -> NDArray[np.float64]:
    """Isotropic Mexican-hat wavelet ``t M^-1 L H_t s`` (``-t dH_t/dt s``), Kirgo et al.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    signal : (N,) or (N, C) float
    t : float, > 0, absolute heat time

    Returns
    -------
    w : real array shaped like ``signal``; aggregate as ``(w**2).sum(axis=1)``
    """
    kernel = HeatKernel(vertices, faces, kind=kind, tol=0.0, rows=False)
    return kernel.mexican_hat(check_signal(signal, kernel.n), as_times(t))[0]
