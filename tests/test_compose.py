"""``docker/compose.yaml`` as written: its services' commands and settings run as local
processes (no Docker engine runs here), the hosts and ports it names mapped onto loopback.
A job posted to its service completes on its two workers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml
from conftest import stop_processes
from helpers import free_port, sphere_obj

pytestmark = pytest.mark.slow
COMPOSE = Path(__file__).parents[1] / "docker" / "compose.yaml"


def test_the_compose_file_runs_as_written(tmp_path):
    services = yaml.safe_load(COMPOSE.read_text())["services"]
    assert set(services) == {"scheduler", "worker", "mahf"}
    scheduler_port, service_port = free_port(), free_port()
    places = {"tcp://scheduler:8786": f"tcp://127.0.0.1:{scheduler_port}",
              "8786": str(scheduler_port), "0.0.0.0": "127.0.0.1", "8000": str(service_port),
              "/data": str(tmp_path / "data"), "/tmp/dask": str(tmp_path / "dask")}
    bin_dir = Path(sys.executable).parent

    def start(name: str) -> subprocess.Popen:
        spec = services[name]
        command = [places.get(word, word) for word in spec["command"]]
        command[0] = str(bin_dir / command[0])   # the installed entry point
        environment = {**os.environ, **{key: places.get(value, value) for key, value in
                                        spec.get("environment", {}).items()}}
        return subprocess.Popen(command, cwd=tmp_path, env=environment,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    processes = [start("scheduler")]
    try:
        processes += [start("worker") for _ in range(services["worker"]["deploy"]["replicas"])]
        processes.append(start("mahf"))
        base = f"http://127.0.0.1:{service_port}"
        deadline = time.monotonic() + 90
        health = None
        while time.monotonic() < deadline:
            try:
                health = httpx.get(f"{base}/healthz", timeout=5).json()
                if health["cluster"]["threads"] == 2:
                    break
            except (httpx.TransportError, ValueError):
                pass
            time.sleep(0.3)
        assert health is not None and health["cluster"] == {
            "scheduler": f"tcp://127.0.0.1:{scheduler_port}", "reachable": True, "threads": 2}
        job = httpx.post(f"{base}/v1/jobs", files=[("files", ("ball.obj", sphere_obj()))],
                         data={"params": json.dumps({"t": [3]})}).json()
        for _ in range(600):
            status = httpx.get(f"{base}/v1/jobs/{job['job_id']}").json()
            if status["state"] not in ("queued", "running"):
                break
            time.sleep(0.2)
        assert status["state"] == "done", status
        assert httpx.get(f"{base}/v1/jobs/{job['job_id']}/result").status_code == 200
    finally:
        stop_processes(processes)
