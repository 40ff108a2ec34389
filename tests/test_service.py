"""The web service: every endpoint, the job life cycle, restarts, and hostile uploads."""

from __future__ import annotations

import io
import json
import re
import signal
import time
import zipfile

import httpx
import numpy as np
import pytest
from conftest import SAMPLES, LocalClient, sphere_mesh
from helpers import (
    BUNNY,
    OBJ,
    free_port,
    png_header,
    problem_of,
    sphere_obj,
    start_service,
    stop_service,
    wait_done,
    zip_of,
)
from plyfile import PlyData

from service.app import create_app
from service.config import Settings


def test_health(client):
    body = client.get("/healthz").json()
    assert body["status"] == "ok" and body["queued"] == 0 and body["running"] == 0


def test_filter_returns_ply_with_quality_and_figures(client):
    response = client.post("/v1/filter", files=[("files", ("ball.obj", sphere_obj()))],
                           data={"params": json.dumps({"t": [4, 8], "k": 1})})
    assert response.status_code == 200, response.text
    vertex = PlyData.read(io.BytesIO(response.content))["vertex"]
    assert len(vertex["quality"]) == 642 and vertex["quality"].max() > 0
    np.testing.assert_array_equal(vertex["quality"], vertex["mahf_r2_t4"])
    assert len(response.headers["x-mahf-t"].split(",")) == 2
    assert response.headers["x-mahf-vertices"] == "642"
    cleaning = json.loads(response.headers["x-mahf-cleaning"])
    assert cleaning[0][0] == "remove duplicate vertices"
    assert 'filename="ball_mahf.ply"' in response.headers["content-disposition"]
    assert list((client.data_dir / "tmp").iterdir()) == []   # nothing left behind


def test_filter_obj_format_answers_a_zip(client):
    response = client.post("/v1/filter", files=[("files", ("ball.obj", sphere_obj()))],
                           data={"params": json.dumps({"format": "obj", "t": [3]})})
    assert response.status_code == 200, response.text
    names = zipfile.ZipFile(io.BytesIO(response.content)).namelist()
    assert "ball_mahf.obj" in names


def test_an_obj_job_keeps_its_ply_too(client):
    job = client.post("/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                      data={"params": json.dumps({"format": "obj", "t": [3]})}).json()
    done = wait_done(client, job["job_id"])
    assert done["format"] == "obj"
    zipped = client.get(f"/v1/jobs/{job['job_id']}/result")
    assert zipped.headers["content-type"] == "application/zip"
    ply = client.get(f"/v1/jobs/{job['job_id']}/result?format=ply")
    assert ply.headers["content-disposition"] == 'attachment; filename="ball_mahf.ply"'
    vertex = PlyData.read(io.BytesIO(ply.content))["vertex"]
    np.testing.assert_array_equal(vertex["quality"], vertex["mahf_r2_t3"])
    problem_of(client.get(f"/v1/jobs/{job['job_id']}/result?format=stl"), 422)


def test_a_features_job_carries_labels_and_lines(client):
    job = client.post("/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                      data={"params": json.dumps({"features": True, "t": [3],
                                                  "format": "obj"})}).json()
    done = wait_done(client, job["job_id"])
    assert done["figures"]["lines_file"] == "result_lines.ply"
    ply = client.get(f"/v1/jobs/{job['job_id']}/result?format=ply")
    assert "mahf_feature" in {p.name for p in PlyData.read(io.BytesIO(ply.content))["vertex"]
                              .properties}
    lines = client.get(f"/v1/jobs/{job['job_id']}/result?format=lines")
    assert lines.headers["content-disposition"] == 'attachment; filename="ball_mahf_lines.ply"'
    PlyData.read(io.BytesIO(lines.content))   # a sphere has no crease: maybe no edge at all
    zipped = zipfile.ZipFile(io.BytesIO(client.get(f"/v1/jobs/{job['job_id']}/result").content))
    assert "ball_mahf_lines.ply" in zipped.namelist()
    plain = client.post("/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                        data={"params": '{"t": [3]}'}).json()
    wait_done(client, plain["job_id"])
    assert problem_of(client.get(f"/v1/jobs/{plain['job_id']}/result?format=lines"), 404) == \
        f"job {plain['job_id']} was not run with features: it has no feature lines"


def test_estimate_answers_the_cost_without_computing(client):
    bunny = [("files", (p.name, p.read_bytes())) for p in
             (SAMPLES / "bunny10k_textured.obj", SAMPLES / "bunny10k_textured.mtl",
              SAMPLES / "TextureDouble_A.png")]
    answer = client.post("/v1/estimate", files=bunny, data={"params": '{"t": [10]}'})
    assert answer.status_code == 200, answer.text
    cost = answer.json()
    assert (cost["vertices"], cost["faces"], cost["refusal"]) == (5051, 9999, None)
    assert cost["method"] in ("chebyshev", "rational") and cost["degree"] > 0
    # the kernel's rows at t = 10 h²: entries in a disc of the support radius, sqrt(4 t
    # log(1/tol)), at about sqrt(3)/2 h² of area per vertex
    assert 800 < cost["support"] < 2500 and cost["summary"].startswith("about ")
    assert list((client.data_dir / "tmp").iterdir()) == []   # the upload is not kept
    laguerre = client.post("/v1/estimate", files=bunny,
                           data={"params": '{"t": [10], "variant": "laguerre"}'}).json()
    assert (laguerre["method"], laguerre["support"]) == ("diffusion", 0.0)
    wide = client.post("/v1/estimate", files=bunny, data={"params": '{"t": [400]}'}).json()
    assert wide["coverage"] == 1.0 and wide["warnings"][0].startswith(
        "t = 400 h²: the kernel's 2σ disc covers about 100% of the surface")
    problem_of(client.post("/v1/estimate", files=bunny, data={"params": '{"k": 9}'}), 422)


def test_job_life_cycle(client):
    response = client.post("/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                           data={"params": json.dumps({"t": [3], "k": 2})})
    assert response.status_code == 202
    job = response.json()
    assert response.headers["location"].endswith(f"/v1/jobs/{job['job_id']}")
    assert job["state"] in ("queued", "running")
    early = client.get(f"/v1/jobs/{job['job_id']}/result")
    state = client.get(f"/v1/jobs/{job['job_id']}").json()["state"]
    # no result before it is done: 409 naming the state it was in
    assert early.status_code == 409 or state == "done"
    if early.status_code == 409:
        assert re.search(r"is (queued|running)", problem_of(early, 409))
    done = wait_done(client, job["job_id"])
    assert done["state"] == "done" and done["progress"] == 1.0 and done["attempts"] == 1
    assert done["figures"]["k"] == 2 and done["result"].endswith("/result")
    result = client.get(f"/v1/jobs/{job['job_id']}/result")
    assert result.status_code == 200
    assert len(PlyData.read(io.BytesIO(result.content))["vertex"]["quality"]) == 642
    assert client.delete(f"/v1/jobs/{job['job_id']}").status_code == 204
    problem_of(client.get(f"/v1/jobs/{job['job_id']}"), 404)
    problem_of(client.get("/v1/jobs/not-a-job"), 404)


def test_cancel_a_running_job(client):
    # the 28k bunny at a large t runs for a while
    data = (SAMPLES / "bunny.obj").read_bytes()
    job = client.post("/v1/jobs", files=[("files", ("bunny.obj", data))],
                      data={"params": json.dumps({"t": [30]})}).json()
    for _ in range(300):
        state = client.get(f"/v1/jobs/{job['job_id']}").json()["state"]
        if state == "running":
            break
        time.sleep(0.1)
    assert state == "running"
    assert client.get("/healthz").json()["running"] == 1
    cancelled = client.delete(f"/v1/jobs/{job['job_id']}")
    assert cancelled.status_code == 200 and cancelled.json()["state"] == "cancelled"
    assert "is cancelled" in problem_of(client.get(f"/v1/jobs/{job['job_id']}/result"), 409)
    assert client.get("/healthz").json()["running"] == 0


def test_a_failed_job_says_why(client):
    job = client.post("/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                      data={"params": json.dumps({"signal": "luminance"})}).json()
    done = wait_done(client, job["job_id"])
    assert done["state"] == "failed"
    assert "needs a texture or vertex colours" in done["error"]
    assert str(client.data_dir) not in done["error"]


def test_sync_size_limit_points_at_jobs(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", sync_max_vertices=100)
    with LocalClient(create_app(settings)) as small:
        detail = problem_of(small.post("/v1/filter", files=[("files", ("b.obj", sphere_obj()))]),
                            413)
    assert "/v1/jobs" in detail


def test_support_cap_refuses_with_a_suggestion(tmp_path):
    with LocalClient(create_app(Settings(data_dir=tmp_path / "d", max_support=300))) as capped:
        detail = problem_of(capped.post("/v1/filter", files=[("files", ("b.obj", sphere_obj()))],
                                        data={"params": json.dumps({"t": [50]})}), 422)
        assert "kernel entries per vertex (limit 300)" in detail and "laguerre" in detail
        ok = capped.post("/v1/filter", files=[("files", ("b.obj", sphere_obj()))],
                         data={"params": json.dumps({"t": [50], "variant": "laguerre"})})
        assert ok.status_code == 200


# -- hostile uploads ------------------------------------------------------------------------

HOSTILE = {
    "zip slip": ([("files", ("a.zip", zip_of({"../evil.obj": OBJ})))], 400, "outside"),
    "absolute member": ([("files", ("a.zip", zip_of({"/tmp/evil.obj": OBJ})))], 400, "outside"),
    "link member": ([("files", ("a.zip", zip_of({"m.obj": OBJ, "x.png": b"/etc/passwd"},
                                                links=("x.png",))))], 400, "is a link"),
    "zip in zip": ([("files", ("a.zip", zip_of({"m.obj": OBJ, "in.zip": zip_of({})})))], 400,
                   "itself a zip"),
    # /v1/filter's own limit, from the archive's directory before a byte is inflated
    "zip bomb": ([("files", ("a.zip", zip_of({"m.obj": b"\n" * 60_000_000})))], 413,
                 "the zip expands to 60000000 bytes, more than this route takes (20971520"),
    "many members": ([("files", ("a.zip", zip_of({f"d/{i}.mtl": b"" for i in range(40)})))],
                     413, "holds more than"),
    "not a zip": ([("files", ("a.zip", b"PK\x03\x04 nothing"))], 400, "not a readable zip"),
    "path in name": ([("files", ("../m.obj", OBJ))], 400, "not a plain file name"),
    "unsupported type": ([("files", ("m.exe", b"MZ"))], 415, "unsupported file type"),
    "no mesh": ([("files", ("t.png", png_header(4, 4)))], 415,
                "no mesh or point cloud (.ply, .obj, .stl, .off, .xyz, .pts)"),
    "two meshes": ([("files", ("a.obj", OBJ)), ("files", ("b.obj", OBJ))], 400, "2 meshes"),
    "mtllib outside": ([("files", ("m.obj", b"mtllib ../../etc/passwd\n" + OBJ))], 400,
                       "refers to material library 'passwd'"),
    "map_Kd absolute": ([("files", ("m.obj", b"mtllib m.mtl\n" + OBJ)),
                         ("files", ("m.mtl", b"newmtl a\nmap_Kd /etc/shadow\n"))], 400,
                        "refers to texture 'shadow'"),
    "huge texture": ([("files", ("m.obj", OBJ)), ("files", ("t.png", png_header(30000, 30000)))],
                     413, "has more pixels than the limit"),
    "large texture": ([("files", ("m.obj", OBJ)), ("files", ("t.png", png_header(9000, 9000)))],
                      413, "9000x9000 pixels (limit"),
    "fake png": ([("files", ("m.obj", OBJ)), ("files", ("t.png", b"GIF89a...."))], 400,
                 "'t.png' is not a readable PNG image"),
    "png named jpg": ([("files", ("m.obj", OBJ)), ("files", ("t.jpg", png_header(4, 4)))], 400,
                      "'t.jpg' is not a readable JPEG image"),
    "stl neither": ([("files", ("m.stl", b"garbage" * 20))], 400,
                    "the STL is neither binary (84 + 50 bytes per triangle) nor ASCII"),
    "stl unknown line": ([("files", ("m.stl", b"solid x\nfacet normal 0 0 1\nouter loop\n"
                                              b"vertex 0 0 0\ninclude /etc/passwd\n"))], 400,
                         "STL line 5 is not understood"),
    "off index out of range": ([("files", ("m.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n"
                                                    b"3 0 1 7\n"))], 400,
                               "OFF line 6: face index '7' is out of range (0..2)"),
    "off counts beyond file": ([("files", ("m.off", b"OFF\n100000 1 0\n0 0 0\n"))], 400,
                               "the file is too short to hold them"),
    "xyz not numbers": ([("files", ("c.xyz", b"1 2 3\n4 5 x\n"))], 400,
                        "point cloud line 2: 3 to 10 numbers expected"),
    "xyz ragged": ([("files", ("c.xyz", b"1 2 3\n4 5 6 7\n"))], 400,
                   "point cloud line 2 has 4 numbers, the first line 3"),
    "obj index out of range": ([("files", ("m.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"))],
                               400, "face index 9 is out of range"),
    "obj index zero": ([("files", ("m.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"))], 400,
                       "face index 0 is out of range"),
    "obj call": ([("files", ("m.obj", b"call other.obj\n" + OBJ))], 400, "'call' statements"),
    "ply count beyond body": (
        [("files", ("m.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000\n"
                             b"property float x\nproperty float y\nproperty float z\n"
                             b"end_header\n" + b"\0" * 120))], 400, "too short"),
    "ply count beyond cap": (
        [("files", ("m.ply", b"ply\nformat ascii 1.0\nelement vertex 999999999\n"
                             b"property float x\nend_header\n0\n"))], 413, "999999999 vertices"),
    "ply no header end": ([("files", ("m.ply", b"ply\nformat ascii 1.0\n" + b"x" * 70000))], 400,
                          "no valid header"),
    "ply texture outside": (
        [("files", ("m.ply", b"ply\nformat ascii 1.0\ncomment TextureFile ../../secret.png\n"
                             b"element vertex 1\nproperty float x\nend_header\n0\n"))], 400,
        "refers to texture 'secret.png'"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_upload_is_refused(client, case):
    files, status, message = HOSTILE[case]
    detail = problem_of(client.post("/v1/filter", files=files), status)
    assert message in detail
    assert str(client.data_dir) not in detail and "Traceback" not in detail
    assert list((client.data_dir / "tmp").iterdir()) == []
    assert not (client.data_dir / "evil.obj").exists()
    assert not (client.data_dir.parent / "evil.obj").exists()
    assert client.get("/healthz").status_code == 200


@pytest.mark.parametrize(("params", "message"), [
    ("not json", "params is not valid JSON"),
    ("[1, 2]", "params must be a JSON object"),
    (json.dumps({"t": [-1]}), "every t must be positive"),
    (json.dumps({"k": 9}), "params.k: Input should be less than or equal to 8"),
    (json.dumps({"laplacian": "magic"}), "params.laplacian"),
    (json.dumps({"surprise": 1}), "params.surprise: Extra inputs are not permitted"),
    (json.dumps({"signal": "../etc"}), "params.signal"),
])
def test_bad_params_are_422(client, params, message):
    detail = problem_of(client.post("/v1/filter", files=[("files", ("m.obj", OBJ))],
                                    data={"params": params}), 422)
    assert message in detail


def test_body_over_the_limit_is_413(tmp_path):
    with LocalClient(create_app(Settings(data_dir=tmp_path / "d", max_upload_bytes=1000))) as c:
        problem_of(c.post("/v1/filter", files=[("files", ("m.obj", OBJ))]), 413)


def test_openapi_file_is_current():
    from service.openapi import TARGET, schema_text

    assert TARGET.read_text() == schema_text(), "run: python -m service.openapi"


# -- a real server ---------------------------------------------------------------------------

def test_real_service_matches_the_command_line(tmp_path):
    from pymeshlab_filters.cli import main as cli

    expected_path = tmp_path / "cli.ply"
    assert cli([str(SAMPLES / BUNNY[0]), "-o", str(expected_path), "--signal", "luminance",
                "--t", "5", "--no-png", "--quiet"]) == 0
    expected = PlyData.read(str(expected_path))["vertex"]["quality"]
    port = free_port()
    process = start_service(tmp_path / "data", port)
    try:
        base = f"http://127.0.0.1:{port}"
        params = {"params": json.dumps({"signal": "luminance", "t": [5]})}
        separate = [("files", (name, (SAMPLES / name).read_bytes())) for name in BUNNY]
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            for name in BUNNY:
                archive.write(SAMPLES / name, f"bunny/{name}")
        zipped = [("files", ("bunny.zip", buffer.getvalue()))]
        for files in (separate, zipped):
            response = httpx.post(f"{base}/v1/filter", files=files, data=params, timeout=300)
            assert response.status_code == 200, response.text
            quality = PlyData.read(io.BytesIO(response.content))["vertex"]["quality"]
            np.testing.assert_allclose(quality, expected, rtol=1e-9, atol=1e-15)
            assert response.headers["x-mahf-signal"] == "luminance"
    finally:
        stop_service(process)


@pytest.mark.slow
def test_jobs_survive_a_restart_and_a_kill(tmp_path):
    port = free_port()
    data_dir = tmp_path / "data"
    process = start_service(data_dir, port)
    base = f"http://127.0.0.1:{port}"
    try:
        job = httpx.post(f"{base}/v1/jobs", files=[("files", ("ball.obj", OBJ))],
                         data={"params": '{"t": [3]}'}).json()
        for _ in range(300):
            if httpx.get(f"{base}/v1/jobs/{job['job_id']}").json()["state"] == "done":
                break
            time.sleep(0.2)
        before = httpx.get(f"{base}/v1/jobs/{job['job_id']}/result").content
        # a long job, then the service is killed while it runs
        long_job = httpx.post(f"{base}/v1/jobs", files=[("files", ("bunny.obj", (
            SAMPLES / "bunny.obj").read_bytes()))], data={"params": '{"t": [10]}'}).json()
        for _ in range(300):
            if httpx.get(f"{base}/v1/jobs/{long_job['job_id']}").json()["state"] == "running":
                break
            time.sleep(0.1)
    finally:
        stop_service(process, signal.SIGKILL)
    process = start_service(data_dir, port)
    try:
        assert httpx.get(f"{base}/v1/jobs/{job['job_id']}/result").content == before
        state = httpx.get(f"{base}/v1/jobs/{long_job['job_id']}").json()
        assert state["state"] in ("queued", "running")     # re-run, not lost, not stuck
        for _ in range(600):
            state = httpx.get(f"{base}/v1/jobs/{long_job['job_id']}").json()
            if state["state"] not in ("queued", "running"):
                break
            time.sleep(0.2)
        assert state["state"] == "done" and state["attempts"] == 2
    finally:
        stop_service(process)


def _rng_bytes(size: int, seed: int) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8).tobytes()


TRI = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"
MALFORMED = {
    "empty ply": ("m.ply", b""),
    "empty obj": ("m.obj", b""),
    "random ply": ("m.ply", b"ply\n" + _rng_bytes(4000, 1)),
    "random obj": ("m.obj", _rng_bytes(4000, 2)),
    "ascii ply with nan": ("m.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                    b"property float y\nproperty float z\nelement face 1\n"
                                    b"property list uchar int vertex_indices\nend_header\n"
                                    b"0 0 0\nnan 1 0\n0 inf 0\n3 0 1 2\n"),
    "negative list length": ("m.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"
                                      b"property float x\nproperty float y\nproperty float z\n"
                                      b"element face 1\nproperty list int int vertex_indices\n"
                                      b"end_header\n" + np.zeros(9, "<f4").tobytes()
                                      + np.array([-1, 0, 1, 2], "<i4").tobytes()),
    "all faces degenerate": ("m.obj", TRI + b"f 1 1 2\nf 2 2 3\n"),
    "collinear faces only": ("m.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"),
    "a single vertex": ("m.obj", b"v 0 0 0\n"),
}


# what each malformed input gets: the status and the message that names its fault
MALFORMED_ANSWER = {
    "empty ply": (400, "the PLY has no valid header"),
    "empty obj": (400, "the OBJ has no vertices"),
    "random ply": (400, "the PLY has no valid header"),
    "random obj": (400, "OBJ line 1 has a control character"),
    # refused by the upload check now, before pymeshlab reads them
    "ascii ply with nan": (400, "PLY line 11: a 'vertex' record is not 3 numbers"),
    "negative list length": (400, "PLY element 'face' has a list of -1 entries (0 to 256 "
                                  "allowed)"),
    "all faces degenerate": (422, "a point cloud Laplacian needs at least 4 points, got 3"),
    "collinear faces only": (422, "nothing is left of the mesh after cleaning"),
    "a single vertex": (422, "a point cloud needs at least 2 points"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_mesh_gets_a_4xx_problem(client, case):
    name, data = MALFORMED[case]
    status, message = MALFORMED_ANSWER[case]
    response = client.post("/v1/filter", files=[("files", (name, data))])
    assert message in problem_of(response, status)
    assert str(client.data_dir) not in response.text
    assert client.get("/healthz").status_code == 200


def nested_zip() -> bytes:
    return zip_of({"a/" * 12 + "ball.obj": OBJ, "x/y/readme.mtl": b"newmtl a\n"})


def fan_obj() -> bytes:
    # three triangles on one edge (non-manifold) next to a proper sphere
    vertices, faces = sphere_mesh(2)
    n = len(vertices)
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
    text += "v 3 0 0\nv 3 1 0\nv 3.5 0.5 1\nv 3.5 0.5 -1\nv 2.5 0.5 1\n"
    text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    text += f"f {n + 1} {n + 2} {n + 3}\nf {n + 1} {n + 2} {n + 4}\nf {n + 1} {n + 2} {n + 5}\n"
    return text.encode()


def two_components() -> bytes:
    vertices, faces = sphere_mesh(2)
    both = np.vstack([vertices, vertices + np.array([3.0, 0.0, 0.0])])
    tris = np.vstack([faces, faces + len(vertices)])
    return ("".join(f"v {x} {y} {z}\n" for x, y, z in both)
            + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tris)).encode()


@pytest.mark.parametrize(("name", "data"), [("deep.zip", nested_zip()),
                                            ("fan.obj", fan_obj()),
                                            ("two.obj", two_components())])
def test_odd_but_valid_uploads_are_filtered(client, name, data):
    response = client.post("/v1/filter", files=[("files", (name, data))],
                           data={"params": '{"t": [3]}'})
    assert response.status_code == 200, response.text[:300]
    quality = PlyData.read(io.BytesIO(response.content))["vertex"]["quality"]
    assert np.isfinite(quality).all()


def test_a_synchronous_request_over_its_time_budget_is_refused_up_front(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", sync_time_limit_s=5)
    with LocalClient(create_app(settings)) as client:
        response = client.post("/v1/filter", files=[("files", (
            "bunny.obj", (SAMPLES / "bunny.obj").read_bytes()))],
            data={"params": json.dumps({"t": [30]})})
        detail = problem_of(response, 413)   # the estimate's refusal, before the filter
        assert "limit 5 s for /v1/filter" in detail and "/v1/jobs" in detail


def test_results_expire_after_their_time_to_live(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", result_ttl_s=60)
    with LocalClient(create_app(settings)) as client:
        job = client.post("/v1/jobs", files=[("files", ("ball.obj", OBJ))],
                          data={"params": '{"t": [3]}'}).json()
        assert wait_done(client, job["job_id"])["state"] == "done"
        store = client.app.state.store
        assert store.expire(now=time.time() + 30) == 0      # still within its time
        assert client.get(f"/v1/jobs/{job['job_id']}/result").status_code == 200
        assert store.expire(now=time.time() + 61) == 1
        problem_of(client.get(f"/v1/jobs/{job['job_id']}"), 404)
        assert not store.folder(job["job_id"]).exists()
