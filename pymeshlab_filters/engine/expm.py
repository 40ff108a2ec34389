"""Matrix functions of a symmetric positive semi-definite sparse ``S``: ``exp(-t S)`` applied to
blocks of vectors, and the spectral bound they need. Pure numerics, no mesh.

``chebyshev_*``
    The Chebyshev expansion of ``exp(-t x)`` on ``[0, bound]``, coefficients
    ``(2 - δ_m0) (-1)^m I_m(a) e^-a`` with ``a = t bound / 2``. Its degree grows like
    ``sqrt(t bound)``.
``rational_*``
    ``exp(-tS) ≈ Re sum_l w_l (z_l + tS)^-1`` from the trapezoid rule on a hyperbolic contour
    (Weideman & Trefethen 2007), one sparse LU per node; its cost does not depend on the
    spectrum.

Every function takes its accuracy as an argument: an absolute bound on the error of each
column of ``exp(-t S) X`` for unit columns of ``X``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, DTypeLike, NDArray
from scipy.special import ive

try:  # scipy's CSR-times-dense kernel, private but unchanged for years; else the public product
    from scipy.sparse._sparsetools import csr_matvecs as _csr_matvecs
except ImportError:  # pragma: no cover
    _csr_matvecs = None

RATIONAL_NODES = 12
# the highest Chebyshev degree whose coefficients are computed (a run at t = 10 h² needs
# tens; every variant's estimate refuses far lower degrees as too slow)
EXACT_DEGREE_LIMIT = 200_000
# the longest expansion kept between calls (16 of them, T x 2,001 floats each at most)
CACHED_DEGREE_LIMIT = 2000
# the Lanczos steps of a spectral bound, at most (the 335k face scan's takes 55)
LANCZOS_STEPS = 2000


def symmetric_operator(L: sp.spmatrix, M: NDArray[np.float64]) -> sp.csr_matrix:
    """``S = M^-1/2 L M^-1/2``, symmetric PSD with the spectrum of ``M^-1 L``.

    Parameters
    ----------
    L : (N, N) scipy.sparse
    M : (N,) float, positive

    Returns
    -------
    S : (N, N) scipy.sparse.csr_matrix
    """
    scale = sp.diags(1.0 / np.sqrt(M))
    return (scale @ L @ scale).tocsr()


def largest_eigenvalue(S: sp.spmatrix | spla.LinearOperator, start: NDArray | None = None,
                       gershgorin: float | None = None) -> float:
    """An upper bound of the largest eigenvalue of symmetric PSD ``S`` (Lanczos, plus margin).

    The start vector is pseudo-random (seeded): a constant one lies in the null space of a
    graph Laplacian, from which Lanczos cannot start. ``start`` ``(n,)`` replaces it (a
    kernel's is keyed by its nodes' first vertices, so that a partitioned operator, whose
    nodes are numbered otherwise, gives the same bound). Where Lanczos does not settle, the
    Gershgorin bound is returned. ``S`` may be a ``LinearOperator`` (the product over a
    cluster's partitions) given with its ``gershgorin`` bound.

    The iteration holds three vectors of ``S``'s size (plain Lanczos, :func:`top_ritz_value`),
    not the twenty of ARPACK's restarted one: on a cluster's client, whose products are done
    by the partitions, they are the largest thing it holds.
    """
    n = S.shape[0]
    if gershgorin is None:
        gershgorin = float(abs(S).sum(axis=1).max())
    if n <= 200:
        return float(np.linalg.eigvalsh(S.toarray())[-1]) * 1.001 + 1e-12
    if start is None:
        start = np.random.default_rng(0).uniform(0.5, 1.5, n)
    # The Ritz value is within tol (relative) of the top eigenvalue; the margin is 20 times
    # that, since a bound below the spectrum makes the Chebyshev terms grow.
    value = top_ritz_value(S.dot, start, tol=1e-3, max_steps=min(n, LANCZOS_STEPS))
    if value is None:
        return gershgorin
    return min(value * 1.02, gershgorin)


def top_ritz_value(multiply: Callable[[NDArray], NDArray], start: NDArray, *, tol: float,
                   max_steps: int, every: int = 5) -> float | None:
    """The largest Ritz value of plain (unrestarted) Lanczos from ``start`` ``(n,)``, once its
    residual ``|beta_m s_m|`` is below ``tol`` times it (checked every ``every`` steps), else
    None after ``max_steps``. ``multiply(x)`` is ``S x`` for ``(n,)`` ``x``, a new array (it
    is updated in place).

    Without reorthogonalisation the Lanczos vectors lose orthogonality once a Ritz value
    converges, which brings copies of it, never a value above the spectrum: the top one is
    still the top eigenvalue's. Three vectors are held (updated in place by BLAS).
    """
    from scipy.linalg import eigh_tridiagonal
    from scipy.linalg.blas import daxpy

    q = np.array(start, dtype=np.float64)
    q /= np.linalg.norm(q)
    previous = np.zeros_like(q)
    alphas: list[float] = []
    betas: list[float] = []
    beta = 0.0
    for step in range(1, max_steps + 1):
        w = np.asarray(multiply(q), dtype=np.float64).ravel()
        alpha = float(q @ w)
        w = daxpy(previous, daxpy(q, w, a=-alpha), a=-beta)
        beta = float(np.linalg.norm(w))
        alphas.append(alpha)
        betas.append(beta)
        if step % every == 0 or beta == 0.0 or step == max_steps:
            values, vectors = eigh_tridiagonal(np.array(alphas), np.array(betas[:-1]),
                                               select="i", select_range=(step - 1, step - 1))
            top = float(values[0])
            if beta * abs(vectors[-1, 0]) <= tol * abs(top) or beta == 0.0:
                return top
        previous, q = q, w
        q /= beta
    return None


def chebyshev_coefficients(times: NDArray[np.float64], bound: float,
                           accuracy: float | ArrayLike) -> NDArray[np.float64]:
    """Chebyshev coefficients of ``exp(-t x)`` on ``x in [0, bound]``, one row per time.

    Parameters
    ----------
    times : (T,) float
    bound : float, an upper bound of the spectrum
    accuracy : float or (T,) float, the largest sum of dropped coefficients (the sup-norm
        error on ``[0, bound]``), per time

    Returns
    -------
    coefficients : (T, d + 1) float, one degree for all times, the lowest that meets every
        time's accuracy; read-only (one array per times, bound and accuracy, computed once)
    """
    times = np.asarray(times, dtype=np.float64)
    accuracy = np.ascontiguousarray(
        np.broadcast_to(np.asarray(accuracy, dtype=np.float64), times.shape))
    key = (times.tobytes(), float(bound), accuracy.tobytes())
    # every patch of a query asks for the same expansion: computed once (read-only); the long
    # ones of an estimate (up to EXACT_DEGREE_LIMIT terms) are not kept
    if _top_degree(times, bound, float(accuracy.min())) > CACHED_DEGREE_LIMIT:
        return _coefficients.__wrapped__(*key)
    return _coefficients(*key)


@functools.lru_cache(maxsize=16)
def _coefficients(times_bytes: bytes, bound: float, accuracy_bytes: bytes) -> NDArray[np.float64]:
    """:func:`chebyshev_coefficients` of times and accuracies given as their float64 bytes."""
    times = np.frombuffer(times_bytes)
    accuracy = np.frombuffer(accuracy_bytes)
    a = times * bound / 2.0
    # |c_m| ~ exp(-m^2 / 2a) / sqrt(2 pi a) while m < a, faster after: this degree is enough.
    top = _top_degree(times, bound, float(accuracy.min()))
    if top > EXACT_DEGREE_LIMIT:
        raise ValueError(f"a Chebyshev expansion of degree {top} is beyond what is computed "
                         f"(limit {EXACT_DEGREE_LIMIT}): use a smaller t")
    m = np.arange(top + 1)
    coeffs = 2.0 * ive(m[None, :], a[:, None]) * np.where(m % 2 == 0, 1.0, -1.0)
    coeffs[:, 0] /= 2.0
    # Keep the shortest expansion whose dropped tail is below the accuracy for every time.
    tail = np.cumsum(np.abs(coeffs[:, ::-1]), axis=1)[:, ::-1]
    below = np.flatnonzero((tail < accuracy[:, None]).all(axis=0))
    degree = max(1, int(below[0]) - 1) if below.size else top
    out = coeffs[:, : degree + 1]
    out.setflags(write=False)
    return out


def _top_degree(times: NDArray[np.float64], bound: float, accuracy: float) -> int:
    """The degree :func:`chebyshev_coefficients` searches up to (an upper bound of the one
    it returns)."""
    a = float(np.max(times)) * bound / 2.0
    top = int(math.sqrt(2.0 * a * math.log(1.0 / accuracy + 1.0))) + 12
    return min(top, int(a) + 60)


def chebyshev_degree(times: NDArray[np.float64], bound: float,
                     accuracy: float | ArrayLike) -> int:
    """Degree the Chebyshev method needs for ``times`` with spectral bound ``bound``.

    Past :data:`EXACT_DEGREE_LIMIT` the search's upper bound is returned without computing a
    coefficient (about 3 % above the exact degree there): such a degree is only ever an
    estimate's, to be refused, and its coefficients alone would take gigabytes."""
    times = np.asarray(times, dtype=np.float64)
    least = float(np.min(np.asarray(accuracy, dtype=np.float64)))
    top = _top_degree(times, bound, least)
    if top > EXACT_DEGREE_LIMIT:
        return top
    return chebyshev_coefficients(times, bound, accuracy).shape[1] - 1


def contour_nodes(n: int = RATIONAL_NODES) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
    """Nodes ``z_l`` and weights ``w_l`` with ``exp(-x) ≈ Re sum_l w_l / (z_l + x)``, ``x >= 0``.

    Trapezoid rule with ``n`` points on the hyperbola ``z(θ) = μ (1 + sin(iθ - α))`` of
    Weideman & Trefethen (2007), in the half ``Im z >= 0`` (the other half is the conjugate):
    error about ``3.2^-n``.
    """
    alpha, h = 1.1721, 1.0818 / (n / 2.0)
    mu = 4.4920 * (n / 2.0)
    # Bromwich: exp(-x) = 1/(2πi) ∫ e^z / (z + x) dz on a contour left of -x; midpoint nodes
    # at θ = ±(l + 1/2) h, the lower half being the conjugates of the upper.
    theta = (np.arange(n // 2) + 0.5) * h
    z = mu * (1.0 + np.sin(1j * theta - alpha))
    dz = mu * 1j * np.cos(1j * theta - alpha)
    weights = 2.0 * h / (2j * np.pi) * np.exp(z) * dz
    return z, weights


def chebyshev_matrix(S: sp.spmatrix, bound: float, dtype: DTypeLike) -> sp.csr_matrix:
    """``A = (4 / bound) S - 2 I`` in ``dtype``, canonical CSR (sorted indices): the
    recursion's matrix (``y = (2/bound) x - 1`` maps the spectrum to ``[-1, 1]``; ``A = 2Y``
    folds the recursion's factor 2).

    Where every row of ``S`` has its diagonal entry (a Laplacian's), ``A`` is made from
    ``S``'s arrays in one pass, with the values scipy's ``(4/bound) * S - 2 * identity``
    gives; otherwise by that expression.
    """
    S = sp.csr_matrix(S)
    if not S.has_canonical_format:
        S = S.copy()
        S.sum_duplicates()
    n = S.shape[0]
    row_of = np.repeat(np.arange(n), np.diff(S.indptr))
    diagonal = S.indices == row_of
    if S.shape[0] == S.shape[1] and np.count_nonzero(diagonal) == n:
        data = (4.0 / bound) * S.data
        data[diagonal] -= 2.0
        if np.all(data != 0):   # scipy's difference drops exact zeros
            return sp.csr_matrix((data.astype(dtype), S.indices.copy(), S.indptr.copy()),
                                 shape=S.shape)
    return ((4.0 / bound) * S - 2.0 * sp.identity(n)).astype(dtype).tocsr()


def chebyshev_apply(S: sp.spmatrix, X: NDArray, times: NDArray, bound: float,
                    accuracy: float | ArrayLike,
                    progress: Callable[[int, int], None] | None = None) -> NDArray:
    """``exp(-t S) X`` for each time by the Chebyshev recursion on ``[0, bound]``.

    Parameters
    ----------
    S : (P, P) scipy.sparse, symmetric with spectrum in ``[0, bound]``
    X : (P, C) float
    times : (T,) float
    accuracy : absolute accuracy aimed at, for unit columns of ``X``
    progress : callable(done, total), optional, told the steps done every 16 steps

    Returns
    -------
    out : (T, P, C), of the dtype of ``X``
    """
    coeffs = chebyshev_coefficients(times, bound, accuracy).astype(X.dtype)
    # y = (2/bound) x - 1 maps the spectrum to [-1, 1]; A = 2 Y folds the recursion's factor 2.
    A = chebyshev_matrix(S, bound, X.dtype)
    degree = coeffs.shape[1] - 1
    prev = X
    cur = 0.5 * (A @ X)
    out = coeffs[:, 0, None, None] * prev[None] + coeffs[:, 1, None, None] * cur[None]
    for m in range(2, degree + 1):
        nxt = A @ cur
        nxt -= prev
        prev, cur = cur, nxt
        for s in range(len(times)):
            out[s] += coeffs[s, m] * cur
        if progress is not None and m % 16 == 0:
            progress(m, degree)
    return out


def _row_prefix(A: sp.csr_matrix, rows: int) -> sp.csr_matrix:
    """The first ``rows`` rows of a CSR matrix, sharing its arrays (no copy)."""
    end = A.indptr[rows]
    return sp.csr_matrix((A.data[:end], A.indices[:end], A.indptr[: rows + 1]),
                         shape=(rows, A.shape[1]))


class _Steps:
    """Chebyshev (or Clenshaw) steps ``y <- A x - y`` on the first rows of a patch's vectors,
    in place, by scipy's own CSR kernel called on the arrays as they are (a patch's steps are
    many and small: the face scan has 78,000 of them, and building a matrix and dispatching
    its product cost a quarter of a step).

    The kernel only adds (``y += M x``), so the vectors are kept up to a sign, ``y`` holding
    ``sign(y) * b``: the step is ``y += (-sign(y) sign(x) A) x``, with ``A`` or ``-A`` as its
    matrix, and ``y``'s sign flips. Sign flips commute with rounding: every value is the one
    a negation and an addition would give, with one pass over ``y`` less per step.
    """

    def __init__(self, A: sp.csr_matrix) -> None:
        self.A = A
        self.data = {1.0: A.data, -1.0: -A.data}

    def __call__(self, rows: int, x: NDArray, x_sign: float, y: NDArray, y_sign: float
                 ) -> float:
        """One step on ``y[:rows]``; returns ``y``'s new sign."""
        A = self.A
        matrix_sign = -y_sign * x_sign
        if _csr_matvecs is None or not (x.flags.c_contiguous and y.flags.c_contiguous
                                        and x.dtype == y.dtype == A.dtype):
            np.add(y[:rows], matrix_sign * (_row_prefix(A, rows) @ x), out=y[:rows])
        else:
            _csr_matvecs(rows, A.shape[1], x.shape[1], A.indptr, A.indices,
                         self.data[matrix_sign], x.ravel(), y[:rows].ravel())
        return -y_sign


def chebyshev_columns(S: sp.spmatrix, local: NDArray[np.int64], times: NDArray,
                      bound: float, accuracy: float | ArrayLike,
                      levels: NDArray[np.int64] | None = None) -> NDArray[np.float32]:
    """Columns ``local`` of ``exp(-t S)`` on a patch, ``(T, P, C)`` (single precision).

    ``levels``, when given, are the patch vertices' hop distances from ``local``, sorted
    (the patch ordered by them): a degree-``m`` term of a unit column reaches ``m`` hops, so
    each step multiplies only the rows it can reach — exact, and the early steps are cheap.
    For one time, Clenshaw's recurrence ``b_k = c_k E + A b_{k+1} - b_{k+2}`` (``A = 2Y``,
    ``E`` the unit columns): a step is one sparse product (:class:`_Steps`).
    """
    P, width = S.shape[0], len(local)
    columns = np.arange(width)
    coeffs = chebyshev_coefficients(times, bound, accuracy).astype(np.float32)
    degree = coeffs.shape[1] - 1
    A = chebyshev_matrix(S, bound, np.float32)
    step = _Steps(A)
    if levels is None:
        reach = np.full(degree + 2, P)
    else:
        reach = np.searchsorted(levels, np.arange(degree + 2), side="right")
    if len(times) > 1:  # the forward recursion, shared by every time
        prev = np.zeros((P, width), np.float32)
        prev[local, columns] = 1.0
        cur = np.zeros_like(prev)
        cur[: reach[1]] = 0.5 * (_row_prefix(A, reach[1]) @ prev)
        out = coeffs[:, 0, None, None] * prev[None] + coeffs[:, 1, None, None] * cur[None]
        prev_sign = cur_sign = 1.0
        for m in range(2, degree + 1):
            rows = reach[m]
            # prev's buffer (m - 2 hops) becomes T_m: rows beyond `rows` are still zero
            prev_sign = step(rows, cur, cur_sign, prev, prev_sign)
            prev, cur, prev_sign, cur_sign = cur, prev, cur_sign, prev_sign
            for s in range(len(times)):
                out[s, :rows] += (cur_sign * coeffs[s, m]) * cur[:rows]
        return out
    c = coeffs[0]
    later = np.zeros((P, width), np.float32)    # b_{k+2}
    current = np.zeros_like(later)              # b_{k+1}
    later_sign = current_sign = 1.0
    for at, k in enumerate(range(degree, 0, -1)):
        # later's buffer (at - 2 hops) becomes b_k
        later_sign = step(reach[at], current, current_sign, later, later_sign)
        later[local, columns] += later_sign * c[k]
        later, current, later_sign, current_sign = current, later, current_sign, later_sign
    out = (0.5 * current_sign) * (A @ current)
    out -= later_sign * later
    out[local, columns] += c[0]
    return out[None]


def rational_apply(S: sp.spmatrix, X: NDArray, times: NDArray, nodes: int = RATIONAL_NODES,
                   progress: Callable[[int, int], None] | None = None) -> NDArray[np.float64]:
    """``exp(-t S) X`` for each time by contour quadrature: ``Re sum_l w_l (z_l + tS)^-1 X``.

    ``progress(done, total)`` is told the factorizations done.

    Returns
    -------
    out : (T, P, C) float
    """
    points, weights = contour_nodes(nodes)
    identity = sp.identity(S.shape[0], format="csc")
    S = sp.csc_matrix(S)
    rhs = np.asarray(X, dtype=np.complex128)
    out = np.zeros((len(times), *X.shape))
    for s, t in enumerate(times):
        for node, (z, w) in enumerate(zip(points, weights, strict=True)):
            lu = spla.splu((t * S + z * identity).astype(np.complex128))
            out[s] += (w * lu.solve(rhs)).real
            if progress is not None:
                progress(s * len(points) + node + 1, len(times) * len(points))
    return out


def rational_columns(S: sp.spmatrix, local: NDArray[np.int64], times: NDArray,
                     nodes: int = RATIONAL_NODES) -> NDArray[np.float64]:
    """Columns ``local`` of ``exp(-t S)`` on a patch by contour quadrature, ``(T, P, C)``."""
    unit = np.zeros((S.shape[0], len(local)))
    unit[local, np.arange(len(local))] = 1.0
    return rational_apply(S, unit, times, nodes)


