"""The kernel on a real Dask cluster on loopback: a scheduler and two worker processes
(``dask scheduler`` / ``dask worker``), the mesh partitioned over them, the same result as the
local processes, and a worker killed in the middle of a run."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest
from conftest import load_sample, sphere_mesh, start_dask, stop_processes
from helpers import free_port
from plyfile import PlyData

from pymeshlab_filters import engine
from pymeshlab_filters.cli import main
from pymeshlab_filters.engine.parallel import cluster, profiler_paused

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """A scheduler and two single-threaded workers, as separate processes."""
    address, processes = start_dask(tmp_path_factory.mktemp("dask"))
    client = cluster(address)
    client.wait_for_workers(2, timeout=60)
    yield address, client, processes
    client.close()
    stop_processes(processes)


@pytest.fixture(scope="module")
def bunny():
    vertices, faces, normals = load_sample("bunny.obj")
    t = 10 * engine.mean_edge_length(vertices, faces) ** 2
    local = engine.MahfSolver(vertices, faces, normals, workers=2).responses(
        {"n": normals}, t, 1)["n", t, 1]
    return vertices, faces, normals, t, local


def profilers(client) -> list[bool]:
    """Whether each worker's statistical profiler runs."""
    def running(dask_worker) -> bool:   # nested: sent by value (the workers lack this module)
        return dask_worker.periodic_callbacks["profile"].is_running()

    return sorted(client.run(running).values())


def inputs_held(client) -> list[int]:
    """How many queries' inputs each worker keeps."""
    def held() -> int:
        from pymeshlab_filters.engine import regions

        return regions._inputs.cache_info().currsize

    return sorted(client.run(held).values())


def test_the_cluster_gives_the_local_result(scheduler, bunny):
    _, client, _ = scheduler
    vertices, faces, normals, t, local = bunny
    done, seen = [], []

    def progress(k: int, total: int) -> None:
        done.append((k, total))
        if k == total // 2:
            seen.append((profilers(client), inputs_held(client)))

    solver = engine.MahfSolver(vertices, faces, normals, workers=client)
    remote = solver.responses({"n": normals}, t, 1, progress=progress)["n", t, 1]
    assert len(vertices) == 28088
    np.testing.assert_allclose(remote, local, rtol=0, atol=1e-12)
    assert done[-1][0] == done[-1][1] > 100   # progress as today, patch by patch
    # the workers' profiler stopped while the patches ran, running again after; each
    # worker read its partition's inputs of the query, and forgot them once it was over
    assert seen == [([False, False], [1, 1])]
    assert profilers(client) == [True, True]
    assert inputs_held(client) == [0, 0]


def test_the_profiler_pauses_count_nested_and_shared_blocks(scheduler):
    _, client, _ = scheduler
    assert profilers(client) == [True, True]
    with profiler_paused(client):
        with profiler_paused(client):   # another query, or another client's
            assert profilers(client) == [False, False]
        assert profilers(client) == [False, False]   # the first holds it
    assert profilers(client) == [True, True]


def test_the_laguerre_variant_runs_partition_wise_on_the_cluster(scheduler, bunny):
    """No worker diffuses the whole mesh: each diffuses its partition, whose margin is deeper
    than the recursion's reach, so its core's values are the local whole-mesh diffusion's."""
    _, client, _ = scheduler
    vertices, faces, normals, t, _ = bunny
    t = 0.3 * t   # 3 h²: partitions smaller than the 28k bunny
    local = engine.MahfSolver(vertices, faces, normals, workers=2).responses(
        {"n": normals}, t, [1, 2], variant="laguerre")
    remote = engine.MahfSolver(vertices, faces, normals, workers=client).responses(
        {"n": normals}, t, [1, 2], variant="laguerre")
    assert remote.method.endswith(", partitioned") and "partition" not in local.method
    for k in (1, 2):
        peak = np.abs(local["n", t, k]).max()
        assert np.abs(remote["n", t, k] - local["n", t, k]).max() <= 1e-12 * peak


def test_a_worker_killed_in_the_middle_leaves_the_result_whole(scheduler, bunny):
    _, client, processes = scheduler
    vertices, faces, normals, t, local = bunny
    killed = threading.Event()

    def progress(done: int, total: int) -> None:
        if done >= total // 5 and not killed.is_set():
            killed.set()
            processes[1].send_signal(signal.SIGKILL)  # one of the two workers

    solver = engine.MahfSolver(vertices, faces, normals, workers=client)
    kernel, recovered = solver.kernel, []
    recover = kernel.recover
    kernel.recover = lambda parts: recovered.append(parts) or recover(parts)
    remote = solver.responses({"n": normals}, t, 1, progress=progress)["n", t, 1]
    assert killed.is_set() and processes[1].wait(timeout=10) == -signal.SIGKILL
    np.testing.assert_allclose(remote, local, rtol=0, atol=1e-12)
    # the cluster goes on with the worker left, which now holds every partition: the dead
    # worker's were built again there from their files
    left = list(client.scheduler_info()["workers"])
    assert len(left) == 1 and len(recovered) == 1 and len(recovered[0]) == 1
    assert {kernel.homes.home[p] for p in range(kernel.parts)} == set(left)
    assert all(set(client.who_has(kernel.part(p))[kernel.part(p).key]) == set(left)
               for p in range(kernel.parts))


def test_the_command_runs_on_a_scheduler(scheduler, tmp_path, capsys):
    address, _, _ = scheduler
    vertices, faces = sphere_mesh(3)
    source = tmp_path / "sphere.obj"
    source.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
                      + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    for name, extra in (("local.ply", []), ("cluster.ply", ["--scheduler", address])):
        assert main([str(source), "-o", str(tmp_path / name), "--no-png", "--json", "--t", "3",
                     *extra]) == 0
        json.loads(capsys.readouterr().out)
    a, b = (PlyData.read(str(tmp_path / name))["vertex"]["quality"]
            for name in ("local.ply", "cluster.ply"))
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    assert main([str(source), "--scheduler", address, "--workers", "2"]) == 2   # usage
    assert capsys.readouterr().err.strip() == (
        "mahf: error: --workers and --scheduler exclude each other: a cluster has its own "
        "workers")


def test_a_result_lost_with_its_home_after_the_task_was_done_is_home_lost(tmp_path,
                                                                          monkeypatch):
    """A task done on its home, whose worker is killed before the result is fetched: Dask
    computes the key again, where only the dead home may run it. Fetching it waited for
    ever (the killed-worker test above hung that way once in a CI run); now the fetch is
    timed and the wait goes back to watching the home, which has gone."""
    import pymeshlab_filters.engine.placement as placement

    monkeypatch.setattr(placement, "RESULT_S", 1.0)
    address, processes = start_dask(tmp_path)
    client = cluster(address)
    try:
        client.wait_for_workers(2, timeout=60)
        homes = placement.Homes(client)
        home = homes.place(0)
        future = homes.submit(0, np.ones, 1_000_000)
        while not future.done():
            time.sleep(0.05)
        pid = client.run(os.getpid, workers=[home])[home]
        worker = next(process for process in processes[1:] if process.pid == pid)
        outcome: list = []

        def fetch() -> None:
            try:
                outcome.append(homes.result(future, 0))
            except Exception as error:   # what the caller would see
                outcome.append(error)

        thread = threading.Thread(target=fetch, daemon=True)
        worker.send_signal(signal.SIGKILL)   # the fetch starts while the task is still done
        thread.start()
        worker.wait(timeout=10)
        thread.join(timeout=60)
        assert not thread.is_alive(), "the fetch of a lost result still waits"
        assert isinstance(outcome[0], placement.HomeLostError) and outcome[0].parts == [0]
    finally:
        client.close()
        stop_processes(processes)


def test_no_scheduler_at_the_address_is_one_clear_error():
    port = free_port()
    started = time.monotonic()
    with pytest.raises(ValueError, match=rf"^no Dask scheduler answers at tcp://127.0.0.1:{port}"):
        cluster(f"tcp://127.0.0.1:{port}")
    assert time.monotonic() - started < 30


@pytest.mark.skipif(engine.parallel._malloc_trim() is None,
                    reason="glibc's malloc_trim only (musl, macOS: a no-op)")
def test_freed_memory_held_by_the_allocator_is_given_back():
    """What a cluster's client calls between its set-up's phases: 3,000 arrays of 64 kB
    (below glibc's mmap threshold, so on its heap), nine in ten freed, leave about 170 MB
    resident that free() does not return; ``release_freed_memory`` returns most of it."""
    from pathlib import Path

    from pymeshlab_filters.engine.parallel import release_freed_memory

    def resident_mb() -> float:
        return int(Path("/proc/self/statm").read_text().split()[1]) * 4096 / 2**20

    release_freed_memory()
    before = resident_mb()
    arrays = [np.ones(8000) for _ in range(3000)]
    kept = arrays[::10]
    del arrays
    held = resident_mb()
    assert held - before > 120
    release_freed_memory()
    assert held - resident_mb() > 100
    assert len(kept) == 300
