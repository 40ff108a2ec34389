"""The service with ``MAHF_SCHEDULER``: its jobs on a real Dask scheduler and two worker
processes on loopback. A job's result equals the command line's; a cancelled job's task
stops, its computation with it; a worker killed mid-job does not lose the job."""

from __future__ import annotations

import io
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import SAMPLES, LocalClient, start_dask, stop_processes
from fastapi.testclient import TestClient
from helpers import wait_done
from plyfile import PlyData

from service.app import create_app
from service.cluster import PROGRESS_TOPIC
from service.config import Settings

pytestmark = pytest.mark.slow
PARAMS = {"t": [10], "signal": "normals"}


@pytest.fixture
def dask_cluster(tmp_path):
    """``(address, client, processes)``: a scheduler and two workers, and a client of it."""
    from distributed import Client

    address, processes = start_dask(tmp_path)
    client = Client(address, timeout=30, set_as_default=False)
    client.wait_for_workers(2, timeout=60)
    yield address, client, processes
    client.close()
    stop_processes(processes)


@pytest.fixture(scope="module")
def expected(tmp_path_factory) -> np.ndarray:
    """The command line's R² of the 28k bunny, on this machine."""
    from pymeshlab_filters.cli import main

    path = tmp_path_factory.mktemp("cli") / "bunny.ply"
    assert main([str(SAMPLES / "bunny.obj"), "-o", str(path), "--t", "10", "--signal",
                 "normals", "--no-png", "--quiet"]) == 0
    return PlyData.read(str(path))["vertex"]["quality"]


def service(tmp_path: Path, address: str) -> TestClient:
    return LocalClient(create_app(Settings(data_dir=tmp_path / "data", workers=2,
                                          scheduler=address)))


def submit(api: TestClient, params: dict) -> str:
    response = api.post("/v1/jobs", files=[("files", ("bunny.obj", (
        SAMPLES / "bunny.obj").read_bytes()))], data={"params": json.dumps(params)})
    assert response.status_code == 202, response.text
    return response.json()["job_id"]


def finished_quality(api: TestClient) -> tuple[str, np.ndarray]:
    """A job of :data:`PARAMS` on the bunny, run to its end: its id and its R² (the result's
    quality), the job asserted done."""
    job_id = submit(api, PARAMS)
    done = wait_done(api, job_id)
    assert done["state"] == "done", done.get("error")
    return job_id, PlyData.read(io.BytesIO(api.get(f"/v1/jobs/{job_id}/result").content))[
        "vertex"]["quality"]


def wait_progress(api: TestClient, job_id: str, above: float, timeout: float = 120) -> dict:
    """The job's status once it is filtering past ``above``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = api.get(f"/v1/jobs/{job_id}").json()
        if status["state"] != "running" and status["state"] != "queued":
            raise AssertionError(f"the job ended first: {status}")
        if status["stage"] == "filter" and status["progress"] > above:
            return status
        time.sleep(0.05)
    raise AssertionError(f"no progress past {above}: {status}")


def computations(job_id: str) -> list[int]:
    """Pids of the job's computations (``python -m service.cluster .../mahf-<id>-...``)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                command = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"service.cluster" in command and any(f"mahf-{job_id}-".encode() in part
                                                     for part in command):
                found.append(int(entry.name))
    return found


def test_a_job_runs_on_the_cluster_with_the_local_result(dask_cluster, expected, tmp_path):
    address, client, _ = dask_cluster
    with service(tmp_path, address) as api:
        health = api.get("/healthz").json()
        assert health["cluster"] == {"scheduler": address, "reachable": True, "threads": 2}
        job_id, quality = finished_quality(api)
    np.testing.assert_allclose(quality, expected, rtol=1e-9, atol=1e-15)
    # it ran on a worker: the worker told its progress
    events = [message for _, message in client.get_events(PROGRESS_TOPIC)]
    assert any(m["job"] == job_id and m["stage"] == "filter" for m in events)


def test_cancelling_a_cluster_job_stops_its_task(dask_cluster, tmp_path):
    _, client, _ = dask_cluster
    with service(tmp_path, dask_cluster[0]) as api:
        job_id = submit(api, {**PARAMS, "t": [30]})
        wait_progress(api, job_id, 0.0)
        assert computations(job_id)   # the computation and its patch processes
        cancelled = api.delete(f"/v1/jobs/{job_id}")
        assert cancelled.status_code == 200 and cancelled.json()["state"] == "cancelled"
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (
                computations(job_id) or
                any(client.run(lambda dask_worker: len(dask_worker.state.executing)).values())):
            time.sleep(0.1)
        assert computations(job_id) == []
        assert set(client.run(lambda dask_worker: len(dask_worker.state.executing)).values()) \
            == {0}
        assert api.get("/healthz").json()["running"] == 0


def test_a_worker_lost_mid_job_is_retried_on_the_other(dask_cluster, expected, tmp_path):
    _, client, processes = dask_cluster
    with service(tmp_path, dask_cluster[0]) as api:
        job_id = submit(api, PARAMS)
        wait_progress(api, job_id, 0.1)
        (busy,) = [address for address, keys in client.processing().items() if keys]
        pid = client.run(os.getpid, workers=[busy])[busy]
        (victim,) = [p for p in processes if p.pid == pid]
        victim.send_signal(signal.SIGKILL)
        assert victim.wait(timeout=10) == -signal.SIGKILL
        done = wait_done(api, job_id)
        assert done["state"] == "done", done.get("error")
        quality = PlyData.read(io.BytesIO(api.get(f"/v1/jobs/{job_id}/result").content))[
            "vertex"]["quality"]
    np.testing.assert_allclose(quality, expected, rtol=1e-9, atol=1e-15)
    # the killed worker's computation went with it
    deadline = time.monotonic() + 10
    while computations(job_id) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert computations(job_id) == []


def test_no_scheduler_at_the_address_fails_the_job_with_the_reason(tmp_path):
    from helpers import free_port

    address = f"tcp://127.0.0.1:{free_port()}"
    with service(tmp_path, address) as api:
        health = api.get("/healthz").json()
        assert health["cluster"] == {"scheduler": address, "reachable": False, "threads": 0}
        done = wait_done(api, submit(api, PARAMS), timeout=120)
    assert done["state"] == "failed"
    assert done["error"].startswith(f"no Dask scheduler answers at {address}")


def test_with_a_shared_folder_a_job_is_partitioned_over_the_workers(dask_cluster, expected,
                                                                    tmp_path):
    """``MAHF_PARTITIONS_DIR``: the job runs on the service's machine as the cluster's client;
    the workers get its partitions' paths (never the mesh) and build their operators there;
    the result is the command line's."""
    from distributed import get_task_stream

    address, client, _ = dask_cluster
    shared = tmp_path / "shared"
    shared.mkdir()
    settings = Settings(data_dir=tmp_path / "data", workers=2, scheduler=address,
                        partitions_dir=shared)
    with get_task_stream(client=client) as stream, LocalClient(create_app(settings)) as api:
        assert api.get("/healthz").json()["cluster"]["reachable"] is True
        _, quality = finished_quality(api)
    np.testing.assert_allclose(quality, expected, rtol=1e-9, atol=1e-15)
    names = {task["key"].split("-")[0] for task in stream.data}
    assert {"read_region", "merge_nodes", "make_part", "paper_task"} <= names
    assert "run_job" not in names   # not one task holding the job
    assert list(shared.iterdir()) == []   # the partitions' files went with the job
