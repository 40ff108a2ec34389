"""Where a partition's work runs: each partition has a home worker, and its tasks run there.

Dask's work stealing moves a queued task to an idle worker when the task's inputs are cheap
to send compared with its run time, and sends the inputs along. A partition is exactly such
an input: tens of MB, with seconds of work per task. Left to stealing, an idle worker took
patch tasks of its neighbour's partition, and a copy of that partition came with them. On the
1.34M scan with 4 workers, a worker then held two or three partitions, and its peak grew with
the mesh rather than with its share. Every partition's stages and tasks are therefore pinned
to its home (``workers=[home]``, ``allow_other_workers=False``), which stealing respects.

Pinning costs Dask's own repair: a pinned task whose home has left would wait for ever.
:meth:`Homes.result` and :meth:`Homes.first` watch the homes while they wait, and raise
:class:`HomeLostError` naming the partitions whose home has gone. The kernel rebuilds those
partitions on the workers left, from their files, and submits their work again. That
includes a task done on a worker that leaves before its result is fetched: Dask computes its
key again, where only its dead home may run it, so fetching it would wait for ever too.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import Any

# seconds between two looks at the cluster's workers while waiting
POLL_S = 1.0
# seconds a done task's result may first take to arrive before its home is looked at again
# (doubled at each look: a large result on a slow link still arrives)
RESULT_S = 5.0


class HomeLostError(Exception):
    """The home worker of some partitions left the cluster (``parts``: their indices)."""

    def __init__(self, parts: Iterable[int]) -> None:
        self.parts = sorted(set(parts))
        super().__init__(f"the workers of partitions {self.parts} left the cluster")


class Homes:
    """The home worker of each partition of a kernel on the Dask ``client``'s cluster."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.home: dict[int, str] = {}

    def live(self) -> dict[str, int]:
        """The cluster's workers now, with their threads."""
        workers = self.client.scheduler_info()["workers"]
        return {address: int(info.get("nthreads", 1)) for address, info in workers.items()}

    def place(self, index: int) -> str:
        """Partition ``index``'s home. Once given, it stays, alive or not: the partition's
        stages are there, and only :meth:`forget` (after :class:`HomeLostError`, the
        partition to be built again) frees it. A new home is the live worker with the
        fewest homes a thread (the first such in the scheduler's order, so that the cores
        go round the workers a thread at a time)."""
        if index in self.home:
            return self.home[index]
        live = self.live()
        if not live:
            raise RuntimeError("the Dask cluster has no workers left")
        count = dict.fromkeys(live, 0)
        for address in self.home.values():
            if address in count:
                count[address] += 1
        self.home[index] = min(live, key=lambda address: count[address] / live[address])
        return self.home[index]

    def forget(self, parts: Iterable[int]) -> None:
        """Drop the homes of ``parts`` (their next :meth:`place` picks a live worker)."""
        for index in parts:
            self.home.pop(index, None)

    def submit(self, index: int, function: Callable[..., Any], *args: Any) -> Any:
        """``function(*args)`` on partition ``index``'s home, never elsewhere: its future."""
        return self.client.submit(function, *args, workers=[self.place(index)],
                                  allow_other_workers=False, pure=False)

    def _check(self, parts: Iterable[int]) -> None:
        live = self.live()
        lost = [index for index in parts if self.home.get(index) not in live]
        if lost:
            raise HomeLostError(lost)

    def result(self, future: Any, index: int) -> Any:
        """The result of a task of partition ``index`` (raises what the task raised, or
        :class:`HomeLostError` if the partition's home leaves before its result is here).

        It waits for the task with :meth:`first`, then fetches the result for at most
        :data:`RESULT_S` (twice that the next time, and so on), and waits again if it has not
        come: a task done on a worker killed before its result was fetched is not done any
        more, and :meth:`first` finds its home gone (seen in the killed-worker test: the
        fetch waited for ever). A timed fetch can race with the answer (distributed 2026.11:
        ``sync`` returns an unassigned result, an ``UnboundLocalError``, on a loaded
        machine); that is a fetch to do again too."""
        timeout = RESULT_S
        while True:
            self.first({future: index})
            try:
                return future.result(timeout=timeout)
            except (TimeoutError, UnboundLocalError):
                if future.status == "error":
                    raise   # the task's own exception
                timeout *= 2

    def results(self, pairs: Iterable[tuple[Any, int]]) -> list[Any]:
        """:meth:`result` of each ``(future, partition)``, in order."""
        return [self.result(future, index) for future, index in pairs]

    def first(self, pending: dict[Any, int]) -> list[Any]:
        """The futures of ``pending`` (future: partition) done, once at least one is
        (:class:`HomeLostError` if the home of one not done leaves meanwhile)."""
        ready = threading.Event()
        for future in pending:
            future.add_done_callback(lambda _: ready.set())
        while True:
            done = [future for future in pending if future.done()]
            if done:
                return done
            ready.wait(POLL_S)
            ready.clear()
            if not any(future.done() for future in pending):
                self._check(set(pending.values()))
