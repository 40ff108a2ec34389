"""The one seam through which patch work is spread over processes, or over a cluster.

``map_patches(function, context, items, workers)`` yields ``function(context, item)`` for each
item, in order. ``workers`` is a number of local processes, forked so that they inherit
``context`` (no copy of the mesh is sent) and run single-threaded BLAS; or a
``distributed.Client`` of a Dask cluster, to which ``context`` is sent once (scattered to every
worker) and the items as tasks, a bounded number in flight, so that the client holds only
the results not yet yielded. A task lost with its worker is run again by Dask.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TYPE_CHECKING, Any, TypeAlias, TypeVar

from mahf.processes import die_with_parent, usable_cores

if TYPE_CHECKING:
    import distributed

Item = TypeVar("Item")
Result = TypeVar("Result")

_CONTEXT: dict[str, Any] = {}
# a cluster's work is cut into about this many tasks per worker thread (patches per task
# follow): fewer round trips to the scheduler, still a balanced load
TASKS_PER_THREAD = 8


# local processes (None: the usable cores), or a Dask cluster's client
Workers: TypeAlias = "int | distributed.Client | None"


def is_client(workers: Any) -> bool:
    """Whether ``workers`` is a Dask ``distributed.Client`` (anything that scatters and
    submits)."""
    return hasattr(workers, "scatter") and hasattr(workers, "submit")


def worker_count(workers: Workers) -> int:
    """Processes (or cluster threads) the work is spread over."""
    if workers is None:
        return default_workers()
    if is_client(workers):
        return max(1, sum(workers.nthreads().values()))
    return int(workers)


@functools.lru_cache(maxsize=4)
def cluster(address: str) -> Any:
    """A ``distributed.Client`` of the Dask scheduler at ``address`` (``tcp://host:8786``),
    one per address for the process's life.

    Raises ValueError naming the address when the scheduler does not answer within 10 s.
    """
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("a Dask scheduler needs the distributed package: pip install "
                         "'pymeshlab-mahf[dask]'") from None
    try:
        return Client(address, timeout=10, set_as_default=False)
    except OSError as error:
        raise ValueError(f"no Dask scheduler answers at {address}: {error}") from None


def executor(workers: Workers, scheduler: str | None,
             names: tuple[str, str] = ("workers", "scheduler")) -> Workers:
    """``workers``, or the client of the Dask cluster at ``scheduler``: the two exclude each
    other (ValueError naming them as ``names``: a cluster has its own workers)."""
    if scheduler is None:
        return workers
    if workers is not None:
        raise ValueError(f"{names[0]} and {names[1]} exclude each other: a cluster has its "
                         "own workers")
    return cluster(scheduler)


def on_this_host(address: str) -> bool:
    """Whether a worker's address (``tcp://host:port``) is on this machine."""
    host = address.split("://", 1)[-1].rsplit(":", 1)[0].strip("[]")
    if address.startswith("inproc://") or host in ("localhost", "::1") or \
            host.startswith("127."):
        return True
    try:
        names = {socket.gethostname(), socket.getfqdn(),
                 *socket.gethostbyname_ex(socket.gethostname())[2]}
    except OSError:
        names = {socket.gethostname()}
    return host in names


def default_workers() -> int:
    """Worker processes to use: the cores this process may use
    (:func:`mahf.processes.usable_cores`)."""
    return usable_cores()


def can_fork() -> bool:
    """Whether local workers can be forked (they inherit the work's context): not on Windows."""
    return "fork" in multiprocessing.get_all_start_methods()




def _initialize(function: Callable, context: Any, parent: int) -> None:
    from threadpoolctl import threadpool_limits

    die_with_parent(parent)

    # Several processes each with multi-threaded BLAS oversubscribe the cores.
    threadpool_limits(1)
    _CONTEXT["function"] = function
    _CONTEXT["context"] = context


def _run(item: Any) -> Any:
    return _CONTEXT["function"](_CONTEXT["context"], item)


def single_threaded() -> None:
    """Single-threaded BLAS in this process from now on, as in the local pool (a Dask
    worker's tasks: limited once per process, since threadpoolctl takes milliseconds a
    call)."""
    if not _CONTEXT.get("limited"):
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
        _CONTEXT["limited"] = True


def _apply(function: Callable, context: Any, items: Sequence[Any]) -> list[Any]:
    """One task on a Dask worker: several patches, with single-threaded BLAS."""
    single_threaded()
    return [function(context, item) for item in items]


def _profiler(pause: bool, dask_worker: Any) -> None:
    """On a Dask worker: one more (``pause``) or one fewer block that wants its statistical
    profiler stopped; stopped at the first, started again after the last (nothing where the
    worker's configuration has no profiler)."""
    callback = dask_worker.periodic_callbacks.get("profile")
    if callback is None:
        return
    pauses = max(0, getattr(dask_worker, "mahf_profiler_pauses", 0) + (1 if pause else -1))
    dask_worker.mahf_profiler_pauses = pauses
    if pauses and callback.is_running():
        callback.stop()
    elif not pauses and not callback.is_running():
        callback.start()


@contextlib.contextmanager
def profiler_paused(client: Any) -> Iterator[None]:
    """Dask's statistical profiler stopped on every worker of ``client`` while the block
    runs, and started again after it (blocks nested or run by several clients count: the
    last one to end starts it).

    A worker samples its threads' stacks every 10 ms (``distributed.worker.profile``) and
    keeps a profile a second. Through the paper variant's patches, which are this library's
    code and not the user's to profile, that history grew each worker by about 0.1 MB a
    second: with the profiler off, a worker's peak on a 336k scan was 233-234 MB against
    245-246 (three runs each). A worker that cannot be reached is left as it is.
    """
    client.run(_profiler, True, on_error="ignore")
    try:
        yield
    finally:
        client.run(_profiler, False, on_error="ignore")


def _map_cluster(function: Callable, context: Any, items: Sequence[Any], client: Any,
                 in_flight: int, per_task: int) -> Iterator[Any]:
    from distributed import as_completed

    # a list of one: scatter would split a tuple or list context into pieces
    (shared,) = client.scatter([context], broadcast=True, hash=False)
    pending = iter(enumerate(items[start:start + per_task]
                             for start in range(0, len(items), per_task)))
    index: dict[str, int] = {}
    running = as_completed(loop=client.loop)

    def submit_next() -> None:
        for number, item in pending:
            future = client.submit(_apply, function, shared, item, pure=False)
            index[future.key] = number
            running.add(future)
            return

    for _ in range(in_flight):
        submit_next()
    done: dict[int, Any] = {}
    following = 0
    try:
        for future in running:
            done[index.pop(future.key)] = future.result()
            future.release()
            submit_next()
            while following in done:
                yield from done.pop(following)
                following += 1
    finally:
        for future in list(running.futures):
            future.cancel()
        shared.release()


def map_patches(function: Callable[[Any, Item], Result], context: Any, items: Sequence[Item],
                workers: Workers = None) -> Iterator[Result]:
    """``function(context, item)`` for every item, in order, over ``workers``.

    Parameters
    ----------
    function : a module-level function (picklable by name)
    context : anything; inherited by forked workers, never pickled locally; scattered once
        to a cluster's workers
    items : sequence of picklable work descriptions
    workers : int (local processes, default :func:`default_workers`) or a
        ``distributed.Client`` (tasks of several patches, :data:`TASKS_PER_THREAD` a
        cluster thread, at most 4 a thread in flight); fewer than two items a process run in
        this process (forking costs more than a few small items)
    """
    if is_client(workers):
        threads = worker_count(workers)
        with profiler_paused(workers):
            yield from _map_cluster(function, context, items, workers, in_flight=4 * threads,
                                    per_task=max(1, len(items) // (TASKS_PER_THREAD * threads)))
        return
    workers = default_workers() if workers is None else workers
    if workers <= 1 or len(items) < 2 * workers or not can_fork():
        for item in items:
            yield function(context, item)
        return
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                               initializer=_initialize,
                               initargs=(function, context, os.getpid()))
    try:
        yield from pool.map(_run, items, chunksize=max(1, len(items) // (workers * 16)))
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None where the C library has none (musl, macOS)."""
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> None:
    """Give the pages the C allocator holds free back to the system (glibc's
    ``malloc_trim(0)``, what Dask's nanny asks of its workers through
    ``MALLOC_TRIM_THRESHOLD_``). A cluster's client receives its partitions' figures on
    Dask's communication thread, whose allocator arena keeps the messages' memory once they
    are freed; called between the set-up's phases, the next phase's peak starts from what is
    held, not from what was. A no-op without glibc."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
