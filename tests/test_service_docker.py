"""The image, built from ``docker/Dockerfile`` and run as users run it: as its own user,
healthy, a job through its port whose R² is the command line's, and results on a volume
that outlives the container (see :mod:`containers` for the engine and the base)."""

from __future__ import annotations

import io
import json
import os
import tempfile
import time
import uuid
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import SAMPLES
from containers import build_image, docker, engine, image_size, wait_healthy
from helpers import BUNNY, free_port
from plyfile import PlyData

from pymeshlab_filters.cli import main as cli

PARAMS = {"signal": "luminance", "t": [5]}
CLI_ARGS = ["--signal", "luminance", "--t", "5", "--no-png", "--quiet"]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def image():
    with engine():
        yield build_image()


def quality_of(ply: bytes) -> np.ndarray:
    return PlyData.read(io.BytesIO(ply))["vertex"]["quality"]


def run_job(base: str) -> tuple[str, bytes]:
    files = [("files", (name, (SAMPLES / name).read_bytes())) for name in BUNNY]
    response = httpx.post(f"{base}/v1/jobs", files=files, data={"params": json.dumps(PARAMS)},
                          timeout=120)
    assert response.status_code == 202, response.text
    job_id = response.json()["job_id"]
    deadline = time.monotonic() + 300
    while (state := httpx.get(f"{base}/v1/jobs/{job_id}", timeout=30).json())["state"] in (
            "queued", "running"):
        assert time.monotonic() < deadline, state
        time.sleep(0.3)
    assert state["state"] == "done", state
    result = httpx.get(f"{base}/v1/jobs/{job_id}/result", timeout=60)
    assert result.status_code == 200
    return job_id, result.content


def test_the_image_serves_jobs_as_its_own_user_and_keeps_results_on_its_volume(image,
                                                                               tmp_path):
    name, volume, port = f"mahf-{uuid.uuid4().hex[:8]}", f"mahf-data-{uuid.uuid4().hex[:8]}", \
        free_port()
    # published on loopback only; the healthcheck is the image's, run every second
    run = ["run", "-d", "--name", name, "-p", f"127.0.0.1:{port}:8000", "-v", f"{volume}:/data",
           "--health-interval", "1s", "--health-start-period", "60s", image]
    docker(*run)
    try:
        assert wait_healthy(name) == "healthy"
        assert docker("exec", name, "id", "-un").stdout.strip() == "mahf"
        assert docker("exec", name, "id", "-u").stdout.strip() == "10001"
        base = f"http://127.0.0.1:{port}"
        health = httpx.get(f"{base}/healthz", timeout=10).json()
        assert (health["status"], health["database"]) == ("ok", "sqlite")
        job_id, result = run_job(base)
        served = quality_of(result)

        # the command line inside the image: the very same numbers
        with tempfile.TemporaryDirectory() as out:
            os.chmod(out, 0o777)
            docker("run", "--rm", "-v", f"{SAMPLES}:/samples:ro", "-v", f"{out}:/out",
                   image, "mahf", f"/samples/{BUNNY[0]}", "-o", "/out/cli.ply", *CLI_ARGS)
            np.testing.assert_array_equal(served, quality_of((Path(out) / "cli.ply")
                                                             .read_bytes()))
        # and the command line here (its own numpy and scipy builds): the same to rounding
        assert cli([str(SAMPLES / BUNNY[0]), "-o", str(tmp_path / "here.ply"), *CLI_ARGS]) == 0
        here = PlyData.read(str(tmp_path / "here.ply"))["vertex"]["quality"]
        np.testing.assert_allclose(served, here, rtol=1e-7, atol=1e-12 * float(here.max()))

        # a new container on the same volume serves the result it did not compute
        docker("rm", "-f", name)
        docker(*run)
        assert wait_healthy(name) == "healthy"
        again = httpx.get(f"{base}/v1/jobs/{job_id}/result", timeout=60)
        assert again.status_code == 200 and again.content == result
    finally:
        docker("rm", "-f", name, check=False)
        docker("volume", "rm", "-f", volume, check=False)


def test_the_image_is_lean(image, capsys):
    size = image_size(image)
    with capsys.disabled():
        print(f"\nimage {image}: {size / 2**20:.0f} MiB")
    # the environment and pymeshlab's libraries, without pip's caches or the sources
    assert size < 1.6 * 2**30
    # neither the sources nor pip's cache were copied into it
    listing = docker("run", "--rm", image, "sh", "-c",
                     "ls /src 2>&1; ls ~/.cache/pip 2>&1", check=False).stdout.splitlines()
    assert len(listing) == 2 and all("No such file" in line for line in listing), listing
