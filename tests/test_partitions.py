"""The kernel partitioned over a real Dask cluster on loopback (issue 30): a scheduler and three
worker processes; every partition's operator built on its worker from its file, the whole
mesh's figures reduced from theirs, and the answers the local run's. (A worker killed in the
middle of a partitioned run: ``tests/test_dask.py``.)"""

from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import load_sample, start_dask, stop_processes
from scipy.spatial import cKDTree

from pymeshlab_filters import engine
from pymeshlab_filters.engine import regions
from pymeshlab_filters.engine.heat import HeatKernel
from pymeshlab_filters.engine.kernels import make_kernel
from pymeshlab_filters.engine.parallel import cluster, on_this_host
from pymeshlab_filters.engine.partitioned import end_query, write_query
from pymeshlab_filters.engine.partitions import PartitionedKernel

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dask_workers(tmp_path_factory):
    """A scheduler and three single-threaded workers, as separate processes."""
    address, processes = start_dask(tmp_path_factory.mktemp("dask"), workers=3)
    client = cluster(address)
    client.wait_for_workers(3, timeout=60)
    yield client, processes
    client.close()
    stop_processes(processes)


@pytest.fixture(scope="module")
def bunny():
    vertices, faces, normals = load_sample("bunny.obj")
    h = engine.mean_edge_length(vertices, faces)
    return vertices, faces, normals, h


def _close(remote, local):
    """Equal to 1e-12 of the local result's peak (measured: bit for bit)."""
    peak = np.abs(local).max()
    np.testing.assert_allclose(remote, local, rtol=0, atol=1e-12 * peak)


def test_the_partitions_give_the_local_results_of_every_route(dask_workers, bunny):
    client, _ = dask_workers
    vertices, faces, normals, h = bunny
    times = [h * h, 2 * h * h]
    local = engine.MahfSolver(vertices, faces, normals, workers=2)
    remote = engine.MahfSolver(vertices, faces, normals, workers=client, parts=4,
                               t_max=times[-1])
    kernel = remote.kernel
    assert isinstance(kernel, PartitionedKernel) and kernel.parts == 4
    # the client's copy of the mesh: the points in the kernel's folder, mapped (the solver's
    # are the kernel's), the faces at 4 bytes an index
    assert isinstance(remote.points, np.memmap) and isinstance(kernel.points, np.memmap)
    np.testing.assert_array_equal(remote.points, vertices)
    assert kernel.faces.dtype == np.int32
    np.testing.assert_array_equal(kernel.faces, faces)
    # the whole mesh's figures, reduced from the partitions', are the local run's
    assert (kernel.kind, kernel.bound, kernel.length_scale, kernel.small_mass, kernel.area) == (
        local.kernel.kind, local.kernel.bound, local.kernel.length_scale,
        local.kernel.small_mass, local.kernel.area)
    # the nodes' centroids are the local ones, read from the kernel's folder, not held: the
    # client keeps no float array of the nodes or of the vertices
    assert isinstance(kernel.centroids, np.memmap)
    np.testing.assert_array_equal(kernel.centroids, local.kernel.nodes)
    floats = [name for name, value in vars(kernel).items()
              if isinstance(value, np.ndarray) and value.dtype.kind == "f" and value.size > 3]
    assert floats == [], floats
    # partitioned for real: no partition holds the mesh, the client no operator or tree
    parts = client.gather([kernel.part(p) for p in range(kernel.parts)])
    sizes = [len(part.nodes.region.ids) for part in parts]
    assert max(sizes) < 0.8 * len(vertices) and sum(part.nodes.region.core.sum()
                                                     for part in parts) == len(vertices)
    held = [value for value in vars(kernel).values()
            for value in (value if isinstance(value, list) else [value])]
    assert not any(sp.issparse(value) or isinstance(value, cKDTree) for value in held)
    unframed = {}
    for variant in ("paper", "laguerre"):
        a = local.responses({"n": normals}, times, [1, 2], variant=variant)
        b = remote.responses({"n": normals}, times, [1, 2], variant=variant)
        for key in a:
            _close(b[key], a[key])
        unframed[variant] = a["n", times[0], 1]
    degree = engine.chebyshev_degree(np.array(times), kernel.bound, 1e-12)
    assert b.method == f"chebyshev diffusion (degree {degree}), partitioned"
    # the frames are made by the partitions from the normals (and the reference directions
    # where given): the client's solver holds no (N, 3) array but maps of the points, unit
    # normals and reference directions, files of the kernel's folder that each query's
    # folder links to
    reference = np.cross(normals, [0.3, 0.5, 0.8]) + 0.2
    framed = [engine.MahfSolver(vertices, faces, normals, frames=reference, kernel=k)
              for k in (local.kernel, kernel)]
    kept = {name: value for name, value in vars(framed[1]).items()
            if isinstance(value, np.ndarray) and value.shape == vertices.shape}
    assert sorted(kept) == ["_reference", "normals", "points"]
    assert all(isinstance(value, np.memmap) for value in kept.values())
    np.testing.assert_array_equal(kept["normals"], framed[0].normals)
    np.testing.assert_array_equal(kept["_reference"], reference)
    query = Path(write_query(kernel, normals, kept["normals"], kept["_reference"]))
    assert (query / "normals.npy").samefile(kept["normals"].filename)
    assert (query / "reference.npy").samefile(kept["_reference"].filename)
    # the signal (not a map of a whole file) is written
    assert (query / "stacked.npy").stat().st_nlink == 1
    np.testing.assert_array_equal(np.load(query / "stacked.npy"), normals)
    end_query(kernel, query)
    for axis in range(2):
        np.testing.assert_array_equal(framed[1].frames[axis], framed[0].frames[axis])
    for variant in ("paper", "laguerre"):
        a = framed[0].responses({"n": normals}, times[:1], 1, variant=variant)
        c = framed[1].responses({"n": normals}, times[:1], 1, variant=variant)
        key = ("n", times[0], 1)
        _close(c[key], a[key])
        assert not np.allclose(a[key], unframed[variant])   # the reference turned them
    kept_file = Path(kept["normals"].filename)
    del framed[1], kept
    gc.collect()
    assert not kept_file.exists()   # removed with its solver
    _close(remote.mhw(normals, times), local.mhw(normals, times))
    # the diffusion needed deeper margins than the rows: its partitions were rebuilt
    assert min(kernel.margins) >= kernel.diffusion_margin(degree + 1) > kernel.paper_margin(
        times[-1])
    # each partition's work ran on its home worker, where it was built: no worker received a
    # partition's stage from another (work stealing would have sent copies along)
    homes = [kernel.homes.home[p] for p in range(kernel.parts)]
    assert sorted(homes.count(address) for address in set(homes)) == [1, 1, 2]
    for p in range(kernel.parts):
        assert client.who_has(kernel.part(p))[kernel.part(p).key] == (homes[p],)
    received = client.run(lambda dask_worker: [str(key) for entry in
                                               dask_worker.transfer_incoming_log
                                               for key in entry["keys"]])
    stages = ("read_region", "merge_nodes", "make_part")
    assert not [key for keys in received.values() for key in keys if key.startswith(stages)]


def test_merged_nodes_and_the_robust_laplacian_partition_exactly(dask_workers):
    """The textured bunny: ``auto`` takes robust (intrinsic Delaunay, the whole mesh's
    mollification given to each partition) and its 5,051 vertices make 4,370 nodes."""
    client, _ = dask_workers
    vertices, faces, normals = load_sample("bunny10k_textured.obj")
    t = 10 * engine.mean_edge_length(vertices, faces) ** 2
    local = engine.MahfSolver(vertices, faces, normals, workers=1)
    remote = engine.MahfSolver(vertices, faces, normals, workers=client, parts=3, t_max=t)
    kernel = remote.kernel
    assert kernel.kind == local.kernel.kind == "robust"
    assert len(kernel.keys) == len(local.kernel.node_mass) == 4370
    assert kernel.bound == pytest.approx(local.kernel.bound, rel=1e-12)
    _close(remote.response(normals, t), local.response(normals, t))


def test_a_patch_that_leaves_its_partition_is_done_on_one_of_its_own(dask_workers, bunny):
    client, _ = dask_workers
    vertices, faces, normals, h = bunny
    t = 3 * h * h
    local = engine.MahfSolver(vertices, faces, normals, workers=2).response(normals, t)
    solver = engine.MahfSolver(vertices, faces, normals, workers=client, parts=3, t_max=t)
    kernel = solver.kernel
    # margins too thin for many patches: those are computed on partitions of their own
    thin = 0.5 * kernel.paper_margin(t)
    kernel.paper_margin = lambda t_max: thin
    for part in range(kernel.parts):
        kernel.rebuild(part, thin)
    made, alive = [], []   # each extra partition's margin, and how many were held before it
    extra_part = kernel.extra_part

    def counted(vertices, margin):
        made.append(margin)
        alive.append(len(kernel.margins) - kernel.parts)
        return extra_part(vertices, margin)

    kernel.extra_part = counted
    _close(solver.response(normals, t), local)
    # grown once, plus the cluster's spread (the patch's ball is its spread beyond the halo)
    assert made and thin * kernel.growth < min(made) < thin * kernel.growth + 8 * h, \
        (made, thin * kernel.growth, h)
    assert len(kernel.margins) == kernel.parts   # the extra partitions are released
    # built a wave at a time, a partition a worker thread, each wave dropped before the next
    threads = sum(client.nthreads().values())
    assert len(made) > threads and max(alive) == threads - 1, (len(made), alive)


def test_a_partition_done_early_takes_clusters_it_holds_of_another(dask_workers, bunny):
    client, _ = dask_workers
    vertices, faces, normals, h = bunny
    t = 3 * h * h
    local = engine.MahfSolver(vertices, faces, normals, workers=2).response(normals, t)
    # four partitions on three single-threaded workers: one worker is home to two, whose
    # clusters go at half the pace; the others end first and take some of them
    solver = engine.MahfSolver(vertices, faces, normals, workers=client, parts=4, t_max=t)
    homes = solver.kernel.homes.home
    assert len(set(homes.values())) == 3, homes
    _close(solver.response(normals, t), local)
    assert solver.kernel.taken > 0


def test_bad_input_is_named(dask_workers, bunny):
    client, _ = dask_workers
    vertices, faces, normals, h = bunny
    with pytest.raises(ValueError, match=r"^a partitioned kernel's kind is auto, cotan or "
                                         r"robust, not 'knn'$"):
        PartitionedKernel(vertices, faces, client=client, kind="knn")
    with pytest.raises(ValueError, match=r"^a partitioned kernel is for meshes of 2000 "
                                         r"vertices or more, got 642$"):
        PartitionedKernel(*engine_sphere(), client=client)
    kernel = PartitionedKernel(vertices, faces, client=client, parts=2)
    with pytest.raises(ValueError, match=r"^a partitioned diffusion needs a Chebyshev degree "
                                         r"of at most 1500 \(its reach in hops\); these times "
                                         r"need \d+: use smaller times"):
        kernel.mexican_hat(normals, 2e4 * h * h)
    # what is not partitioned: point clouds, small meshes, the dense oracle, given operators
    assert type(make_kernel(vertices, None, workers=client)) is HeatKernel
    assert type(make_kernel(*engine_sphere(), workers=client)) is HeatKernel
    given = engine.laplacian(vertices, faces)
    assert type(make_kernel(vertices, faces, workers=client, operator=given)) is HeatKernel
    with pytest.raises(FileNotFoundError, match="the partitions' folder must be one every "
                                                "worker sees"):
        regions.read_region("/nonexistent/part0.npz", "cotan")
    assert on_this_host("tcp://127.0.0.1:8786") and not on_this_host("tcp://192.0.2.7:8786")


def test_a_worker_lost_during_the_set_up_is_replaced_by_the_workers_left(dask_workers, bunny,
                                                                          monkeypatch):
    """The set-up's work is pinned to each partition's home: when a home dies in the middle
    (here: just before the Lanczos bound), the set-up starts again on the workers left, and
    the answers are the local run's. (Last in this module: it kills one of its workers.)"""
    client, processes = dask_workers
    vertices, faces, normals, h = bunny
    t = h * h
    local = engine.MahfSolver(vertices, faces, normals, workers=2)
    lanczos, starts = PartitionedKernel._lanczos, []

    def kill_then_bound(kernel, nodes, figures):
        if not starts:
            processes[1].kill()   # a worker: processes[0] is the scheduler
            processes[1].wait()
        starts.append(set(kernel.homes.home.values()))
        return lanczos(kernel, nodes, figures)

    monkeypatch.setattr(PartitionedKernel, "_lanczos", kill_then_bound)
    remote = engine.MahfSolver(vertices, faces, normals, workers=client, parts=3, t_max=t)
    left = set(client.scheduler_info()["workers"])
    assert len(left) == 2 and len(starts) == 2
    assert len(starts[0]) == 3 and starts[1] == left   # three homes, then the two left
    assert remote.kernel.bound == local.kernel.bound
    _close(remote.response(normals, t), local.response(normals, t))


def engine_sphere():
    from conftest import sphere_mesh

    return sphere_mesh(3)
