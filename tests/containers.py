"""Docker for the tests: the engine (started here when none runs), a base image built from
Debian's own packages, and the project's image built from ``docker/Dockerfile`` on it.

No image can be pulled here, so the base of the official ``python:3.11-slim`` is replaced by
one of the same shape: Debian bookworm with python3 and its venv module, made by
``mmdebstrap`` and ``docker import``. The machine's CA bundle is added to this test base
only (pip inside a build reaches the package index only with it); the project's image adds
nothing of the machine. Both images are kept between runs, so a second run reuses Docker's
build cache.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASE = "mahf-test-base:bookworm"
IMAGE = "mahf-service:test"
CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")
BASE_DOCKERFILE = """FROM mahf-test-base:raw
COPY machine-ca.crt /usr/local/share/ca-certificates/machine-ca.crt
ENV PIP_CERT=/usr/local/share/ca-certificates/machine-ca.crt
"""


def docker(*args: str, check: bool = True, timeout: float = 600,
           **options) -> subprocess.CompletedProcess:
    """``docker args…`` (text output); RuntimeError with its stderr if it fails and
    ``check``."""
    done = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout,
                          **options)
    if check and done.returncode != 0:
        raise RuntimeError(f"docker {' '.join(args[:3])} failed: "
                           f"{(done.stderr or done.stdout)[-3000:]}")
    return done


def _engine_answers() -> bool:
    try:
        return docker("info", check=False, timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def _missing(what: str) -> None:
    """Skip (fail under CI, which installs Docker) when ``what`` is missing."""
    import pytest

    if os.environ.get("CI"):
        pytest.fail(what)
    pytest.skip(what)


@contextlib.contextmanager
def _building():
    """One build at a time on this machine (``.ci/run`` starts one before the tests)."""
    with open(Path(tempfile.gettempdir()) / "mahf-docker-build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


@contextlib.contextmanager
def engine():
    """A Docker engine that answers: the running one, or ``dockerd`` started here (and
    stopped at the end)."""
    if shutil.which("docker") is None:
        _missing("Docker is not installed (apt-get install docker.io)")
    if _engine_answers():
        yield
        return
    if shutil.which("dockerd") is None or os.geteuid() != 0:
        _missing("no Docker engine runs, and dockerd cannot be started here (root only)")
    log = open(Path(tempfile.gettempdir()) / "mahf-dockerd.log", "ab")   # noqa: SIM115
    daemon = subprocess.Popen(["dockerd"], stdout=log, stderr=log, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not _engine_answers():
            if daemon.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("dockerd did not start: see "
                                   f"{Path(tempfile.gettempdir()) / 'mahf-dockerd.log'}")
            time.sleep(0.5)
        yield
    finally:
        daemon.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            daemon.wait(timeout=30)
        log.close()


def has_image(name: str) -> bool:
    return docker("image", "inspect", name, check=False).returncode == 0


def build_base() -> str:
    """The test base image (kept once built): Debian bookworm from Debian's packages, with
    python3, its venv module and the machine's CA bundle for pip."""
    with _building():
        return _build_base()


def _build_base() -> str:
    if has_image(BASE):
        return BASE
    if shutil.which("mmdebstrap") is None:
        _missing("mmdebstrap is not installed (apt-get install mmdebstrap)")
    with tempfile.TemporaryDirectory() as folder:
        tarball = Path(folder) / "base.tar"
        done = subprocess.run(["mmdebstrap", "--variant=minbase",
                               "--include=python3,python3-venv,ca-certificates", "bookworm",
                               str(tarball)], capture_output=True, text=True, timeout=900)
        if done.returncode != 0:
            raise RuntimeError(f"mmdebstrap failed: {done.stderr[-3000:]}")
        docker("import", "--change", 'CMD ["/bin/bash"]', str(tarball), "mahf-test-base:raw")
        shutil.copy(CA_BUNDLE, Path(folder) / "machine-ca.crt")
        (Path(folder) / "Dockerfile").write_text(BASE_DOCKERFILE)
        docker("build", "-q", "-t", BASE, folder)
    return BASE


def build_image() -> str:
    """The project's image from ``docker/Dockerfile`` on the test base (Docker's cache makes
    a rebuild of unchanged sources quick)."""
    base = build_base()
    with _building():
        docker("build", "--network", "host", "--build-arg", f"BASE={base}", "-f",
               "docker/Dockerfile", "-t", IMAGE, ".", cwd=ROOT, timeout=1800)
    return IMAGE


def build_postgres() -> str:
    """compose.yaml's PostgreSQL image on the test base (its build, cached for compose)."""
    base = build_base()
    with _building():
        docker("build", "--network", "host", "--build-arg", f"BASE={base}", "-f",
               "docker/postgres.Dockerfile", "-t", "mahf-postgres", ".", cwd=ROOT,
               timeout=1800)
    return "mahf-postgres"


def image_size(name: str) -> int:
    """Bytes of an image, as ``docker image ls`` reports them."""
    return int(docker("image", "inspect", "-f", "{{.Size}}", name).stdout.strip())


def wait_healthy(container: str, timeout: float = 120) -> str:
    """The container's health once it is ``healthy`` (AssertionError if it is not within
    ``timeout`` s, with its log)."""
    deadline = time.monotonic() + timeout
    status = ""
    while time.monotonic() < deadline:
        status = docker("inspect", "-f", "{{.State.Health.Status}}", container).stdout.strip()
        if status == "healthy":
            return status
        time.sleep(0.5)
    log = docker("logs", "--tail", "40", container, check=False)
    raise AssertionError(f"{container} is {status!r}, not healthy: {log.stderr[-2000:]}")


if __name__ == "__main__":
    # ``python3 tests/containers.py``: the images built ahead of the tests (by .ci/run, with an
    # engine already running), which then find them in Docker's cache
    print(build_image(), build_postgres(), file=sys.stderr)
