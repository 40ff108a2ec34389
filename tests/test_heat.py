"""The heat operator: invariants, analytic diffusion, fast methods against the exact one."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, load_sample, near_duplicates, sphere_mesh

from pymeshlab_filters import engine
from pymeshlab_filters.engine.expm import chebyshev_coefficients, chebyshev_columns, contour_nodes
from pymeshlab_filters.engine.heat import HeatKernel


@pytest.fixture(scope="module")
def sphere_kernel() -> HeatKernel:
    vertices, faces = sphere_mesh(3)
    return HeatKernel(vertices, faces, tol=0.0, method="exact")


def test_exact_invariants(sphere_kernel):
    H = sphere_kernel.operator(0.05).toarray()
    M = sphere_kernel.M
    np.testing.assert_allclose(H.sum(axis=1), 1.0, atol=1e-10)        # H 1 = 1
    u = np.cos(3 * sphere_kernel.points[:, 0])
    assert M @ (H @ u) == pytest.approx(M @ u, rel=1e-10)             # mass conservation
    K = H / M[None, :]                                                # H = K M
    assert np.abs(K - K.T).max() < 1e-10 * np.abs(K).max()
    assert H.min() > -1e-12 * H.max()


def test_identity_as_t_goes_to_zero(sphere_kernel):
    errors = [np.abs(sphere_kernel.operator(t).toarray() - np.eye(sphere_kernel.n)).max()
              for t in (1e-3, 1e-4, 1e-5)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-5 * sphere_kernel.bound


def test_diffusing_the_first_harmonic_decays_exactly():
    vertices, faces = sphere_mesh(5, radius=1.5)
    kernel = HeatKernel(vertices, faces)
    z = vertices[:, 2]
    t = np.array([0.01, 0.1, 0.5])
    out = kernel.diffuse(z, t)
    # z is the first spherical harmonic: -Δ z = (2 / r^2) z, so H_t z = exp(-2t / r^2) z.
    for s in range(len(t)):
        np.testing.assert_allclose(out[s], np.exp(-2 * t[s] / 1.5**2) * z, atol=2e-3)


def test_truncated_rows_keep_their_mass():
    vertices, faces = sphere_mesh(4)
    h = engine.mean_edge_length(vertices, faces)
    H = engine.heat_operator(vertices, faces, 10 * h**2)
    np.testing.assert_allclose(np.asarray(H.sum(axis=1)).ravel(), 1.0, atol=2e-3)
    peak = H.max(axis=1).toarray().ravel()
    assert (H.tocoo().data >= 1e-4 * peak[H.tocoo().row] * (1 - 1e-6)).all()


def test_chebyshev_expansion_is_accurate():
    x = np.linspace(0, 1, 4001)
    for a in (0.5, 40.0, 3000.0):
        coeffs = chebyshev_coefficients(np.array([a]), 1.0, 1e-9)[0]
        approx = np.polynomial.chebyshev.chebval(2 * x - 1, coeffs)
        assert np.abs(approx - np.exp(-a * x)).max() < 1e-9


def test_chebyshev_coefficients_are_computed_once_and_long_ones_not_kept():
    """Every patch of a query asks for the same expansion: the second call returns the first
    one's (read-only) array; an estimate's long expansion is computed and not kept, so a
    long-running service's cache stays at 16 short expansions."""
    import pymeshlab_filters.engine.expm as expm

    times = np.array([0.37])
    first = chebyshev_coefficients(times, 61.0, 1e-7)
    assert chebyshev_coefficients(times, 61.0, np.array([1e-7])) is first
    assert not first.flags.writeable
    kept = expm._coefficients.cache_info().currsize
    long = chebyshev_coefficients(times, 4e6, 1e-7)
    assert long.shape[1] - 1 > expm.CACHED_DEGREE_LIMIT
    assert expm._coefficients.cache_info().currsize == kept
    np.testing.assert_array_equal(long, chebyshev_coefficients(times, 4e6, 1e-7))


def _sphere_operator(subdiv: int):
    from pymeshlab_filters.engine.expm import symmetric_operator

    V, F = sphere_mesh(subdiv)
    V = V * np.array([1.0, 1.0, 0.3])   # an ellipsoid: its spectrum's top is not degenerate
    L, M = engine.laplacian(V, F)
    return symmetric_operator(L, M)


def test_the_spectral_bound_is_just_above_the_top_eigenvalue():
    """Within the 2% margin above the top eigenvalue (dense ``eigvalsh`` of a 2,562-node
    ellipsoid's ``S``), the same through a LinearOperator, and Gershgorin's where Lanczos is
    not allowed the steps to settle."""
    import scipy.sparse.linalg as spla

    from pymeshlab_filters.engine import expm

    S = _sphere_operator(4)
    top = np.linalg.eigvalsh(S.toarray())[-1]
    bound = expm.largest_eigenvalue(S)
    assert top * 1.018 <= bound <= top * 1.022
    gershgorin = float(abs(S).sum(axis=1).max())
    assert gershgorin > bound * 1.05
    operator = spla.LinearOperator(S.shape, matvec=S.dot, dtype=np.float64)
    assert expm.largest_eigenvalue(operator, gershgorin=gershgorin) == bound
    start = np.random.default_rng(0).uniform(0.5, 1.5, S.shape[0])
    assert expm.top_ritz_value(S.dot, start, tol=1e-3, max_steps=3) is None
    saved = expm.LANCZOS_STEPS
    try:
        expm.LANCZOS_STEPS = 3
        assert expm.largest_eigenvalue(S) == gershgorin
    finally:
        expm.LANCZOS_STEPS = saved


def test_lanczos_stops_on_an_invariant_subspace_with_its_exact_top():
    """A start inside a 3-dimensional invariant subspace: the third step's residual is 0 and
    the top Ritz value is that subspace's top eigenvalue, not the matrix's."""
    import scipy.sparse as sp

    from pymeshlab_filters.engine.expm import top_ritz_value

    diagonal = np.arange(1.0, 301.0)
    start = np.zeros(300)
    start[[4, 9, 99]] = 1.0
    top = top_ritz_value(sp.diags(diagonal).tocsr().dot, start, tol=1e-12, max_steps=300)
    assert top == pytest.approx(100.0, rel=1e-12)


def test_the_spectral_bound_holds_a_few_vectors():
    """The bound of a 40,962-node operator allocates at most 5 vectors of its size at once
    (ARPACK's restarted Lanczos, which it replaced, held 44): on a cluster's client, whose
    products are the partitions', this was the set-up's largest item."""
    import tracemalloc

    from pymeshlab_filters.engine import expm

    S = _sphere_operator(6)
    n = S.shape[0]
    gershgorin = float(abs(S).sum(axis=1).max())
    tracemalloc.start()
    try:
        expm.largest_eigenvalue(S, gershgorin=gershgorin)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 5 * 8 * n


def test_contour_quadrature_is_accurate():
    x = np.concatenate([np.linspace(0, 60, 3001), np.logspace(-6, 8, 500)])
    nodes, weights = contour_nodes(16)
    approx = (weights[None, :] / (nodes[None, :] + x[:, None])).sum(axis=1).real
    assert np.abs(approx - np.exp(-x)).max() < 1e-7


def test_several_times_in_one_pass_match_one_at_a_time():
    vertices, faces = sphere_mesh(4)
    kernel = HeatKernel(vertices, faces)
    h2 = engine.mean_edge_length(vertices, faces) ** 2
    together = kernel.operators([5 * h2, 30 * h2], method="chebyshev")
    alone = kernel.operator(5 * h2, method="chebyshev")
    # the pass for both uses the larger patches of t = 30: equal within the accuracy aimed at
    assert abs(together[0] - alone).max() < 1e-3 * alone.max()
    assert together[1].nnz > 3 * together[0].nnz


@pytest.fixture(scope="module", params=["cotan", "cotan unmerged", "robust"])
def bunny5k(request):
    """pymeshlab's 5k textured bunny: slivers and near-duplicates make its cotan spectrum wide
    (λmax h² 2,887: the rational method's case) until their stiff edges are merged (122: the
    Chebyshev method's); its intrinsic Delaunay Laplacian is the Chebyshev method's."""
    vertices, faces, _ = load_sample("bunny10k_textured.obj")
    assert len(vertices) == 5051
    kind, *unmerged = request.param.split()
    kernel = HeatKernel(vertices, faces, kind=kind,
                        stiffness_limit=np.inf if unmerged else 4.0)
    h2 = engine.mean_edge_length(vertices, faces) ** 2
    return kernel, 10 * h2, request.param


@pytest.mark.slow
def test_fast_method_matches_exact_on_a_5k_mesh(bunny5k):
    kernel, t, case = bunny5k
    method = kernel.choose_method([t])
    assert method == ("rational" if case == "cotan unmerged" else "chebyshev")
    exact = kernel.operator(t, method="exact")
    fast = kernel.operator(t, method=method)
    peak = abs(exact).max(axis=1).toarray()
    error = abs(fast - exact).max(axis=1).toarray() / peak
    assert error.max() <= kernel.accuracy + kernel.tol   # the two may cut one entry apart


def test_bad_arguments_are_named(small_sphere):
    vertices, faces = small_sphere
    with pytest.raises(ValueError, match=r"t must be positive and finite, got \[0.0\]"):
        engine.heat_operator(vertices, faces, 0.0)
    with pytest.raises(ValueError, match="t must be positive and finite"):
        engine.heat_operator(vertices, faces, float("nan"))
    with pytest.raises(ValueError, match="method must be one of auto, exact, chebyshev, rational"):
        engine.heat_operator(vertices, faces, 0.1, method="fast")
    with pytest.raises(ValueError, match=r"tol must be in \[0, 1\), got 1.5"):
        engine.heat_operator(vertices, faces, 0.1, tol=1.5)
    big = sphere_mesh(6)
    with pytest.raises(ValueError, match="method='exact' is for meshes of at most 6000 vertices"):
        engine.heat_operator(*big, 0.1, method="exact")


def test_whole_signal_diffusion_methods_agree():
    vertices, faces = sphere_mesh(3)
    kernel = HeatKernel(vertices, faces)
    signal = np.c_[np.cos(3 * vertices[:, 0]), vertices[:, 1] > 0.2]
    times = [0.005, 0.05]
    chebyshev = kernel.diffuse(signal, times, method="chebyshev")
    rational = kernel.diffuse(signal, times, method="rational")
    np.testing.assert_allclose(rational, chebyshev, atol=1e-10)
    assert kernel.diffusion_method(times) == "chebyshev"
    with pytest.raises(ValueError, match="method must be chebyshev or rational, got 'x'"):
        kernel.diffuse(signal, times, method="x")


def test_hop_ordered_patches_change_nothing():
    """Restricting each Chebyshev step to the rows its terms can reach is exact."""
    from pymeshlab_filters.engine.patches import hop_levels

    vertices, faces = sphere_mesh(3)
    kernel = HeatKernel(vertices, faces)
    local = np.array([0, 5, 17])
    levels = hop_levels(kernel.S, local)
    assert (levels[local] == 0).all() and (levels >= 0).all()
    # breadth-first hops: one more than the nearest neighbour's, off the sources
    S = kernel.S.tocsr()
    nearest = np.array([levels[S.indices[S.indptr[i]:S.indptr[i + 1]]].min()
                        for i in range(S.shape[0])])
    off = np.setdiff1d(np.arange(S.shape[0]), local)
    np.testing.assert_array_equal(levels[off], nearest[off] + 1)
    order = np.argsort(levels, kind="stable")
    position = np.empty_like(order)
    position[order] = np.arange(len(order))
    for times in ([0.01], [0.01, 0.05]):
        plain = chebyshev_columns(kernel.S, local, np.array(times), kernel.bound, 1e-5)
        ordered = chebyshev_columns(kernel.S[order][:, order], position[local], np.array(times),
                                    kernel.bound, 1e-5, levels[order])
        np.testing.assert_allclose(ordered[:, position], plain, atol=1e-6)


def test_chebyshev_steps_by_scipys_kernel_match_the_public_product(monkeypatch):
    """The in-place steps on row prefixes (the hop-ordered case) against scipy's ``@``."""
    import pymeshlab_filters.engine.expm as expm
    from pymeshlab_filters.engine.patches import hop_levels

    vertices, faces = sphere_mesh(3)
    kernel = HeatKernel(vertices, faces)
    levels = hop_levels(kernel.S, np.array([0, 5, 17]))
    order = np.argsort(levels, kind="stable")
    S, local = kernel.S[order][:, order].tocsr(), np.flatnonzero(levels[order] == 0)
    for times in ([0.01], [0.01, 0.05]):
        args = (S, local, np.array(times), kernel.bound, 1e-5, levels[order])
        fast = chebyshev_columns(*args)
        monkeypatch.setattr(expm, "_csr_matvecs", None)
        public = chebyshev_columns(*args)
        monkeypatch.undo()
        np.testing.assert_allclose(fast, public, rtol=0, atol=1e-6 * float(np.abs(public).max()))


def _same_csr(a, b):
    """Two CSR matrices stored alike: the same pattern, entry order and bits."""
    for name in ("indptr", "indices", "data"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.data.dtype == b.data.dtype and a.shape == b.shape


def test_chebyshev_matrix_is_scipys_expression_bit_for_bit():
    """``(4/b) S - 2 I`` made from the operator's arrays holds, entry for entry, what scipy's
    sparse expression gives: for a Laplacian (every diagonal present), in both precisions,
    stored alike for sorted rows and sorted for unsorted ones; by that expression where a
    diagonal is missing or becomes 0."""
    import scipy.sparse as sp

    from pymeshlab_filters.engine.expm import chebyshev_matrix

    vertices, faces = sphere_mesh(3)
    S = HeatKernel(vertices, faces).S.tocsr()
    S.sort_indices()
    order = np.random.default_rng(3).permutation(S.shape[0])
    shuffled = S[order][:, order]             # scipy's column indexing leaves rows unsorted
    assert not shuffled.has_sorted_indices
    for matrix in (S, shuffled):
        for dtype in (np.float32, np.float64):
            expected = ((4.0 / 7.3) * matrix - 2.0 * sp.identity(S.shape[0])).astype(dtype)
            expected = expected.tocsr()
            expected.sort_indices()
            got = chebyshev_matrix(matrix, 7.3, dtype)
            assert got.has_sorted_indices
            _same_csr(got, expected)
    missing = sp.csr_matrix(np.array([[1.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]))
    missing.eliminate_zeros()                 # row 1 has no diagonal entry
    vanishing = sp.csr_matrix(np.array([[2.0, -1.0], [-1.0, 3.0]]))   # (4/4) 2 - 2 = 0
    for matrix, bound in ((missing, 3.0), (vanishing, 4.0)):
        expected = ((4.0 / bound) * matrix - 2.0 * sp.identity(matrix.shape[0]))
        _same_csr(chebyshev_matrix(matrix, bound, np.float64), expected.astype(np.float64).tocsr())
    assert chebyshev_matrix(vanishing, 4.0, np.float64).nnz == 3


def test_a_patch_in_hop_order_is_its_submatrix_renumbered():
    """The hop-ordered operator of a patch's reached nodes equals ``S[order][:, order]``,
    in canonical form; nodes no path reaches (another component) are left out."""
    import scipy.sparse as sp

    from pymeshlab_filters.engine.patches import hop_levels
    from pymeshlab_filters.engine.spectral import _reordered

    vertices, faces = sphere_mesh(3)
    one = HeatKernel(vertices, faces).S.tocsr()
    S = sp.block_diag([one, one], format="csr")      # two spheres: the second is not reached
    levels = hop_levels(S, np.array([0, 7]))
    reached = np.flatnonzero(levels >= 0)
    assert len(reached) == one.shape[0]
    order = reached[np.argsort(levels[reached], kind="stable")]
    position = np.empty(S.shape[0], np.int64)
    position[order] = np.arange(len(order))
    got = _reordered(S, order, position)
    expected = S[order][:, order].tocsr()
    expected.sort_indices()
    _same_csr(got, expected)


def _reference_rows(L, M, rows, t):
    """Rows of ``exp(-t M^-1 L)`` by scipy's ``expm_multiply``: ``H^T e_i = exp(-t L M^-1) e_i``."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import expm_multiply

    unit = np.zeros((len(M), len(rows)))
    unit[rows, np.arange(len(rows))] = 1.0
    return expm_multiply(-t * (L @ sp.diags(1.0 / M)).tocsc(), unit).T


@pytest.mark.parametrize("method", ["chebyshev", "rational"])
def test_rows_meet_the_stated_accuracy_against_expm_multiply(method):
    """Each row within ``accuracy`` (1e-4) of its maximum, on a mesh with obtuse triangles
    (cow.obj, 53% obtuse), at 2 and 10 h², for the vertices' own operator (nothing merged)."""
    vertices, faces, _ = load_sample("cow.obj")
    kernel = HeatKernel(vertices, faces, tol=0.0, stiffness_limit=np.inf)
    h2 = engine.mean_edge_length(vertices, faces) ** 2
    rows = np.random.default_rng(3).choice(kernel.n, 12, replace=False)
    for t in (2 * h2, 10 * h2):
        block = kernel.block(rows, [t], method=method)
        dense = np.zeros((len(rows), kernel.n))
        dense[:, block.cols] = block.values[0]
        reference = _reference_rows(kernel.L, kernel.M, rows, t)
        error = np.abs(dense - reference).max(axis=1) / np.abs(reference).max(axis=1)
        assert error.max() <= kernel.accuracy, (t / h2, error.max())


def test_rows_beside_long_edges_meet_the_accuracy_the_halo_is_checked(monkeypatch):
    """Beside the face scan's longest edges (4.7 to 5.7 h, border slivers) heat runs further
    than a Gaussian's tail: with the halo assumed, single-row patches were off by up to 1e-2
    of the row's peak against scipy's ``expm_multiply``; checked (the row at the patch's edge,
    the mass it misses) and grown where a row is not held, they are within 3 times
    ``accuracy`` (computation and ``tol`` truncation together; 2.3 measured), also when a
    cluster's patch holds some of its rows and computes the others again."""
    import pymeshlab_filters.engine.spectral as heat

    vertices, faces, _ = load_sample("rangemaps/face000.ply")
    kernel = HeatKernel(vertices, faces)
    t = 10 * engine.length_unit(vertices, faces) ** 2
    lengths = np.linalg.norm(vertices[faces] - vertices[np.roll(faces, 1, axis=1)], axis=2)
    longest = np.zeros(len(vertices))
    np.maximum.at(longest, faces.ravel(), np.repeat(lengths.max(axis=1), 3))
    rows = np.argsort(-longest, kind="stable")[:24]
    # and a cluster of 64 around one of them whose patch holds some of its rows and not
    # others (the first such: which of the tied longest edges sorts first varies)
    held, check = [], heat.held
    monkeypatch.setattr(heat, "held", lambda *a: held.append(check(*a)) or held[-1])
    for centre in rows:
        held.clear()
        cluster = kernel.tree.query(vertices[centre], k=64)[1]
        clustered = kernel.block(cluster, [t], method="chebyshev")
        if 0 < held[0].sum() < len(held[0]):
            break
    else:
        pytest.fail("no cluster beside the longest edges is held in part")
    assert held[-1].all()  # recomputed in part, then all held
    monkeypatch.setattr(heat, "held", check)
    reference = _reference_rows(kernel.L, kernel.M, np.r_[rows, cluster[:5]], t)

    def error(dense, reference):
        return (np.abs(dense - reference).max(axis=1) / np.abs(reference).max(axis=1)).max()

    errors, limits = {}, (heat.HALO_EDGE, heat.HALO_LEAK)
    for check, (edge, leak) in (("checked", limits), ("assumed", (np.inf, np.inf))):
        monkeypatch.setattr(heat, "HALO_EDGE", edge)
        monkeypatch.setattr(heat, "HALO_LEAK", leak)
        dense = np.zeros((len(rows), kernel.n))
        for a, row in enumerate(rows):
            block = kernel.block([row], [t], method="chebyshev")
            dense[a, block.cols] = block.values[0, 0]
        errors[check] = error(dense, reference[: len(rows)])
    assert errors["checked"] <= 3 * kernel.accuracy, errors
    assert errors["assumed"] > 30 * kernel.accuracy, errors
    dense = np.zeros((5, kernel.n))
    dense[:, clustered.cols] = clustered.values[0, :5]
    assert error(dense, reference[len(rows):]) <= 3 * kernel.accuracy


def test_rows_beside_a_scans_border_are_held_by_mass_weighed_edges():
    """Beside the border of the face scan subdivided once (336k vertices), the heavy nodes
    just outside a patch hold more of a row than its outer layer shows. With the outer layer
    weighed by the largest mass next to it (``reach_mass``), the rows of the 36 clusters of
    the 200 vertices with the longest edges are within 4e-4 of their peak against the same
    rows over patches of twice the halo (3.5e-4 measured; the unweighed check at 4 times
    ``accuracy`` let rows through off by 7.0e-4)."""
    import pymeshlab

    import pymeshlab_filters.engine.spectral as spectral

    vertices, faces, _ = load_sample("rangemaps/face000.ply")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    ms.meshing_surface_subdivision_midpoint(iterations=1, threshold=pymeshlab.PercentageValue(0))
    vertices, faces = ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix()
    kernel = HeatKernel(vertices, faces)
    times = np.array([10 * engine.length_unit(vertices, faces) ** 2])
    work = kernel.work("chebyshev", times)
    lengths = np.linalg.norm(vertices[faces] - vertices[np.roll(faces, 1, axis=1)], axis=2)
    longest = np.zeros(len(vertices))
    np.maximum.at(longest, faces.ravel(), np.repeat(lengths.max(axis=1), 3))
    owner = np.empty(len(kernel.nodes), np.int64)
    for number, item in enumerate(work):
        owner[item.rows] = number
    label = kernel.aggregation.label if kernel.aggregation.merged else np.arange(len(vertices))
    clusters = np.unique(owner[label[np.argsort(-longest, kind="stable")[:200]]])
    assert len(clusters) >= 20
    halo = kernel.halo(float(times.max()))
    worst = 0.0
    for number in clusters:
        kernel.halo = lambda t: halo
        block = spectral.patch_block(kernel, work[number])
        kernel.halo = lambda t: 2 * halo
        wide = spectral.patch_block(kernel, work[number])
        cols = np.union1d(block.cols, wide.cols)
        got, reference = (np.zeros((len(block.rows), len(cols))) for _ in range(2))
        got[:, np.searchsorted(cols, block.cols)] = block.values[0]
        order = np.argsort(wide.rows)
        at = np.searchsorted(wide.rows[order], block.rows)
        reference[:, np.searchsorted(cols, wide.cols)] = wide.values[0][order][at]
        error = np.abs(got - reference).max(axis=1) / np.abs(reference).max(axis=1)
        worst = max(worst, float(error.max()))
    assert worst <= 4e-4, worst


def test_negative_entries_are_kept_and_rows_sum_to_one():
    """cow.obj's cotan kernel has negative entries; they are truncated by magnitude, so rows
    still sum to one (they summed to 1 ± 1.2e-2 when only positive entries were kept)."""
    vertices, faces, _ = load_sample("cow.obj")
    h2 = engine.mean_edge_length(vertices, faces) ** 2
    kernel = HeatKernel(vertices, faces, kind="cotan", stiffness_limit=np.inf, method="exact")
    H = kernel.operator(5 * h2)
    assert H.data.min() < -1e-3 * H.data.max()
    np.testing.assert_allclose(np.asarray(H.sum(axis=1)).ravel(), 1.0, atol=2e-3)


def test_graph_kind_spreads_like_the_metric_ones():
    """``kind="graph"`` on a mesh over 200 vertices (the Lanczos start vector was in its null
    space) with ``t`` in length² like the others: supports within a factor 2 of robust's."""
    vertices, faces = sphere_mesh(4)
    h2 = engine.mean_edge_length(vertices, faces) ** 2
    graph = HeatKernel(vertices, faces, kind="graph")
    robust = HeatKernel(vertices, faces, kind="robust")
    support = [k.operator(10 * h2).getnnz(axis=1).mean() for k in (graph, robust)]
    assert 0.5 < support[0] / support[1] < 2.0, support
    assert support[1] > 300


def test_merged_kernel_rows_sum_to_one_and_conserve_heat(rng):
    """A sphere with 40 near-duplicate vertices: they merge, the spectrum's top falls to the
    clean sphere's, every vertex has a row that sums to one, ``Σ M H u = Σ M u``, and the
    vertices of one node share their row."""
    clean = sphere_mesh(3)
    vertices, faces = near_duplicates(*clean, 40, rng)
    h2 = engine.mean_edge_length(*clean) ** 2
    kernel = HeatKernel(vertices, faces, tol=0.0, method="exact")
    unmerged = HeatKernel(vertices, faces, stiffness_limit=np.inf)
    aggregation = kernel.aggregation
    assert len(kernel.nodes) == len(clean[0])
    assert unmerged.bound > 50 * HeatKernel(*clean).bound   # measured 77 times
    assert kernel.bound < 1.5 * HeatKernel(*clean).bound
    H = kernel.operator(10 * h2).toarray()
    np.testing.assert_allclose(H.sum(axis=1), 1.0, atol=1e-9)
    u = np.cos(vertices[:, 0] * 5)
    assert kernel.M @ (H @ u) == pytest.approx(kernel.M @ u, rel=1e-9)
    label = aggregation.label
    pair = np.flatnonzero(np.bincount(label) > 1)[0]
    members = np.flatnonzero(label == pair)
    np.testing.assert_array_equal(H[members[0]], H[members[1]])
    vertices_of, position = aggregation.members(np.array([pair, 0]))
    np.testing.assert_array_equal(label[vertices_of], np.array([pair, 0])[position])
    np.testing.assert_allclose(aggregation.lift(aggregation.restrict(np.ones(kernel.n))), 1.0)
    # the diffusion and the rows agree
    np.testing.assert_allclose(kernel.diffuse(u, [10 * h2])[0], H @ u, atol=1e-8)


def test_auto_takes_robust_where_a_face_has_no_area():
    """Cotangents are undefined on a face of three collinear corners; ``auto`` then takes the
    intrinsic Delaunay Laplacian, which mollifies it, and an explicit cotan names the face."""
    vertices, faces = grid_mesh(10)
    vertices = np.r_[vertices, [[0.5 * vertices[1, 0], 0.0, 0.0]]]
    faces = np.r_[faces, [[0, len(vertices) - 1, 1]]]
    assert HeatKernel(vertices, faces).kind == "robust"
    with pytest.raises(ValueError, match=r"1 faces have zero area \(first: face"):
        HeatKernel(vertices, faces, kind="cotan")


@pytest.mark.parametrize("kind", ["cotan", "robust"])
def test_merged_operator_is_the_galerkin_product_of_its_labels_softened(kind):
    """The nodes' operator, carried on edge lists through the rounds, is ``Pᵀ L P`` for the
    prolongation ``P`` of the labels and the masses ``Pᵀ M``; where every weight is positive
    (intrinsic Delaunay), the weights out of merged nodes are softened
    (:func:`aggregate_stiff`): the rows still sum to zero, the matrix is symmetric, no weight
    is above Galerkin's nor negative, and the weights between vertices that no merge touched
    are Galerkin's. The cow's cotangent weights have negative ones: its nodes' operator is
    Galerkin's. Nodes of three or more vertices took several rounds (cow.obj: 4 to 5)."""
    import scipy.sparse as sp

    from pymeshlab_filters.engine.coarsen import aggregate_stiff

    vertices, faces, _ = load_sample("cow.obj")
    L, M = engine.laplacian(vertices, faces, kind=kind)
    aggregation = aggregate_stiff(L, M, vertices)
    label = aggregation.label
    assert np.bincount(label).max() >= 3
    P = sp.csr_matrix((np.ones(len(label)), (np.arange(len(label)), label)))
    galerkin = (P.T @ L @ P).tocsr()
    merged = aggregation.L.tocsr()
    np.testing.assert_allclose(aggregation.M, P.T @ M, rtol=1e-13)
    assert abs(merged - merged.T).max() == 0.0
    negative = (sp.triu(L, k=1).data > 0).any()
    assert negative == (kind == "cotan")
    if negative:
        assert sp.linalg.norm(merged - galerkin) < 1e-13 * sp.linalg.norm(galerkin)
        return
    np.testing.assert_allclose(np.asarray(merged.sum(axis=1)).ravel(), 0.0,
                               atol=1e-12 * abs(merged).max())
    off = sp.triu(galerkin, k=1).tocoo()
    softened = np.asarray(merged[off.row, off.col]).ravel()
    # entries of L: -w, softened towards zero, never past it
    assert (softened >= off.data - 1e-12 * abs(off.data).max()).all()
    assert (softened <= 0).all()
    size = np.bincount(label)
    alone = (size[off.row] == 1) & (size[off.col] == 1)
    np.testing.assert_array_equal(softened[alone], off.data[alone])
    assert alone.any() and (softened > off.data + 1e-9 * abs(off.data).max()).any()


def test_a_mesh_merged_along_its_long_strips_diffuses_as_fast_as_unmerged():
    """A flat triangular lattice squeezed ten times along x (as a CAD export's strips are):
    every short edge is stiff and merges (1,920 vertices, 780 nodes), but heat must spread
    as it does on the plane, variance 2t along each axis. The weights out of merged nodes are
    softened in series with the merged edges (along their direction): variance 1.03-1.05 of
    2t along x and 1.00 along y (Galerkin's ``Pᵀ L P`` alone: 2.35-2.39 along x, heat ran
    more than twice as fast along the strips)."""
    vertices, faces = grid_mesh(80)
    rows = 24
    faces = faces[(faces < rows * 80).all(axis=1)]
    vertices = vertices[: rows * 80] * [0.1, 0.6 / (np.sqrt(3) / 2), 1.0]
    t = 0.5
    kernel = HeatKernel(vertices, faces, kind="cotan", method="exact", tol=0.0)
    assert len(kernel.nodes) < 0.5 * len(vertices)
    centre = np.flatnonzero((np.abs(vertices[:, 0] - 4) < 0.3)
                            & (np.abs(vertices[:, 1] - 6.6) < 0.7))
    block = kernel.block(centre, [t])
    H = np.zeros((len(centre), len(vertices)))
    H[:, block.cols] = block.values[0]
    offset = vertices[None, :, :2] - vertices[centre][:, None, :2]
    variance = (H[..., None] * offset**2).sum(axis=1) / (2 * t)
    assert variance[:, 0].min() > 0.97 and variance[:, 0].max() < 1.07, variance[:, 0]
    np.testing.assert_allclose(variance[:, 1], 1.0, atol=0.01)


def _state(kernel: HeatKernel) -> tuple[list[str], bytes]:
    """A kernel's attribute names and their pickled values (arrays, matrices, tree)."""
    import pickle

    return sorted(vars(kernel)), pickle.dumps(kernel.__getstate__())


def test_a_kernel_is_not_changed_by_its_queries():
    """Everything a kernel holds is built when it is made: after rows of one patch, all rows,
    an operator and a diffusion (chebyshev and rational), exact rows included, its attributes
    pickle to the same bytes."""
    vertices, faces = sphere_mesh(4)
    kernel = HeatKernel(vertices, faces, workers=1)
    before = _state(kernel)
    t = 4 * engine.mean_edge_length(vertices, faces) ** 2
    kernel.block([0, 5, 9], [t], method="chebyshev")
    kernel.block([3], [t, 2 * t], method="rational")
    kernel.block([1, 2], [t], method="exact")
    list(kernel.blocks([0.5 * t]))
    kernel.operator(t)
    kernel.diffuse(vertices[:, 0], [t])
    kernel.diffuse(vertices, [t], method="rational")
    kernel.mexican_hat(vertices[:, 1], [t])
    assert _state(kernel) == before


def test_a_query_answers_the_same_whatever_was_asked_first():
    """Whether patches take their own spectral bound is decided per query, from its times: on
    a grid whose first columns are four times denser (the spectrum's top is theirs), it pays
    at t = 1 and not at t = 100 (patches then reach the dense part). Asked at one scale
    first, a kernel's work and rows at the other are a fresh kernel's, bit for bit."""
    from pymeshlab_filters.engine.spectral import patch_block

    vertices, faces = grid_mesh(120)
    x = vertices[:, 0] / vertices[:, 0].max()
    vertices[:, 0] = np.where(x < 0.15, 0.25 * x, 0.0375 + x - 0.15) * vertices[:, 0].max()
    for first, then in ((1.0, 100.0), (100.0, 1.0)):
        kernel, fresh = HeatKernel(vertices, faces, workers=1), HeatKernel(vertices, faces,
                                                                            workers=1)
        expected = fresh.work("chebyshev", [then])
        kernel.work("chebyshev", [first])
        kernel.block(np.arange(0, 14400, 97), [first])
        again = kernel.work("chebyshev", [then])
        assert {w.local_bound for w in again} == {then == 1.0}
        assert [w.local_bound for w in again] == [w.local_bound for w in expected]
        middle = len(again) // 2
        np.testing.assert_array_equal(patch_block(kernel, again[middle]).values,
                                      patch_block(fresh, expected[middle]).values)


def test_a_kernel_for_diffusion_only_diffuses_the_same_and_refuses_rows():
    """``rows=False`` builds no tree nor spatial copy: its diffusions and Mexican hats are
    the full kernel's, bit for bit, and a query for rows says what to do."""
    vertices, faces = sphere_mesh(4)
    full, lean = HeatKernel(vertices, faces), HeatKernel(vertices, faces, rows=False)
    assert lean.tree is None and lean.spatial is None and full.tree is not None
    t = [0.01, 0.04]
    np.testing.assert_array_equal(lean.diffuse(vertices, t), full.diffuse(vertices, t))
    np.testing.assert_array_equal(lean.mexican_hat(vertices[:, 0], t),
                                  full.mexican_hat(vertices[:, 0], t))
    message = "this kernel was made with rows=False: it diffuses whole signals only"
    for query in (lambda: lean.block([0], t, method="chebyshev"), lambda: list(lean.blocks(t)),
                  lambda: lean.work("chebyshev", t)):
        with pytest.raises(ValueError, match=message):
            query()
