"""The paper variant's clusters queued on their partitions: tasks of several clusters, a few
in flight on each partition's home, smaller as a partition's queue ends; and, once a
partition has none of its own left, the last clusters of another that it holds too, so that
partitions of unequal work end together.

On the 1.34M scan with 2 workers, one partition's patches took 197 s of paper_task and the
other's 207 s (their cores have as many vertices, not as much work): the first worker then
waited about 9 s at the end.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import regions
from .parallel import worker_count
from .placement import HomeLostError

# tasks in flight a partition: one running, one queued behind it on its home
IN_FLIGHT = 2
# a partition's clusters in about this many tasks a worker thread (the replicated path's
# :data:`.parallel.TASKS_PER_THREAD` is 8): the last task's seconds are what a partition
# done early waits for the others (at 8, about 32 s on the 1.34M scan: 254 s of paper_task
# in 8 tasks); the queued task hides the client's round trip
PAPER_TASKS_PER_THREAD = 32


def run_clusters(kernel: Any, numbers: list[int], clusters: list[NDArray],
                 owner: NDArray | dict[int, int], times: NDArray, method: str, local: bool,
                 query: str, orders: list[int], share: bool = False) -> Iterator[tuple]:
    """The clusters ``numbers`` on their owners' partitions of ``kernel`` (a
    :class:`.partitioned.PartitionedKernel`) by :func:`.regions.paper_task`,
    several to a task, :data:`IN_FLIGHT` tasks a partition at a time: each cluster's
    ``(number, vertices, values, support)`` as tasks complete (``vertices`` None where it
    left). A partition whose home leaves is built again, its clusters submitted again.

    A partition's last tasks are smaller (:func:`_batch`). With ``share``, a partition with
    none of its own clusters left takes the last ones of the partition with most left that
    it holds too (:func:`_holders`: they are queued last), so that partitions of unequal
    work end together (counted in ``kernel.taken``); a taken patch that leaves it goes back
    to its owner. A patch's rows
    are the same on either partition: the nodes' operator rows are the whole mesh's."""
    homes = kernel.homes
    per_task = max(1, len(numbers) // (PAPER_TASKS_PER_THREAD
                                       * max(1, worker_count(kernel.workers))))
    by_part: dict[int, list[int]] = {}
    for number in numbers:
        by_part.setdefault(int(owner[number]), []).append(number)
    holders = _holders(kernel, clusters, by_part) if share else {}
    queues = {part: collections.deque(sorted(chunk, key=lambda n: (n in holders,
                                                                   holders.get(n, ()))))
              for part, chunk in by_part.items()}
    running: dict[Any, tuple[int, list[int]]] = {}   # future: (partition, its clusters)
    busy = dict.fromkeys(queues, 0)
    if share:
        kernel.taken = 0
    missing: list[tuple] = []

    def take(part: int) -> list[int]:
        if queues[part]:
            return _batch(queues[part], per_task, lambda _: True)
        donors = [p for p in queues if queues[p] and part in holders.get(queues[p][-1], ())]
        if not donors:
            return []
        donor = max(donors, key=lambda p: len(queues[p]))
        return _batch(queues[donor], per_task, lambda n: part in holders.get(n, ()), right=True)

    def fill() -> None:
        for part in queues:
            while busy[part] < IN_FLIGHT:
                batch = take(part)
                if not batch:
                    break
                items = []
                for number in batch:
                    rows = kernel.local_nodes(part, clusters[number])
                    if rows is None:
                        missing.append((number, None, None, None))
                    else:
                        items.append((number, rows, times, method, local))
                running[homes.submit(part, regions.paper_task, kernel.part(part), query,
                                     items, orders)] = (part, batch)
                busy[part] += 1

    fill()
    try:
        while running or missing:
            yield from missing
            missing.clear()
            if not running:
                break
            try:
                for future in homes.first({f: part for f, (part, _) in running.items()}):
                    part, _ = running[future]
                    out = homes.result(future, part)
                    del running[future]
                    busy[part] -= 1
                    future.release()
                    for found in out:
                        if found[1] is None and int(owner[found[0]]) != part:
                            holders.pop(found[0])   # (not taken again)
                            queues[int(owner[found[0]])].appendleft(found[0])
                            continue
                        if int(owner[found[0]]) != part:
                            kernel.taken += 1
                        yield found
                    fill()
            except HomeLostError as lost:
                kernel.recover(lost.parts)
                for future, (part, batch) in list(running.items()):
                    if part in lost.parts:
                        del running[future]
                        future.cancel()
                        busy[part] -= 1
                        for number in reversed(batch):
                            queues[int(owner[number])].appendleft(number)
                fill()
    finally:
        for future in running:
            future.cancel()


def _batch(queue: collections.deque, per_task: int, held: Callable[[int], bool],
           right: bool = False) -> list[int]:
    """A task's clusters from ``queue``'s front (``right``: its back, while ``held``): at
    most ``per_task``, fewer as the queue ends (an eighth of what is left, but at least
    an eighth of ``per_task``), so that the last tasks are short."""
    size = min(per_task, max(per_task // 8, -(-len(queue) // 8), 1))
    out = []
    while queue and len(out) < size and held(queue[-1] if right else queue[0]):
        out.append(queue.pop() if right else queue.popleft())
    return out


def _holders(kernel: Any, clusters: list[NDArray],
             by_part: dict[int, list[int]]) -> dict[int, tuple[int, ...]]:
    """For each cluster another partition holds whole, the partitions holding it other than
    its owner (sorted): the clusters that could be done elsewhere, by where."""
    # each partition's clusters' nodes end to end, and where each cluster starts (once)
    flat = {own: (np.concatenate([clusters[n] for n in numbers]),
                  np.cumsum([0] + [len(clusters[n]) for n in numbers[:-1]]))
            for own, numbers in by_part.items() if numbers}
    out: dict[int, list[int]] = {}
    for part in range(kernel.parts):
        held = kernel.held_nodes(part)
        for own, (nodes, starts) in flat.items():
            if own == part:
                continue
            whole = np.logical_and.reduceat(held[nodes], starts)
            for n in np.asarray(by_part[own])[whole]:
                out.setdefault(int(n), []).append(part)
    return {n: tuple(parts) for n, parts in out.items()}
