"""Correct by default in every route (issue 25): the normal signal is unit length whatever
pymeshlab loaded, and MeshLab's own XYZ export (normals 2π long) is read."""

from __future__ import annotations

import json

import numpy as np
import pymeshlab
import pytest
from conftest import SAMPLES

import pymeshlab_filters  # noqa: F401  (binds the filters on MeshSet)
from pymeshlab_filters.clouds import read_points
from pymeshlab_filters.notes import LoadWarning


def loaded(name: str) -> pymeshlab.MeshSet:
    """A bundled mesh as ``ms.load_new_mesh`` leaves it: pymeshlab's own normals, 2π long at
    interior vertices."""
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(SAMPLES / name))
    return ms


def quality_with_normals(ms: pymeshlab.MeshSet, normals: np.ndarray) -> np.ndarray:
    mesh = ms.current_mesh()
    copy = pymeshlab.MeshSet()
    copy.add_mesh(pymeshlab.Mesh(mesh.vertex_matrix(), mesh.face_matrix(),
                                 v_normals_matrix=normals))
    copy.compute_scalar_by_mahf_per_vertex(t=[5], workers=1)
    return copy.current_mesh().vertex_scalar_array().copy()


def test_the_pymeshlab_filter_normalises_the_loaded_normals():
    """``ms.load_new_mesh(...)`` then the filter: the normals pymeshlab loaded (0.53 to 6.28
    long on the textured bunny) give the R² of unit normals, to round-off. With the raw
    normals R² came out about 40 times too large."""
    ms = loaded("bunny10k_textured.obj")
    raw = ms.current_mesh().vertex_normal_matrix().copy()
    length = np.linalg.norm(raw, axis=1)
    assert length.min() < 0.6 and length.max() > 6.2
    direct = ms.current_mesh()
    ms.compute_scalar_by_mahf_per_vertex(t=[5], workers=1)
    q_loaded = direct.vertex_scalar_array().copy()
    q_unit = quality_with_normals(ms, raw / length[:, None])
    np.testing.assert_allclose(q_loaded, q_unit, rtol=1e-9, atol=1e-12 * q_unit.max())
    # any other lengths, per vertex: the same R²
    scaled = raw / length[:, None] * np.random.default_rng(3).uniform(0.05, 7, len(raw))[:, None]
    np.testing.assert_allclose(quality_with_normals(ms, scaled), q_unit, rtol=1e-9,
                               atol=1e-12 * q_unit.max())
    assert q_unit.max() < 1.0   # R² of unit normals: |r| is at most the kernel's mass


def test_the_selection_filter_takes_unit_normals_too():
    ms = loaded("bunny10k_textured.obj")
    raw = ms.current_mesh().vertex_normal_matrix().copy()
    first = ms.compute_selection_by_mahf_features_per_vertex(workers=1)
    unit = pymeshlab.MeshSet()
    mesh = ms.current_mesh()
    unit.add_mesh(pymeshlab.Mesh(mesh.vertex_matrix(), mesh.face_matrix(),
                                 v_normals_matrix=raw / np.linalg.norm(raw, axis=1)[:, None]))
    second = unit.compute_selection_by_mahf_features_per_vertex(workers=1)
    assert first["features"] == second["features"] > 0
    np.testing.assert_array_equal(mesh.vertex_selection_array(),
                                  unit.current_mesh().vertex_selection_array())


def test_vertices_without_faces_are_named_as_the_reason():
    ms = loaded("airplane.obj")   # 1,617 vertices that no face uses
    with pytest.raises(ValueError, match=r"^1617 vertices belong to no face \(first: vertex "
                                         r"5400\), so they have no normal: remove them first "
                                         r"\(ms.meshing_remove_unreferenced_vertices\(\)\)$"):
        ms.compute_scalar_by_mahf_per_vertex(t=[10], workers=1)


@pytest.fixture
def meshlab_xyz(tmp_path):
    """MeshLab's own XYZ export of the bundled cow: its normals in columns 4-6, 0.28 to 6.28
    long."""
    ms = loaded("cow.obj")
    path = tmp_path / "cow.xyz"
    ms.save_current_mesh(str(path))
    lengths = np.linalg.norm(np.loadtxt(path)[:, 3:6], axis=1)
    assert lengths.min() < 0.3 and lengths.max() > 6.2
    return path


def test_meshlabs_xyz_export_is_read_with_its_normals_normalised(meshlab_xyz):
    with pytest.warns(LoadWarning, match=r"^cow.xyz: columns 4-6 are normals of length "
                                         r"0.281 to 6.28, normalised to unit length$"):
        points = read_points(meshlab_xyz)
    data = np.loadtxt(meshlab_xyz)
    assert points.colors is None
    np.testing.assert_allclose(np.linalg.norm(points.normals, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(points.normals * np.linalg.norm(data[:, 3:6], axis=1)[:, None],
                               data[:, 3:6], atol=1e-12)


def test_the_command_line_reads_meshlabs_xyz_and_says_so(meshlab_xyz, tmp_path, capsys):
    from pymeshlab_filters.cli import main

    assert main([str(meshlab_xyz), "-o", str(tmp_path / "out.ply"), "--no-png"]) == 0
    err = capsys.readouterr().err
    assert "mahf: warning: cow.xyz: columns 4-6 are normals of length 0.281 to 6.28, " \
           "normalised to unit length" in err


def test_the_service_reads_meshlabs_xyz_and_says_so(client, meshlab_xyz):
    answer = client.post("/v1/filter", files=[("files", ("cow.xyz", meshlab_xyz.read_bytes()))])
    assert answer.status_code == 200, answer.text[:300]
    assert "cow.xyz: columns 4-6 are normals of length 0.281 to 6.28, normalised to unit " \
           "length" in json.loads(answer.headers["x-mahf-warnings"])


# -- 4. work checked before it starts; 5. the service's input checks; 6. nothing overwritten

def sphere_obj_text() -> str:
    from conftest import sphere_mesh

    vertices, faces = sphere_mesh(3)
    return ("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
            + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))


@pytest.mark.parametrize("args,message", [
    (["-o", "x.stl"], "mahf: error: -o x.stl: unsupported output format '.stl'; use .ply, "
                      ".obj, .glb"),
    (["--png", "p.jpg"], "mahf: error: --png p.jpg: pictures are written as .png"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
     "mahf: error: --workers and --scheduler exclude each other: a cluster has its own "
     "workers"),
])
def test_outputs_and_options_are_checked_before_the_mesh_is_read(tmp_path, capsys, monkeypatch,
                                                                  args, message):
    """The input is not even a mesh: had it been read first, the error would be about it
    (``mahf igea.ply -o x.stl`` filtered for 60 s before refusing the format)."""
    from pymeshlab_filters.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "junk.obj").write_text("this is no mesh\n")
    assert main(["junk.obj", *args]) == 2
    assert capsys.readouterr().err.strip() == message


def test_an_out_of_range_obj_index_is_one_line_not_an_abort(tmp_path):
    """pymeshlab aborts the process (free(): corrupted unsorted chunks, exit 134) on this
    file; the service's check now runs first on the command line too."""
    import subprocess
    import sys

    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    done = subprocess.run([sys.executable, "-m", "pymeshlab_filters.cli", "bad.obj",
                           "--no-png"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 1
    assert done.stderr == "mahf: error: bad.obj: OBJ line 3: face index 3 is out of range " \
                          "(1..2)\n"


def test_a_file_cut_short_is_warned_about(tmp_path, capsys):
    from pymeshlab_filters.cli import main

    text = sphere_obj_text()
    cut = text[: text.index("\nf ") - 3]     # inside the last vertex's last number
    (tmp_path / "cut.obj").write_text(cut)
    assert main([str(tmp_path / "cut.obj"), "-o", str(tmp_path / "o.ply"), "--no-png",
                 "-q"]) == 0
    assert "mahf: warning: cut.obj does not end with a line break: it may be cut short" in \
        capsys.readouterr().err


def test_nothing_is_overwritten_without_force_and_no_input_ever(tmp_path, capsys, monkeypatch):
    """Run twice: the second run refuses (x.stl, x.off and x.ply all wrote x_mahf.ply); with
    --force it overwrites. Run beside the bunny's files, the texture it writes would replace
    the input's texture: refused, even with --force."""
    import shutil

    from pymeshlab_filters.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.obj").write_text(sphere_obj_text())
    assert main(["x.obj", "--no-png", "-q"]) == 0
    capsys.readouterr()
    before = (tmp_path / "x_mahf.ply").read_bytes()
    assert main(["x.obj", "--no-png", "-q"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"mahf: error: {tmp_path / 'x_mahf.ply'} exists; --force overwrites it (or -o names "
        "another file or folder)")
    assert (tmp_path / "x_mahf.ply").read_bytes() == before
    assert main(["x.obj", "--no-png", "-q", "--force"]) == 0
    for name in ("bunny10k_textured.obj", "bunny10k_textured.mtl", "TextureDouble_A.png"):
        shutil.copy(SAMPLES / name, tmp_path / name)
    texture = (tmp_path / "TextureDouble_A.png").read_bytes()
    for extra in ([], ["--force"]):
        capsys.readouterr()
        assert main(["bunny10k_textured.obj", "--no-png", "-q", *extra]) == 2
        assert capsys.readouterr().err.strip() == (
            f"mahf: error: {tmp_path / 'TextureDouble_A.png'} is one of the input's files; the "
            "result would replace it: write into another folder (-o)")
    assert (tmp_path / "TextureDouble_A.png").read_bytes() == texture
    assert main(["bunny10k_textured.obj", "--no-png", "-q", "-o", "out/"]) == 0
    assert (tmp_path / "out" / "TextureDouble_A.png").is_file()


# -- 8. the Laguerre variant carries no length unit -------------------------------------------

@pytest.mark.parametrize("variant", ["paper", "laguerre"])
def test_r2_is_the_same_in_millimetres_and_in_metres(variant):
    """The bunny as loaded and scaled by 1000, t in h² (the default unit): the same R². The
    Laguerre profile rho^k once made its maximum 1e6 times smaller on a millimetre scan."""
    ms = loaded("bunny10k_textured.obj")
    mesh = ms.current_mesh()
    qualities = []
    for scale in (1.0, 1000.0):
        copy = pymeshlab.MeshSet()
        copy.add_mesh(pymeshlab.Mesh(mesh.vertex_matrix() * scale, mesh.face_matrix(),
                                     v_normals_matrix=mesh.vertex_normal_matrix()))
        copy.compute_scalar_by_mahf_per_vertex(t=[10], variant=variant, workers=1)
        qualities.append(copy.current_mesh().vertex_scalar_array().copy())
    np.testing.assert_allclose(qualities[1], qualities[0], rtol=1e-6,
                               atol=1e-9 * qualities[0].max())


def test_the_two_variants_are_on_one_scale():
    ms = loaded("bunny10k_textured.obj")
    top = {}
    for variant in ("paper", "laguerre"):
        ms.compute_scalar_by_mahf_per_vertex(t=[10], variant=variant, workers=1)
        top[variant] = float(np.percentile(ms.current_mesh().vertex_scalar_array(), 99))
    assert 0.1 < top["laguerre"] / top["paper"] < 10, top


# -- 7. reports -------------------------------------------------------------------------------

def test_a_missing_texture_is_warned_once_and_a_missing_library_at_all(tmp_path, capsys):
    from pymeshlab_filters.cli import main

    (tmp_path / "m.mtl").write_text("newmtl a\nmap_Kd gone.png\n")
    lines = sphere_obj_text().splitlines()
    faces = ["f " + " ".join(f"{i}/1" for i in line.split()[1:]) for line in lines
             if line.startswith("f ")]
    vertices = [line for line in lines if line.startswith("v ")]
    (tmp_path / "a.obj").write_text("\n".join(["mtllib m.mtl", "usemtl a", *vertices, "vt 0 0",
                                               *faces]) + "\n")
    assert main([str(tmp_path / "a.obj"), "-o", str(tmp_path / "a_out.ply"), "--no-png", "-q",
                 "--signal", "normals"]) == 0
    err = capsys.readouterr().err
    # the consequence was said twice ("…read without it; the mesh is read without it")
    assert err.strip() == ("mahf: warning: texture 'gone.png' (named by m.mtl) is not beside "
                           "a.obj; the mesh is read without it")
    (tmp_path / "b.obj").write_text("mtllib nowhere.mtl\n" + sphere_obj_text())
    assert main([str(tmp_path / "b.obj"), "-o", str(tmp_path / "b_out.ply"), "--no-png",
                 "-q"]) == 0
    err = capsys.readouterr().err
    assert err.strip() == ("mahf: warning: material library 'nowhere.mtl' (named by b.obj) is "
                           "not beside it; the mesh is read without its materials and textures")


def test_a_batch_names_a_failing_file_once(tmp_path, capsys):
    from pymeshlab_filters.cli import main

    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    (folder / "good.obj").write_text(sphere_obj_text())
    assert main([str(folder), "-o", str(tmp_path / "out"), "--no-png", "-q"]) == 1
    captured = capsys.readouterr()
    assert f"mahf: error: {folder / 'bad.obj'}: OBJ line 3: face index 3 is out of range " \
           "(1..2)\n" in captured.err
    assert "failed: OBJ line 3: face index 3 is out of range (1..2)" in captured.out
    assert captured.out.count("bad.obj") == 1


def test_the_estimate_counts_the_faces_a_job_reads(client):
    """Triangle strips are faces once pymeshlab reads them: /v1/estimate said 0."""
    ply = (b"ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\n"
           b"property float z\nelement tristrips 1\nproperty list int int vertex_indices\n"
           b"end_header\n0 0 0\n1 0 0\n0 1 0\n1 1 0.2\n0 2 0\n1 2 0.1\n6 0 1 2 3 4 5\n")
    answer = client.post("/v1/estimate", files=[("files", ("s.ply", ply))],
                         data={"params": json.dumps({"signal": "normals"})})
    assert answer.status_code == 200, answer.text[:300]
    assert answer.json()["faces"] == 4


def test_mesh_options_on_a_point_cloud_are_said_to_change_nothing(tmp_path, capsys):
    from pymeshlab_filters.cli import main

    rng = np.random.default_rng(5)
    points = rng.normal(size=(400, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    np.savetxt(tmp_path / "c.xyz", np.c_[points, points])
    assert main([str(tmp_path / "c.xyz"), "-o", str(tmp_path / "c.ply"), "--no-png", "-q",
                 "--min-component-faces", "10", "--no-repair-non-manifold"]) == 0
    assert "mahf: warning: --min-component-faces and --repair-non-manifold act on a mesh's " \
           "faces: a point cloud has none, so they change nothing here" in capsys.readouterr().err


# -- 9. an estimate on a loaded machine is a loaded one ---------------------------------------

ESTIMATE_CHILD = """
import json, os, sys
os.sched_setaffinity(0, {0})
from mahf.params import RunParams
from pymeshlab_filters.pipeline import prepare
ready = prepare(sys.argv[1], RunParams(t=[10]), workers=1)
print(json.dumps({"seconds": ready.cost.seconds, "share": ready.cost.cpu_share,
                  "summary": ready.cost.describe()}))
"""


@pytest.mark.slow
def test_the_estimate_allows_for_the_share_of_a_core_the_run_gets():
    """The same set-up pinned to one core, alone and then beside three busy loops on that
    core: the share measured while loading falls to about a quarter, and the estimate grows
    by its inverse (it was 5 times short on a loaded machine: 15 s said, 72 s taken)."""
    import os
    import subprocess
    import sys

    if 0 not in os.sched_getaffinity(0):
        pytest.skip("core 0 is not this process's to pin to")
    mesh = str(SAMPLES / "bunny.obj")

    def estimate() -> dict:
        out = subprocess.run([sys.executable, "-c", ESTIMATE_CHILD, mesh], capture_output=True,
                             text=True, timeout=300, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    alone = estimate()
    busy = [subprocess.Popen([sys.executable, "-c", "import os, time\n"
                              "os.sched_setaffinity(0, {0})\nend = time.time() + 120\n"
                              "while time.time() < end: pass\n"]) for _ in range(3)]
    try:
        loaded = estimate()
    finally:
        for process in busy:
            process.kill()
            process.wait()
    # relative to the share alone, which a shared machine's other tenants lower too (0.42 was
    # seen alone in a CI run): three loops on the core leave the child about a quarter of it
    assert loaded["share"] < 0.6 * alone["share"], (alone, loaded)
    # the model's seconds divided by the share: the ratio follows the shares
    ratio = (loaded["seconds"] * loaded["share"]) / (alone["seconds"] * alone["share"])
    assert 0.9 < ratio < 1.1, (alone, loaded)
    assert loaded["seconds"] > 1.5 * alone["seconds"]
    assert f"(this process gets {100 * loaded['share']:.0f}% of a core now)" in \
        loaded["summary"]


def test_the_estimate_is_said_again_when_the_run_falls_behind(capsys):
    """During the filter, its projection from the fraction done is compared with the
    estimate: past 1.5 times, after a fifth and 5 s, the new figure is said (once per such
    step), on a clock that runs as a loaded machine's would."""
    from pymeshlab_filters.cli_options import ProgressBar

    now = [100.0]
    bar = ProgressBar(True, terminal=False, clock=lambda: now[0])
    bar.expected = 10.0
    bar("filter", 0.0)
    now[0] += 1.5
    bar("filter", 0.15)          # 10 s projected: as estimated
    now[0] += 2.0
    bar("filter", 0.2)           # 17.5 s projected, but 3.5 s are too few to say so
    now[0] += 1.5
    bar("filter", 0.25)          # 20 s projected
    now[0] += 1.0
    bar("filter", 0.3)           # 20 s: no new word
    lines = [line for line in capsys.readouterr().err.splitlines() if "expects" in line]
    assert lines == ["mahf: the filter now expects about 20 s in all (25% done): the machine "
                     "is busier than when it started"]
