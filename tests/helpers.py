"""What several test modules share: uploads (a sphere's OBJ, zips, PNG headers), the checks
of a problem+json answer and of a job's end, small meshes as MeshSets, and the real service
on loopback (from :mod:`service.local`)."""

from __future__ import annotations

import io
import struct
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pymeshlab
from conftest import grid_mesh, sphere_mesh
from PIL import Image

import pymeshlab_filters
from service.local import CHROMIUM, CHROMIUM_ARGS, free_port, start_service, stop_service

__all__ = ["BUNNY", "CHROMIUM", "CHROMIUM_ARGS", "OBJ", "free_port", "meshset", "png_header",
           "problem_of", "sphere_obj", "start_service", "stop_service", "wait_done",
           "write_textured_grid", "zip_of"]

BUNNY = ["bunny10k_textured.obj", "bunny10k_textured.mtl", "TextureDouble_A.png"]


def sphere_obj() -> bytes:
    vertices, faces = sphere_mesh(3)
    return ("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
            + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)).encode()


def problem_of(response, status: int) -> str:
    assert response.status_code == status, response.text[:500]
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["status"] == status and body["title"]
    return body["detail"]


def wait_for(condition, timeout: float, what: str, every: float = 0.2):
    """Poll ``condition()`` until it is truthy (returned), or fail naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"{what} within {timeout:g} s")


def wait_done(client, job_id: str, timeout: float = 300) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = client.get(f"/v1/jobs/{job_id}").json()
        if status["state"] in ("done", "failed", "cancelled"):
            return status
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not finish: {status}")


def zip_of(members: dict[str, bytes], links: tuple[str, ...] = ()) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            info = zipfile.ZipInfo(name)
            info.compress_type = zipfile.ZIP_DEFLATED
            if name in links:
                info.external_attr = (0o120777 << 16)
            archive.writestr(info, data)
    return buffer.getvalue()


def png_header(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk
            + struct.pack(">I", zlib.crc32(chunk)) + struct.pack(">I", 0) + b"IEND"
            + struct.pack(">I", zlib.crc32(b"IEND")))


OBJ = sphere_obj()


def meshset(vertices, faces) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    pymeshlab_filters.preprocess(ms)
    return ms


def write_textured_grid(folder: Path, texture: str = "tex.png", write_texture: bool = True
                        ) -> Path:
    """A flat 21 x 21 grid whose UVs span the unit square, with an MTL and a texture that is
    bright (230) in its top-left quadrant and dark (40) elsewhere."""
    vertices, faces = grid_mesh(21, spacing=0.05, lattice="square")
    uv = vertices[:, :2] / vertices[:, :2].max(axis=0)
    if write_texture:
        pixels = np.full((64, 64, 3), 40, np.uint8)
        pixels[:32, :32] = 230  # image rows go down: top-left is u < 0.5, v > 0.5
        Image.fromarray(pixels).save(folder / texture)
    (folder / "grid.mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {texture}\n")
    lines = ["mtllib grid.mtl", "usemtl m"]
    lines += [f"v {x} {y} {z}" for x, y, z in vertices]
    lines += [f"vt {u} {v}" for u, v in uv]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in faces]
    path = folder / "grid.obj"
    path.write_text("\n".join(lines) + "\n")
    return path
