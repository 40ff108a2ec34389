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


def test_a_cloud_built_in_slabs_has_the_rows_of_one_build(stepped_cloud, monkeypatch):
    # the module, which engine's function of the same name hides
    module = importlib.import_module("pymeshlab_filters.engine.laplacian")
    monkeypatch.setattr(module, "CLOUD_SLAB_POINTS", 4000)
    slabs = module.cloud_slabs(stepped_cloud, 2)
    assert len(slabs) == 2
    owners = np.zeros(len(stepped_cloud), dtype=int)
    for held, owned in slabs:
        np.add.at(owners, held[owned], 1)
        assert len(held) < len(stepped_cloud)
    assert (owners == 1).all()
    L1, M1 = engine.laplacian(stepped_cloud, None, kind="robust", workers=1)
    L2, M2 = engine.laplacian(stepped_cloud, None, kind="robust", workers=2)
    scale = abs(L1.diagonal()).max()
    assert abs(L1 - L2).max() <= 1e-12 * scale
    np.testing.assert_allclose(M2, M1, rtol=1e-12)
    # a margin of one neighbour distance misses what rows at the cut depend on
    monkeypatch.setattr(module, "CLOUD_SLAB_MARGIN", 1.0)
    L3, _ = engine.laplacian(stepped_cloud, None, kind="robust", workers=2)
    assert abs(L1 - L3).max() > 1e-3 * scale


def test_a_long_cloud_in_three_slabs_has_the_rows_of_one_build(monkeypatch):
    """A middle slab, cut on both sides, on a wavy strip of uniformly random points."""
    module = importlib.import_module("pymeshlab_filters.engine.laplacian")
    monkeypatch.setattr(module, "CLOUD_SLAB_POINTS", 3000)
    rng = np.random.default_rng(3)
    u, v = rng.uniform(0, 30, 12000), rng.uniform(0, 4, 12000)
    points = np.c_[u, v, 0.5 * np.sin(u / 2) * np.cos(v)]
    slabs = module.cloud_slabs(points, 3)
    assert len(slabs) == 3
    middle, owned = slabs[1]
    assert owned.sum() == 4000
    # it holds points of both neighbours, beyond each of its cuts
    extra = u[middle[~owned]]
    assert (extra < 10).any() and (extra > 20).any()
    L1, M1 = engine.laplacian(points, None, kind="robust", workers=1)
    L3, M3 = engine.laplacian(points, None, kind="robust", workers=3)
    assert abs(L1 - L3).max() <= 1e-12 * abs(L1.diagonal()).max()
    np.testing.assert_allclose(M3, M1, rtol=1e-12)
