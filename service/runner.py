"""Computations in child processes: at most ``settings.workers`` at once, each under memory,
load-time and wall-time limits.

A synchronous request waits for a free slot and for its child with ``await`` (no thread is
held while it waits), so a queue of slow requests never keeps ``/healthz`` waiting.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from mahf.processes import usable_cores

from .config import Settings
from .worker import compute, process_start, read_status, service_process

SLOT_POLL_S = 0.05


def _context() -> multiprocessing.context.BaseContext:
    # A fork server forks clean children (no threads of the API process in them).
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["pymeshlab_filters.pipeline", "service.worker",
                                        "service.checks", "PIL.Image"])
        return context
    return multiprocessing.get_context("spawn")


def stop_orphan(pid: int | None, start: int | None) -> bool:
    """Kill a previous service's worker if ``(pid, start)`` still names that very process."""
    if not pid or start is None or process_start(pid) != start:
        return False
    with contextlib.suppress(OSError):
        os.kill(pid, signal.SIGKILL)
    return True


class JobHandle(Protocol):
    """A started computation, as the dispatcher watches it: a process, or a cluster task
    (:class:`~service.cluster.ClusterJob`, whose ``pid`` is None)."""

    pid: int | None
    exitcode: int | None

    def is_alive(self) -> bool: ...

    def kill(self) -> None: ...

    def join(self) -> None: ...


class JobRunner(Protocol):
    """Where jobs run: :class:`Runner` (child processes on this machine) or
    :class:`~service.cluster.ClusterRunner` (tasks on a Dask cluster)."""

    def acquire(self) -> bool:
        """Take a free slot for a job, if there is one."""
        ...

    def release(self) -> None:
        """Give back a job's slot."""
        ...

    def start(self, folder: Path, mesh: str, params: dict, output_format: str,
              job_id: str | None = None, database: str | None = None,
              max_seconds: float | None = None) -> JobHandle:
        """Start the computation of the upload in ``folder``."""
        ...


@dataclass
class Finished:
    """What a computation left: ok with figures and result file, or an error."""

    ok: bool
    figures: dict[str, Any] | None = None
    result: str | None = None
    status: int = 500
    detail: str = ""
    estimate: dict[str, Any] | None = None  # what /v1/estimate asked for


def partitioned(settings: Settings) -> bool:
    """Whether jobs run here as a Dask cluster's client, their meshes partitioned over its
    workers (``MAHF_SCHEDULER`` and ``MAHF_PARTITIONS_DIR``), rather than each as one task."""
    return bool(settings.scheduler and settings.partitions_dir)


def engine_workers(settings: Settings) -> int:
    """Processes one computation uses for its patches: the cores the configured concurrency
    leaves it (``MAHF_ENGINE_WORKERS`` overrides)."""
    if settings.engine_workers:
        return settings.engine_workers
    cores = usable_cores()
    return max(1, cores // settings.workers)


class Runner:
    """Starts computations in child processes, at most ``settings.workers`` at once (a
    :class:`JobRunner`)."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.context = _context()
        self.slots = threading.BoundedSemaphore(settings.workers)

    def acquire(self) -> bool:
        """Take a free slot for a job, if there is one."""
        return self.slots.acquire(blocking=False)

    def release(self) -> None:
        """Give back a job's slot."""
        self.slots.release()

    def start(self, folder: Path, mesh: str, params: dict, output_format: str,
              job_id: str | None = None, database: str | None = None,
              max_seconds: float | None = None) -> JobHandle:
        settings = self.settings
        process = self.context.Process(
            target=compute, daemon=False,
            args=(str(folder), mesh, params, output_format),
            kwargs={"memory_mb": settings.memory_limit_mb, "max_support": settings.max_support,
                    "database": database, "job_id": job_id, "max_seconds": max_seconds,
                    # no store of its own to write to: progress goes to the job's folder
                    "progress_file": job_id is not None and database is None,
                    "load_seconds": settings.load_time_limit_s,
                    "workers": engine_workers(settings), "nice": settings.worker_nice,
                    "parent": service_process(),
                    # a job partitioned over the cluster, with a folder its workers see
                    **({"scheduler": settings.scheduler,
                        "partitions": str(settings.partitions_dir)}
                       if partitioned(settings) and job_id is not None else {})})
        process.start()
        return process

    async def run(self, folder: Path, mesh: str, params: dict, output_format: str,
                  timeout: float) -> Finished:
        """Run one computation now; a free slot is awaited up to ``settings.slot_wait_s``."""
        deadline = time.monotonic() + self.settings.slot_wait_s
        while not self.slots.acquire(blocking=False):
            if time.monotonic() > deadline:
                return Finished(False, status=503, detail="all workers are busy; retry, or use "
                                                          "/v1/jobs")
            await asyncio.sleep(SLOT_POLL_S)
        process = None
        try:
            process = await asyncio.to_thread(self.start, folder, mesh, params, output_format,
                                              max_seconds=timeout)
            started = time.monotonic()
            while process.is_alive():
                if time.monotonic() - started > timeout:
                    return Finished(False, status=504, detail=(
                        f"the computation took longer than {timeout:g} s, the limit of a "
                        "synchronous request: POST it to /v1/jobs (or use a smaller t, or "
                        "variant 'laguerre')"))
                await asyncio.sleep(SLOT_POLL_S)
            process.join()
            return outcome(folder, process.exitcode, self.settings)
        finally:
            if process is not None and process.is_alive():  # timed out, or the client left
                process.kill()
                process.join()
            self.slots.release()


def outcome(folder: Path, exitcode: int | None, settings: Settings) -> Finished:
    """How a child ended, from the status file it left or the way it died."""
    status = read_status(folder)
    if status is None:
        if exitcode == -signal.SIGALRM:
            return Finished(False, status=422, detail=(
                f"reading and cleaning this mesh took longer than "
                f"{settings.load_time_limit_s:g} s (the limit for loading): it may be "
                "malformed, or far larger than its file suggests"))
        # The child only dies without a word when its input broke the reader or the limits
        # (SIGSEGV in a mesh reader, SIGKILL at the memory cap): the client's to fix.
        how = f"signal {-exitcode}" if exitcode is not None and exitcode < 0 else \
            f"exit status {exitcode}"
        return Finished(False, status=422,
                        detail=f"the worker process died ({how}) while reading or filtering "
                               f"this mesh: it may be malformed, or need more than the memory "
                               f"limit ({settings.memory_limit_mb} MiB)")
    if status["ok"]:
        return Finished(True, figures=status.get("figures"), result=status.get("result"),
                        estimate=status.get("estimate"))
    return Finished(False, status=int(status["status"]), detail=status["detail"])
