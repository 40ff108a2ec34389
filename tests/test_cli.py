"""The ``mahf`` command: the default run, outputs, and every bad input's message and status."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import sphere_mesh
from plyfile import PlyData

from pymeshlab_filters.cli import main


@pytest.fixture
def sphere_obj(tmp_path):
    vertices, faces = sphere_mesh(3)
    path = tmp_path / "sphere.obj"
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    return path


@pytest.mark.slow
def test_no_arguments_filters_the_bundled_bunny(tmp_path):
    # the installed entry point when there is one, as a user runs it
    out = subprocess.run([sys.executable, "-m", "pymeshlab_filters.cli"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    ply, png = tmp_path / "bunny10k_textured_mahf.ply", tmp_path / "bunny10k_textured_mahf.png"
    assert str(ply) in out.stdout and str(png) in out.stdout
    vertex = PlyData.read(str(ply))["vertex"]
    assert len(vertex["quality"]) == 5051
    assert {"mahf_r2_t10", "mahf_re_luminance_t10", "mahf_re_normals_x_t10"} <= {
        p.name for p in vertex.properties}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fusion" in out.stdout
    # no progress bar without a terminal: the estimate of a run expected over 5 s, a
    # progress line every 10 s, and (on a machine that got busier) a new estimate
    import re

    lines = (r"about .* s|(load|clean|filter|save) \d+% \(\d+ s\)|the filter now expects "
             r"about \d+ s in all \(\d+% done\): the machine is busier than when it started")
    assert all(re.fullmatch(f"mahf: ({lines})", line) for line in out.stderr.splitlines()), \
        out.stderr


def test_json_figures_and_several_scales(tmp_path, sphere_obj, capsys):
    output = tmp_path / "result.ply"
    status = main([str(sphere_obj), "-o", str(output), "--t", "3", "6", "--json", "--no-png"])
    assert status == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["t_edge"] == pytest.approx([3, 6])
    assert figures["signal"] == "normals" and figures["png"] is None
    vertex = PlyData.read(str(output))["vertex"]
    np.testing.assert_array_equal(vertex["quality"], vertex["mahf_r2_t3"])
    assert "mahf_r2_t6" in {p.name for p in vertex.properties}


@pytest.mark.parametrize(("args", "message"), [
    (["--k", "12"], "mahf: error: --k: Input should be less than or equal to 8"),
    (["--t", "-1"], "mahf: error: --t: Value error, every t must be positive and finite"),
    (["--beta", "-2"], "mahf: error: --beta: Input should be greater than or equal to 0"),
    (["--tol", "0.5"], "mahf: error: --tol: Input should be less than or equal to 0.1"),
])
def test_a_parameter_out_of_its_limits_is_a_usage_error(sphere_obj, capsys, args, message):
    assert main([str(sphere_obj), *args]) == 2
    err = capsys.readouterr().err
    assert err.strip() == message


@pytest.mark.parametrize(("args", "message"), [
    (["missing.ply"], "mahf: error: no such file: missing.ply"),
    (["{empty}"], "mahf: error: {empty} is a folder with no mesh or point cloud in it"),
    (["{mesh}", "--signal", "nope"], "mahf: error: unknown signal 'nope'"),
    # the service's input check, before pymeshlab reads it
    (["{bad}"], "mahf: error: broken.ply: the PLY header declares 99999999 vertices and 0 faces "
                "but the file is too short to hold them"),
    (["{mesh}", "--signal", "luminance"],
     "mahf: error: signal 'luminance' needs a texture or vertex colours that vary"),
])
def test_bad_input_gives_one_line_and_status_1(tmp_path, sphere_obj, capsys, monkeypatch,
                                               args, message):
    monkeypatch.chdir(tmp_path)
    broken = tmp_path / "broken.ply"
    broken.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 99999999\nproperty float x\n"
                       b"end_header\n1 2\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    args = [a.format(mesh=sphere_obj, bad=broken, empty=empty) for a in args]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith(message.format(empty=empty))
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("args", "message"), [
    (["--laplacian", "bogus"], "mahf: error: argument --laplacian: invalid choice: 'bogus'"),
    (["--t", "abc"], "mahf: error: argument --t: invalid float value: 'abc'"),
    (["--sigal", "normals"],
     "mahf: error: unrecognized arguments: --sigal normals (did you mean --signal?)"),
    (["--k", "9"], "mahf: error: --k: Input should be less than or equal to 8"),
    (["--workers", "0"], "mahf: error: --workers must be at least 1, got 0"),
])
def test_usage_errors_are_one_line_with_status_2(sphere_obj, capsys, args, message):
    assert main([str(sphere_obj), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and len(err.strip().splitlines()) == 1, err


def test_help_lists_the_options(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    for option in ("--signal", "--t", "--t-unit", "--k", "--beta", "--laplacian", "--method",
                   "--png", "--quiet"):
        assert option in text


EXPECTED_FIGURES = (
    [f"fig1_heat_kernel_t{t}.png" for t in (5, 25, 50, 100)]
    + [f"fig3_mahf_sphere_k{k}.png" for k in range(4)]
    + ["fig4a_two_level_signal.png", "fig4b_two_level_r2.png", "fig5a_multiscale_signal.png",
       "fig5_multiscale_t5.png", "fig5_multiscale_t30.png"]
    + [f"fig6_n{a}.png" for a in "xyz"] + [f"fig6_r2_{a}.png" for a in "xyz"]
    + ["fig7a_mahf_r2n.png", "fig7b_mhw.png", "fig8a_face_mesh.png", "fig8b_face_r2n.png",
       "fig9a_luminance.png", "fig9b_r2_luminance.png", "fig9b_r2_luminance_centered.png",
       "fig10_fusion.png", "fig10_fusion_centered.png"])


@pytest.mark.slow
def test_figures_writes_every_picture_and_the_index(tmp_path, capsys):
    assert main(["figures", str(tmp_path / "figs"), "--quiet"]) == 0
    folder = tmp_path / "figs"
    assert capsys.readouterr().out.strip() == str(folder / "index.html")
    written = sorted(p.name for p in folder.glob("*.png"))
    assert written == sorted(EXPECTED_FIGURES)
    page = (folder / "index.html").read_text()
    for name in EXPECTED_FIGURES:
        assert f"src='{name}'" in page
        assert (folder / name).read_bytes()[:4] == b"\x89PNG"


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as listing:
            text = listing.read()
    except OSError:
        return []
    return [int(p) for p in text.split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("how", ["kill the parent", "Ctrl-C"])
def test_stopping_the_command_leaves_no_workers(tmp_path, how):
    import os
    import signal
    import time

    from conftest import SAMPLES

    command = [sys.executable, "-m", "pymeshlab_filters.cli", str(SAMPLES / "bunny.obj"),
               "-o", str(tmp_path / "out.ply"), "--t", "30", "--no-png", "--workers", "2"]
    # as from a terminal: a shell without job control starts background commands with SIGINT
    # ignored (a CI script run with "&" did), and Python then keeps it ignored
    run = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           start_new_session=True,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2 and run.poll() is None:
        workers = _children(run.pid)
        time.sleep(0.05)
    assert len(workers) == 2, "the filter's worker processes never started"
    if how == "Ctrl-C":   # a terminal sends SIGINT to the whole process group
        os.killpg(run.pid, signal.SIGINT)
        assert run.wait(timeout=60) == 130
        assert "mahf: interrupted" in run.stderr.read().decode()
    else:
        run.kill()
        run.wait(timeout=10)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers)


def test_progress_is_a_line_every_few_seconds_without_a_terminal(capsys):
    from pymeshlab_filters.cli_options import ProgressBar

    progress = ProgressBar(True, terminal=False)
    progress.LINE_SECONDS = 0.0
    progress("filter", 0.5)
    progress.LINE_SECONDS = 3600.0
    progress("filter", 0.75)      # within the interval: nothing
    progress.close()
    assert capsys.readouterr().err.splitlines() == ["mahf: filter 50% (0 s)"]
    quiet = ProgressBar(False, terminal=False)
    quiet.LINE_SECONDS = 0.0
    quiet("filter", 0.5)
    assert capsys.readouterr().err == ""


def test_progress_moves_while_pymeshlab_reads_a_large_file(tmp_path, monkeypatch):
    """pymeshlab's reader is one C++ call; a heartbeat reports the load stage meanwhile (the
    reader releases the GIL), so progress moves however long a file takes to read."""
    import time as clock

    from conftest import grid_mesh

    from mahf.params import RunParams
    from pymeshlab_filters import pipeline

    vertices, faces = grid_mesh(150)   # a reader call of about a second
    path = tmp_path / "big.ply"
    with path.open("w") as out:
        out.write(f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty float x\n"
                  f"property float y\nproperty float z\nelement face {len(faces)}\n"
                  "property list uchar int vertex_indices\nend_header\n")
        np.savetxt(out, vertices, fmt="%.6f")
        np.savetxt(out, np.c_[np.full(len(faces), 3), faces], fmt="%d")
    monkeypatch.setattr(pipeline, "HEARTBEAT_S", 0.01)
    calls = []
    real_load = pipeline.load_mesh

    def load(source, **options):
        calls.append(("reader starts", clock.monotonic()))
        ms = real_load(source, **options)
        calls.append(("reader ends", clock.monotonic()))
        return ms

    class EnoughError(Exception):
        pass

    def clean(ms, **options):
        raise EnoughError  # what follows the load is not this test's

    monkeypatch.setattr(pipeline, "load_mesh", load)
    monkeypatch.setattr(pipeline, "preprocess", clean)
    with pytest.raises(EnoughError):
        pipeline.prepare(path, RunParams(t=[1]), workers=1,
                         stage=lambda name, fraction: calls.append((name, fraction)))
    names = [c[0] for c in calls]
    start, end = names.index("reader starts"), names.index("reader ends")
    during = [fraction for name, fraction in calls[start:end] if name == "load"]
    assert calls[end][1] - calls[start][1] > 0.1   # long enough to need it
    assert len(during) >= 3 and during == sorted(during) and 0 < during[-1] <= 0.95
    assert calls[0] == ("load", 0.0) and calls[-1] == ("clean", 0.0)
