"""The dispatcher: a thread that starts queued jobs in free slots and records how they end.

A job that was running when the service stopped is queued again on start (at most
``max_attempts`` runs in all) or marked failed with the reason; its old worker, if it still
runs, is stopped first (recognised by pid *and* start time). Inputs are deleted when a job
ends; results stay until they expire.

A slot is held by a job whose process runs *or whose state change is not yet recorded*: when
the store cannot be written (its disk full, its lock held by another process), the change
waits in :attr:`Dispatcher.unrecorded` and is tried again every step, and its slot is given
back only once it is written. So no job stays ``running`` without a process once the store
can be written again, and no slot is lost.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import threading
import time
from typing import Any

from .runner import JobHandle, JobRunner, Runner, outcome, process_start, stop_orphan
from .store import ACTIVE, JobStore
from .worker import DISK_FULL_EXIT

log = logging.getLogger("mahf.service")


class Dispatcher:
    """Starts queued jobs, watches running ones, expires old results.

    Jobs run where ``jobs`` starts them (a :class:`~service.runner.JobRunner`): the
    ``runner``'s child processes by default, or a :class:`~service.cluster.ClusterRunner`'s
    Dask tasks.
    """

    def __init__(self, store: JobStore, runner: Runner, jobs: JobRunner | None = None
                 ) -> None:
        self.store = store
        self.runner = runner
        self.jobs: JobRunner = jobs if jobs is not None else runner
        self.running: dict[str, tuple[JobHandle, float]] = {}
        # job id -> (from states, to state, columns): changes the store refused, to retry
        self.unrecorded: dict[str, tuple[tuple[str, ...], str, dict[str, Any]]] = {}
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
        store.sweep_orphans()   # nothing is being uploaded yet: any folder without a row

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
        with self.guard:
            self._reap()
            self._record()
            # a store that refuses writes, or a full disk, starts no job
            if not self.unrecorded and self.store.has_room():
                self._start_queued()
        if time.time() - self.last_expiry > 60:
            self.last_expiry = time.time()
            self.store.expire()
            self.store.sweep_orphans(min_age_s=60)

    def _reap(self) -> None:
        """Jobs whose process ended or ran over time: their ending, to record."""
        limit = self.runner.settings.time_limit_s
        store = self.store
        for job_id, (process, started) in list(self.running.items()):
            overtime = time.monotonic() - started > limit
            if process.is_alive() and not overtime:
                continue
            if overtime:
                process.kill()
            process.join()
            del self.running[job_id]
            now = time.time()
            if process.exitcode == DISK_FULL_EXIT and not overtime:
                self._disk_full(job_id)
                continue
            if overtime:
                change = {"error_status": 422, "error": f"the job took longer than {limit:g} s "
                          "and was stopped"}
                state = "failed"
            else:
                result = outcome(store.folder(job_id), process.exitcode, self.runner.settings)
                if result.ok:
                    state, change = "done", {"stage": "save", "progress": 1.0,
                                             "figures": json.dumps(result.figures),
                                             "result": result.result}
                else:
                    state, change = "failed", {"error": result.detail,
                                               "error_status": result.status}
            # the input goes first: it frees the disk the change may need
            shutil.rmtree(store.folder(job_id) / "input", ignore_errors=True)
            change["bytes"] = store.folder_size(job_id)
            self.unrecorded[job_id] = (("running",), state, {"finished": now, **change})

    def _disk_full(self, job_id: str) -> None:
        """A computation that stopped because the service's disk is full: queued again with
        its input (the next start waits for a writable store), or failed after
        ``max_attempts`` runs."""
        store = self.store
        row = store.get(job_id)
        attempts = row["attempts"] if row is not None else 0
        for name in ("result.ply", "result.zip", "result.glb", "status.json"):
            (store.folder(job_id) / name).unlink(missing_ok=True)
        if attempts < store.settings.max_attempts:
            log.warning("job %s stopped on a full disk; queued again", job_id)
            self.unrecorded[job_id] = (("running",), "queued", {"stage": None,
                                                                "progress": 0.0})
            return
        shutil.rmtree(store.folder(job_id) / "input", ignore_errors=True)
        self.unrecorded[job_id] = (("running",), "failed", {
            "finished": time.time(), "error_status": 507, "bytes": store.folder_size(job_id),
            "error": f"the service's disk was full while this job ran, {attempts} times; "
                     "send it again later"})

    def _record(self) -> None:
        """Write the pending state changes; each one written gives back its job's slot."""
        for job_id, (from_states, state, values) in list(self.unrecorded.items()):
            try:
                self.store.transition(job_id, from_states, state, **values)
            except Exception as error:   # sqlite3.Error: full disk, a lock held too long
                log.warning("job %s: its state could not be recorded (%s); retrying", job_id,
                            error)
                return
            del self.unrecorded[job_id]
            self.jobs.release()

    def _start_queued(self) -> None:
        store = self.store
        for row in store.in_state("queued"):
            if not self.jobs.acquire():
                break
            try:
                moved = store.transition(row["id"], ("queued",), "running", stage="load",
                                         progress=0.0, attempts=row["attempts"] + 1)
            except Exception:
                self.jobs.release()
                raise
            if not moved:
                self.jobs.release()
                continue
            folder = store.folder(row["id"])
            try:
                (folder / "status.json").unlink(missing_ok=True)
                process = self.jobs.start(
                    folder, row["mesh"], json.loads(row["params"]), row["format"], row["id"],
                    store.database)
            except Exception as error:   # no process: the job goes back to the queue
                log.warning("job %s could not be started (%s)", row["id"], error)
                self.unrecorded[row["id"]] = (("running",), "queued",
                                              {"stage": None, "progress": 0.0,
                                               "attempts": row["attempts"]})
                return
            if process.pid is not None:
                with contextlib.suppress(Exception):   # advisory: finds an orphan after a crash
                    store.set_worker(row["id"], process.pid, process_start(process.pid))
            self.running[row["id"]] = (process, time.monotonic())
