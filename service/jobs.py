"""Durable jobs: SQLite rows under the data dir, files beside them, worker processes.

States: ``queued`` -> ``running`` -> ``done`` | ``failed``; ``cancelled`` by DELETE. A job
that was running when the service stopped is queued again on start (at most
``max_attempts`` runs in all) or marked failed with the reason; finished results stay until
they expire.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import shutil
import signal
import sqlite3
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import Settings
from .worker import compute, read_status

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, stage TEXT, progress REAL NOT NULL DEFAULT 0,
    created REAL NOT NULL, updated REAL NOT NULL, attempts INTEGER NOT NULL DEFAULT 0,
    mesh TEXT NOT NULL, params TEXT NOT NULL, format TEXT NOT NULL,
    figures TEXT, error TEXT, error_status INTEGER, result TEXT, finished REAL, pid INTEGER)
"""


def _context() -> multiprocessing.context.BaseContext:
    # A fork server forks clean children (no threads of the API process in them).
    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["pymeshlab_filters.pipeline", "service.worker"])
        return context
    return multiprocessing.get_context("spawn")


@dataclass
class Finished:
    """What a computation left: ok with figures and result file, or an error."""

    ok: bool
    figures: dict[str, Any] | None = None
    result: str | None = None
    status: int = 500
    detail: str = ""


class Runner:
    """Starts computations in child processes, at most ``settings.workers`` at once."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.context = _context()
        self.slots = threading.BoundedSemaphore(settings.workers)

    def start(self, folder: Path, mesh: str, params: dict, output_format: str,
              job_id: str | None = None, database: str | None = None,
              max_seconds: float | None = None):
        process = self.context.Process(
            target=compute, daemon=False,
            args=(str(folder), mesh, params, output_format, self.settings.memory_limit_mb,
                  self.settings.max_support, database, job_id, max_seconds))
        process.start()
        return process

    def run(self, folder: Path, mesh: str, params: dict, output_format: str,
            timeout: float) -> Finished:
        """Run one computation now (a free slot is awaited up to 30 s)."""
        if not self.slots.acquire(timeout=30):
            return Finished(False, status=503, detail="all workers are busy; retry, or use "
                                                      "/v1/jobs")
        try:
            process = self.start(folder, mesh, params, output_format, max_seconds=timeout)
            process.join(timeout)
            if process.is_alive():
                process.kill()
                process.join()
                return Finished(False, status=422,
                                detail=f"the computation took longer than {timeout:g} s: use "
                                       "/v1/jobs, a smaller t or variant 'laguerre'")
            return outcome(folder, process.exitcode, self.settings)
        finally:
            self.slots.release()


def outcome(folder: Path, exitcode: int | None, settings: Settings) -> Finished:
    status = read_status(folder)
    if status is None:
        # The child only dies without a word when its input broke the reader or the limits
        # (SIGSEGV in a mesh reader, SIGKILL at the memory cap): the client's to fix.
        how = f"signal {-exitcode}" if exitcode is not None and exitcode < 0 else \
            f"exit status {exitcode}"
        return Finished(False, status=422,
                        detail=f"the worker process died ({how}) while reading or filtering "
                               f"this mesh: it may be malformed, or need more than the memory "
                               f"limit ({settings.memory_limit_mb} MiB)")
    if status["ok"]:
        return Finished(True, figures=status["figures"], result=status["result"])
    return Finished(False, status=int(status["status"]), detail=status["detail"])


def stop_orphan(pid: int | None) -> None:
    """Kill a previous service's worker process, if that pid is still one."""
    if not pid:
        return
    try:
        command = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return
    if b"multiprocessing" in command or b"forkserver" in command:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


class JobStore:
    """Jobs in SQLite (``data_dir/jobs.sqlite``) and folders (``data_dir/jobs/<id>``)."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.root = Path(settings.data_dir)
        (self.root / "jobs").mkdir(parents=True, exist_ok=True)
        (self.root / "tmp").mkdir(parents=True, exist_ok=True)
        self.database = str(self.root / "jobs.sqlite")
        self.lock = threading.Lock()
        self.local = threading.local()
        self.connection = sqlite3.connect(self.database, check_same_thread=False, timeout=10)
        self.connection.row_factory = sqlite3.Row
        with self.lock, self.connection:
            self.connection.execute("PRAGMA journal_mode=WAL")
            self.connection.execute(SCHEMA)

    def folder(self, job_id: str) -> Path:
        return self.root / "jobs" / job_id

    def scratch(self) -> Path:
        """A fresh folder for a request that is not a job (removed by the caller)."""
        return self.root / "tmp" / uuid.uuid4().hex

    def new_id(self) -> str:
        return uuid.uuid4().hex

    def create(self, job_id: str, mesh: str, params: dict, output_format: str) -> None:
        now = time.time()
        with self.lock, self.connection:
            self.connection.execute(
                "INSERT INTO jobs (id, state, created, updated, mesh, params, format) VALUES "
                "(?, 'queued', ?, ?, ?, ?, ?)", (job_id, now, now, mesh, json.dumps(params),
                                                  output_format))

    def reader(self) -> sqlite3.Connection:
        """This thread's own connection for reads: in WAL mode they wait for no writer."""
        connection = getattr(self.local, "connection", None)
        if connection is None:
            connection = sqlite3.connect(self.database, timeout=10)
            connection.row_factory = sqlite3.Row
            self.local.connection = connection
        return connection

    def get(self, job_id: str) -> sqlite3.Row | None:
        return self.reader().execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()

    def update(self, job_id: str, **values: Any) -> None:
        values["updated"] = time.time()
        columns = ", ".join(f"{key} = ?" for key in values)
        with self.lock, self.connection:
            self.connection.execute(f"UPDATE jobs SET {columns} WHERE id = ?",
                                    (*values.values(), job_id))

    def delete(self, job_id: str) -> None:
        with self.lock, self.connection:
            self.connection.execute("DELETE FROM jobs WHERE id = ?", (job_id,))
        shutil.rmtree(self.folder(job_id), ignore_errors=True)

    def in_state(self, state: str) -> list[sqlite3.Row]:
        return self.reader().execute(
            "SELECT * FROM jobs WHERE state = ? ORDER BY created", (state,)).fetchall()

    def counts(self) -> dict[str, int]:
        rows = self.reader().execute(
            "SELECT state, COUNT(*) AS n FROM jobs GROUP BY state").fetchall()
        return {row["state"]: row["n"] for row in rows}

    def recover(self) -> None:
        """After a restart: re-queue interrupted jobs, or fail them with the reason.

        A worker of the previous service may outlive it (it was forked from the fork server):
        it is stopped first, so that two processes never write one job's folder.
        """
        for row in self.in_state("running"):
            stop_orphan(row["pid"])
            if row["attempts"] < self.settings.max_attempts:
                self.update(row["id"], state="queued", stage=None, progress=0.0)
            else:
                self.update(row["id"], state="failed", error_status=500, finished=time.time(),
                            error=f"the service stopped while this job was running, "
                                  f"{row['attempts']} times")
        shutil.rmtree(self.root / "tmp", ignore_errors=True)
        (self.root / "tmp").mkdir(parents=True, exist_ok=True)

    def expire(self, now: float | None = None) -> int:
        """Remove finished jobs older than the results' time to live."""
        cutoff = (now or time.time()) - self.settings.result_ttl_s
        rows = self.reader().execute(
            "SELECT id FROM jobs WHERE state IN ('done', 'failed', 'cancelled') AND "
            "finished IS NOT NULL AND finished < ?", (cutoff,)).fetchall()
        for row in rows:
            self.delete(row["id"])
        return len(rows)


class Dispatcher:
    """A thread that starts queued jobs in free slots and records how they end."""

    def __init__(self, store: JobStore, runner: Runner) -> None:
        self.store = store
        self.runner = runner
        self.running: dict[str, tuple[Any, float]] = {}
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self.loop, name="mahf-jobs", daemon=True)
        self.last_expiry = 0.0
        self.guard = threading.Lock()

    def start(self) -> None:
        self.store.recover()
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

    def cancel(self, job_id: str) -> None:
        with self.guard:
            entry = self.running.pop(job_id, None)
        if entry is not None:
            entry[0].kill()
            entry[0].join()
            self.runner.slots.release()

    def loop(self) -> None:
        while not self.stop_event.wait(0.1):
            try:
                self.step()
            except Exception:  # keep dispatching; the next step retries
                import traceback

                traceback.print_exc()

    def step(self) -> None:
        limit = self.runner.settings.time_limit_s
        with self.guard:
            for job_id, (process, started) in list(self.running.items()):
                overtime = time.monotonic() - started > limit
                if process.is_alive() and not overtime:
                    continue
                if overtime:
                    process.kill()
                process.join()
                del self.running[job_id]
                self.runner.slots.release()
                if overtime:
                    self.store.update(job_id, state="failed", finished=time.time(),
                                      error_status=422, error=f"the job took longer than "
                                      f"{limit:g} s and was stopped")
                else:
                    self.finish(job_id, process.exitcode)
            for row in self.store.in_state("queued"):
                if not self.runner.slots.acquire(blocking=False):
                    break
                folder = self.store.folder(row["id"])
                self.store.update(row["id"], state="running", stage="load", progress=0.0,
                                  attempts=row["attempts"] + 1)
                (folder / "status.json").unlink(missing_ok=True)
                process = self.runner.start(
                    folder, row["mesh"], json.loads(row["params"]), row["format"], row["id"],
                    self.store.database)
                self.store.update(row["id"], pid=process.pid)
                self.running[row["id"]] = (process, time.monotonic())
        if time.time() - self.last_expiry > 60:
            self.last_expiry = time.time()
            self.store.expire()

    def finish(self, job_id: str, exitcode: int | None) -> None:
        row = self.store.get(job_id)
        if row is None or row["state"] != "running":
            return
        result = outcome(self.store.folder(job_id), exitcode, self.runner.settings)
        now = time.time()
        if result.ok:
            self.store.update(job_id, state="done", stage="save", progress=1.0, finished=now,
                              figures=json.dumps(result.figures), result=result.result)
        else:
            self.store.update(job_id, state="failed", finished=now, error=result.detail,
                              error_status=result.status)
