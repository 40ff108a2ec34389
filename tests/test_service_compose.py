"""``docker/compose.yaml`` brought up for real with Debian's ``docker-compose``: PostgreSQL
(built on the tests' Debian base), two API replicas, the Dask scheduler and two workers. A
job through each replica; then a worker container and a replica container killed while jobs
run, and every job still ends, served by the replica that is left."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import time

import httpx
import pytest
from containers import ROOT, build_base, docker, engine
from helpers import free_port, sphere_obj, wait_for

pytestmark = pytest.mark.slow
COMPOSE = ROOT / "docker" / "compose.yaml"
PARAMS = json.dumps({"t": [3]})


class Compose:
    """``docker-compose -f docker/compose.yaml -p PROJECT …`` with the test's settings."""

    def __init__(self, project: str, environment: dict[str, str]) -> None:
        program = shutil.which("docker-compose")
        if program is None:
            if os.environ.get("CI"):
                pytest.fail("docker-compose is not installed (apt-get install docker-compose)")
            pytest.skip("docker-compose is not installed (apt-get install docker-compose)")
        self.command = [program, "-f", str(COMPOSE), "-p", project]
        self.environment = {**os.environ, **environment}

    def __call__(self, *args: str, timeout: float = 1800) -> str:
        done = subprocess.run([*self.command, *args], capture_output=True, text=True,
                              env=self.environment, cwd=ROOT, timeout=timeout)
        if done.returncode != 0:
            raise RuntimeError(f"docker-compose {' '.join(args)} failed: {done.stderr[-3000:]}")
        return done.stdout

    def containers(self, service: str) -> list[str]:
        return self("ps", "-q", service).split()


def healthy(base: str) -> dict | None:
    try:
        response = httpx.get(f"{base}/healthz", timeout=5)
    except httpx.TransportError:
        return None
    health = response.json() if response.status_code == 200 else None
    ready = health and health["database"] == "postgresql" and health["cluster"] and \
        health["cluster"]["threads"] == 2
    return health if ready else None


def submit(base: str) -> str:
    response = httpx.post(f"{base}/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                          data={"params": PARAMS}, timeout=60)
    assert response.status_code == 202, response.text
    return response.json()["job_id"]


def ended(base: str, job_id: str) -> dict | None:
    try:
        state = httpx.get(f"{base}/v1/jobs/{job_id}", timeout=10).json()
    except httpx.TransportError:
        return None
    return state if state["state"] in ("done", "failed", "cancelled") else None


def test_compose_up_two_replicas_survive_a_killed_worker_and_a_killed_replica():
    with engine():
        base_image = build_base()
        ports = free_port(), free_port()
        compose = Compose(f"mahftest{secrets.token_hex(3)}", {
            "MAHF_PYTHON_BASE": base_image, "MAHF_DEBIAN_BASE": base_image,
            "POSTGRES_PASSWORD": secrets.token_hex(12), "MAHF_LEASE_S": "8",
            "MAHF_HEARTBEAT_S": "1",
            "MAHF_API1_PORT": str(ports[0]), "MAHF_API2_PORT": str(ports[1])})
        bases = [f"http://127.0.0.1:{port}" for port in ports]
        clock = time.monotonic()
        try:
            compose("build")
            built = time.monotonic()
            compose("up", "-d")
            assert len(compose.containers("worker")) == 2
            for base in bases:
                wait_for(lambda base=base: healthy(base), 180, f"{base} healthy on PostgreSQL "
                         "and the cluster's two workers")
            up = time.monotonic()
            # a job through each replica; each result served by the other one too
            first = [submit(base) for base in bases]
            for job_id in first:
                state = wait_for(lambda j=job_id: ended(bases[0], j), 300, "a job ending")
                assert state["state"] == "done", state
                for base in bases:
                    result = httpx.get(f"{base}/v1/jobs/{job_id}/result", timeout=30)
                    assert result.status_code == 200 and result.content.startswith(b"ply")
            # jobs running while a worker and a replica are killed
            jobs = [submit(bases[i % 2]) for i in range(6)]
            wait_for(lambda: any(httpx.get(f"{bases[0]}/v1/jobs/{j}", timeout=10)
                                 .json()["state"] == "running" for j in jobs), 120,
                     "a job running", every=0.1)
            docker("kill", compose.containers("worker")[0])
            docker("kill", compose.containers("api1")[0])
            started = time.monotonic()
            finals = [wait_for(lambda j=job_id: ended(bases[1], j), 300, "every job ending")
                      for job_id in jobs]
            assert [f["state"] for f in finals] == ["done"] * 6, finals
            print(f"\ncompose: built in {built - clock:.0f} s, up and healthy in "
                  f"{up - built:.0f} s, 6 jobs ended {time.monotonic() - started:.0f} s after "
                  "the kills")
            for job_id in jobs:
                result = httpx.get(f"{bases[1]}/v1/jobs/{job_id}/result", timeout=30)
                assert result.status_code == 200
        except BaseException:   # what the containers said, for the failure's report
            for service in ("api1", "api2", "worker"):
                print(compose("logs", "--no-color", "--tail", "15", service, timeout=120))
            for base in bases:
                print(base, httpx.get(f"{base}/healthz", timeout=10).text)
            raise
        finally:
            compose("down", "-v", "--remove-orphans", timeout=300)
