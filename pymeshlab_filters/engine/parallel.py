"""The one seam through which patch work is spread over processes.

``map_patches(function, context, items)`` yields ``function(context, item)`` for each item, in
order. Locally it forks worker processes that inherit ``context`` (no copy of the mesh is sent)
and run single-threaded BLAS; a distributed executor can replace this function without touching
the numerics, as long as ``function`` and the items can be shipped.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

Item = TypeVar("Item")
Result = TypeVar("Result")

_CONTEXT: dict[str, Any] = {}


def default_workers() -> int:
    """Worker processes to use: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _die_with_parent() -> None:
    """Ask Linux to end this process when its parent ends (``PR_SET_PDEATHSIG``): a killed
    or interrupted parent leaves no workers behind."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() == 1:  # the parent is already gone
        os._exit(1)


def _initialize(function: Callable, context: Any) -> None:
    from threadpoolctl import threadpool_limits

    _die_with_parent()

    # Several processes each with multi-threaded BLAS oversubscribe the cores.
    threadpool_limits(1)
    _CONTEXT["function"] = function
    _CONTEXT["context"] = context


def _run(item: Any) -> Any:
    return _CONTEXT["function"](_CONTEXT["context"], item)


def map_patches(function: Callable[[Any, Item], Result], context: Any, items: Sequence[Item],
                workers: int | None = None) -> Iterator[Result]:
    """``function(context, item)`` for every item, in order, over ``workers`` processes.

    Parameters
    ----------
    function : a module-level function (picklable by name)
    context : anything; inherited by forked workers, never pickled
    items : sequence of picklable work descriptions
    workers : int, default :func:`default_workers`
    """
    workers = default_workers() if workers is None else workers
    fork_ok = "fork" in multiprocessing.get_all_start_methods()
    if workers <= 1 or len(items) < 2 * workers or not fork_ok:
        for item in items:
            yield function(context, item)
        return
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                               initializer=_initialize, initargs=(function, context))
    try:
        yield from pool.map(_run, items, chunksize=max(1, len(items) // (workers * 16)))
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
