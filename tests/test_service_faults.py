"""The service under fire: schema fuzzing, killed workers, full disks, dropped clients, load."""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from conftest import SAMPLES, LocalClient
from helpers import free_port, problem_of, sphere_obj, start_service, stop_service

from service import receive
from service.app import create_app
from service.config import Settings

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def server(tmp_path):
    port = free_port()
    process = start_service(tmp_path / "data", port)
    yield f"http://127.0.0.1:{port}", tmp_path / "data"
    stop_service(process)


def wait(base: str, job_id: str, states=("done", "failed", "cancelled"), timeout=300) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = httpx.get(f"{base}/v1/jobs/{job_id}", timeout=10).json()
        if status["state"] in states:
            return status
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} stuck: {status}")


def test_schema_fuzzing_finds_no_server_error(server):
    base, _ = server
    st = Path(sys.executable).with_name("st")
    command = [str(st) if st.exists() else "st", "run", str(ROOT / "openapi" / "openapi.json"),
               "--url", base, "-n", "15", "-c", "not_a_server_error", "--request-timeout", "60",
               "--seed", "20261212"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:]
    assert " passed" in out.stdout and "failed" not in out.stdout.split("SUMMARY")[-1]


def test_a_killed_worker_fails_its_job_and_the_pool_recovers(server):
    base, _ = server
    data = (SAMPLES / "bunny.obj").read_bytes()
    job = httpx.post(f"{base}/v1/jobs", files=[("files", ("bunny.obj", data))],
                     data={"params": '{"t": [30]}'}).json()
    running = wait(base, job["job_id"], states=("running",))
    time.sleep(1.0)
    import sqlite3

    database = sqlite3.connect(str(server[1] / "jobs.sqlite"))
    pid = database.execute("SELECT pid FROM jobs WHERE id = ?", (job["job_id"],)).fetchone()[0]
    assert running["state"] == "running" and pid
    os.kill(pid, signal.SIGKILL)
    failed = wait(base, job["job_id"])
    assert failed["state"] == "failed"
    assert "worker process died (signal 9)" in failed["error"]
    # the pool has its slot back: the next job runs to the end
    after = httpx.post(f"{base}/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                       data={"params": '{"t": [3]}'}).json()
    assert wait(base, after["job_id"])["state"] == "done"


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS])
def test_full_or_read_only_disk_is_503_and_leaves_nothing(tmp_path, monkeypatch, code):
    def broken(*args, **kwargs):
        raise OSError(code, os.strerror(code))

    with LocalClient(create_app(Settings(data_dir=tmp_path / "d"))) as client:
        before = client.post("/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))]).json()
        monkeypatch.setattr(receive, "open", broken, raising=False)
        for path in ("/v1/filter", "/v1/jobs"):
            response = client.post(path, files=[("files", ("ball.obj", sphere_obj()))])
            detail = problem_of(response, 503)
            assert "disk is full or read-only" in detail
            assert response.headers["retry-after"] == "60"
        assert list((tmp_path / "d" / "tmp").iterdir()) == []
        assert [p.name for p in (tmp_path / "d" / "jobs").iterdir()] == [before["job_id"]]
        monkeypatch.undo()
        assert client.get(f"/v1/jobs/{before['job_id']}").status_code == 200


def test_a_client_that_disconnects_mid_upload_leaves_nothing(server):
    base, data_dir = server
    port = int(base.rsplit(":", 1)[1])
    boundary = "mahfboundary"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"files\"; "
            f"filename=\"big.obj\"\r\nContent-Type: application/octet-stream\r\n\r\n").encode()
    with socket.create_connection(("127.0.0.1", port)) as connection:
        connection.sendall(
            f"POST /v1/filter HTTP/1.1\r\nHost: localhost\r\nContent-Type: multipart/form-data; "
            f"boundary={boundary}\r\nContent-Length: 50000000\r\n\r\n".encode() + head
            + b"v 0 0 0\n" * 100000)
    time.sleep(1.0)
    assert httpx.get(f"{base}/healthz").status_code == 200
    assert list((data_dir / "tmp").iterdir()) == []
    response = httpx.post(f"{base}/v1/filter", files=[("files", ("ball.obj", sphere_obj()))],
                          data={"params": '{"t": [3]}'}, timeout=120)
    assert response.status_code == 200


PROBE = """
import json, sys, time, os, httpx
url, stop = sys.argv[1], sys.argv[2]
seconds = []
with httpx.Client(timeout=10) as client:
    while not os.path.exists(stop):
        started = time.perf_counter()
        assert client.get(url).status_code == 200
        seconds.append(time.perf_counter() - started)
        time.sleep(0.05)
print(json.dumps(seconds))
"""


@pytest.mark.slow
def test_load_fifty_jobs_and_polls_with_a_responsive_health_check(server, capsys, tmp_path):
    base, _ = server
    mesh = sphere_obj()
    # the probe runs in a process of its own, so that the load's threads here do not delay it
    stop_file = tmp_path / "stop"
    probe = subprocess.Popen([sys.executable, "-c", PROBE, f"{base}/healthz", str(stop_file)],
                             stdout=subprocess.PIPE, text=True)

    def submit(_: int) -> str:
        with httpx.Client(timeout=60) as client:
            response = client.post(f"{base}/v1/jobs", files=[("files", ("ball.obj", mesh))],
                                   data={"params": '{"t": [2], "method": "exact"}'})
            assert response.status_code == 202, response.text
            return response.json()["job_id"]

    started = time.perf_counter()
    try:
        with ThreadPoolExecutor(16) as pool:
            ids = list(pool.map(submit, range(50)))
            polls = list(pool.map(lambda i: httpx.get(f"{base}/v1/jobs/{ids[i % 50]}",
                                                      timeout=30).status_code, range(200)))
        assert polls.count(200) == 200
        finals = [wait(base, job_id) for job_id in ids]
    finally:
        stop_file.touch()
        health = json.loads(probe.communicate(timeout=60)[0])
    elapsed = time.perf_counter() - started
    assert [f["state"] for f in finals] == ["done"] * 50
    result = httpx.get(f"{base}/v1/jobs/{ids[0]}/result")
    assert result.status_code == 200 and result.content.startswith(b"ply")
    latency = sorted(health)
    p50 = statistics.median(latency) * 1000
    p99 = latency[int(0.99 * (len(latency) - 1))] * 1000
    with capsys.disabled():
        print(f"\nload: 50 jobs + 200 polls in {elapsed:.1f} s = {50 / elapsed:.2f} jobs/s; "
              f"/healthz p50 {p50:.1f} ms, p99 {p99:.1f} ms, max {latency[-1] * 1000:.1f} ms "
              f"over {len(latency)} probes")
    # it answers while 50 jobs run (the figures go to the README): a loop blocked by a job
    # would hold many probes for the job's length; one slow probe is the shared machine
    assert p99 < 500 and latency[-1] < 3.0
