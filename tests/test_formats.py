"""A user's first hour: textures and formats as they come, results that open again, batches,
pictures that say what they show."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pymeshlab
import pytest
from conftest import SAMPLES, sphere_mesh
from helpers import meshset, write_textured_grid
from PIL import Image
from plyfile import PlyData
from scipy.spatial import cKDTree

import pymeshlab_filters
from mahf.params import RunParams
from mahf.results import RunResult
from pymeshlab_filters.attributes import has_vertex_attribute
from pymeshlab_filters.cli import main
from pymeshlab_filters.clouds import read_points
from pymeshlab_filters.engine import mean_edge_length
from pymeshlab_filters.filter_command import title_of
from pymeshlab_filters.io import load_mesh
from pymeshlab_filters.pipeline import run
from pymeshlab_filters.render import bar_label, render, view_matrix
from pymeshlab_filters.results import load_result, save_result
from pymeshlab_filters.signals import luminance


def write_sphere(folder: Path, suffix: str, subdiv: int = 3) -> Path:
    """The icosphere as ``sphere<suffix>``: a plain OFF written here (pymeshlab writes an
    ``NCOFF`` it reads back with the normals as colours), other formats by pymeshlab."""
    vertices, faces = sphere_mesh(subdiv)
    path = folder / f"sphere{suffix}"
    if suffix == ".off":
        path.write_text(f"OFF\n# an icosphere\n{len(vertices)} {len(faces)} 0\n"
                        + "".join(f"{x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in vertices)
                        + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces))
        return path
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    ms.save_current_mesh(str(path))
    return path


def jpeg_bunny(folder: Path) -> Path:
    """pymeshlab's textured bunny with its texture as a JPEG, the MTL and the texture named
    with spaces, as exporters write them."""
    source = SAMPLES / "bunny10k_textured.obj"
    Image.open(SAMPLES / "TextureDouble_A.png").convert("RGB").save(folder / "fuze uv.jpg",
                                                                    quality=95)
    (folder / "bunny lib.mtl").write_text("newmtl 01_-_Default\nKd 0.6 0.6 0.6\n"
                                          "map_Kd -clamp on fuze uv.jpg\n")
    text = source.read_text().replace("mtllib ./bunny10k_textured.mtl", "mtllib bunny lib.mtl")
    path = folder / "bunny.obj"
    path.write_text(text)
    return path


# -- textures ------------------------------------------------------------------------------

@pytest.mark.parametrize(("suffix", "options", "tolerance"), [
    (".jpg", {"quality": 95}, 0.02), (".tiff", {}, 0.0), (".webp", {"lossless": True}, 0.0),
    (".tga", {}, 0.0), (".bmp", {}, 0.0)])
def test_textures_are_read_whatever_pymeshlab_decodes(tmp_path, suffix, options, tolerance):
    (tmp_path / "png").mkdir()
    (tmp_path / "other").mkdir()
    ms = load_mesh(write_textured_grid(tmp_path / "png"))  # a mesh lives with its MeshSet
    reference = luminance(ms.current_mesh())
    path = write_textured_grid(tmp_path / "other", texture=f"tex{suffix}")
    Image.open(tmp_path / "png" / "tex.png").convert("RGB").save(
        tmp_path / "other" / f"tex{suffix}", **options)
    plain = pymeshlab.MeshSet()
    plain.load_new_mesh(str(path))
    if suffix in (".jpg", ".tiff", ".webp"):  # what pymeshlab alone makes of it
        assert list(plain.current_mesh().textures()) == ["dummy.png"]
    other = load_mesh(path)
    values = luminance(other.current_mesh())
    assert np.abs(values - reference).max() <= tolerance + 1e-12
    assert np.abs(values - reference).mean() <= tolerance / 4 + 1e-12


def test_texture_and_library_names_with_spaces_and_another_case(tmp_path):
    (tmp_path / "ref").mkdir()
    ref = load_mesh(write_textured_grid(tmp_path / "ref"))
    reference = luminance(ref.current_mesh())
    folder = tmp_path / "odd"
    folder.mkdir()
    path = write_textured_grid(folder, texture="fuze uv.png")
    (folder / "grid.mtl").rename(folder / "grid lib.mtl")
    path.write_text(path.read_text().replace("mtllib grid.mtl", "mtllib grid lib.mtl"))
    spaced = load_mesh(path)
    np.testing.assert_allclose(luminance(spaced.current_mesh()), reference, atol=1e-12)
    # the file on disk in another case than the MTL names it (a Windows export)
    (folder / "fuze uv.png").rename(folder / "Fuze UV.PNG")
    ms = load_mesh(path)
    np.testing.assert_allclose(luminance(ms.current_mesh()), reference, atol=1e-12)
    # the OBJ written opens in plain pymeshlab with its texture, under a name without spaces
    pymeshlab_filters.preprocess(ms)
    ms.compute_scalar_by_mahf_per_vertex(signal="luminance", t=2)
    (tmp_path / "out").mkdir()
    out = save_result(ms, tmp_path / "out" / "grid_mahf.obj")
    again = pymeshlab.MeshSet()
    again.load_new_mesh(str(out))
    assert list(again.current_mesh().textures()) == ["fuze_uv.png"]


def test_jpeg_textured_bunny_runs_like_the_png_one(tmp_path, capsys):
    original = tmp_path / "png.ply"
    assert main([str(SAMPLES / "bunny10k_textured.obj"), "-o", str(original), "--no-png",
                 "--json"]) == 0
    png_figures = json.loads(capsys.readouterr().out)
    path = jpeg_bunny(tmp_path)
    assert main([str(path), "-o", str(tmp_path / "jpg.ply"), "--no-png", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["signal"] == png_figures["signal"] == "fusion"
    assert figures["warnings"] == [] and figures["textures"] == ["fuze_uv.png"]
    a = PlyData.read(str(original))["vertex"]["mahf_r2_t10"]
    b = PlyData.read(str(tmp_path / "jpg.ply"))["vertex"]["mahf_r2_t10"]
    assert np.corrcoef(a, b)[0, 1] > 0.999
    assert np.linalg.norm(a - b) / np.linalg.norm(a) < 0.03
    assert (tmp_path / "fuze_uv.png").is_file()


# -- results that open again ---------------------------------------------------------------

@pytest.fixture
def filtered(small_sphere):
    ms = meshset(*small_sphere)
    figures = ms.compute_scalar_by_mahf_per_vertex(signal="normals", t=[2, 4])
    return ms, figures


def test_load_result_gives_back_every_attribute(tmp_path, filtered):
    ms, figures = filtered
    path = save_result(ms, tmp_path / "r.ply", figures)
    plain = pymeshlab.MeshSet()
    plain.load_new_mesh(str(path))
    assert not has_vertex_attribute(plain.current_mesh(), "mahf_r2_t2")  # pymeshlab drops them
    result = load_result(path)  # the mesh lives as long as its MeshSet
    loaded, mesh = result.current_mesh(), ms.current_mesh()
    np.testing.assert_array_equal(loaded.vertex_scalar_array(), mesh.vertex_scalar_array())
    for name in figures["attributes"]:
        np.testing.assert_array_equal(loaded.vertex_custom_scalar_attribute_array(name),
                                      mesh.vertex_custom_scalar_attribute_array(name))
    plain_ply = tmp_path / "plain.ply"
    plain.save_current_mesh(str(plain_ply))
    with pytest.raises(ValueError, match=r"^plain.ply holds no filter result \(no per-vertex "
                                         r"attribute such as mahf_r2_t10\)$"):
        load_result(plain_ply)


def glb_parts(path: Path) -> tuple[dict, bytes]:
    """The JSON and binary chunks of a GLB, read by the spec (not by trimesh)."""
    data = path.read_bytes()
    magic, version, length = struct.unpack("<4sII", data[:12])
    assert (magic, version, length) == (b"glTF", 2, len(data))
    size, kind = struct.unpack("<I4s", data[12:20])
    assert kind == b"JSON"
    header = json.loads(data[20:20 + size])
    bsize, bkind = struct.unpack("<I4s", data[20 + size:28 + size])
    assert bkind == b"BIN\x00"
    return header, data[28 + size:28 + size + bsize]


def accessor(header: dict, binary: bytes, index: int) -> np.ndarray:
    acc = header["accessors"][index]
    view = header["bufferViews"][acc["bufferView"]]
    dtype = {5126: np.float32, 5121: np.uint8, 5125: np.uint32}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(binary, dtype, acc["count"] * width, start).reshape(acc["count"], -1)


def test_glb_carries_colours_normals_and_r2(tmp_path, filtered):
    ms, figures = filtered
    path = save_result(ms, tmp_path / "r.glb", figures)
    header, binary = glb_parts(path)
    (primitive,) = header["meshes"][0]["primitives"]
    names = primitive["attributes"]
    assert {"POSITION", "NORMAL", "COLOR_0", "_R2", "_mahf_r2_t2", "_mahf_dir_x_t4"} <= set(names)
    mesh = ms.current_mesh()
    np.testing.assert_array_equal(accessor(header, binary, names["_R2"])[:, 0],
                                  mesh.vertex_scalar_array().astype(np.float32))
    np.testing.assert_allclose(accessor(header, binary, names["POSITION"]),
                               mesh.vertex_matrix(), rtol=1e-6, atol=1e-7)
    colours = accessor(header, binary, names["COLOR_0"])
    quality = mesh.vertex_scalar_array()
    # viridis: the highest R² is yellow (much red), the lowest purple (little green)
    assert colours[np.argmax(quality), 0] > 200 and colours[np.argmin(quality), 1] < 40
    result = load_result(path)
    loaded = result.current_mesh()
    np.testing.assert_allclose(loaded.vertex_custom_scalar_attribute_array("mahf_r2_t4"),
                               mesh.vertex_custom_scalar_attribute_array("mahf_r2_t4"),
                               rtol=1e-6)
    assert loaded.face_number() == mesh.face_number()


def test_a_second_filter_replaces_quality_and_keeps_the_first_results(filtered):
    ms, _ = filtered
    mesh = ms.current_mesh()
    r2 = mesh.vertex_custom_scalar_attribute_array("mahf_r2_t2").copy()
    mhw = ms.compute_scalar_by_mhw_per_vertex(signal="normals", t=2)
    np.testing.assert_array_equal(mesh.vertex_scalar_array(),
                                  mesh.vertex_custom_scalar_attribute_array("mhw_w2_t2"))
    np.testing.assert_array_equal(mesh.vertex_custom_scalar_attribute_array("mahf_r2_t2"), r2)
    assert "mhw_w2_t2" in mhw["attributes"]
    with pytest.warns(DeprecationWarning, match="now called prefix="):
        old = ms.compute_scalar_by_mahf_per_vertex(signal="normals", t=2, attribute="again")
    assert "again_r2_t2" in old["attributes"]
    with pytest.raises(ValueError, match=r"^prefix must be a plain name"):
        ms.compute_scalar_by_mahf_per_vertex(prefix="no spaces")


# -- more inputs ---------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".stl", ".off"])
def test_stl_and_off_give_the_obj_result(tmp_path, suffix):
    params = RunParams(t=[3.0])
    _, reference = run(write_sphere(tmp_path, ".obj"), tmp_path / "a.ply", params)
    _, figures = run(write_sphere(tmp_path, suffix), tmp_path / "b.ply", params)
    assert figures.vertices == reference.vertices == 642
    a, b = (PlyData.read(str(tmp_path / name))["vertex"] for name in ("a.ply", "b.ply"))
    xyz = lambda v: np.stack([v["x"], v["y"], v["z"]], axis=1)  # noqa: E731
    _, match = cKDTree(xyz(a)).query(xyz(b))  # STL merges corners in its own order
    np.testing.assert_allclose(b["quality"], a["quality"][match], rtol=1e-3, atol=1e-6)


def cloud(rng, n: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    points = rng.normal(size=(n, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    return points, points.copy()


def test_xyz_with_and_without_normals(tmp_path, rng):
    points, normals = cloud(rng)
    np.savetxt(tmp_path / "bare.xyz", points)
    np.savetxt(tmp_path / "normals.xyz", np.hstack([points, normals]), delimiter=",")
    _, bare = run(tmp_path / "bare.xyz", tmp_path / "bare.ply", RunParams(t=[3.0]))
    assert bare.cleaning[-1].step == ("point cloud normals estimated (multi-scale PCA, 10 to 40 "
                                      "neighbours)")
    _, given = run(tmp_path / "normals.xyz", tmp_path / "normals.ply", RunParams(t=[3.0]))
    assert given.cleaning[-1].step == "point cloud normals from the file"
    vertex = PlyData.read(str(tmp_path / "normals.ply"))["vertex"]
    order = cKDTree(points).query(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1))[1]
    np.testing.assert_allclose(np.stack([vertex["nx"], vertex["ny"], vertex["nz"]], 1),
                               normals[order], atol=1e-6)


def test_coloured_pts_cloud_keeps_its_colours_and_defaults_to_fusion(tmp_path, rng):
    points, _ = cloud(rng)
    colours = np.where(points[:, :1] > 0, [[200, 30, 30]], [[20, 20, 220]])
    intensity = rng.integers(-2000, 2000, len(points))
    rows = [f"{len(points)}"] + [f"{x:.6f} {y:.6f} {z:.6f} {i} {r} {g} {b}" for (x, y, z), i,
                                 (r, g, b) in zip(points, intensity, colours, strict=True)]
    path = tmp_path / "scan.pts"
    path.write_text("\n".join(rows) + "\n")
    read = read_points(path)
    np.testing.assert_allclose(read.colors, colours / 255)
    np.testing.assert_array_equal(read.intensity, intensity)
    assert read.normals is None
    _, figures = run(path, tmp_path / "scan.ply", RunParams(t=[3.0]))
    assert figures.signal == "fusion"
    vertex = PlyData.read(str(tmp_path / "scan.ply"))["vertex"]
    order = cKDTree(points).query(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1))[1]
    np.testing.assert_array_equal(np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1),
                                  colours[order])
    # R²_L of the colour change lies along the x = 0 circle, where red meets blue
    # (centered: the paper's filter answers a little to constants where random points
    # crowd on one side)
    run(path, tmp_path / "lum.ply", RunParams(signal="luminance", t=[3.0],
                                               centered=True))
    vertex = PlyData.read(str(tmp_path / "lum.ply"))["vertex"]
    x = np.asarray(vertex["x"])
    r2 = vertex["quality"]
    assert np.median(r2[np.abs(x) < 0.05]) > 20 * np.median(r2[np.abs(x) > 0.5])
    _, by_intensity = run(path, tmp_path / "i.ply", RunParams(signal="intensity", t=[3.0]))
    assert by_intensity.signal == "intensity"


def test_six_columns_are_colours_when_they_are_not_unit_normals(tmp_path, rng):
    points, _ = cloud(rng, 200)
    colours = rng.integers(0, 256, (200, 3))
    np.savetxt(tmp_path / "c.xyz", np.hstack([points, colours]), fmt="%.6f")
    read = read_points(tmp_path / "c.xyz")
    assert read.normals is None
    np.testing.assert_allclose(read.colors, colours / 255)
    plain = pymeshlab.MeshSet()
    plain.load_new_mesh(str(tmp_path / "c.xyz"))  # pymeshlab alone takes them for normals
    assert not plain.current_mesh().has_vertex_color() or np.ptp(
        plain.current_mesh().vertex_color_matrix()) == 0


def test_the_bundled_binary_pts_is_read_by_pymeshlab():
    ms = load_mesh(SAMPLES / "chameleon.pts")  # an Expe point set, not a text table
    mesh = ms.current_mesh()
    assert (mesh.vertex_number(), mesh.face_number()) == (4594, 0)


@pytest.mark.parametrize(("text", "message"), [
    ("1 2\n3 4\n", "c.xyz has 2 columns; expected x y z, optionally with nx ny nz and r g b"),
    ("1 2 3\n4 5 x\n", "c.xyz is not a table of numbers"),
    # neither colours nor normals: a zero row (a row of any other length is a normal, scaled)
    ("1 2 3 4 5 -6\n1 2 3 0 0 0\n", "c.xyz: columns 4-6 are neither normals (row 2 is zero) "
                                    "nor colours"),
    ("# only a comment\n", "c.xyz has no points"),
])
def test_bad_point_clouds_name_what_is_wrong(tmp_path, text, message):
    (tmp_path / "c.xyz").write_text(text)
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        read_points(tmp_path / "c.xyz")


# -- batches -------------------------------------------------------------------------------

def test_a_batch_goes_on_past_a_failure_and_ends_with_a_table(tmp_path, capsys):
    folder = tmp_path / "in"
    folder.mkdir()
    write_sphere(folder, ".obj")
    write_sphere(folder, ".stl")
    (folder / "broken.xyz").write_text("1 2\n")
    (folder / "notes.txt").write_text("not a mesh")
    out = tmp_path / "out"
    assert main([str(folder), "-o", str(out), "--no-png", "-q", "--t", "3"]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["file", "vertices", "seconds", "status"]
    rows = {Path(line.split()[0]).name: line for line in lines[1:4]}
    assert set(rows) == {"broken.xyz", "sphere.obj", "sphere.stl"}
    assert "failed: broken.xyz has 2 columns" in rows["broken.xyz"]
    assert rows["sphere.obj"].split()[1] == "642" and "ok:" in rows["sphere.obj"]
    assert lines[4] == "2 of 3 done, 1 failed"
    assert sorted(p.name for p in out.iterdir()) == ["sphere_mahf.ply", "sphere_stl_mahf.ply"]
    # a glob pattern (as a shell without globbing passes it), into a folder, as GLB
    assert main([str(folder / "*.obj"), "-o", str(tmp_path / "glb"), "--format", "glb", "-q",
                 "--t", "3"]) == 0
    assert {p.name for p in (tmp_path / "glb").iterdir()} == {"sphere_mahf.glb",
                                                              "sphere_mahf.png"}


def test_png_and_a_file_output_are_refused_for_a_batch(tmp_path, capsys):
    a, b = write_sphere(tmp_path, ".obj"), write_sphere(tmp_path, ".off")
    assert main([str(a), str(b), "-o", str(tmp_path / "x.ply")]) == 2
    assert capsys.readouterr().err.strip() == (f"mahf: error: -o {tmp_path / 'x.ply'} is a "
                                               "file; with several inputs it names a folder")


# -- pictures ------------------------------------------------------------------------------

def test_the_title_says_scales_sigma_variant_and_centering():
    figures = RunResult.model_construct(filter="mahf", signal="normals", k=2, sigma=[0.5, 0.75])
    params = RunParams(t=[5, 10], variant="laguerre", centered=True)
    assert title_of(Path("a/b.obj"), figures, params) == (
        "b.obj: MAHF R² of normals, k = 2, t = 5, 10 h² (σ = 0.5, 0.75), laguerre variant, "
        "centered")
    mhw = RunResult.model_construct(filter="mhw", signal="luminance", sigma=[2.0])
    assert title_of(Path("b.ply"), mhw, RunParams(t=[3], t_unit="absolute")) == (
        "b.ply: MHW w² of luminance, t = 3 (σ = 2)")


def test_the_colour_bar_says_when_it_clips():
    values = np.r_[np.linspace(0, 0.1, 99), 0.38]
    assert bar_label("R²", values, 0.0, 0.1, (1.0, 99.0)) == \
        "R² (colours span the 1–99th percentiles; max 0.38)"
    assert bar_label("R²", values, 0.0, 0.38, (0.0, 100.0)) == "R²"


def capsule(length: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    vertices, faces = sphere_mesh(3)
    vertices = vertices.copy()
    vertices[:, 2] += np.sign(vertices[:, 2]) * length / 2
    return vertices, faces


def test_the_automatic_view_sees_the_shape_broadside():
    vertices, _ = capsule()
    towards = view_matrix("auto", vertices)[2]
    assert abs(towards[2]) < 1e-6  # down its axis, the front view shows a disc
    assert abs(view_matrix("front", vertices)[2][2]) == 1.0
    # a scan facing -z is seen from -z
    x, y = np.meshgrid(np.linspace(-2, 2, 30), np.linspace(-1, 1, 15))
    scan = np.stack([x.ravel(), y.ravel(), 0.05 * np.sin(3 * x.ravel())], axis=1)
    normals = np.tile([0.0, 0.0, -1.0], (len(scan), 1))
    np.testing.assert_allclose(view_matrix("auto", scan, normals)[2], [0, 0, -1], atol=0.02)
    np.testing.assert_allclose(view_matrix("auto", scan, -normals)[2], [0, 0, 1], atol=0.02)


def test_shading_is_smooth_across_triangles(tmp_path):
    vertices, faces = sphere_mesh(2)  # 162 vertices: big facets
    path = render(vertices, faces, np.ones(len(vertices)), tmp_path / "s.png", view="front",
                  size=4, dpi=100)
    image = np.asarray(Image.open(path).convert("RGB"), dtype=float)
    inside = image[80:230, 80:230]  # well within the disc of the sphere
    steps = np.abs(np.diff(inside, axis=1)).max(axis=2)
    # flat shading jumps at facet edges; Gouraud varies by a level or two between pixels
    assert steps.max() <= 3, steps.max()


def test_points_are_discs_that_cover_the_surface(tmp_path):
    x, y = np.meshgrid(np.arange(20) * 0.1, np.arange(20) * 0.1)
    grid = np.stack([x.ravel(), y.ravel(), np.zeros(400)], axis=1)
    assert mean_edge_length(grid) == pytest.approx(0.1)  # the spacing the discs use
    path = render(grid, None, np.zeros(400), tmp_path / "p.png", view="front")
    image = np.asarray(Image.open(path).convert("L"), dtype=float)
    # discs 1.5 spacings wide leave no white between the points of a square grid (1 would
    # leave 1 - π/4 of the picture white, √2 is the least that covers it)
    cropped = image[image.shape[0] // 3: 2 * image.shape[0] // 3, 200:400]
    assert (cropped > 240).mean() == 0.0


def test_jpeg_textures_and_new_formats_are_uploaded(client, tmp_path):
    path = jpeg_bunny(tmp_path)
    files = [("files", (p.name, p.read_bytes())) for p in
             (path, tmp_path / "bunny lib.mtl", tmp_path / "fuze uv.jpg")]
    response = client.post("/v1/filter", files=files, data={"params": '{"format": "glb"}'})
    assert response.status_code == 200, response.text
    assert response.headers["x-mahf-signal"] == "fusion"
    assert response.headers["content-type"] == "model/gltf-binary"
    assert response.content[:4] == b"glTF"
    assert json.loads(response.headers["x-mahf-warnings"]) == []
    for suffix in (".stl", ".off"):
        sphere = write_sphere(tmp_path, suffix)
        response = client.post("/v1/filter", files=[("files", (sphere.name,
                                                               sphere.read_bytes()))])
        assert response.status_code == 200, response.text
        assert response.headers["x-mahf-vertices"] == "642"
    points = sphere_mesh(3)[0]
    body = "".join(f"{x:.6f},{y:.6f},{z:.6f}\n" for x, y, z in points).encode()
    response = client.post("/v1/filter", files=[("files", ("c.xyz", b"// x,y,z\n" + body))])
    assert response.status_code == 200, response.text
    assert response.headers["x-mahf-vertices"] == "642"
    assert "point cloud normals estimated" in response.headers["x-mahf-cleaning"]
