"""Laplacians: analytic values on a plane and a sphere, structure, and bad input."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import grid_mesh, sphere_mesh

from pymeshlab_filters import engine


def interior(vertices: np.ndarray, margin: float) -> np.ndarray:
    lo, hi = vertices[:, :2].min(axis=0) + margin, vertices[:, :2].max(axis=0) - margin
    return np.all((vertices[:, :2] > lo) & (vertices[:, :2] < hi), axis=1)


@pytest.mark.parametrize("kind", ["cotan", "robust", "graph"])
def test_structure_symmetric_psd_rows_sum_to_zero(kind, small_sphere):
    L, M = engine.laplacian(*small_sphere, kind=kind)
    assert sp.issparse(L) and L.shape == (len(M), len(M))
    assert abs(L - L.T).max() < 1e-12
    assert np.abs(np.asarray(L.sum(axis=1))).max() < 1e-10
    assert np.linalg.eigvalsh(L.toarray()).min() > -1e-10
    assert (M > 0).all()


def test_cotan_plane_quadratic_is_exact():
    vertices, faces = grid_mesh(12, spacing=0.5)
    L, M = engine.laplacian(vertices, faces)
    assert M.sum() == pytest.approx(11**2 * 2 * np.sqrt(3) / 4 * 0.5**2, rel=1e-12)
    x, y = vertices[:, 0], vertices[:, 1]
    inside = interior(vertices, 0.6)
    # M^-1 L approximates -Δ; on a regular grid it is exact for quadratics.
    np.testing.assert_allclose((L @ (x**2 + y**2))[inside] / M[inside], -4.0, rtol=1e-10)
    np.testing.assert_allclose((L @ (3 * x - 2 * y))[inside], 0.0, atol=1e-10)


def test_cotan_sphere_mass_and_first_harmonic():
    vertices, faces = sphere_mesh(5, radius=2.0)
    L, M = engine.laplacian(vertices, faces)
    assert M.sum() == pytest.approx(4 * np.pi * 4.0, rel=2e-3)
    z = vertices[:, 2]
    # -Δ z = (2 / r^2) z on the sphere of radius r.
    ratio = (z @ (L @ z)) / (z @ (M * z))
    assert ratio == pytest.approx(0.5, rel=2e-3)


def test_robust_matches_cotan_on_a_delaunay_mesh():
    vertices, faces = grid_mesh(10)
    L1, M1 = engine.laplacian(vertices, faces, kind="cotan")
    L2, M2 = engine.laplacian(vertices, faces, kind="robust")
    assert abs(L1 - L2).max() < 1e-4
    np.testing.assert_allclose(M1, M2, rtol=1e-4)


@pytest.mark.parametrize("kind", ["knn", "robust"])
def test_point_cloud_laplacian_keeps_the_meaning_of_t(kind, rng):
    vertices, _ = grid_mesh(40, spacing=0.1, lattice="square")
    jitter = vertices + np.c_[rng.normal(0, 0.005, (len(vertices), 2)), np.zeros(len(vertices))]
    L, M = engine.laplacian(jitter, None, kind=kind)
    x, y = jitter[:, 0], jitter[:, 1]
    inside = interior(jitter, 0.8)
    value = (L @ (x**2 + y**2))[inside] / M[inside]
    assert np.median(value) == pytest.approx(-4.0, rel=0.1)


def test_graph_laplacian_is_degree_minus_adjacency():
    vertices, faces = grid_mesh(5, lattice="square")
    L, M = engine.laplacian(vertices, faces, kind="graph")
    np.testing.assert_array_equal(M, 1.0)
    off = L.toarray() - np.diag(L.diagonal())
    assert set(np.unique(off)) == {-1.0, 0.0}
    # corner (0, 0) is joined to (0, 1) and (1, 0) only; inner vertices have valence 6
    assert L[0, 0] == 2
    assert L[6, 6] == 6


def test_bad_input_is_named():
    vertices, faces = grid_mesh(4, lattice="square")
    with pytest.raises(ValueError, match=r"vertices must have shape \(N, 3\)"):
        engine.laplacian(vertices[:, :2], faces)
    bad = vertices.copy()
    bad[3, 1] = np.nan
    message = r"1 rows with NaN or infinite coordinates \(first at index 3\)"
    with pytest.raises(ValueError, match=message):
        engine.laplacian(bad, faces)
    with pytest.raises(ValueError, match=r"faces index vertices outside \[0, 16\)"):
        engine.laplacian(vertices, np.vstack([faces, [0, 1, 16]]))
    with pytest.raises(ValueError, match="1 faces repeat a vertex"):
        engine.laplacian(vertices, np.vstack([faces, [0, 1, 1]]))
    with pytest.raises(ValueError, match="faces must have shape"):
        engine.laplacian(vertices, faces[:, :2])
    with pytest.raises(ValueError, match="faces must hold integer vertex indices"):
        engine.laplacian(vertices, faces + 0.5)
    flat = np.vstack([vertices, [[0.5, 0, 0]]])
    with pytest.raises(ValueError, match="1 faces have zero area"):
        engine.laplacian(flat, np.vstack([faces, [0, 16, 1]]))
    with pytest.raises(ValueError, match=r"1 vertices belong to no face \(first: vertex 16\)"):
        engine.laplacian(np.vstack([vertices, [[9.0, 9, 9]]]), faces)
    with pytest.raises(ValueError, match="kind must be one of cotan, robust, knn, graph; got 'x'"):
        engine.laplacian(vertices, faces, kind="x")


@pytest.mark.parametrize("kind", ["cotan", "robust"])
def test_a_square_grid_gives_the_five_point_stencil(kind):
    """Squares cut along a diagonal, turned in space: the diagonal's weight is
    cot 90° + cot 90° = 0, computed as round-off (1e-17). It is dropped, so each interior
    row is the five-point stencil ``[4, -1, -1, -1, -1]``, rows still sum to zero, and
    nothing else moved."""
    from pymeshlab_filters.engine.laplacian import cotan_laplacian, without_round_off

    n, spacing = 12, 0.1
    vertices, faces = grid_mesh(n, spacing, lattice="square")
    # turned in space, so that the right angles' dot products are round-off, not exact zeros
    rotation, _ = np.linalg.qr(np.random.default_rng(5).normal(size=(3, 3)))
    vertices = vertices @ rotation.T
    L, _ = engine.laplacian(vertices, faces, kind=kind)
    i, j = np.meshgrid(np.arange(1, n - 1), np.arange(1, n - 1), indexing="ij")
    for v in (i * n + j).ravel():
        row = L.getrow(v)
        assert sorted(row.indices.tolist()) == sorted([v, v - 1, v + 1, v - n, v + n])
        np.testing.assert_allclose(row.toarray().ravel()[[v, v - 1, v + 1, v - n, v + n]],
                                   [4.0, -1.0, -1.0, -1.0, -1.0], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(L.sum(axis=1)).ravel(), 0.0, atol=1e-12)
    raw, _ = cotan_laplacian(vertices, faces)
    assert raw.nnz > L.nnz  # the raw weights have the diagonals, as round-off
    assert abs(raw - L).max() <= 1e-12 * abs(raw.diagonal()).max()
    assert without_round_off(L).nnz == L.nnz


@pytest.fixture(scope="module")
def stepped_cloud() -> np.ndarray:
    """About 12,000 points of the textured bunny, four times as dense on one side."""
    import pymeshlab

    from pymeshlab_filters import samples

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(samples.bundled_mesh("bunny10k_textured.obj")))
    points, _ = samples.stepped_cloud(ms, np.random.default_rng(5))
    return points


def _scipy_local_triangles(points: np.ndarray, centers: np.ndarray, k: int) -> set:
    """The oracle: each center's triangles in scipy's (Qhull's) Delaunay triangulation of it
    and its k nearest neighbours, projected to the plane of least squares through it."""
    from scipy.spatial import Delaunay, cKDTree

    _, near = cKDTree(points).query(points[centers], k=k + 1)
    found = set()
    for center, ids in zip(centers, near, strict=True):
        ids = np.r_[center, ids[ids != center][:k]]
        offsets = points[ids] - points[center]
        basis = np.linalg.svd(offsets[1:], full_matrices=False)[2][:2]
        simplices = Delaunay(offsets @ basis.T).simplices
        found |= {tuple(sorted(ids[s])) for s in simplices if (s == 0).any()}
    return found


def fans_context(module, points: np.ndarray, k: int) -> tuple:
    """What ``cloud_triangles`` gives its second pass: the neighbourhoods of the first."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    near, distance, normal = module._neighbourhoods((points, tree, k, True),
                                                    np.arange(len(points)))
    return points, tree, k, normal, near, distance


@pytest.mark.parametrize("first", [16, 5])
def test_local_triangulations_are_scipys_delaunay(stepped_cloud, first, monkeypatch):
    """On a density-stepped cloud and on an open, jittered sheet (points on its border have
    their neighbours on one side), the triangles found for all points at once are those of
    Qhull's triangulation one point at a time, also when few points are tried first (5: most
    points' triangulations are then found again from all 30)."""
    module = importlib.import_module("pymeshlab_filters.engine.cloud")
    monkeypatch.setattr(module, "CLOUD_HULL_FIRST", first)
    rng = np.random.default_rng(11)
    u, v = rng.uniform(0, 1, (2, 3000))
    sheet = np.c_[u, v, 0.1 * np.sin(3 * u) + rng.normal(0, 0.002, 3000)]

    k = module.CLOUD_NEIGHBORS
    border = np.flatnonzero((u < 0.01) | (u > 0.99) | (v < 0.01) | (v > 0.99))

    def context(points):
        return fans_context(module, points, k)

    for points, extra in ((stepped_cloud, border[:0]), (sheet, border)):
        centers = np.union1d(np.arange(0, len(points), 7), extra)
        normal, near, distance = context(points)[3:]
        # the plain nearest points where no neighbour is across a thin sheet: all of the
        # smooth sheet's; the bunny's folds (its base's rim) have some, left out here
        across = module._other_sheet(points, normal, centers, near[centers],
                                     distance[centers]).any(axis=1)
        assert across.mean() < (0.15 if points is stepped_cloud else 1e-9), across.mean()
        centers = centers[~across]
        found = module._local_delaunay(context(points), centers)
        assert {tuple(sorted(t)) for t in found.tolist()} == _scipy_local_triangles(
            points, centers, k)
    # the points on their neighbourhood's hull were among them (46 of these 96 measured): their
    # fans are open, two of their neighbours in one triangle only
    fans = module._local_delaunay(context(sheet), border)
    open_fans = sum((np.unique(fans[fans[:, 0] == c, 1:], return_counts=True)[1] == 1).any()
                    for c in border)
    assert open_fans >= 30


def test_a_cloud_laplacian_has_the_spectrum_of_the_sphere():
    """8,000 uniformly random points of the unit sphere: the first 24 non-zero eigenvalues
    of ``L v = λ M v`` for the cotangent weights of the local triangles (what ``auto`` takes
    here) are l(l + 1) for l = 1..4 within 1.5% (0.27% on average, 0.62% at most measured;
    robust-laplacian's own point-cloud Laplacian: 5.2%). The intrinsic Delaunay Laplacian of
    the same triangles, each stacked as often as triangulations hold it, is 5.2% off too:
    the flips among the stacked copies cost that. Both keep the area."""
    from scipy.sparse.linalg import eigsh

    rng = np.random.default_rng(7)
    points = rng.normal(size=(8000, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    degree = np.arange(1, 5)
    expected = np.repeat(degree * (degree + 1), 2 * degree + 1)
    kernel = engine.HeatKernel(points, None)
    assert kernel.kind == "cotan"
    for (L, M), rtol in (((kernel.L, kernel.M), 0.015),
                         (engine.laplacian(points, None, kind="robust"), 0.07)):
        values = np.sort(eigsh(L.tocsc(), 25, sp.diags(M).tocsc(), sigma=-1e-6,
                               return_eigenvectors=False))
        assert abs(values[0]) < 1e-6
        np.testing.assert_allclose(values[1:], expected, rtol=rtol)
        assert M.sum() == pytest.approx(4 * np.pi, rel=2e-3)


def test_a_clouds_cotan_laplacian_is_its_triangles_stacked_over_three(stepped_cloud):
    """Each local triangle counts once for each corner whose triangulation holds it, over
    three: the cotangent Laplacian of the stacked triangles divided by three."""
    module = importlib.import_module("pymeshlab_filters.engine.laplacian")
    faces, counts = module.cloud_triangles(stepped_cloud)
    L, M = engine.laplacian(stepped_cloud, None, kind="cotan")
    stacked, mass = module.cotan_laplacian(stepped_cloud, np.repeat(faces, counts, axis=0))
    assert abs(L - stacked / 3).max() <= 1e-12 * abs(L.diagonal()).max()
    np.testing.assert_allclose(M, mass / 3, rtol=1e-12)


def test_cloud_triangles_are_the_same_on_threads_and_cover_every_point(stepped_cloud):

    module = importlib.import_module("pymeshlab_filters.engine.cloud")
    faces, counts = module.cloud_triangles(stepped_cloud, workers=1)
    again, again_counts = module.cloud_triangles(stepped_cloud, workers=2)
    assert np.array_equal(faces, again) and np.array_equal(counts, again_counts)
    assert (np.bincount(faces.ravel(), minlength=len(stepped_cloud)) > 0).all()
    # each triangle once, with the local triangulations that hold it
    assert len(np.unique(faces, axis=0)) == len(faces) and (faces[:, :2] < faces[:, 1:]).all()
    every = module._local_delaunay(fans_context(module, stepped_cloud, module.CLOUD_NEIGHBORS),
                                   np.arange(len(stepped_cloud)))
    assert counts.sum() == len(every) and set(np.unique(counts)) == {1, 2, 3}


def test_a_cloud_without_triangles_is_refused():
    line = np.c_[np.linspace(0, 1, 40), np.zeros(40), np.zeros(40)]
    with pytest.raises(ValueError, match=r"points have no local triangle .* on one line"):
        engine.laplacian(line, None, kind="robust")
    with pytest.raises(ValueError, match="needs at least 4 points, got 3"):
        engine.HeatKernel(line[:3], None)


TUFTED_CASES = ("cow.obj", "bunny10k_textured.obj", "bunny decimated, no quality",
                "height field in long fans", "obtuse triangle", "obtuse strip",
                "sphere, half the faces turned over", "Möbius strip")


def _tufted_case(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Meshes whose intrinsic Delaunay flips differ: slivers, fans, obtuse triangles on the
    border (flipped across the border, onto the face's own back), faces oriented both ways."""
    from conftest import load_sample

    from pymeshlab_filters import samples

    if name.endswith(".obj"):
        return load_sample(name)[:2]
    if name == "bunny decimated, no quality":
        sliver = samples.sliver_bunny()
        mesh = sliver.current_mesh()
        return mesh.vertex_matrix(), mesh.face_matrix()
    cases = {}
    n = 30
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x, y = j.ravel() / (n - 1), i.ravel() / (n - 1)
    cases["height field in long fans"] = (np.c_[x, y, 0.1 * np.sin(3 * x) * y],
                                          samples.fan_strips(n, 10))
    # one obtuse triangle and a strip of them: every border edge's opposite angle is 150°
    cases["obtuse triangle"] = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 0.13, 0]]), \
        np.array([[0, 1, 2]])
    top, bottom = np.c_[np.arange(8), np.zeros(8), np.zeros(8)], \
        np.c_[np.arange(7) + 0.5, np.full(7, 0.2), np.zeros(7)]
    strip = [[k, k + 1, 8 + k] for k in range(7)] + [[k + 1, 9 + k, 8 + k] for k in range(6)]
    cases["obtuse strip"] = np.r_[top, bottom], np.array(strip)
    # one-sided: its tufted cover is the two-sided strip; the long diagonals of its
    # parallelograms flip
    rows = []
    for k in range(30):
        for s, shift in ((-0.25, 0.0), (0.25, 0.6)):
            a = (k + shift) * 2 * np.pi / 30
            rows.append([(1 + s * np.cos(a / 2)) * np.cos(a), (1 + s * np.cos(a / 2)) * np.sin(a),
                         s * np.sin(a / 2)])
    strip = []
    for k in range(30):
        b0, b1 = (2 * k + 2, 2 * k + 3) if k < 29 else (1, 0)  # the half twist
        strip += [[2 * k, b1, 2 * k + 1], [2 * k, b0, b1]]
    cases["Möbius strip"] = np.array(rows), np.array(strip)
    vertices, faces = sphere_mesh(3)
    faces = faces.copy()
    faces[::2] = faces[::2, ::-1]  # half the faces turned over
    cases["sphere, half the faces turned over"] = vertices + 0.05 * np.sin(
        7 * vertices[:, [1, 2, 0]]), faces
    return cases[name]


@pytest.mark.parametrize("case", TUFTED_CASES)
def test_tufted_flips_give_robust_laplacians_own_matrices(case):
    """Rounds of simultaneous flips reach robust-laplacian's (Sharp & Crane's) tufted
    intrinsic Delaunay Laplacian: the same stiffness and mass to round-off, where the
    mesh's own cotangent weights are far from it."""
    import robust_laplacian

    from pymeshlab_filters.engine.intrinsic import _Cover, tufted_laplacian

    vertices, faces = _tufted_case(case)
    faces = faces.astype(np.int64)
    reference, mass = robust_laplacian.mesh_laplacian(vertices, faces, mollify_factor=1e-5)
    L, M = tufted_laplacian(vertices, faces)
    scale = sp.linalg.norm(reference)
    assert sp.linalg.norm(L - reference) < 1e-12 * scale
    np.testing.assert_allclose(M, mass.diagonal(), rtol=1e-12, atol=1e-15 * M.max())
    assert abs(L - L.T).max() == 0.0
    assert np.abs(np.asarray(L.sum(axis=1))).max() < 1e-12 * abs(L).max()
    cover = _Cover(vertices, faces, 1e-5)
    assert cover.flip_to_delaunay() > 1  # flips were needed ...
    plain, _ = engine.laplacian(vertices, faces, kind="cotan")
    assert sp.linalg.norm(plain - reference) > 1e-3 * scale  # ... and changed the weights


def test_an_edge_of_three_faces_is_left_to_robust_laplacian():
    """Three faces on one edge (a book of pages): no halfedge pairing, so robust-laplacian's
    own tufted cover, which orders the pages by angle, builds it."""
    import robust_laplacian

    from pymeshlab_filters.engine.intrinsic import tufted_laplacian

    vertices = np.array([[0.0, 0, 0], [0, 0, 1], [1, 0, 0.5], [-0.5, 0.8, 0.5],
                         [-0.5, -0.8, 0.5]])
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert tufted_laplacian(vertices, faces) is None
    L, M = engine.laplacian(vertices, faces, kind="robust")
    reference, mass = robust_laplacian.mesh_laplacian(vertices, faces)
    assert abs(L - reference).max() < 1e-12 * abs(reference).max()
    np.testing.assert_allclose(M, mass.diagonal(), rtol=1e-12)


def test_flips_that_do_not_end_are_left_to_robust_laplacian(monkeypatch):
    """Where the rounds run out (one allowed here, the textured bunny needs 7), the mesh goes
    to robust-laplacian's queue instead, and the result is still its Laplacian."""
    import robust_laplacian

    from pymeshlab_filters.engine import intrinsic

    vertices, faces = _tufted_case("bunny10k_textured.obj")
    monkeypatch.setattr(intrinsic, "MAX_ROUNDS", 1)
    assert intrinsic.tufted_laplacian(vertices, faces.astype(np.int64)) is None
    L, M = engine.laplacian(vertices, faces, kind="robust")
    reference, mass = robust_laplacian.mesh_laplacian(vertices, faces.astype(np.int64))
    assert sp.linalg.norm(L - reference) < 1e-12 * sp.linalg.norm(reference)
    np.testing.assert_allclose(M, mass.diagonal(), rtol=1e-12)


def test_without_caps_drops_the_flat_triangles_a_point_can_do_without():
    """Caps are triangles with an angle over 150°; one goes unless a corner has no other."""
    module = importlib.import_module("pymeshlab_filters.engine.cloud")
    points = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0],    # a square's corners
                       [0.5, 1.1, 0],                                   # a cap on its top
                       [1.5, 0.5, 0], [1.9, 0.85, 0],                   # a cap with point 6
                       [0.5, 0.5, 0], [0.5, 1.6, 0]])                   # centre, above
    faces = np.array([[0, 1, 7], [1, 3, 7], [2, 3, 7], [0, 2, 7],
                      [2, 3, 4],      # 2-4-3: 157° at 4, every corner held elsewhere: dropped
                      [1, 3, 5],      # 90° at 5: kept
                      [1, 5, 6],      # 176° at 5, but point 6 has no other triangle: kept
                      [0, 7, 7],      # a side of no length: dropped
                      [2, 4, 8]])     # holds point 4 too
    counts = np.arange(1, 10) % 3 + 1
    kept, kept_counts = module.without_caps(points, (faces, counts))
    np.testing.assert_array_equal(kept, faces[[0, 1, 2, 3, 5, 6, 8]])
    np.testing.assert_array_equal(kept_counts, counts[[0, 1, 2, 3, 5, 6, 8]])
    # at 160° the top cap (157°) stays; without the other triangle at 4 it stays too
    assert len(module.without_caps(points, (faces, counts), max_angle=160.0)[0]) == 8
    assert len(module.without_caps(points, (faces[:8], counts[:8]))[0]) == 7


@pytest.mark.parametrize("thickness", [0.05, 0.06])
def test_heat_stays_on_its_face_of_a_thin_plate(thickness):
    """A 3 x 2 plate 1.8 and 2.2 spacings thick, sampled with 10,000 points: heat put on its
    top face stays there far from the rims (diffusion length at t = 10 h² about 4.5 h, the
    rims over 10 h away). The neighbours of a point on one face include the other face's,
    which before the sheet test mixed the two (the bottom's mean 0.49 and 0.50)."""
    import manifold3d

    from pymeshlab_filters.samples import labelled_cloud

    mesh = manifold3d.Manifold.cube((3, 2, thickness), center=True).to_mesh()
    points, _ = labelled_cloud(np.asarray(mesh.vert_properties)[:, :3],
                               np.asarray(mesh.tri_verts), 10000, seed=1)
    h = engine.mean_edge_length(points, None)
    assert 1.7 < thickness / h < 2.3
    top, bottom = points[:, 2] > thickness / 4, points[:, 2] < -thickness / 4
    inner = (np.abs(points[:, 0]) < 1.2) & (np.abs(points[:, 1]) < 0.7)
    heat = engine.HeatKernel(points, None).diffuse(top.astype(float), [10 * h * h])[0]
    assert heat[bottom & inner].mean() < 0.05, heat[bottom & inner].mean()   # 0.031, 0.0058
    assert heat[top & inner].mean() > 0.95


def test_given_normals_of_any_length_and_sign_make_the_same_triangles():
    """A cloud's normals as pymeshlab hands them (area-weighted, not unit) serve the sheet test
    as the unit ones do. On a plate 1.8 spacings thick, given exact normals, few triangles
    join its faces away from its rims (20 of 12,653 when written, where a point's
    spacing passes the plate's thickness; 23,288 of 30,842 without the test)."""
    import manifold3d

    from pymeshlab_filters.engine.cloud import cloud_triangles
    from pymeshlab_filters.samples import labelled_cloud

    mesh = manifold3d.Manifold.cube((3, 2, 0.06), center=True).to_mesh()
    points, _ = labelled_cloud(np.asarray(mesh.vert_properties)[:, :3],
                               np.asarray(mesh.tri_verts), 10000, seed=2)
    normals = np.zeros_like(points)
    normals[:, 2] = 1.0
    scale = np.random.default_rng(0).uniform(-3, 3, (len(points), 1))
    faces, _ = cloud_triangles(points, normals=normals)
    again, _ = cloud_triangles(points, normals=normals * np.where(scale == 0, 1, scale))
    np.testing.assert_array_equal(faces, again)
    top = points[:, 2] > 0.015
    inner = (np.abs(points[:, 0]) < 1.3) & (np.abs(points[:, 1]) < 0.8)
    inside = inner[faces].all(axis=1)
    mixed = top[faces].any(axis=1) & ~top[faces].all(axis=1) & inside
    assert mixed.sum() < 0.002 * inside.sum(), (int(mixed.sum()), int(inside.sum()))


@pytest.mark.parametrize("dtype", [np.int32, np.int64, np.uint64])
def test_edges_compacted_in_blocks_are_numpys_unique_pairs(dtype, monkeypatch):
    """The undirected edges, deduplicated in place a block at a time (blocks of 7 keys here,
    so that runs of equal keys straddle blocks), are np.unique's rows of the sorted pairs,
    for faces of any integer type; the mean edge length is the same float."""
    from pymeshlab_filters.engine import geometry

    faces = np.random.default_rng(3).integers(0, 40, (600, 3)).astype(dtype)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                  & (faces[:, 0] != faces[:, 2])]
    pairs = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(int)
    expected = np.unique(np.sort(pairs, axis=1), axis=0)
    points = np.random.default_rng(4).normal(size=(40, 3))
    mean = np.linalg.norm(points[expected[:, 0]] - points[expected[:, 1]], axis=1).mean()
    whole = geometry.mean_edge_length(points, faces)
    monkeypatch.setattr(geometry, "EDGE_BLOCK", 7)
    assert np.array_equal(geometry.unique_edges(faces), expected)
    assert geometry.mean_edge_length(points, faces) == whole == pytest.approx(mean, rel=1e-15)
