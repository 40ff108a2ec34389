"""The service on this machine, as the tests, the benchmarks and a developer start it: a real
server on a loopback port (its own process), and the flags a headless Chromium needs to show
its page offline (WebGL in software)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
# what a headless Chromium needs on a closed network, and WebGL in software
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
START_S = 60.0


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_service(data_dir: Path, port: int, log: Path | None = None, **settings: str
                  ) -> subprocess.Popen:
    """A real server on ``127.0.0.1:port`` once its ``/healthz`` answers 200; ``settings``
    become ``MAHF_<NAME>`` variables, and its log goes to ``log`` (else a pipe, read if it
    fails to start). It runs in a session of its own (its computations too). RuntimeError
    (with its log's end) if it does not start within :data:`START_S` seconds."""
    command = [sys.executable, "-c", "from service.main import main; main()", "--port",
               str(port), "--data-dir", str(data_dir), "--log-level", "warning"]
    environment = {**os.environ, **{f"MAHF_{k.upper()}": v for k, v in settings.items()}}
    # never a pipe nobody reads: a server whose log fills it would hang on its next line
    own_log = log is None
    if own_log:
        handle, name = tempfile.mkstemp(prefix="mahf-service-", suffix=".log")
        os.close(handle)
        log = Path(name)
    with open(log, "ab") as stream:   # kept open by the child only
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stream,
                                   env=environment, start_new_session=True)
    if own_log:
        process.own_log = log   # type: ignore[attr-defined]   (removed by stop_service)
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return process
        except httpx.TransportError:
            time.sleep(0.2)
    process.kill()
    process.wait()
    text = log.read_bytes()
    if own_log:
        log.unlink(missing_ok=True)
    raise RuntimeError(f"the service did not start: {text.decode()[-2000:]}")


def stop_service(process: subprocess.Popen, how: int = signal.SIGTERM) -> None:
    """Stop a server by ``how`` (SIGTERM: a clean stop), killing it after 30 s."""
    process.send_signal(how)
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    own_log = getattr(process, "own_log", None)
    if own_log is not None:
        own_log.unlink(missing_ok=True)
