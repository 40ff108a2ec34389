"""Jobs on a Dask cluster (``MAHF_SCHEDULER``): the job store stays the record, Dask runs them.

A job is one Dask task. Its upload travels with it (in the task itself, held by the scheduler
until the task ends, so that a task whose worker dies can run again elsewhere; no shared disk
is needed); on the worker, :func:`run_job` writes it to a folder under the worker's local
directory and runs :func:`service.worker.compute` there in a child interpreter
(``python -m service.cluster FOLDER``), under the same memory, load-time and wall-time limits
as on the service's own machine. The child's progress goes to the service as Dask events
(topic :data:`PROGRESS_TOPIC`); its result files come back as the task's result and are
written to the job's folder, where the dispatcher reads them as it reads a local child's.

A worker lost mid-job: the scheduler runs the task again on another worker (Dask's
``distributed.scheduler.allowed-failures``, 3 by default), and the job goes on. A cancelled
job: the task is cancelled, the worker marks it so, and :func:`run_job`, which watches for
that, kills its child. A service that stops loses its client, which releases the tasks the
same way; the jobs are queued again on start, as local ones are.

Only the dispatcher's jobs go to the cluster: ``/v1/filter`` and ``/v1/estimate`` are bounded
to small, quick work by their limits and run on the service's machine.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mahf.processes import usable_cores

from .config import Settings
from .worker import (
    STATUS_FILE,
    compute,
    read_progress,
    read_status,
    write_atomic,
    write_status,
)

PROGRESS_TOPIC = "mahf-progress"
POLL_S = 0.25
CAPACITY_S = 2.0
# how long a failed connection to the scheduler is taken as the answer
RETRY_S = 5.0
JOB_FILE = "job.json"


# -- on a Dask worker ------------------------------------------------------------------------

def _collect(folder: Path) -> dict[str, bytes]:
    """The files a computation left in its folder (its results), by name."""
    return {item.name: item.read_bytes() for item in folder.iterdir()
            if item.is_file() and item.name not in (JOB_FILE, STATUS_FILE)
            and not item.name.startswith("progress")}


def run_job(inputs: dict[str, bytes], mesh: str, params: dict, output_format: str,
            job_id: str, limits: dict[str, Any]) -> dict[str, Any]:
    """One job on a Dask worker (the task's function).

    Parameters
    ----------
    inputs : the upload's files, by path relative to the job's ``input`` folder
    mesh : the mesh's name among them
    params : the job's :class:`mahf.params.RunParams` as JSON
    output_format : ``"ply"``, ``"obj"`` or ``"glb"``
    limits : ``memory_mb``, ``max_support``, ``time_limit_s``, ``load_seconds``

    Returns
    -------
    ``{"exitcode": int | None, "status": dict | None, "files": {name: bytes}}``, or
    ``{"cancelled": True}`` when the task was cancelled while it ran.
    """
    from distributed import get_worker

    worker = get_worker()
    key = worker.get_current_task()
    # this worker's share of its machine's cores, for the job's patches
    workers = max(1, usable_cores() // max(1, worker.state.nthreads))
    folder = Path(tempfile.mkdtemp(prefix=f"mahf-{job_id}-", dir=worker.local_directory))
    try:
        for name, data in inputs.items():
            target = folder / "input" / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        (folder / JOB_FILE).write_text(json.dumps({
            "mesh": mesh, "params": params, "format": output_format, "workers": workers,
            "memory_mb": limits["memory_mb"], "max_support": limits["max_support"],
            "load_seconds": limits["load_seconds"]}))
        child = subprocess.Popen([sys.executable, "-m", "service.cluster", str(folder),
                                  str(os.getpid())],
                                 stdin=subprocess.DEVNULL)
        started = time.monotonic()
        last = None
        while child.poll() is None:
            task = worker.state.tasks.get(key)
            gone = task is None or task.state != "executing"
            if gone or time.monotonic() - started > limits["time_limit_s"]:
                child.kill()
                child.wait()
                if gone:
                    return {"cancelled": True}
                break
            progress = read_progress(folder)
            if progress is not None and progress != last:
                last = progress
                worker.log_event(PROGRESS_TOPIC, {"job": job_id, "stage": progress[0],
                                                  "fraction": progress[1]})
            time.sleep(POLL_S)
        return {"exitcode": child.returncode, "status": read_status(folder),
                "files": _collect(folder)}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _child(folder: str, parent: int) -> None:
    """``python -m service.cluster FOLDER PARENT``: the computation of ``FOLDER/job.json``
    for the Dask worker process ``PARENT``."""
    from mahf.processes import die_with_parent

    die_with_parent(parent)  # a killed worker leaves no computation behind
    job = json.loads((Path(folder) / JOB_FILE).read_text())
    compute(folder, job["mesh"], job["params"], job["format"], memory_mb=job["memory_mb"],
            max_support=job["max_support"], load_seconds=job["load_seconds"],
            workers=job["workers"], progress_file=True)


# -- in the service --------------------------------------------------------------------------

class ClusterJob:
    """A job's task on the cluster, watched by the dispatcher as it watches a local child:
    ``is_alive()``, ``kill()``, ``join()`` (which writes the results to the job's folder),
    ``exitcode``; ``pid`` is None."""

    pid = None

    def __init__(self, future: Any, folder: Path, error: str | None = None) -> None:
        self.future = future
        self.folder = folder
        self.exitcode: int | None = 0
        self.killed = False
        if error is not None:  # it never reached the cluster: fail with the reason
            write_status(folder, {"ok": False, "status": 503, "detail": error})

    def is_alive(self) -> bool:
        return self.future is not None and not self.future.done()

    def kill(self) -> None:
        """Cancel the task: its worker stops the computation."""
        self.killed = True
        if self.future is not None:
            self.future.cancel()

    def join(self) -> None:
        """Bring the task's results into the job's folder (once it is done)."""
        future, self.future = self.future, None
        if future is None or self.killed:
            return
        try:
            answer = future.result()
        except Exception as error:  # lost more often than the scheduler allows, or a bug
            self.exitcode = None
            write_status(self.folder, {
                "ok": False, "status": 503, "detail": f"the cluster could not run this job "
                f"({type(error).__name__}: {str(error)[:200]})"})
            return
        finally:
            future.release()
        if answer.get("cancelled"):
            self.exitcode = -signal.SIGKILL
            return
        self.exitcode = answer["exitcode"]
        for name, data in answer["files"].items():
            write_atomic(self.folder / name, data)
        if answer["status"] is not None:  # written last: the dispatcher reads it
            write_status(self.folder, answer["status"])


class ClusterRunner:
    """Starts jobs as tasks on the Dask scheduler at ``settings.scheduler``: at most as many
    at once as the cluster has worker threads (the others wait in the job store's queue)."""

    def __init__(self, settings: Settings, progress: Callable[[str, str, float], None]
                 ) -> None:
        self.settings = settings
        self.write_progress = progress
        self.lock = threading.Lock()
        self._client: Any = None
        self.running = 0
        self.threads = 0
        self.asked = -float("inf")
        self.failed = (-float("inf"), "")   # the last failed connection: when, why

    def client(self) -> Any:
        """The ``distributed.Client`` (connected on first use); ValueError if no scheduler
        answers."""
        with self.lock:
            if self._client is None:
                from distributed import Client

                # a connection that failed a moment ago is not tried again at once: each
                # try waits out its timeout, and every caller would queue behind it
                if time.monotonic() - self.failed[0] < RETRY_S:
                    raise ValueError(self.failed[1])
                try:
                    client = Client(self.settings.scheduler, timeout=10, set_as_default=False)
                except OSError as error:
                    self.failed = (time.monotonic(), f"no Dask scheduler answers at "
                                   f"{self.settings.scheduler}: {error}")
                    raise ValueError(self.failed[1]) from None
                client.subscribe_topic(PROGRESS_TOPIC, self._progress)
                self._client = client
            return self._client

    def _progress(self, event: tuple[float, dict]) -> None:
        # on the client's event-loop thread: one short write to the job's row
        message = event[1]
        self.write_progress(message["job"], message["stage"], message["fraction"])

    def capacity(self) -> int:
        """The cluster's worker threads, asked of the scheduler at most every
        :data:`CAPACITY_S` seconds; ValueError if it does not answer."""
        now = time.monotonic()
        if now - self.asked > CAPACITY_S:
            self.threads = sum(self.client().nthreads().values())
            self.asked = now
        return self.threads

    def acquire(self) -> bool:
        try:
            # jobs at once: the cluster's threads (one while it has none: it waits there)
            free = self.running < max(1, self.capacity())
        except (ValueError, OSError, TimeoutError):  # no scheduler, or it went away
            free = self.running == 0  # start one: it fails with the reason
        if free:
            self.running += 1
        return free

    def release(self) -> None:
        self.running -= 1

    def start(self, folder: Path, mesh: str, params: dict, output_format: str,
              job_id: str, database: str | None = None) -> ClusterJob:
        """Submit the job in ``folder`` (its ``input`` files travel with the task)."""
        settings = self.settings
        try:
            client = self.client()
        except ValueError as error:
            return ClusterJob(None, folder, str(error))
        source = folder / "input"
        inputs = {str(path.relative_to(source)): path.read_bytes()
                  for path in sorted(source.rglob("*")) if path.is_file()}
        limits = {"memory_mb": settings.memory_limit_mb, "max_support": settings.max_support,
                  "time_limit_s": settings.time_limit_s,
                  "load_seconds": settings.load_time_limit_s}
        # The upload is part of the task (not scattered: data scattered to a worker that
        # dies is lost with it, and the task could not be run again elsewhere).
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*large graph", category=UserWarning)
            future = client.submit(run_job, inputs, mesh, params, output_format, job_id,
                                   limits, key=f"mahf-job-{job_id}-{time.time_ns()}",
                                   pure=False)
        return ClusterJob(future, folder)

    def close(self) -> None:
        with self.lock:
            if self._client is not None:
                with contextlib.suppress(Exception):
                    self._client.close(timeout=5)
                self._client = None


if __name__ == "__main__":
    _child(sys.argv[1], int(sys.argv[2]))
