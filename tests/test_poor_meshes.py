"""Poor meshes and point clouds: the same surface gives the same R², at a cost set by its size.

Each poor input is generated from a good one: the bundled 28k bunny decimated without quality
constraints (slivers and near-duplicate vertices), a plane re-triangulated with long fans, and
a jittered point cloud whose density steps by four. The good one is the bunny remeshed
isotropically. R² is compared at the poor input's points, the good mesh's R² carried there by
libigl's closest points and barycentric coordinates. The tolerance is the subdivision test's:
relative L2 ≤ 0.08, correlation ≥ 0.985.
"""

from __future__ import annotations

import importlib

import igl  # libigl (a test extra): the independent closest-point reference
import numpy as np
import pymeshlab
import pytest
from conftest import SAMPLES, grid_mesh, load_sample

from pymeshlab_filters import engine
from pymeshlab_filters.filters import mesh_arrays
from pymeshlab_filters.samples import fan_strips, sliver_bunny, stepped_cloud, strip_torus


def _arrays(ms: pymeshlab.MeshSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ms.compute_normal_per_vertex(weightmode="By Angle")
    vertices, faces, normals = mesh_arrays(ms.current_mesh())
    return vertices, faces, normals


def _good(scale: float) -> dict:
    """The bunny remeshed isotropically at ``scale`` times its mean edge length, its R²."""
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(SAMPLES / "bunny.obj"))
    mesh = ms.current_mesh()
    h = engine.mean_edge_length(mesh.vertex_matrix(), mesh.face_matrix())
    ms.meshing_isotropic_explicit_remeshing(iterations=6,
                                            targetlen=pymeshlab.PureValue(scale * h))
    vertices, faces, normals = _arrays(ms)
    h = engine.mean_edge_length(vertices, faces)
    t = 10 * h * h
    solver = engine.MahfSolver(vertices, faces, normals)
    r2 = engine.squared_modulus(solver.response(normals, t))
    return {"ms": ms, "vertices": vertices, "faces": faces, "t": t, "h": h, "r2": r2}


@pytest.fixture(scope="module")
def good() -> dict:
    """27k vertices, as many as the bunny."""
    return _good(1.0)


def _at(good: dict, points: np.ndarray) -> np.ndarray:
    """The good mesh's R² at the closest points of its surface."""
    vertices, faces = good["vertices"], good["faces"]
    _, face, closest = igl.point_mesh_squared_distance(points, vertices, faces)
    corners = faces[face]
    weights = igl.barycentric_coordinates(closest, *(vertices[corners[:, c]] for c in range(3)))
    return (weights * good["r2"][corners]).sum(axis=1)


def _agreement(r2: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    return (float(np.linalg.norm(r2 - reference) / np.linalg.norm(reference)),
            float(np.corrcoef(r2, reference)[0, 1]))


def test_a_sliver_mesh_gives_the_good_mesh_r2_at_the_same_cost(good):
    vertices, faces, normals = _arrays(sliver_bunny())
    h2 = engine.mean_edge_length(vertices, faces) ** 2
    clean = load_sample("bunny.obj")
    clean_h2 = engine.mean_edge_length(clean[0], clean[1]) ** 2
    clean_bound = engine.HeatKernel(*clean[:2], stiffness_limit=np.inf).bound * clean_h2
    for kind in ("cotan", "robust"):  # the poor mesh's spectrum is wide ...
        kernel = engine.HeatKernel(vertices, faces, kind=kind, stiffness_limit=np.inf)
        assert kernel.bound * h2 > 20 * clean_bound
    solver = engine.MahfSolver(vertices, faces, normals)
    # ... the kernel's is the clean 28k bunny's, and so is the Chebyshev degree at 10 h²
    assert solver.kernel.bound * h2 <= 1.5 * clean_bound
    assert len(solver.kernel.nodes) < len(vertices)
    r2 = engine.squared_modulus(solver.response(normals, good["t"]))
    error, correlation = _agreement(r2, _at(good, vertices))
    assert error <= 0.08 and correlation >= 0.985, (error, correlation)


def test_the_laguerre_variant_and_mhw_on_a_sliver_mesh_use_the_fast_diffusion(good):
    vertices, faces, normals = _arrays(sliver_bunny())
    solver = engine.MahfSolver(vertices, faces, normals)
    t = good["t"]
    assert solver.kernel.diffusion_method([t]) == "chebyshev"
    unmerged = engine.HeatKernel(vertices, faces, kind="cotan", stiffness_limit=np.inf)
    # the diffusion's Chebyshev degree, sqrt(t bound): a fifth of the unmerged one's
    assert solver.kernel.bound < unmerged.bound / 25
    out = solver.responses({"n": normals}, t, 1, variant="laguerre")
    assert out.method.startswith("chebyshev diffusion")
    # the good mesh's Laguerre R², through the same transfer
    g = good
    g_solver = engine.MahfSolver(g["vertices"], g["faces"], _arrays(g["ms"])[2])
    g_r2 = engine.squared_modulus(g_solver.responses({"n": g_solver.normals}, t, 1,
                                                     variant="laguerre")["n", t, 1])
    error, correlation = _agreement(engine.squared_modulus(out["n", t, 1]),
                                    _at({**g, "r2": g_r2}, vertices))
    assert error <= 0.08 and correlation >= 0.985, (error, correlation)
    w = solver.mhw(normals, t)
    g_w = g_solver.mhw(g_solver.normals, t)
    error, correlation = _agreement((w**2).sum(axis=1),
                                    _at({**g, "r2": (g_w**2).sum(axis=1)}, vertices))
    assert error <= 0.08 and correlation >= 0.985, (error, correlation)


@pytest.mark.parametrize("variant", ["paper", "laguerre"])
def test_a_torus_in_long_strips_gives_its_remeshes_r2(variant):
    """A CAD export's strips (issue 27): every short edge of the torus is stiff and its ends
    merge; the weights out of the merged nodes are softened in series with the merged edges,
    so heat spreads as on the remesh. Against the isotropic remesh (nothing merged there):
    relative L2 0.009 and 0.003, correlation 0.9998 and 0.9999 (paper, Laguerre); with
    Galerkin's weights alone they were 0.093 and 0.219, correlation 0.904 and 0.974."""
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(*strip_torus()))
    vertices, faces, normals = _arrays(ms)
    h = engine.mean_edge_length(vertices, faces)
    good = pymeshlab.MeshSet()
    good.add_mesh(pymeshlab.Mesh(vertices, faces))
    good.meshing_isotropic_explicit_remeshing(iterations=6, targetlen=pymeshlab.PureValue(h))
    good_v, good_f, good_n = _arrays(good)
    t = 10 * engine.mean_edge_length(good_v, good_f) ** 2
    solver = engine.MahfSolver(vertices, faces, normals)
    assert len(solver.kernel.nodes) < 0.9 * len(vertices)
    r2 = engine.squared_modulus(solver.response(normals, t, variant=variant))
    reference = engine.squared_modulus(engine.MahfSolver(
        good_v, good_f, good_n, stiffness_limit=np.inf).response(good_n, t, variant=variant))
    error, correlation = _agreement(r2, _at({"vertices": good_v, "faces": good_f,
                                              "r2": reference}, vertices))
    assert error <= 0.03 and correlation >= 0.999, (error, correlation)


def _plane_in_fans(n: int = 90) -> tuple:
    """The unit square's ``n x n`` samples as a square grid and cut in long fans, with their
    normals and a luminance of a slanted edge and a disc: ``(vertices, grid, fans, normals,
    luminance)``."""
    vertices, grid = grid_mesh(n, 1.0 / (n - 1), lattice="square")
    normals = np.tile([0.0, 0.0, 1.0], (len(vertices), 1))
    x, y = vertices[:, 0], vertices[:, 1]
    luminance = (x > 0.3 + 0.2 * y) + ((x - 0.65) ** 2 + (y - 0.5) ** 2 < 0.02)
    return vertices, grid, fan_strips(n, 20), normals, luminance


def test_a_plane_cut_in_long_fans_filters_like_the_grid():
    n = 90
    vertices, grid, fans, normals, luminance = _plane_in_fans(n)
    t = 10 / (n - 1) ** 2
    out = {}
    for name, faces in (("grid", grid), ("fans", fans)):
        solver = engine.MahfSolver(vertices, faces, normals)
        out[name] = engine.squared_modulus(solver.response(luminance, t, centered=True))
        assert len(solver.kernel.nodes) == len(vertices)  # long edges never merge
    error, correlation = _agreement(out["fans"], out["grid"])
    assert error <= 0.01 and correlation >= 0.9999, (error, correlation)


@pytest.mark.slow
def test_t_in_edge_units_means_the_same_scale_on_fans_and_on_the_grid(tmp_path):
    """``t = 10 h²`` on each mesh's own ``h``: the fans' mean edge is 3.4 times the grid's
    (spokes), so ``h`` is their vertices' spacing there and the two R² agree; with the mean
    edge itself the fans' kernel is 11 times wider in area and they do not."""
    from mahf.params import RunParams
    from pymeshlab_filters.pipeline import MahfWarning, run

    vertices, grid, fans, normals, luminance = _plane_in_fans()
    spacing = engine.lattice_spacing(vertices, fans)
    assert engine.lattice_spacing(vertices, grid) == pytest.approx(spacing)
    assert engine.mean_edge_length(vertices, fans) > 3 * spacing
    assert engine.length_unit(vertices, fans) == spacing
    assert engine.length_unit(vertices, grid) == engine.mean_edge_length(vertices, grid)
    out = {}
    for name, faces, h in (("grid", grid, engine.length_unit(vertices, grid)),
                           ("fans", fans, engine.length_unit(vertices, fans)),
                           ("fans, mean edge", fans, engine.mean_edge_length(vertices, fans))):
        solver = engine.MahfSolver(vertices, faces, normals)
        out[name] = engine.squared_modulus(solver.response(luminance, 10 * h * h,
                                                           centered=True))
    error, correlation = _agreement(out["fans"], out["grid"])
    assert error <= 0.08 and correlation >= 0.985, (error, correlation)
    error, _ = _agreement(out["fans, mean edge"], out["grid"])
    assert error > 0.5
    # the command line's run says so
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, fans))
    ms.save_current_mesh(str(tmp_path / "fans.ply"))
    with pytest.warns(MahfWarning, match="^long edges: "):
        _, figures = run(tmp_path / "fans.ply", tmp_path / "out.ply", RunParams(t=[10]))
    assert figures.h == pytest.approx(spacing)
    assert figures.t[0] == pytest.approx(10 * spacing**2)
    assert figures.warnings[0].startswith(
        f"long edges: the mean edge ({figures.mean_edge_length:.4g}) is 3.4 times the "
        f"vertices' spacing, so t is in units of the spacing, h = {spacing:.4g}")


@pytest.mark.slow
def test_a_point_cloud_whose_density_steps_gives_the_mesh_r2(rng):
    good = _good(2.0)  # 7k vertices: the cloud has 17k points
    points, normals = stepped_cloud(good["ms"], rng)
    assert len(points) > 1.8 * len(good["vertices"])  # four times as dense on one side
    solver = engine.MahfSolver(points, None, normals)
    r2 = engine.squared_modulus(solver.response(normals, good["t"]))
    error, correlation = _agreement(r2, _at(good, points))
    assert error <= 0.08 and correlation >= 0.985, (error, correlation)


def _border_distance(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Each vertex's distance to the nearest vertex on the mesh's border."""
    from scipy.spatial import cKDTree

    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]),
                    axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    border = np.unique(unique[counts == 1])
    return cKDTree(vertices[border]).query(vertices)[0]


def test_a_range_scans_vertices_as_a_cloud_give_the_scans_r2_without_its_caps():
    """The face scan's vertices as a cloud: where the scan ends, the local triangulations'
    hulls leave flat caps whose cotangent weights put the spectrum's top at 27,000 / h², so
    ``auto`` took the intrinsic Delaunay Laplacian of the stacked triangles (2 s, 1.1 GB).
    Without the caps the cotangent weights hold (bound under 30 / h²), and away from the
    border the Laguerre R² is the scan mesh's."""
    vertices, faces, normals = load_sample("rangemaps/face000.ply")
    h = engine.mean_edge_length(vertices, faces)
    t = 10 * h * h
    module = importlib.import_module("pymeshlab_filters.engine.laplacian")
    triangles = module.cloud_triangles(vertices)
    cloud_h2 = engine.mean_edge_length(vertices, triangles[0]) ** 2
    solver = engine.MahfSolver(vertices, None, normals)
    kernel = solver.kernel
    assert kernel.kind == "cotan" and kernel.bound * cloud_h2 <= 30
    assert 1000 < kernel.caps_dropped < 0.01 * len(triangles[0])
    with_caps = engine.HeatKernel(vertices, None, kind="cotan")
    assert with_caps.bound * cloud_h2 > 1000
    assert with_caps.M.sum() == pytest.approx(kernel.M.sum(), rel=0.01)
    r2 = engine.squared_modulus(solver.responses({"n": normals}, t, 1,
                                                 variant="laguerre")["n", t, 1])
    mesh = engine.MahfSolver(vertices, faces, normals)
    reference = engine.squared_modulus(mesh.responses({"n": normals}, t, 1,
                                                      variant="laguerre")["n", t, 1])
    inside = _border_distance(vertices, faces) > 2 * np.sqrt(2 * t)
    assert inside.mean() > 0.5
    error, correlation = _agreement(r2[inside], reference[inside])
    assert error <= 0.02 and correlation >= 0.999, (error, correlation)
