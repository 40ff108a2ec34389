"""The pymeshlab filters, preprocessing, signals and files."""

from __future__ import annotations

import re

import numpy as np
import pymeshlab
import pytest
from conftest import SAMPLES, grid_mesh, load_sample, sphere_mesh
from helpers import meshset, write_textured_grid
from plyfile import PlyData, PlyElement

import pymeshlab_filters
from mahf.params import RunParams as Params
from pymeshlab_filters import engine
from pymeshlab_filters.io import load_mesh
from pymeshlab_filters.notes import TextureWarning
from pymeshlab_filters.pipeline import run
from pymeshlab_filters.results import save_result
from pymeshlab_filters.signals import luminance


def test_filter_is_a_meshset_method_writing_quality_and_attributes():
    vertices, faces = sphere_mesh(3)
    ms = meshset(vertices, faces)
    figures = ms.compute_scalar_by_mahf_per_vertex(signal="normals", t=[5, 10], k=1)
    mesh = ms.current_mesh()
    h = engine.mean_edge_length(vertices, faces)
    assert figures["t"] == pytest.approx([5 * h**2, 10 * h**2])
    assert figures["sigma"] == pytest.approx(np.sqrt(2 * np.array(figures["t"])))
    assert {"mahf_r2_t5", "mahf_r2_t10", "mahf_re_normals_x_t5", "mahf_dir_z_t10"} <= set(
        figures["attributes"])
    expected = engine.squared_modulus(engine.mahf(
        mesh.vertex_matrix(), mesh.face_matrix(), mesh.vertex_normal_matrix(),
        mesh.vertex_normal_matrix(), figures["t"][0]))
    # one pass serves both scales with the patches of the larger: equal within its accuracy
    np.testing.assert_allclose(mesh.vertex_scalar_array(), expected, rtol=1e-3)
    np.testing.assert_allclose(mesh.vertex_custom_scalar_attribute_array("mahf_r2_t10"),
                               engine.squared_modulus(engine.mahf(
                                   mesh.vertex_matrix(), mesh.face_matrix(),
                                   mesh.vertex_normal_matrix(), mesh.vertex_normal_matrix(),
                                   figures["t"][1])), rtol=1e-5)  # float32 kernel rows
    # running again overwrites instead of failing on existing attribute names
    again = ms.compute_scalar_by_mahf_per_vertex(signal="normals", t=5, k=2)
    assert again["k"] == 2
    assert not np.allclose(ms.current_mesh().vertex_scalar_array(), expected)


def test_ply_round_trip(tmp_path):
    vertices, faces = sphere_mesh(3)
    ms = meshset(vertices, faces)
    figures = pymeshlab_filters.compute_scalar_by_mahf_per_vertex(ms, t=5)
    mesh = ms.current_mesh()
    path = save_result(ms, tmp_path / "out.ply", figures["attributes"])
    data = PlyData.read(str(path))
    assert data.text is False
    assert data["vertex"]["quality"].dtype == np.float64
    np.testing.assert_array_equal(data["vertex"]["quality"], mesh.vertex_scalar_array())
    for name in figures["attributes"]:
        np.testing.assert_array_equal(data["vertex"][name],
                                      mesh.vertex_custom_scalar_attribute_array(name))
    loaded = load_mesh(path)
    back = loaded.current_mesh()
    np.testing.assert_array_equal(back.vertex_scalar_array(), mesh.vertex_scalar_array())
    np.testing.assert_array_equal(back.vertex_custom_scalar_attribute_array("mahf_r2_t5"),
                                  mesh.vertex_custom_scalar_attribute_array("mahf_r2_t5"))


def test_textured_obj_luminance_follows_the_texture(tmp_path):
    path = write_textured_grid(tmp_path)
    ms = load_mesh(path)
    mesh = ms.current_mesh()
    lum = luminance(mesh)
    uv = mesh.vertex_matrix()[:, :2] / mesh.vertex_matrix()[:, :2].max(axis=0)
    bright = (uv[:, 0] < 0.4) & (uv[:, 1] > 0.6)
    dark = (uv[:, 0] > 0.6) | (uv[:, 1] < 0.4)
    np.testing.assert_allclose(lum[bright], 230 / 255, atol=1e-6)
    np.testing.assert_allclose(lum[dark], 40 / 255, atol=1e-6)
    border = ~bright & ~dark
    assert (lum[border] > 40 / 255 - 1e-9).all() and (lum[border] < 230 / 255 + 1e-9).all()


def test_bundled_bunny_luminance_is_bright_in_the_bright_quadrant():
    ms = load_mesh(SAMPLES / "bunny10k_textured.obj")
    mesh = ms.current_mesh()
    lum = luminance(mesh)
    uv = mesh.wedge_tex_coord_matrix().reshape(-1, 3, 2)
    faces = mesh.face_matrix()
    in_bright = np.zeros(mesh.vertex_number(), bool)
    outside = np.zeros(mesh.vertex_number(), bool)
    inside_face = ((uv[..., 0] < 0.45) & (uv[..., 1] > 0.55)).all(axis=1)
    np.logical_or.at(in_bright, faces[inside_face].ravel(), True)
    np.logical_or.at(outside, faces[~inside_face].ravel(), True)
    only = in_bright & ~outside
    assert only.sum() > 100
    # the top-left quadrant of TextureDouble_A.png is light grey (0.70) with black text
    assert np.mean(lum[only] > 0.6) > 0.9
    assert np.median(lum[~in_bright]) < 0.5


def test_missing_texture_is_warned_at_load_and_named_by_the_run(tmp_path):
    path = write_textured_grid(tmp_path, write_texture=False)
    warned = "texture 'tex.png' (named by grid.mtl) is not beside grid.obj; the mesh is read " \
             "without it"
    with pytest.warns(TextureWarning, match=re.escape(warned)):
        ms = load_mesh(path)
    pymeshlab_filters.preprocess(ms)
    with pytest.raises(ValueError, match="the mesh's texture is pymeshlab's placeholder"):
        ms.compute_scalar_by_mahf_per_vertex(signal="luminance")
    with pytest.warns(TextureWarning), pytest.raises(ValueError, match=re.escape(
            "signal 'luminance' needs the mesh's texture: texture 'tex.png' (named by "
            "grid.mtl) is not beside grid.obj")):
        run(path, tmp_path / "out.ply", Params(signal="luminance"))
    # without a signal named, the run filters the normals (the texture is not there)
    with pytest.warns(TextureWarning):
        _ms, figures = run(path, tmp_path / "out.ply", Params())
    assert figures.signal == "normals" and figures.warnings[0] == warned
    # the 1 x 1 grid at t = 10 h² (h = 0.0569: sides 0.05 and diagonals): 8π t = 0.81
    h = figures.mean_edge_length
    assert 8 * np.pi * 10 * h**2 == pytest.approx(0.81, abs=0.01)
    assert figures.warnings[1].startswith("t = 10 h²: the kernel's 2σ disc covers about 81% "
                                             "of the surface")
    ms2 = meshset(*sphere_mesh(2))
    message = "signal 'luminance' needs a texture or vertex colours that vary"
    with pytest.raises(ValueError, match=message):
        ms2.compute_scalar_by_mahf_per_vertex(signal="luminance")


def test_fusion_is_luminance_plus_beta_normals(tmp_path):
    path = write_textured_grid(tmp_path)
    results = {}
    for signal in ("fusion", "luminance", "normals"):
        ms = load_mesh(path)
        pymeshlab_filters.preprocess(ms)
        ms.compute_scalar_by_mahf_per_vertex(signal=signal, t=3, beta=0.25)
        results[signal] = ms.current_mesh().vertex_scalar_array()
    np.testing.assert_allclose(results["fusion"],
                               results["luminance"] + 0.25 * results["normals"], rtol=1e-9)
    assert results["luminance"].max() > 0


def test_point_cloud_ply_end_to_end(tmp_path):
    vertices, _ = sphere_mesh(3)
    element = np.array([tuple(v) for v in vertices], dtype=[("x", "f8"), ("y", "f8"),
                                                            ("z", "f8")])
    source = tmp_path / "cloud.ply"
    PlyData([PlyElement.describe(element, "vertex")]).write(str(source))
    _ms, figures = run(source, tmp_path / "cloud_mahf.ply", Params(t=[4.0]))
    assert figures.faces == 0 and figures.vertices == len(vertices)
    out = PlyData.read(str(tmp_path / "cloud_mahf.ply"))["vertex"]
    assert len(out["quality"]) == len(vertices)
    assert np.isfinite(out["quality"]).all() and out["quality"].max() > 0


def test_ply_property_is_a_signal(tmp_path):
    vertices, faces = sphere_mesh(3)
    height = vertices[:, 2] > 0.2
    dtype = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("height", "f8")]
    element = np.array([(*v, float(s)) for v, s in zip(vertices, height, strict=True)], dtype)
    tris = np.array([(list(f),) for f in faces], dtype=[("vertex_indices", "i4", (3,))])
    source = tmp_path / "with_property.ply"
    PlyData([PlyElement.describe(element, "vertex"), PlyElement.describe(tris, "face")]).write(
        str(source))
    ms, _figures = run(source, tmp_path / "out.ply", Params(signal="height", t=[3.0]))
    quality = ms.current_mesh().vertex_scalar_array()
    edge = np.abs(vertices[:, 2] - 0.2) < 0.1
    assert quality[edge].mean() > 10 * quality[np.abs(vertices[:, 2] - 0.2) > 0.5].mean()
    with pytest.raises(ValueError, match="unknown signal 'nope'"):
        run(source, tmp_path / "out.ply", Params(signal="nope"))


def test_preprocess_removes_what_it_says():
    vertices, faces = grid_mesh(6, lattice="square")
    n = len(vertices)
    dup, stray, mid = n, n + 1, n + 2
    extra = np.vstack([vertices, vertices[3], [[50.0, 50.0, 50.0]],
                       (vertices[0] + vertices[1]) / 2])
    tris = faces.copy()
    tris[tris[:, 0] == 3, 0] = dup          # a copy of vertex 3 used by some faces
    tris = np.vstack([tris, faces[0],         # a duplicate face
                      [[0, mid, 1]]])         # a null face on a border edge
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(extra, tris))
    assert stray == n + 1
    report = pymeshlab_filters.preprocess(ms)
    steps = [(r["step"], r["removed_vertices"], r["removed_faces"]) for r in report]
    assert steps[:4] == [("remove duplicate vertices", 1, 0),
                         ("remove unreferenced vertices", 1, 0),
                         ("remove null faces", 0, 1), ("remove duplicate faces", 0, 1)]
    assert ("remove unreferenced vertices", 1, 0) in steps[4:]   # the null face's vertex
    assert steps[-1][0] == "angle-weighted vertex normals"
    mesh = ms.current_mesh()
    assert (mesh.vertex_number(), mesh.face_number()) == (n, len(faces))
    np.testing.assert_allclose(np.linalg.norm(mesh.vertex_normal_matrix(), axis=1), 1.0)


def test_mhw_filter_and_bad_parameters():
    ms = meshset(*sphere_mesh(3))
    figures = ms.compute_scalar_by_mhw_per_vertex(signal="normals", t=5)
    assert "mhw_w2_t5" in figures["attributes"]
    assert ms.current_mesh().vertex_scalar_array().max() > 0
    with pytest.raises(ValueError, match="t_unit must be one of edge, absolute; got 'px'"):
        ms.compute_scalar_by_mahf_per_vertex(t_unit="px")
    with pytest.raises(ValueError, match="beta must be a finite number >= 0, got -1"):
        ms.compute_scalar_by_mahf_per_vertex(beta=-1)
    with pytest.raises(ValueError, match=r"k must be an integer in \[0, 8\]"):
        ms.compute_scalar_by_mahf_per_vertex(k=12)


def test_textured_ply_gives_the_same_luminance_as_the_obj(tmp_path):
    ms = load_mesh(SAMPLES / "bunny10k_textured.obj")
    pymeshlab_filters.preprocess(ms)
    from_obj = luminance(ms.current_mesh())
    path = save_result(ms, tmp_path / "bunny.ply", [])
    assert b"comment TextureFile TextureDouble_A.png" in path.read_bytes()[:400]
    assert (tmp_path / "TextureDouble_A.png").is_file()
    loaded = load_mesh(path)
    np.testing.assert_allclose(luminance(loaded.current_mesh()), from_obj, atol=1e-6)


def test_the_estimate_counts_scales_orders_channels_and_the_method():
    from pymeshlab_filters.plan import estimate

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(SAMPLES / "bunny.obj"))
    pymeshlab_filters.preprocess(ms)
    base = estimate(ms, Params(signal="normals", t=10, k=1))
    assert base.method == "chebyshev" and base.degree > 0
    assert estimate(ms, Params(signal="normals", t=[10, 10, 10], k=1)).seconds > base.seconds
    assert estimate(ms, Params(signal="normals", t=10, k=8)).seconds > base.seconds
    assert estimate(ms, Params(signal="normals", t=30, k=1)).seconds > 3 * base.seconds
    assert estimate(ms, Params(signal="normals", t=10, centered=True)).seconds > base.seconds
    assert estimate(ms, Params(signal="normals", t=10, method="rational")).method == "rational"
    many = estimate(ms, Params(signal="normals", t=[5, 10, 15, 20, 25, 30, 35, 40], k=8))
    assert many.seconds > 10 * base.seconds    # what the service's budgets now refuse
    assert estimate(ms, Params(variant="laguerre")).method == "diffusion"


def test_the_parameter_model_and_the_engine_take_the_same_choices():
    """Each set of choices is written once (``mahf/choices.py``): the OpenAPI/CLI schema's
    enums and the engine's refusals list the same values."""
    from mahf import choices

    schema = Params.model_json_schema()["properties"]
    assert schema["laplacian"]["enum"] == list(choices.LAPLACIANS)
    assert schema["method"]["enum"] == list(choices.METHODS)
    assert schema["variant"]["enum"] == list(choices.VARIANTS)
    assert schema["k"]["maximum"] == choices.MAX_ORDER
    vertices, faces = sphere_mesh(2)
    with pytest.raises(ValueError, match=f"^method must be one of {', '.join(choices.METHODS)}"):
        engine.HeatKernel(vertices, faces, method="x")
    with pytest.raises(ValueError, match=f"^kind must be one of {', '.join(choices.LAPLACIANS)}"):
        engine.HeatKernel(vertices, faces, kind="x")
    solver = engine.MahfSolver(vertices, faces, vertices)
    with pytest.raises(ValueError, match=f"^variant must be one of {', '.join(choices.VARIANTS)}"):
        solver.responses({"s": vertices[:, 0]}, 0.1, variant="x")
    with pytest.raises(ValueError, match=rf"^k must be an integer in \[0, {choices.MAX_ORDER}\]"):
        engine.check_order(choices.MAX_ORDER + 1)
    assert Params(t=3).t == [3.0] and Params(t=[3, 4]).t == [3.0, 4.0]


def test_every_run_parameter_reaches_the_run():
    """A field of RunParams is either a keyword of a filter (which ``pipeline.run`` hands on
    through the plan or by name) or one of the few the pipeline itself uses: none is
    dropped."""
    import inspect

    from mahf.params import RunParams
    from pymeshlab_filters.filters import (
        compute_scalar_by_mahf_per_vertex,
        compute_scalar_by_mhw_per_vertex,
    )

    taken = set(inspect.signature(compute_scalar_by_mahf_per_vertex).parameters) | set(
        inspect.signature(compute_scalar_by_mhw_per_vertex).parameters)
    used_by_the_pipeline = {"filter", "min_component_faces", "repair_non_manifold", "colors",
                            "features"}
    assert set(RunParams.model_fields) - taken == used_by_the_pipeline


@pytest.mark.parametrize("params", [Params(), Params(variant="laguerre"), Params(filter="mhw")])
def test_a_run_sets_the_kernel_up_once(tmp_path, monkeypatch, params):
    """The estimate's kernel (Laplacian, merged nodes, bound) is the one the filter uses: the
    textured bunny resolves ``auto`` to robust, so one cotan and one robust Laplacian."""
    import pymeshlab_filters.engine.operators as heat

    built: list[str] = []
    real = heat.laplacian

    def counting(vertices, faces, *, kind):
        built.append(kind)
        return real(vertices, faces, kind=kind)

    monkeypatch.setattr(heat, "laplacian", counting)
    _, figures = run(SAMPLES / "bunny10k_textured.obj", tmp_path / "out.ply", params)
    assert built == ["cotan", "robust"]
    assert figures.laplacian == "robust"
    with pytest.raises(ValueError, match="kernel is set up for 5051 vertices, the mesh has 642"):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(*sphere_mesh(3)))
        ms.compute_normal_per_vertex()
        kernel = engine.HeatKernel(*load_sample("bunny10k_textured.obj")[:2])
        pymeshlab_filters.compute_scalar_by_mahf_per_vertex(ms, kernel=kernel)
