"""The dispatcher: a thread that starts queued jobs in free slots and records how they end.

A job that was running when the service stopped is queued again on start (at most
``max_attempts`` runs in all) or marked failed with the reason; its old worker, if it still
runs, is stopped first (recognised by pid *and* start time). Inputs are deleted when a job
ends, once its ending is recorded (a replica that dies between the two leaves the job running
in the store with its input, for another replica to run again); results stay until they
expire.

With several replicas on one PostgreSQL database, each dispatcher claims queued jobs for
itself (:meth:`~service.store.JobStore.claim`) and renews their leases every
``heartbeat_s``. A job whose heartbeat is older than ``lease_s`` belonged to a replica that
died (its computations die with it) or lost the database: any replica queues it again, or
fails it after ``max_attempts`` runs. A replica that cannot renew its leases for half of
``lease_s`` stops those jobs itself, before another replica may take them over, so no job
runs in two places. Every ending is recorded under the run's lease: a run that was taken
over records nothing.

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
import threading
import time
from typing import Any

from .runner import JobHandle, JobRunner, Runner, outcome, process_start, stop_orphan
from .store import ACTIVE, FINISHED, JobStore
from .worker import DISK_FULL_EXIT, read_progress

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
        # job id -> (its computation, when it started, its run's lease)
        self.running: dict[str, tuple[JobHandle, float, str]] = {}
        # job id -> (from states, to state, columns, lease): changes the store refused, to
        # retry
        self.unrecorded: dict[str, tuple[tuple[str, ...], str, dict[str, Any], str]] = {}
        self.last_beat = 0.0
        self.renewed = time.monotonic()   # the last heartbeat the store took
        self.store_down = False   # the last heartbeat failed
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
            for process, *_ in self.running.values():
                process.kill()
            for process, *_ in self.running.values():
                process.join()
            self.running.clear()

    def recover(self) -> None:
        """After a restart: re-queue interrupted jobs, or fail them with the reason. Alone on
        SQLite, every running job was this service's; on a shared database, only those of
        this replica's name (the others' wait for their leases to lapse)."""
        store = self.store
        for row in store.in_state("running"):
            if store.db.shared and row["owner"] != store.replica:
                continue
            stop_orphan(row["pid"], row["pid_start"])
            self._give_back(row, "the service stopped while this job was running")
        store.clear_tmp()
        # alone, nothing is being uploaded yet: any folder without a row; shared, another
        # replica may be between a job's folder and its row
        store.sweep_orphans(min_age_s=60 if store.db.shared else 0)

    def _give_back(self, row: Any, reason: str, beat_before: float | None = None) -> None:
        """A run that ended without its replica: the job is queued again, or failed with
        ``reason`` after ``max_attempts`` runs (under the run's lease, once; with
        ``beat_before``, only if its heartbeat is still older than that)."""
        store = self.store
        guards = {"held_by": row["lease"], "beat_before": beat_before}
        if row["attempts"] < store.settings.max_attempts:
            store.transition(row["id"], ("running",), "queued", **guards, stage=None,
                             progress=0.0, owner=None, lease=None)
        elif store.transition(row["id"], ("running",), "failed", **guards, error_status=500,
                              finished=time.time(),
                              error=f"{reason}, {row['attempts']} times"):
            store.drop_input(row["id"])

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
            # while the database is down, every step tries it again
            if self.store_down or \
                    time.monotonic() - self.last_beat >= self.store.settings.heartbeat_s:
                self.last_beat = time.monotonic()
                self._heartbeat()
            # a store that refuses writes, or a full disk, starts no job
            if not self.unrecorded and not self.store_down and self.store.has_room():
                self._start_queued()
        if time.time() - self.last_expiry > 60:
            self.last_expiry = time.time()
            self.store.expire()
            self.store.sweep_orphans(min_age_s=60)

    def _heartbeat(self) -> None:
        """Renew this replica's leases (relaying the progress its computations wrote to
        their folders when they cannot reach the store), stop what is no longer ours, and
        take over the jobs of replicas whose heartbeats stopped."""
        store = self.store
        leases = {job_id: lease for job_id, (_, _, lease) in self.running.items()}
        leases.update({job_id: entry[3] for job_id, entry in self.unrecorded.items()})
        progress = {}
        if store.database is None:
            for job_id in self.running:
                reported = read_progress(store.folder(job_id))
                if reported is not None:
                    progress[job_id] = reported
        try:
            held = store.renew(leases, progress)
            self.store_down = False
        except Exception as error:   # the database is down, or refuses writes
            if not self.store_down:
                log.error("the job store cannot be written (%s)", error)
            self.store_down = True
            lapse = time.monotonic() - self.renewed
            # alone on SQLite no one else takes a job over: nothing to stop
            if store.db.shared and lapse > store.settings.lease_s / 2 and (
                    self.running or self.unrecorded):
                log.error("job leases not renewed for %.0f s (%s): stopping %d jobs, which "
                          "another replica may now take over", lapse, error,
                          len(self.running) + len(self.unrecorded))
                self._stop(list(self.running) + list(self.unrecorded))
            return
        self.renewed = time.monotonic()
        self._stop([job_id for job_id in leases if job_id not in held])
        cutoff = time.time() - store.settings.lease_s
        for row in store.stale(cutoff):
            if row["id"] not in self.running and row["id"] not in self.unrecorded:
                log.warning("job %s: its replica %s stopped renewing its lease; taking it over",
                            row["id"], row["owner"])
                # its replica may renew it meanwhile: then it is not taken
                self._give_back(row, f"the replica running this job stopped answering for "
                                     f"{store.settings.lease_s:g} s", beat_before=cutoff)

    def _stop(self, job_ids: list[str]) -> None:
        """Stop these jobs' computations here, recording nothing: they are not (or can no
        longer be shown to be) this replica's."""
        for job_id in job_ids:
            entry = self.running.pop(job_id, None)
            if entry is not None:
                entry[0].kill()
                entry[0].join()
            if entry is not None or self.unrecorded.pop(job_id, None) is not None:
                self.jobs.release()

    def _reap(self) -> None:
        """Jobs whose process ended or ran over time: their ending, to record."""
        limit = self.runner.settings.time_limit_s
        store = self.store
        for job_id, (process, started, lease) in list(self.running.items()):
            overtime = time.monotonic() - started > limit
            if process.is_alive() and not overtime:
                continue
            if overtime:
                process.kill()
            process.join()
            del self.running[job_id]
            now = time.time()
            if process.exitcode == DISK_FULL_EXIT and not overtime:
                self._disk_full(job_id, lease)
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
            # the input is dropped once the ending is recorded (:meth:`_record`)
            change["bytes"] = store.folder_size(job_id, without_input=True)
            self.unrecorded[job_id] = (("running",), state, {"finished": now, **change}, lease)

    def _disk_full(self, job_id: str, lease: str) -> None:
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
            self.unrecorded[job_id] = (("running",), "queued", {
                "stage": None, "progress": 0.0, "owner": None, "lease": None}, lease)
            return
        self.unrecorded[job_id] = (("running",), "failed", {
            "finished": time.time(), "error_status": 507,
            "bytes": store.folder_size(job_id, without_input=True),
            "error": f"the service's disk was full while this job ran, {attempts} times; "
                     "send it again later"}, lease)

    def _record(self) -> None:
        """Write the pending state changes; each one written gives back its job's slot, and
        an ending written drops the job's input. The input stays until then: a replica that
        dies before its ending is written leaves the job running, and the replica that takes
        it over runs it again from its input. A run taken over meanwhile (its lease no longer
        the job's) records nothing and leaves the input to the run that holds it."""
        store = self.store
        for job_id, (from_states, state, values, lease) in list(self.unrecorded.items()):
            try:
                recorded = store.transition(job_id, from_states, state, held_by=lease,
                                            **values)
            except Exception as error:   # sqlite3.Error: full disk, a lock held too long
                log.warning("job %s: its state could not be recorded (%s); retrying", job_id,
                            error)
                if state in FINISHED and not store.db.shared:
                    # alone (SQLite), no replica takes the job over: its input goes, to free
                    # the disk the change may need
                    store.remove_input(job_id)
                return
            del self.unrecorded[job_id]
            if recorded and state in FINISHED:
                store.remove_input(job_id)
            self.jobs.release()

    def _start_queued(self) -> None:
        store = self.store
        while self.jobs.acquire():
            try:
                row = store.claim()
            except Exception:
                self.jobs.release()
                raise
            if row is None:
                self.jobs.release()
                return
            job_id, lease = row["id"], row["lease"]
            folder = store.folder(job_id)
            try:
                (folder / "status.json").unlink(missing_ok=True)
                (folder / "progress.json").unlink(missing_ok=True)
                process = self.jobs.start(folder, row["mesh"], json.loads(row["params"]),
                                          row["format"], job_id, store.database)
            except Exception as error:   # no process: the job goes back to the queue
                log.warning("job %s could not be started (%s)", job_id, error)
                self.unrecorded[job_id] = (("running",), "queued", {
                    "stage": None, "progress": 0.0, "attempts": row["attempts"] - 1,
                    "owner": None, "lease": None}, lease)
                return
            if process.pid is not None:
                with contextlib.suppress(Exception):   # advisory: finds an orphan after a crash
                    store.set_worker(job_id, process.pid, process_start(process.pid))
            self.running[job_id] = (process, time.monotonic(), lease)
