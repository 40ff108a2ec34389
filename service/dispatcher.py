"""The dispatcher: a thread that starts queued jobs in free slots and records how they end.

A job that was running when the service stopped is queued again on start (at most
``max_attempts`` runs in all) or marked failed with the reason; its old worker, if it still
runs, is stopped first (recognised by pid *and* start time). Inputs are deleted when a job
ends; results stay until they expire.
"""

from __future__ import annotations

import json
import logging
import shutil
import threading
import time
from typing import Any

from .runner import Runner, outcome, process_start, stop_orphan
from .store import ACTIVE, JobStore

log = logging.getLogger("mahf.service")


class Dispatcher:
    """Starts queued jobs, watches running ones, expires old results.

    Jobs run where ``jobs`` starts them: the ``runner``'s child processes by default, or a
    :class:`~service.cluster.ClusterRunner`'s Dask tasks (the same interface: ``acquire``,
    ``release``, ``start``, and a process-like handle).
    """

    def __init__(self, store: JobStore, runner: Runner, jobs: Any = None) -> None:
        self.store = store
        self.runner = runner
        self.jobs = jobs if jobs is not None else runner
        self.running: dict[str, tuple[Any, float]] = {}
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self.loop, name="mahf-jobs", daemon=True)
        self.last_expiry = 0.0
        self.guard = threading.Lock()

    def start(self) -> None:
        self.recover()
        self.thread.start()

    def stop(self) -> None:
        self.stop_event.set()
        self.thread.join(timeout=5)
        with self.guard:
            for process, _ in self.running.values():
                process.kill()
            for process, _ in self.running.values():
                process.join()
            self.running.clear()

    def recover(self) -> None:
        """After a restart: re-queue interrupted jobs, or fail them with the reason."""
        store = self.store
        for row in store.in_state("running"):
            stop_orphan(row["pid"], row["pid_start"])
            if row["attempts"] < store.settings.max_attempts:
                store.transition(row["id"], ("running",), "queued", stage=None, progress=0.0)
            else:
                store.transition(row["id"], ("running",), "failed", error_status=500,
                                 finished=time.time(),
                                 error=f"the service stopped while this job was running, "
                                       f"{row['attempts']} times")
                store.drop_input(row["id"])
        shutil.rmtree(store.root / "tmp", ignore_errors=True)
        (store.root / "tmp").mkdir(parents=True, exist_ok=True)

    def cancel(self, job_id: str) -> bool:
        """Cancel a queued or running job: True if this call did it."""
        with self.guard:
            if not self.store.transition(job_id, ACTIVE, "cancelled", finished=time.time()):
                return False
            entry = self.running.pop(job_id, None)
        if entry is not None:
            entry[0].kill()
            entry[0].join()
            self.jobs.release()
        self.store.drop_input(job_id)
        return True

    def loop(self) -> None:
        while not self.stop_event.wait(0.1):
            try:
                self.step()
            except Exception:  # keep dispatching; the next step retries
                log.exception("dispatcher step failed")

    def step(self) -> None:
        limit = self.runner.settings.time_limit_s
        store = self.store
        with self.guard:
            for job_id, (process, started) in list(self.running.items()):
                overtime = time.monotonic() - started > limit
                if process.is_alive() and not overtime:
                    continue
                if overtime:
                    process.kill()
                process.join()
                del self.running[job_id]
                self.jobs.release()
                if overtime:
                    store.transition(job_id, ("running",), "failed", finished=time.time(),
                                     error_status=422, error=f"the job took longer than "
                                     f"{limit:g} s and was stopped")
                else:
                    self.finish(job_id, process.exitcode)
                store.drop_input(job_id)
            for row in store.in_state("queued"):
                if not self.jobs.acquire():
                    break
                if not store.transition(row["id"], ("queued",), "running", stage="load",
                                        progress=0.0, attempts=row["attempts"] + 1):
                    self.jobs.release()
                    continue
                folder = store.folder(row["id"])
                (folder / "status.json").unlink(missing_ok=True)
                process = self.jobs.start(
                    folder, row["mesh"], json.loads(row["params"]), row["format"], row["id"],
                    store.database)
                if process.pid is not None:
                    store.set_worker(row["id"], process.pid, process_start(process.pid))
                self.running[row["id"]] = (process, time.monotonic())
        if time.time() - self.last_expiry > 60:
            self.last_expiry = time.time()
            store.expire()

    def finish(self, job_id: str, exitcode: int | None) -> None:
        result = outcome(self.store.folder(job_id), exitcode, self.runner.settings)
        now = time.time()
        if result.ok:
            self.store.transition(job_id, ("running",), "done", stage="save", progress=1.0,
                                  finished=now, figures=json.dumps(result.figures),
                                  result=result.result)
        else:
            self.store.transition(job_id, ("running",), "failed", finished=now,
                                  error=result.detail, error_status=result.status)
