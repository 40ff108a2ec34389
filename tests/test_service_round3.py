"""The service's third round: no reference reaches outside the upload through any file, no
request escapes the quota, a full disk heals itself, work bounded by what was sent, and the
browser's defences (issue 24, in its order)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import sqlite3
import struct
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pymeshlab
import pytest
from conftest import LocalClient, grid_mesh
from helpers import OBJ, free_port, problem_of, sphere_obj, start_service, wait_done
from PIL import Image, PngImagePlugin

from mahf.params import RunParams
from service.app import create_app
from service.config import Settings
from service.uploads import UploadError, check_folder

SETTINGS = Settings(data_dir=Path("/nonexistent-unused"))


def textured_sphere() -> bytes:
    """pymeshlab's 642-vertex icosphere (1,280 faces) as an OBJ with texture coordinates
    (longitude, latitude) and ``usemtl a``."""
    from conftest import sphere_mesh

    vertices, faces = sphere_mesh(3)
    u = 0.5 + np.arctan2(vertices[:, 1], vertices[:, 0]) / (2 * np.pi)
    v = 0.5 + np.arcsin(np.clip(vertices[:, 2], -1, 1)) / np.pi
    return ("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
            + "".join(f"vt {a} {b}\n" for a, b in zip(u, v, strict=True))
            + "".join(f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}\n"
                      for a, b, c in faces)).encode()
TRIANGLE = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"


def carrier(kind: str, secret: Path) -> bytes:
    """A valid 8x8 image of format ``kind`` that also carries MTL text naming ``secret``: in
    a PNG text chunk, a JPEG comment, a TIFF description, WebP XMP, or trailing bytes (TGA,
    BMP)."""
    text = f"\nnewmtl a\nKd 1 1 1\nmap_Kd {secret}\n"
    image = Image.new("RGB", (8, 8), (200, 30, 30))
    buffer = io.BytesIO()
    if kind == "PNG":
        info = PngImagePlugin.PngInfo()
        info.add_text("Comment", text)
        image.save(buffer, "PNG", pnginfo=info)
    elif kind == "JPEG":
        image.save(buffer, "JPEG", comment=text.encode())
    elif kind == "TIFF":
        image.save(buffer, "TIFF", tiffinfo={270: text})
    elif kind == "WEBP":
        image.save(buffer, "WEBP", xmp=text.encode())
    else:
        image.save(buffer, kind)
        buffer.write(text.encode())
    data = buffer.getvalue()
    assert f"map_Kd {secret}".encode() in data
    return data


FORMATS = {"PNG": ".png", "JPEG": ".jpg", "TGA": ".tga", "BMP": ".bmp", "TIFF": ".tif",
           "WEBP": ".webp"}


# -- 1. no file pymeshlab parses as text is one a client wrote ------------------------------

@pytest.mark.parametrize("kind", sorted(FORMATS))
def test_an_image_carrying_mtl_text_is_no_material_library(client, tmp_path, kind):
    """``mtllib`` naming an uploaded image (which pymeshlab would parse as MTL text) is
    refused, through /v1/filter and through a zip to /v1/jobs."""
    secret = tmp_path / "outside" / "secret.png"
    name = "t" + FORMATS[kind]
    files = {"m.obj": b"mtllib " + name.encode() + b"\nusemtl a\n" + TRIANGLE,
             name: carrier(kind, secret)}
    detail = problem_of(client.post("/v1/filter", files=[("files", item) for item in
                                                         files.items()]), 400)
    assert detail == (f"m.obj uses {name!r} as a material library; that must be a material "
                      "library (.mtl)")
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as packed:
        for member, data in files.items():
            packed.writestr(member, data)
    detail = problem_of(client.post("/v1/jobs", files=[("files", ("u.zip",
                                                                  archive.getvalue()))]), 400)
    assert "as a material library" in detail
    assert list((client.data_dir / "jobs").iterdir()) == []


def rebuilt(folder: Path, kind: str, secret: Path) -> Path:
    """An OBJ + MTL whose texture is a carrier of ``kind``, checked: the folder's files."""
    folder.mkdir(parents=True)
    name = "tex ture" + FORMATS[kind]
    (folder / "m.obj").write_bytes(b"mtllib m.mtl\nusemtl a\n" + TRIANGLE)
    (folder / "m.mtl").write_bytes(f"newmtl a\nmap_Kd {name}\n".encode())
    (folder / name).write_bytes(carrier(kind, secret))
    (folder / "unused.mtl").write_bytes(f"newmtl b\nmap_Kd {secret}\n".encode())
    check_folder(folder, SETTINGS, 0)
    return folder


@pytest.mark.parametrize("kind", sorted(FORMATS))
def test_what_pymeshlab_is_handed_is_only_what_the_service_wrote(tmp_path, kind):
    """The rebuilt folder holds the rewritten OBJ and MTL and the texture re-encoded as a
    plain PNG under an ASCII name; nothing a client wrote (the carrier's text, the unnamed
    library) is in it."""
    secret = tmp_path / "outside" / "secret.png"
    folder = rebuilt(tmp_path / "upload", kind, secret)
    assert sorted(p.name for p in folder.iterdir()) == ["m.mtl", "m.obj", "tex_ture.png"]
    assert (folder / "m.mtl").read_text() == "newmtl a\nmap_Kd tex_ture.png\n"
    png = (folder / "tex_ture.png").read_bytes()
    assert b"secret" not in png and b"newmtl" not in png
    with Image.open(folder / "tex_ture.png") as image:
        assert image.format == "PNG" and image.size == (8, 8) and image.mode == "RGB"
        assert not image.info.get("Comment") and not image.text
        red = np.asarray(image)[..., 0]
    assert abs(float(red.mean()) - 200) < 8      # the pixels survive (a JPEG's within loss)
    assert not (tmp_path / "upload.clean").exists()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("strace") is None, reason="strace is not installed")
def test_the_loader_opens_only_the_upload_for_carriers_of_every_format(tmp_path):
    """The product's loader (pymeshlab with the Pillow texture path) on rebuilt uploads whose
    textures carried MTL text, under strace: every file it opens below the test's folder is
    inside an upload folder, and the decoy is never named."""
    decoys = tmp_path / "outside"
    decoys.mkdir()
    secret = decoys / "decoy-7f3a.png"   # a name nothing else has ("secret" is a module's)
    Image.new("RGB", (4, 4)).save(secret)
    folders = [rebuilt(tmp_path / f"u{kind}", kind, secret) for kind in sorted(FORMATS)]
    script = ("import sys\nfrom pymeshlab_filters.io import load_mesh\n"
              "for path in sys.argv[1:]:\n    ms = load_mesh(path)\n"
              "    print(ms.current_mesh().vertex_number(), len(ms.current_mesh().textures()))\n")
    log = tmp_path / "strace.log"
    out = subprocess.run(["strace", "-f", "-e", "trace=open,openat,openat2,stat,newfstatat",
                          "-o", str(log), sys.executable, "-c", script,
                          *[str(f / "m.obj") for f in folders]],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["3", "1"] * len(folders)
    opened = log.read_text()
    assert "decoy-7f3a" not in opened and "outside" not in opened
    below = [line for line in opened.splitlines() if str(tmp_path) in line]
    assert below, "the loads were traced"
    for line in below:
        path = line.split('"')[1]
        assert any(path.startswith(str(f)) for f in folders), line


# -- 2. names that are not UTF-8; no folder without a row -----------------------------------

def raw_multipart(filename: bytes, data: bytes) -> tuple[bytes, dict[str, str]]:
    boundary = b"XyZ"
    body = (b"--" + boundary + b'\r\nContent-Disposition: form-data; name="files"; filename="'
            + filename + b'"\r\nContent-Type: application/octet-stream\r\n\r\n' + data
            + b"\r\n--" + boundary + b"--\r\n")
    return body, {"Content-Type": "multipart/form-data; boundary=XyZ"}


@pytest.mark.parametrize("route", ["/v1/jobs", "/v1/filter", "/v1/estimate"])
def test_a_filename_that_is_not_utf8_is_refused_and_leaves_nothing(client, route):
    body, headers = raw_multipart(b"m\xff\xfe.obj", OBJ)
    detail = problem_of(client.post(route, content=body, headers=headers), 400)
    assert detail == "file name b'm\\xff\\xfe.obj' is not valid UTF-8"
    assert list((client.data_dir / "jobs").iterdir()) == []
    assert list((client.data_dir / "tmp").iterdir()) == []
    assert client.get("/healthz").json()["queued"] == 0


def test_a_non_ascii_name_is_normalised_for_every_reader(client):
    """A texture named with U+202E and accents: the result's PLY header is ASCII, and plyfile
    reads it back (it could not: the name went into the header as it came)."""
    from plyfile import PlyData

    name = "t\u202eg\u00e9n\u00e9.png"
    image = io.BytesIO()
    Image.new("RGB", (8, 8), (10, 200, 10)).save(image, "PNG")
    files = [("files", ("m\u00e9sh.obj", b"mtllib m.mtl\nusemtl a\n" + textured_sphere())),
             ("files", ("m.mtl", f"newmtl a\nmap_Kd {name}\n".encode())),
             ("files", (name, image.getvalue()))]
    answer = client.post("/v1/filter", files=files)
    assert answer.status_code == 200, answer.text[:300]
    header = answer.content.split(b"end_header", 1)[0]
    header.decode("ascii")
    assert b"comment TextureFile t_gene.png\n" in header
    ply = PlyData.read(io.BytesIO(answer.content))
    assert len(ply["vertex"]) == 642
    assert answer.headers["content-disposition"] == 'attachment; filename="mesh_mahf.ply"'


def test_recovery_removes_job_folders_that_have_no_row(tmp_path):
    settings = Settings(data_dir=tmp_path / "d")
    orphan = tmp_path / "d" / "jobs" / ("ab" * 16)
    (orphan / "input").mkdir(parents=True)
    (orphan / "input" / "big.stl").write_bytes(b"\0" * 100_000)
    with LocalClient(create_app(settings)) as client:
        job = client.post("/v1/jobs", files=[("files", ("s.obj", sphere_obj()))]).json()
        assert not orphan.exists()
        assert (tmp_path / "d" / "jobs" / job["job_id"]).is_dir()


# -- 3. a full disk heals itself ------------------------------------------------------------

@pytest.fixture
def small_disk(tmp_path):
    """A 48 MiB tmpfs for the service's data (skipped where mounting is not allowed)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48m", "tmpfs", str(mount)],
                          capture_output=True)
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here: " + done.stderr.decode()[:200])
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(path: Path) -> None:
    """Fill the disk ``path`` is on, to the last byte (unbuffered writes, smaller and
    smaller)."""
    handle = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        for size in (1 << 20, 1 << 12, 1):
            block = b"\0" * size
            try:
                while True:
                    os.write(handle, block)
            except OSError:
                pass
    finally:
        os.close(handle)


@pytest.mark.slow
def test_a_full_disk_heals_without_a_restart(small_disk, tmp_path):
    """Jobs finishing while the data disk is full cannot record their ends; once the disk is
    freed, every job ends (done), every slot comes back (the queued ones run), /healthz says
    what it was, and /v1/filter answers again, all without a restart."""
    port = free_port()
    process = start_service(small_disk / "data", port, workers="2")
    base = f"http://127.0.0.1:{port}"
    try:
        ids = [httpx.post(f"{base}/v1/jobs", files=[("files", ("s.obj", sphere_obj()))],
                          data={"params": json.dumps({"t": [10 + i]})}, timeout=30
                          ).json()["job_id"] for i in range(6)]
        filler = small_disk / "filler"
        fill(filler)
        deadline = time.monotonic() + 5    # the probe's answer is kept for a second
        while (health := httpx.get(f"{base}/healthz", timeout=10)).status_code == 200:
            assert time.monotonic() < deadline
            time.sleep(0.2)
        assert health.status_code == 503
        assert health.json()["status"] == "degraded" and health.json()["store"] == "full"
        time.sleep(6)   # jobs end meanwhile, and cannot be recorded
        filler.unlink()
        deadline = time.monotonic() + 120
        states = []
        while time.monotonic() < deadline:
            states = [httpx.get(f"{base}/v1/jobs/{i}", timeout=10).json()["state"]
                      for i in ids]
            if all(state in ("done", "failed") for state in states):
                break
            time.sleep(0.5)
        errors = [httpx.get(f"{base}/v1/jobs/{i}", timeout=10).json()["error"] for i in ids]
        assert states == ["done"] * 6, errors
        health = httpx.get(f"{base}/healthz", timeout=10)
        assert health.status_code == 200 and health.json()["store"] == "ok"
        assert health.json()["running"] == 0 and health.json()["queued"] == 0
        answer = httpx.post(f"{base}/v1/filter", files=[("files", ("s.obj", sphere_obj()))],
                            timeout=60)
        assert answer.status_code == 200
    finally:
        process.terminate()
        process.wait(timeout=30)


# -- 4. the checkers cannot be starved ------------------------------------------------------

def comment_obj(lines: int) -> bytes:
    """An OBJ of ``lines`` comment lines of random hex digits (10 bytes each, about 1 s of
    checking a million: line work, not bytes) and one triangle."""
    words = np.random.default_rng(lines).integers(0, 16, (lines, 8), dtype=np.uint8)
    text = np.frombuffer(b"0123456789abcdef", np.uint8)[words]
    rows = np.concatenate([np.full((lines, 1), ord("#"), np.uint8), text,
                           np.full((lines, 1), ord("\n"), np.uint8)], axis=1)
    return rows.tobytes() + TRIANGLE


def zipped(name: str, data: bytes) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(name, data)
    return buffer.getvalue()


def test_filter_refuses_a_large_zip_from_its_directory_at_once(client):
    big = zipped("m.obj", (b"# " + b"x" * 97 + b"\n") * 600_000 + TRIANGLE)   # 170 KB
    detail = problem_of(client.post("/v1/filter", files=[("files", ("c.zip", big))]), 413)
    assert detail.startswith("the zip expands to 60000059 bytes")
    assert detail.endswith("more than this route takes (20971520 bytes)")


def test_filter_refuses_a_large_body_while_it_arrives(client):
    body = b"v 0 0 0\n" * (3 << 20)    # 24 MiB
    detail = problem_of(client.post("/v1/filter", files=[("files", ("m.obj", body))]), 413)
    assert detail == "the upload is larger than this route takes (20971520 bytes): POST it to " \
                     "/v1/jobs"


def test_a_check_over_its_time_limit_is_stopped(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", check_time_limit_s=1)
    with LocalClient(create_app(settings)) as client:
        started = time.monotonic()
        detail = problem_of(client.post("/v1/jobs", files=[("files", (
            "c.obj", comment_obj(4_000_000)))]), 413)
        assert time.monotonic() - started < 4
        assert detail == "checking this upload took longer than 1 s; send a smaller one"
        assert not client.app.state.checks.running   # the check's process is gone
        assert list((tmp_path / "d" / "jobs").iterdir()) == []


@pytest.mark.slow
def test_small_requests_never_wait_behind_large_checks(tmp_path):
    """Two large uploads hold both large-lane checks for many seconds; a small cube sent
    meanwhile is answered as fast as on an idle service."""
    port = free_port()
    process = start_service(tmp_path / "data", port, workers="2")
    base = f"http://127.0.0.1:{port}"
    threads: list[threading.Thread] = []
    try:
        big = zipped("m.obj", comment_obj(10_000_000))   # about 10 s of checking each

        def post_big() -> None:
            # (cut off when the service is stopped: the check's length is not this test's)
            with contextlib.suppress(httpx.HTTPError):
                httpx.post(f"{base}/v1/jobs", files=[("files", ("c.zip", big))], timeout=600)

        threads += [threading.Thread(target=post_big) for _ in range(2)]
        for thread in threads:
            thread.start()
        time.sleep(3)   # both big checks are under way
        started = time.monotonic()
        small = httpx.post(f"{base}/v1/estimate", files=[("files", ("s.obj", sphere_obj()))],
                           timeout=60)
        latency = time.monotonic() - started
        assert small.status_code == 200
        assert latency < 2, latency
        assert any(t.is_alive() for t in threads), "the big checks were still running"
    finally:
        process.terminate()
        process.wait(timeout=30)
        for thread in threads:
            thread.join()


def test_a_killed_check_costs_one_503(client):
    """A check's process killed from outside (the OOM killer) answers that request 503; the
    next one is served."""
    import signal

    def kill_soon() -> None:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            for process in list(client.app.state.checks.running):
                os.kill(process.pid, signal.SIGKILL)
                return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_soon)
    killer.start()
    failed = client.post("/v1/jobs", files=[("files", ("c.obj", comment_obj(4_000_000)))])
    killer.join()
    assert problem_of(failed, 503) == "the upload checker stopped while reading this upload; " \
                                      "send it again"
    assert client.post("/v1/filter", files=[("files", ("s.obj", sphere_obj()))]
                       ).status_code == 200


# -- 5. textures cost what their bytes and their mesh warrant -------------------------------

def rle_tga(width: int, height: int) -> bytes:
    """An RLE true-colour TGA claiming ``width`` x ``height``, with one run packet."""
    header = struct.pack("<BBBHHBHHHHBB", 0, 0, 10, 0, 0, 0, 0, 0, width, height, 24, 0)
    return header + bytes([0xFF, 1, 2, 3])


def rle8_bmp(width: int, height: int) -> bytes:
    """An RLE8 BMP claiming ``width`` x ``height`` in about 1 KB."""
    palette = b"\0\0\0\0" * 256
    data = b"\x00\x01"   # end of bitmap
    offset = 14 + 40 + len(palette)
    info = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 8, 1, len(data), 2835, 2835,
                       256, 0)
    return b"BM" + struct.pack("<IHHI", offset + len(data), 0, 0, offset) + info + palette + data


def repeated_scans_jpeg(copies: int) -> bytes:
    """A progressive JPEG whose last scan is repeated ``copies`` times."""
    buffer = io.BytesIO()
    Image.new("RGB", (64, 64), (1, 2, 3)).save(buffer, "JPEG", progressive=True)
    data = buffer.getvalue()
    last = data.rfind(b"\xff\xda")
    scan = data[last:-2]
    return data[:-2] + scan * copies + b"\xff\xd9"


def big_16bit_png(side: int) -> bytes:
    """A 16-bit RGBA PNG of ``side`` x ``side`` (flat: compresses to about 500 KB)."""
    import zlib

    row = b"\0" + b"\0" * (side * 8)
    raw = zlib.compress(row * side, 9)
    ihdr = struct.pack(">IIBBBBB", side, side, 16, 6, 0, 0, 0)

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(
            ">I", zlib.crc32(kind + body))

    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


TEXTURES = {
    "rle tga 8000²": ("t.tga", rle_tga(8000, 8000), "claims 8000x8000 pixels in 22 bytes"),
    "rle8 bmp 8000²": ("t.bmp", rle8_bmp(8000, 8000), "claims 8000x8000 pixels in 1080 bytes"),
    "jpeg of 1500 scans": ("t.jpg", repeated_scans_jpeg(1500), "a JPEG of more than 64 scans"),
    "16-bit png 8192²": ("t.png", big_16bit_png(8192),
                         "is 8192x8192 pixels; a mesh of 1280 faces uses at most about "
                         "4194304 pixels: send it downsampled"),
}


@pytest.mark.parametrize("case", sorted(TEXTURES))
@pytest.mark.parametrize("route", ["/v1/filter", "/v1/estimate"])
def test_a_texture_that_costs_more_than_its_bytes_is_refused_at_once(client, case, route):
    name, data, message = TEXTURES[case]
    files = [("files", ("m.obj", b"mtllib m.mtl\nusemtl a\n" + textured_sphere())),
             ("files", ("m.mtl", f"newmtl a\nmap_Kd {name}\n".encode())),
             ("files", (name, data))]
    detail = problem_of(client.post(route, files=files), 413)
    assert message in detail


def test_a_texture_larger_than_its_mesh_can_use_is_downsampled(tmp_path):
    """A 4096² JPEG on a 1,280-face mesh is decoded at a reduced size by the JPEG decoder
    itself and written at most 2048² (what such a mesh can use); a 4096² PNG is reduced."""
    from service.images import needed_pixels

    for suffix in (".jpg", ".png"):
        folder = tmp_path / suffix[1:]
        folder.mkdir()
        (folder / "m.obj").write_bytes(b"mtllib m.mtl\nusemtl a\n" + textured_sphere())
        (folder / "m.mtl").write_text(f"newmtl a\nmap_Kd t{suffix}\n")
        gradient = np.tile(np.linspace(0, 255, 4096, dtype=np.uint8), (4096, 1))
        Image.fromarray(np.stack([gradient] * 3, axis=2)).save(folder / f"t{suffix}")
        check_folder(folder, SETTINGS, 0)
        with Image.open(folder / "t.png") as image:
            assert image.size == (2048, 2048)
            assert image.size[0] * image.size[1] <= needed_pixels(1280)
            row = np.asarray(image)[0, :, 0].astype(float)
        assert abs(row[1024] - 127.5) < 3    # the gradient, at half resolution


# -- 6. a huge t is refused cheaply ---------------------------------------------------------

@pytest.mark.parametrize("variant,kind", [("paper", "mahf"), ("laguerre", "mahf"),
                                          ("paper", "mhw")])
def test_a_huge_absolute_t_is_estimated_without_its_coefficients_and_refused(
        tmp_path, monkeypatch, variant, kind):
    """t = 1e12 in the mesh's units on a 400-vertex plane: the estimate no longer computes
    Chebyshev coefficients of degree ~1e7 (4.7 GB) before its budget check: the plan of the
    run asks for none over degree 200,000 (in this process), and the service's estimate and
    refusal (413) say what /v1/filter allows."""
    import pymeshlab_filters.engine.expm as expm
    from pymeshlab_filters.plan import resolve

    real = expm.chebyshev_coefficients

    def bounded(times, bound, accuracy):
        assert float(np.max(times)) * bound < 1e6, "coefficients of a huge degree asked for"
        return real(times, bound, accuracy)

    monkeypatch.setattr(expm, "chebyshev_coefficients", bounded)
    vertices, faces = grid_mesh(20)
    obj = ("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
           + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)).encode()
    params = json.dumps({"t": [1e12], "t_unit": "absolute", "variant": variant,
                         "filter": kind})
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    plan = resolve(ms, RunParams.model_validate_json(params), workers=1)
    assert plan.cost.degree > 200_000 and plan.cost.seconds > 10
    with LocalClient(create_app(Settings(data_dir=tmp_path / "d", sync_time_limit_s=10))) \
            as client:
        estimate = client.post("/v1/estimate", files=[("files", ("p.obj", obj))],
                               data={"params": params})
        assert estimate.status_code == 200 and estimate.json()["seconds"] > 10
        detail = problem_of(client.post("/v1/filter", files=[("files", ("p.obj", obj))],
                                        data={"params": params}), 413)
        assert "(limit 10 s for /v1/filter): POST it to /v1/jobs" in detail


# -- 7. PLY list counts ---------------------------------------------------------------------

def binary_ply(count_type: str, last_count: int) -> bytes:
    code = {"char": "b", "int": "i", "uchar": "B"}[count_type]
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            "property float y\nproperty float z\nelement face 2\n"
            f"property list {count_type} int vertex_indices\nend_header\n").encode()
    body = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    body += struct.pack("<" + code + "3i", 3, 0, 1, 2)
    body += struct.pack("<" + code, last_count) + struct.pack("<3i", 0, 1, 2)
    return head + body


@pytest.mark.parametrize("count_type,count", [("char", -1), ("int", -1), ("int", -2**31),
                                              ("int", 300), ("int", 2**31 - 1)])
def test_a_ply_list_count_out_of_bounds_is_refused(client, count_type, count):
    detail = problem_of(client.post("/v1/filter", files=[("files", (
        "m.ply", binary_ply(count_type, count)))]), 400)
    assert detail == f"PLY element 'face' has a list of {count} entries (0 to 256 allowed)"


def test_an_ascii_ply_list_count_out_of_bounds_is_refused(client):
    ply = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
           b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
           b"end_header\n0 0 0\n1 0 0\n0 1 0\n-3 0 1 2\n")
    detail = problem_of(client.post("/v1/filter", files=[("files", ("m.ply", ply))]), 400)
    assert detail == "PLY element 'face' has a list of -3 entries (0 to 256 allowed)"


def test_mixed_polygons_are_checked_record_by_record(tmp_path):
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 2\n"
            b"property list uchar int vertex_indices\nend_header\n")
    body = struct.pack("<12f", 0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0)
    quad_then_bad = body + struct.pack("<B4i", 4, 0, 1, 2, 3) + struct.pack("<B", 200) + \
        b"\0" * 12
    folder = tmp_path / "u"
    folder.mkdir()
    (folder / "m.ply").write_bytes(head + quad_then_bad)
    with pytest.raises(UploadError, match="the PLY body is shorter than its header declares"):
        check_folder(folder, SETTINGS, 0)
    (folder / "m.ply").write_bytes(head + body + struct.pack("<B4iB3i", 4, 0, 1, 2, 3, 3, 0, 1,
                                                              2))
    assert check_folder(folder, SETTINGS, 0).faces == 2


# -- 8. hosts and origins -------------------------------------------------------------------

def test_a_foreign_host_is_refused(client):
    answer = client.get("/healthz", headers={"Host": "evil.example"})
    assert problem_of(answer, 400) == "this service does not answer for host 'evil.example' " \
                                      "(MAHF_ALLOWED_HOSTS)"
    assert client.get("/healthz", headers={"Host": "127.0.0.1:8000"}).status_code == 200
    assert client.get("/healthz", headers={"Host": "[::1]:8000"}).status_code == 200


def test_a_cross_origin_write_is_refused_before_its_body(client):
    answer = client.post("/v1/jobs", files=[("files", ("s.obj", sphere_obj()))],
                         headers={"Origin": "http://evil.example"})
    assert problem_of(answer, 403) == "cross-origin request from 'http://evil.example' " \
                                      "refused (MAHF_CORS_ORIGINS)"
    assert list((client.data_dir / "jobs").iterdir()) == []
    same = client.post("/v1/jobs", files=[("files", ("s.obj", sphere_obj()))],
                       headers={"Origin": "http://localhost"})
    assert same.status_code == 202
    assert "access-control-allow-origin" not in same.headers
    # a read from elsewhere is answered, without CORS headers: the browser keeps it from
    # the other page
    read = client.get("/healthz", headers={"Origin": "http://evil.example"})
    assert read.status_code == 200 and "access-control-allow-origin" not in read.headers


def test_configured_origins_may_call_the_api(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", cors_origins=["https://lab.example"],
                        allowed_hosts=["mahf.lab.example"])
    with LocalClient(create_app(settings)) as client:
        headers = {"Origin": "https://lab.example", "Host": "mahf.lab.example"}
        answer = client.post("/v1/jobs", files=[("files", ("s.obj", sphere_obj()))],
                             headers=headers)
        assert answer.status_code == 202
        assert answer.headers["access-control-allow-origin"] == "https://lab.example"
        assert "Location" in answer.headers["access-control-expose-headers"]
        assert client.get("/healthz").status_code == 400     # Host: localhost is not listed


def test_the_command_defaults_to_the_bound_address_and_loopback():
    from service.security import default_hosts

    assert default_hosts("127.0.0.1") == ["localhost", "127.0.0.1", "::1"]
    assert default_hosts("192.0.2.7") == ["localhost", "127.0.0.1", "::1", "192.0.2.7"]
    assert default_hosts("0.0.0.0") == ["localhost", "127.0.0.1", "::1"]


# -- 9. ASCII digits only ------------------------------------------------------------------

@pytest.mark.parametrize("name,data,message", [
    ("m.ply", "ply\nformat ascii 1.0\nelement vertex ³\nproperty float x\nend_header\n0\n",
     "PLY element line 'element vertex ³' is malformed"),
    ("m.obj", "v \u0661 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
     "OBJ line 1: a vertex needs 3 to 7 numbers"),
    ("m.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 \u0662\n",
     "OFF line 6: face index '\u0662' is out of range (0..2)"),
    ("c.xyz", "\u0663\n1 2 3\n4 5 6\n7 8 9\n", "point cloud line 1: 3 to 10 numbers expected"),
])
def test_numbers_are_ascii_digits(client, name, data, message):
    assert problem_of(client.post("/v1/filter", files=[("files", (name, data.encode()))]),
                      400) == message


# -- 10. a store locked by another process --------------------------------------------------

def test_a_locked_store_answers_503_and_keeps_no_folder(tmp_path):
    settings = Settings(data_dir=tmp_path / "d", store_wait_s=0.5)
    with LocalClient(create_app(settings)) as client:
        holder = sqlite3.connect(tmp_path / "d" / "jobs.sqlite", timeout=1)
        holder.execute("BEGIN IMMEDIATE")
        try:
            answer = client.post("/v1/jobs", files=[("files", ("s.obj", sphere_obj()))])
            assert problem_of(answer, 503).startswith("the job store cannot be written right "
                                                      "now")
            assert answer.headers["retry-after"] == "30"
            assert list((tmp_path / "d" / "jobs").iterdir()) == []
            health = client.get("/healthz")
            assert health.status_code == 503 and health.json()["store"] == "locked"
        finally:
            holder.rollback()
            holder.close()
        time.sleep(1.1)   # the health probe's answer is kept for a second
        assert client.get("/healthz").json()["store"] == "ok"
        assert client.post("/v1/jobs", files=[("files", ("s.obj", sphere_obj()))]
                           ).status_code == 202


def test_progress_does_not_wait_for_a_locked_store(tmp_path):
    """A job's progress writes give up at once while another process holds the lock (each
    waited 5 s: 6-s jobs took a minute); the job's end is recorded once it is released."""
    from service.store import PROGRESS_WAIT_S, write_progress

    settings = Settings(data_dir=tmp_path / "d")
    with LocalClient(create_app(settings)):
        database = str(tmp_path / "d" / "jobs.sqlite")
        holder = sqlite3.connect(database, timeout=1)
        holder.execute("BEGIN IMMEDIATE")
        started = time.monotonic()
        for _ in range(5):
            write_progress(database, "0" * 32, "filter", 0.5)
        assert time.monotonic() - started < 5 * PROGRESS_WAIT_S + 1
        holder.rollback()
        holder.close()


# -- 12, 13 --------------------------------------------------------------------------------

def test_features_on_a_cube_of_eight_vertices(tmp_path):
    """Every vertex of a cube is a corner: all 8 are labelled (the threshold once failed
    with numpy's 'attempt to get argmax of an empty sequence')."""
    import pymeshlab

    from pymeshlab_filters.cli import main

    ms = pymeshlab.MeshSet()
    ms.create_cube()
    ms.save_current_mesh(str(tmp_path / "cube.obj"))
    assert main(["features", str(tmp_path / "cube.obj"), "-o", str(tmp_path / "c.ply"),
                 "--no-png", "-q"]) == 0
    from plyfile import PlyData

    assert list(PlyData.read(tmp_path / "c.ply")["vertex"]["mahf_feature"]) == [1] * 8


def test_every_answer_carries_the_browser_defences(client):
    job = client.post("/v1/jobs", files=[("files", ("s.obj", sphere_obj()))]).json()
    wait_done(client, job["job_id"])
    for path in ("/", "/docs", "/redoc", "/static/page/app.js", "/healthz", "/openapi.json",
                 f"/v1/jobs/{job['job_id']}/result", "/v1/jobs/nothing"):
        answer = client.get(path)
        assert answer.headers["x-content-type-options"] == "nosniff", path
        assert answer.headers["x-frame-options"] == "DENY", path
        policy = answer.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in policy, path
        assert "http:" not in policy and "https:" not in policy, path
    page = client.get("/").headers["content-security-policy"]
    assert "script-src 'self' 'sha256-" in page and "unsafe-inline" not in page
    download = client.get(f"/v1/jobs/{job['job_id']}/result").headers
    assert "sandbox" in download["content-security-policy"]
