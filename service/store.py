"""The job store: every job's row in the database (SQLite at ``data_dir/jobs.sqlite`` by
default, PostgreSQL at ``MAHF_DATABASE_URL`` for several replicas; see
:mod:`service.database`) and its folder (``data_dir/jobs/<id>``, on storage every replica
reaches). All SQL of the service is here and in :mod:`service.database`.

States: ``queued`` -> ``running`` -> ``done`` | ``failed``; ``queued``/``running`` ->
``cancelled``. Every state change is a compare-and-set (``UPDATE … WHERE state IN (…)``) that
reports whether it happened, so two requests racing on one job cannot both win. A queued job
is claimed by one dispatcher (:meth:`JobStore.claim`: ``FOR UPDATE SKIP LOCKED`` on
PostgreSQL), which then holds it by a lease token, renewed by heartbeats
(:meth:`JobStore.renew`); a job whose heartbeat stops is taken over (:meth:`JobStore.stale`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sqlite3
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .config import Settings
from .database import Database, Row, connect, migrate

ACTIVE = ("queued", "running")
PROGRESS_WAIT_S = 0.2
FINISHED = ("done", "failed", "cancelled")
# the tmp folders another replica left, removed after this long unused
STALE_TMP_S = 24 * 3600.0


PROGRESS_SQL = ("UPDATE jobs SET stage = ?, progress = ?, updated = ? WHERE id = ? AND "
                "state = 'running'")


def _progress_values(job_id: str, stage: str, fraction: float) -> tuple:
    return stage, round(min(max(fraction, 0.0), 1.0), 4), time.time(), job_id


def write_progress(database: str, job_id: str, stage: str, fraction: float,
                   connection: sqlite3.Connection | None = None) -> sqlite3.Connection:
    """A running job's stage and fraction, from its worker process, in the SQLite store at
    ``database`` (advisory: a failed write is ignored). Returns the connection, for the next
    call to reuse."""
    # the worker's heartbeat thread may write while its main thread reads a mesh
    # a short wait: a progress line is not worth stalling the computation for a locked store
    connection = connection or sqlite3.connect(database, timeout=PROGRESS_WAIT_S,
                                               check_same_thread=False)
    with contextlib.suppress(sqlite3.Error), connection:
        connection.execute(PROGRESS_SQL, _progress_values(job_id, stage, fraction))
    return connection


class JobStore:
    """Jobs in the database and in folders under ``settings.data_dir``."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.root = Path(settings.data_dir)
        (self.root / "jobs").mkdir(parents=True, exist_ok=True)
        self.db: Database = connect(settings.database_url, str(self.root / "jobs.sqlite"),
                                    settings.store_wait_s)
        #: this process's name in the ``owner`` column of the jobs it runs
        self.replica = settings.replica_id or f"{os.uname().nodename}-{os.getpid()}"
        # a replica's uploads in progress, apart from the others' (the data folder is shared)
        self.tmp = self.root / "tmp" / self.replica if self.db.shared else self.root / "tmp"
        self.tmp.mkdir(parents=True, exist_ok=True)
        # the last write probe's (monotonic time, answer), see writable()
        self._writable: tuple[float, str] | None = None
        try:
            migrate(self.db, upgrade=settings.migrate)
        except BaseException:
            self.db.close()
            raise

    @property
    def database(self) -> str | None:
        """Where a worker process writes its progress itself: the SQLite file; None with
        PostgreSQL (the dispatcher relays ``progress.json`` with its heartbeats)."""
        return None if self.db.shared else self.db.url

    def close(self) -> None:
        self.db.close()

    # -- places ------------------------------------------------------------------------------

    def folder(self, job_id: str) -> Path:
        return self.root / "jobs" / job_id

    def scratch(self) -> Path:
        """A fresh folder for a request that is not a job (removed by the caller)."""
        return self.tmp / uuid.uuid4().hex

    def new_id(self) -> str:
        return uuid.uuid4().hex

    # -- reads -------------------------------------------------------------------------------

    def get(self, job_id: str) -> Row | None:
        rows = self.db.fetch("SELECT * FROM jobs WHERE id = ?", (job_id,))
        return rows[0] if rows else None

    def in_state(self, state: str) -> list[Row]:
        return self.db.fetch("SELECT * FROM jobs WHERE state = ? ORDER BY created", (state,))

    def recent(self, ids: list[str]) -> list[Row]:
        marks = ",".join("?" * len(ids))
        return self.db.fetch(f"SELECT * FROM jobs WHERE id IN ({marks}) ORDER BY created DESC",
                             ids)

    def counts(self) -> dict[str, int]:
        rows = self.db.fetch("SELECT state, COUNT(*) AS n FROM jobs GROUP BY state")
        return {row["state"]: row["n"] for row in rows}

    def usage(self) -> int:
        """Bytes the jobs hold on disk (inputs of active jobs, results of finished ones)."""
        return int(self.db.fetch("SELECT COALESCE(SUM(bytes), 0) AS n FROM jobs")[0]["n"])

    # -- writes ------------------------------------------------------------------------------

    def _execute(self, sql: str, values: tuple) -> int:
        return self.db.execute(sql, values)

    def create(self, job_id: str, mesh: str, params: dict, output_format: str,
               size: int) -> None:
        now = time.time()
        self._execute(
            "INSERT INTO jobs (id, state, created, updated, mesh, params, format, bytes) "
            "VALUES (?, 'queued', ?, ?, ?, ?, ?, ?)",
            (job_id, now, now, mesh, json.dumps(params), output_format, size))

    def transition(self, job_id: str, from_states: tuple[str, ...], to_state: str,
                   held_by: str | None = None, beat_before: float | None = None,
                   **values: Any) -> bool:
        """Move a job from one of ``from_states`` to ``to_state`` (with more columns set);
        False when it was in none of them (another request or the dispatcher won), or, with
        ``held_by`` (a lease), when the job's current run is not that one (it was taken
        over), or, with ``beat_before`` (a time), when its run's heartbeat is not older."""
        values["state"] = to_state
        values["updated"] = time.time()
        columns = ", ".join(f"{key} = ?" for key in values)
        marks = ",".join("?" * len(from_states))
        guards, extra = "", []
        if held_by is not None:
            guards, extra = " AND lease = ?", [held_by]
        if beat_before is not None:
            guards += " AND COALESCE(heartbeat, updated) < ?"
            extra.append(beat_before)
        return self._execute(
            f"UPDATE jobs SET {columns} WHERE id = ? AND state IN ({marks}){guards}",
            (*values.values(), job_id, *from_states, *extra)) == 1

    def claim(self) -> Row | None:
        """The oldest queued job, now running under a new lease held by this replica (its
        row, with ``lease``); None if none is queued. Two dispatchers never claim one job:
        the row is locked and skipped by the others (PostgreSQL), or the one writer's
        compare-and-set decides (SQLite)."""
        now = time.time()
        lock = " FOR UPDATE SKIP LOCKED" if self.db.shared else ""
        rows = self.db.fetch(
            "UPDATE jobs SET state = 'running', stage = 'load', progress = 0, "
            "attempts = attempts + 1, owner = ?, lease = ?, heartbeat = ?, updated = ? "
            "WHERE state = 'queued' AND id = (SELECT id FROM jobs WHERE state = 'queued' "
            f"ORDER BY created LIMIT 1{lock}) RETURNING *",
            (self.replica, uuid.uuid4().hex, now, now))
        return rows[0] if rows else None

    def renew(self, leases: dict[str, str],
              progress: dict[str, tuple[str, float]] | None = None) -> set[str]:
        """Heartbeat of this replica's running jobs (job id -> lease), with the progress
        their computations reported in their folders; returns the ids still held (a job
        cancelled, or taken over after a lapse, is not)."""
        held = set()
        now = time.time()
        # a heartbeat that waits long for a connection is late anyway: fail it soon
        wait = min(self.settings.store_wait_s, self.settings.lease_s / 8)
        for job_id, lease in leases.items():
            stage, fraction = (progress or {}).get(job_id, (None, None))
            changed = self.db.execute(
                "UPDATE jobs SET heartbeat = ?, stage = COALESCE(?, stage), "
                "progress = COALESCE(?, progress) WHERE id = ? AND lease = ? AND "
                "state = 'running'", (now, stage, fraction, job_id, lease), timeout=wait)
            if changed:
                held.add(job_id)
        return held

    def stale(self, cutoff: float) -> list[Row]:
        """Running jobs whose last heartbeat came before ``cutoff`` (a time: their replica
        died, or lost the database and stopped them)."""
        return self.db.fetch("SELECT * FROM jobs WHERE state = 'running' AND "
                             "COALESCE(heartbeat, updated) < ? ORDER BY created", (cutoff,))

    def progress_writer(self) -> Callable[[str, str, float], None]:
        """``write(job_id, stage, fraction)``: a running job's progress, written by a thread
        that must not wait for the store (advisory: a write that fails, or would wait, is
        dropped)."""
        if not self.db.shared:
            connection: list[sqlite3.Connection | None] = [None]

            def write(job_id: str, stage: str, fraction: float) -> None:
                connection[0] = write_progress(self.db.url, job_id, stage, fraction,
                                               connection[0])

            return write

        def write_shared(job_id: str, stage: str, fraction: float) -> None:
            with contextlib.suppress(Exception):
                self.db.execute(PROGRESS_SQL, _progress_values(job_id, stage, fraction),
                                timeout=PROGRESS_WAIT_S)

        return write_shared

    def set_worker(self, job_id: str, pid: int, pid_start: int | None) -> None:
        self._execute("UPDATE jobs SET pid = ?, pid_start = ? WHERE id = ? AND state = "
                      "'running'", (pid, pid_start, job_id))

    def set_bytes(self, job_id: str, size: int) -> None:
        self._execute("UPDATE jobs SET bytes = ? WHERE id = ?", (size, job_id))

    def delete_finished(self, job_id: str) -> bool:
        """Remove a finished job and its files; False if it is not (or no longer) finished."""
        marks = ",".join("?" * len(FINISHED))
        removed = self._execute(f"DELETE FROM jobs WHERE id = ? AND state IN ({marks})",
                                (job_id, *FINISHED)) == 1
        if removed:
            shutil.rmtree(self.folder(job_id), ignore_errors=True)
        return removed

    def folder_size(self, job_id: str, without_input: bool = False) -> int:
        """Bytes under a job's folder now (``without_input``: what it will hold once its
        input is dropped)."""
        folder = self.folder(job_id)
        return _tree_size(folder) - (_tree_size(folder / "input") if without_input else 0)

    def has_room(self) -> bool:
        """Whether the data disk has ``min_free_bytes`` free now (one statvfs call)."""
        try:
            return shutil.disk_usage(self.root).free >= self.settings.min_free_bytes
        except OSError:
            return False

    def writable(self) -> str:
        """``"ok"`` if a row can be written now, else what stops it: ``"full"`` (the disk has
        less than ``min_free_bytes`` free, or SQLite says so), ``"locked"`` (another process
        holds the write lock), ``"unwritable"``. Probed at most once a second (the last
        answer is kept meanwhile)."""
        if self._writable is not None and time.monotonic() - self._writable[0] < 1.0:
            return self._writable[1]
        answer = self._probe_write()
        self._writable = (time.monotonic(), answer)
        return answer

    def _probe_write(self) -> str:
        if not self.has_room():
            return "full"
        return self.db.probe()

    def remove_input(self, job_id: str) -> None:
        """Delete a job's input files (its row is left as it is)."""
        shutil.rmtree(self.folder(job_id) / "input", ignore_errors=True)

    def drop_input(self, job_id: str) -> None:
        """A finished job keeps its result only; its row's size follows."""
        self.remove_input(job_id)
        self.set_bytes(job_id, _tree_size(self.folder(job_id)))

    def expire(self, now: float | None = None) -> int:
        """Remove finished jobs older than the results' time to live."""
        cutoff = (now or time.time()) - self.settings.result_ttl_s
        marks = ",".join("?" * len(FINISHED))
        rows = self.db.fetch(
            f"SELECT id FROM jobs WHERE state IN ({marks}) AND finished IS NOT NULL AND "
            "finished < ?", (*FINISHED, cutoff))
        return sum(self.delete_finished(row["id"]) for row in rows)

    def clear_tmp(self) -> None:
        """On start: this replica's unfinished uploads go, and other replicas' tmp folders
        unused for :data:`STALE_TMP_S` (a replica that is gone)."""
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir(parents=True, exist_ok=True)
        if not self.db.shared:
            return
        for path in (self.root / "tmp").iterdir():
            with contextlib.suppress(FileNotFoundError):
                if path != self.tmp and time.time() - path.stat().st_mtime > STALE_TMP_S:
                    shutil.rmtree(path, ignore_errors=True)

    def sweep_orphans(self, min_age_s: float = 0.0) -> int:
        """Remove job folders that have no row (left by a crash between a job's folder and
        its row), at least ``min_age_s`` old; returns how many."""
        now = time.time()
        old = []
        for path in (self.root / "jobs").iterdir():
            with contextlib.suppress(FileNotFoundError):
                if now - path.stat().st_mtime >= min_age_s:
                    old.append(path)
        if not old:
            return 0
        # the rows after the folders: a folder listed has its row by now, or never will
        rows = {row["id"] for row in self.db.fetch("SELECT id FROM jobs")}
        orphans = [path for path in old if path.name not in rows]
        for path in orphans:
            shutil.rmtree(path, ignore_errors=True)
        return len(orphans)


def _tree_size(folder: Path) -> int:
    """Bytes of the files under `folder`; 0 if it is gone, even while being walked (a
    concurrent DELETE may remove a job's folder at any moment)."""
    size = 0
    for root, _dirs, files in os.walk(folder):   # os.walk ignores vanished folders
        for name in files:
            with contextlib.suppress(FileNotFoundError):
                size += os.stat(os.path.join(root, name)).st_size
    return size
