"""Shared fixtures: seeded generators, generated meshes and pymeshlab's bundled meshes."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pymeshlab
import pytest

from pymeshlab_filters.samples import SAMPLES, near_duplicates  # noqa: F401  (shared)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261212)


def grid_mesh(n: int, spacing: float = 1.0, *, lattice: str = "triangular"
              ) -> tuple[np.ndarray, np.ndarray]:
    """A flat ``n x n`` vertex grid in the z = 0 plane.

    ``"triangular"``: equilateral triangles of side ``spacing`` (odd rows shifted by half a
    step), valence 6 everywhere inside: the most isotropic lattice. ``"square"``: squares cut
    along one diagonal. Returns ``(vertices (n*n, 3), faces)``.
    """
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    if lattice == "triangular":
        x = (j + 0.5 * (i % 2)) * spacing
        y = i * spacing * np.sqrt(3) / 2
    else:
        x, y = j * spacing, i * spacing
    vertices = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1).astype(float)
    faces = []
    for r in range(n - 1):
        for c in range(n - 1):
            a, b, d, e = r * n + c, r * n + c + 1, (r + 1) * n + c, (r + 1) * n + c + 1
            if lattice == "triangular" and r % 2 == 1:
                faces += [(a, b, e), (a, e, d)]
            else:
                faces += [(a, b, d), (b, e, d)]
    return vertices, np.array(faces)


def sphere_mesh(subdiv: int = 4, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere from pymeshlab, vertices on the sphere of ``radius``."""
    ms = pymeshlab.MeshSet()
    ms.create_sphere(radius=radius, subdiv=subdiv)
    mesh = ms.current_mesh()
    vertices = mesh.vertex_matrix().copy()
    vertices *= radius / np.linalg.norm(vertices, axis=1, keepdims=True)
    return vertices, mesh.face_matrix().copy()


def load_sample(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A bundled mesh, unreferenced vertices removed, with angle-weighted vertex normals."""
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(SAMPLES / name))
    ms.meshing_remove_unreferenced_vertices()
    ms.compute_normal_per_vertex(weightmode="By Angle")
    mesh = ms.current_mesh()
    return (mesh.vertex_matrix().copy(), mesh.face_matrix().copy(),
            mesh.vertex_normal_matrix().copy())


@pytest.fixture(scope="session")
def sphere() -> tuple[np.ndarray, np.ndarray]:
    return sphere_mesh(4)


@pytest.fixture(scope="session")
def small_sphere() -> tuple[np.ndarray, np.ndarray]:
    return sphere_mesh(3)


def LocalClient(app, **options):  # noqa: N802 (a TestClient, named as one)
    """A TestClient that sends ``Host: localhost``: the service answers loopback names only
    (``MAHF_ALLOWED_HOSTS``), not TestClient's own ``testserver``."""
    from fastapi.testclient import TestClient

    return TestClient(app, base_url="http://localhost", **options)


@pytest.fixture
def client(tmp_path):
    """The service in-process (TestClient), with its data dir as ``client.data_dir``."""

    from service.app import create_app
    from service.config import Settings

    settings = Settings(data_dir=tmp_path / "data", workers=2, sync_time_limit_s=300)
    with LocalClient(create_app(settings)) as test_client:
        test_client.data_dir = settings.data_dir
        yield test_client


def start_dask(folder: Path, workers: int = 2) -> tuple[str, list[subprocess.Popen]]:
    """A real Dask scheduler and ``workers`` single-threaded workers (``dask scheduler``,
    ``dask worker --no-nanny``) on loopback, as processes: ``(address, [scheduler,
    workers...])``. Stop them with :func:`stop_processes`."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).parent / "dask")
    processes = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port",
                                   str(port), "--no-dashboard"], cwd=folder,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    for _ in range(workers):
        processes.append(subprocess.Popen(
            [dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--no-nanny",
             "--local-directory", str(folder)], cwd=folder, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL))
    return address, processes


def stop_processes(processes: list[subprocess.Popen]) -> None:
    """Kill and reap processes."""
    for process in processes:
        process.kill()
        process.wait()
