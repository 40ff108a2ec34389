"""Queries of a :class:`.partitions.PartitionedKernel`: the paper variant's rows, the Laguerre
variant and MHW, each partition's work done where it lives.

A query's per-vertex inputs (the stacked signal, the frames) are written once to a folder
in the kernel's shared directory and read by each partition for its own vertices; only the
responses at the partitions' cores (paper: at each cluster's rows) come back. Work that
leaves its partition's trusted part is done again: a patch on a small partition of its own,
cut around it with a margin :data:`.partitions.GROWTH` times wider each round; a diffusion
on its partition rebuilt wider. Every task runs on its partition's home worker
(:mod:`.placement`); a partition whose home leaves is built again on another, and its work
submitted again.
"""

from __future__ import annotations

import functools
import os
import shutil
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import regions
from .expm import chebyshev_degree
from .parallel import profiler_paused, release_freed_memory, worker_count
from .patches import EscapedError, spatial_clusters
from .placement import HomeLostError, Homes
from .queues import run_clusters
from .spectral import CLUSTER_SIZES, DIFFUSION_ACCURACY, LOCAL_BOUND_RATIO, MAX_DIFFUSION_DEGREE


class PartitionedKernel(Protocol):
    """What the queries read of a :class:`.partitions.PartitionedKernel` (see there)."""

    n: int
    workers: Any
    homes: Homes
    box: tuple[NDArray[np.float64], float]
    centroids: NDArray[np.float64]
    label: NDArray[np.int64]
    node_part: NDArray[np.int64]
    bound: float
    cluster_size: int | None
    parts: int
    margins: list[float]
    directory: Path
    growth: float
    max_growths: int

    def choose_method(self, times: NDArray) -> str: ...
    def paper_margin(self, t_max: float) -> float: ...
    def need_rows(self, t_max: float) -> None: ...
    def need_reach(self, reach: int) -> None: ...
    def next_version(self) -> int: ...
    def part(self, index: int) -> Any: ...
    def local_nodes(self, part: int, nodes: NDArray[np.int64]) -> NDArray[np.int64] | None: ...
    def held_nodes(self, part: int) -> NDArray[np.bool_]: ...
    def extra_part(self, vertices: NDArray[np.int64], margin: float) -> int: ...
    def drop_parts(self, count: int) -> None: ...
    def rebuild(self, part: int, margin: float) -> None: ...
    def recover(self, parts: list[int]) -> None: ...

def write_query(kernel: PartitionedKernel, stacked: NDArray, normals: NDArray | None = None,
                reference: NDArray | None = None) -> str:
    """A folder of the kernel's directory holding a query's per-vertex inputs (``.npy``,
    read memory-mapped by the partitions): the stacked signal ``(N, C)``, and for the frames
    the unit normals and reference directions ``(N, 3)`` each (optional), from which each
    partition makes its own vertices' frames (:func:`.regions.frame`): the client holds no
    ``(N, 3)`` frames. An input that is a whole ``.npy`` file's map (as
    :func:`keep_input` gives) is linked to, not read and written."""
    folder = kernel.directory / f"query-{kernel.next_version()}"
    folder.mkdir()
    for name, array in (("stacked", stacked), ("normals", normals), ("reference", reference)):
        if array is None:
            continue
        target, source = folder / f"{name}.npy", _whole_file(array)
        if source is None:
            np.save(target, np.ascontiguousarray(array, np.float64))
            continue
        try:
            os.link(source, target)
        except OSError:   # (a file system without hard links)
            shutil.copyfile(source, target)
    release_freed_memory()   # the query's work starts from what the client holds
    return str(folder)


def keep_input(kernel: PartitionedKernel, array: NDArray[np.float64], owner: object
               ) -> NDArray[np.float64]:
    """``array``, a per-vertex input of the queries (such as the unit normals ``(N, 3)``), as
    a file of the kernel's folder, and its read-only map: what the client holds of it, which
    each query's folder links to instead of writing it again (:func:`write_query`). The file
    is removed with ``owner``."""
    path = kernel.directory / f"kept-{kernel.next_version()}.npy"
    np.save(path, np.ascontiguousarray(array, np.float64))
    weakref.finalize(owner, path.unlink, missing_ok=True)
    return np.load(path, mmap_mode="r")


def _whole_file(array: NDArray) -> str | None:
    """The ``.npy`` file ``array`` maps the whole of, as float64 of its shape, or None."""
    if not isinstance(array, np.memmap) or not array.filename or array.dtype != np.float64 \
            or not array.flags.c_contiguous \
            or os.path.getsize(array.filename) != array.offset + array.nbytes:
        return None
    whole = np.load(array.filename, mmap_mode="r")
    return array.filename if whole.shape == array.shape and whole.dtype == array.dtype \
        and whole.offset == array.offset else None


def end_query(kernel: PartitionedKernel, query: str) -> None:
    """A query's folder removed, and its inputs forgotten by every worker that read them
    (:func:`.regions.forget_inputs`; a worker that cannot be reached is left as it is)."""
    shutil.rmtree(query, ignore_errors=True)
    kernel.workers.run(regions.forget_inputs, on_error="ignore")


# -- the paper variant's rows ---------------------------------------------------------------

def _quiet(query: Callable) -> Callable:
    """The query run with the workers' statistical profiler paused
    (:func:`.parallel.profiler_paused`)."""
    @functools.wraps(query)
    def run(kernel: PartitionedKernel, *args: Any, **kwargs: Any) -> Any:
        with profiler_paused(kernel.workers):
            return query(kernel, *args, **kwargs)

    return run


@_quiet
def paper(kernel: PartitionedKernel, stacked: NDArray, times: NDArray, orders: list[int],
          normals: NDArray, reference: NDArray | None,
          progress: Callable[[int, int], None] | None = None) -> tuple[NDArray, str, list[float]]:
    """The paper variant's responses ``(T, K, N, C)`` in the frames of ``normals`` (unit,
    ``(N, 3)``) and ``reference`` (:func:`.frames.tangent_frames`), how the rows were
    computed and their mean support per time: the local run's clusters (cut on the nodes'
    centroids), each on the partition owning its first node; patches the partition cannot
    hold on partitions of their own."""
    method = kernel.choose_method(times)
    kernel.need_rows(float(times.max()))
    # cut on the nodes' centroids (mapped from the kernel's file while they are cut)
    clusters = spatial_clusters(kernel.centroids,
                                kernel.cluster_size or CLUSTER_SIZES.get(method, 64))
    owner = kernel.node_part[[int(cluster[0]) for cluster in clusters]]
    local = method == "chebyshev" and bounds_pay(kernel, clusters, owner, times)
    result = np.zeros((len(times), len(orders), kernel.n, stacked.shape[1]), np.complex128)
    support = np.zeros(len(times))
    query = write_query(kernel, stacked, normals, reference)
    extra = len(kernel.margins)
    try:
        done, margin = 0, kernel.paper_margin(float(times.max()))
        waves: Iterator[tuple[list[int], Any]] = iter([(list(range(len(clusters))), owner)])
        for _ in range(kernel.max_growths):
            escaped = []
            for pending, owners in waves:
                for number, vertices, values, count in run_clusters(
                        kernel, pending, clusters, owners, times, method, local, query,
                        orders, share=owners is owner):
                    if vertices is None:
                        escaped.append(number)
                        continue
                    result[:, :, vertices] = values
                    support += count
                    done += 1
                    if progress is not None:
                        progress(done, len(clusters))
                kernel.drop_parts(extra)   # a wave's partitions of their own, done with
            if not escaped:
                break
            margin *= kernel.growth
            waves = _extra_waves(kernel, clusters, escaped, margin)
        else:
            raise RuntimeError(f"{len(escaped)} patches leave every partition tried")
    finally:
        kernel.drop_parts(extra)
        end_query(kernel, query)
    return result, method, (support / kernel.n).tolist()


def _extra_waves(kernel: PartitionedKernel, clusters: list[NDArray], escaped: list[int],
                 margin: float) -> Iterator[tuple[list[int], dict[int, int]]]:
    """The ``escaped`` clusters on partitions of their own ``margin`` wide
    (:func:`_groups`), built a wave at a time, a partition a worker thread: each wave's
    clusters and their partitions, which the caller drops before the next wave is built (a
    worker holds one wave's, not every one of them)."""
    groups = _groups(kernel, clusters, escaped, margin)
    size = max(1, worker_count(kernel.workers))
    for start in range(0, len(groups), size):
        owners: dict[int, int] = {}
        for group in groups[start:start + size]:
            nodes = [clusters[number] for number in group]
            vertices = np.flatnonzero(np.isin(kernel.label, np.concatenate(nodes)))
            # a patch's ball is its cluster's spread beyond the halo: a cluster of nodes
            # scattered over a sparse part of a scan can span more than any margin grown
            index = kernel.extra_part(vertices, margin + _spread(kernel, nodes))
            owners.update(dict.fromkeys(group, index))
        yield list(owners), owners


def _spread(kernel: PartitionedKernel, nodes: list[NDArray]) -> float:
    """The largest distance of a cluster's node centroids from their mean, over ``nodes``
    (the clusters' nodes), as :func:`.patches.make_patch` measures a patch's ball."""
    centroids = kernel.centroids
    return max(float(np.sqrt(((centroids[cluster] - centroids[cluster].mean(axis=0)) ** 2)
                             .sum(axis=1).max())) for cluster in nodes)


def _groups(kernel: PartitionedKernel, clusters: list[NDArray], numbers: list[int],
            extent: float) -> list[list[int]]:
    """Escaped clusters in groups that share a partition: halved across their widest axis
    until each spans at most ``extent`` (or is one cluster), so that an extra partition is
    never much more than its patches need."""
    centroids = kernel.centroids
    centres = np.array([centroids[clusters[number]].mean(axis=0) for number in numbers])
    del centroids
    out, stack = [], [np.arange(len(numbers))]
    while stack:
        group = stack.pop()
        span = np.ptp(centres[group], axis=0)
        if len(group) == 1 or span.max() <= extent:
            out.append([numbers[a] for a in group])
            continue
        order = group[np.argsort(centres[group, int(np.argmax(span))], kind="stable")]
        stack += [order[: len(order) // 2], order[len(order) // 2:]]
    return out


def bounds_pay(kernel: PartitionedKernel, clusters: list[NDArray], owner: NDArray,
               times: NDArray) -> bool:
    """:func:`.spectral.patch_bounds_pay` on the same sample, its patches' bounds found by
    their partitions (a patch that leaves its partition on one of its own)."""
    if len(clusters) < 16:
        return False
    sample = list(range(0, len(clusters), max(1, len(clusters) // 8)))[:8]
    parts = [int(owner[number]) for number in sample]
    extra = len(kernel.margins)
    margin = kernel.paper_margin(float(times.max()))
    try:
        for _ in range(kernel.max_growths):
            rows = [kernel.local_nodes(part, clusters[number])
                    for part, number in zip(parts, sample, strict=True)]
            futures = {at: kernel.homes.submit(part, regions.patch_ratio, kernel.part(part),
                                               found, times)
                       for at, (part, found) in enumerate(zip(parts, rows, strict=True))
                       if found is not None}
            ratios, left = {}, [at for at, found in enumerate(rows) if found is None]
            try:
                for at, future in futures.items():
                    try:
                        ratios[at] = kernel.homes.result(future, parts[at])
                    except EscapedError:
                        left.append(at)
            except HomeLostError as lost:
                kernel.recover(lost.parts)   # this round again
                continue
            if not left:
                return float(np.median([ratios[at] for at in range(len(sample))])) \
                    < LOCAL_BOUND_RATIO
            margin *= kernel.growth
            for at in left:
                vertices = np.flatnonzero(np.isin(kernel.label, clusters[sample[at]]))
                parts[at] = kernel.extra_part(vertices,
                                              margin + _spread(kernel, [clusters[sample[at]]]))
        raise RuntimeError("a sampled patch leaves every partition tried")
    finally:
        kernel.drop_parts(extra)


# -- whole-signal diffusions: the Laguerre variant and MHW ----------------------------------

def diffuse(kernel: PartitionedKernel, what: str, stacked: NDArray, times: NDArray,
            orders: list[int], normals: NDArray | None, reference: NDArray | None
            ) -> list[tuple]:
    """Each partition's core values of one Chebyshev diffusion
    (:func:`.regions.diffusion_task`): exact, since a partition whose margin is shallower
    than the recursion's reach is rebuilt wider."""
    degree = chebyshev_degree(times, kernel.bound, DIFFUSION_ACCURACY)
    if degree > MAX_DIFFUSION_DEGREE:
        raise ValueError(
            f"a partitioned diffusion needs a Chebyshev degree of at most "
            f"{MAX_DIFFUSION_DEGREE} (its reach in hops); these times need {degree}: use "
            "smaller times, or run the filter in one process")
    reach = degree + (what == "mhw")
    kernel.need_reach(reach)
    query = write_query(kernel, stacked, normals, reference)
    out = []
    try:
        pending = list(range(kernel.parts))
        for _ in range(kernel.max_growths):
            futures = [(kernel.homes.submit(part, regions.diffusion_task, kernel.part(part),
                                            query, what, times, orders, kernel.box, reach),
                        part) for part in pending]
            try:
                answers = kernel.homes.results(futures)
            except HomeLostError as lost:
                kernel.recover(lost.parts)   # this round again
                continue
            shallow = []
            for part, found in zip(pending, answers, strict=True):
                if isinstance(found, int):
                    shallow.append(part)
                else:
                    out.append(found)
            if not shallow:
                return out
            for part in shallow:
                kernel.rebuild(part, kernel.margins[part] * kernel.growth)
            pending = shallow
        raise RuntimeError("a partition stays shallower than the diffusion's reach")
    finally:
        end_query(kernel, query)


@_quiet
def laguerre(kernel: PartitionedKernel, stacked: NDArray, times: NDArray, orders: list[int],
             normals: NDArray, reference: NDArray | None) -> tuple[NDArray, str]:
    """The Laguerre variant's responses ``(T, K, N, C)`` in the frames of ``normals`` and
    ``reference`` (as :func:`paper`), and how they were diffused."""
    result = np.zeros((len(times), len(orders), kernel.n, stacked.shape[1]), np.complex128)
    for vertices, values in diffuse(kernel, "laguerre", stacked, times, orders, normals,
                                    reference):
        result[:, :, vertices] = values
    degree = chebyshev_degree(times, kernel.bound, DIFFUSION_ACCURACY)
    return result, f"chebyshev diffusion (degree {degree}), partitioned"


@_quiet
def mexican_hat(kernel: PartitionedKernel, signal: ArrayLike, times: NDArray) -> NDArray:
    """``t M^-1 L H_t u`` for every time: ``(T,) + signal.shape``."""
    u = np.asarray(signal, dtype=np.float64)
    flat = u.reshape(kernel.n, -1)
    result = np.zeros((len(times), kernel.n, flat.shape[1]))
    for vertices, values in diffuse(kernel, "mhw", flat, times, [0], None, None):
        result[:, vertices] = values
    return result.reshape((len(times), *u.shape))

