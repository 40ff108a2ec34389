"""The job store: every job's row in SQLite (``data_dir/jobs.sqlite``) and its folder
(``data_dir/jobs/<id>``). All SQL of the service is here.

States: ``queued`` -> ``running`` -> ``done`` | ``failed``; ``queued``/``running`` ->
``cancelled``. Every state change is a compare-and-set (``UPDATE … WHERE state IN (…)``) that
reports whether it happened, so two requests racing on one job cannot both win.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sqlite3
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from .config import Settings

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, stage TEXT, progress REAL NOT NULL DEFAULT 0,
    created REAL NOT NULL, updated REAL NOT NULL, attempts INTEGER NOT NULL DEFAULT 0,
    mesh TEXT NOT NULL, params TEXT NOT NULL, format TEXT NOT NULL,
    figures TEXT, error TEXT, error_status INTEGER, result TEXT, finished REAL, pid INTEGER,
    pid_start INTEGER, bytes INTEGER NOT NULL DEFAULT 0)
"""
# columns added after the first release, for databases made before them
ADDED = {"pid_start": "INTEGER", "bytes": "INTEGER NOT NULL DEFAULT 0"}
ACTIVE = ("queued", "running")
PROGRESS_WAIT_S = 0.2
FINISHED = ("done", "failed", "cancelled")


def write_progress(database: str, job_id: str, stage: str, fraction: float,
                   connection: sqlite3.Connection | None = None) -> sqlite3.Connection:
    """A running job's stage and fraction, from its worker process (advisory: a failed write
    is ignored). Returns the connection, for the next call to reuse."""
    # the worker's heartbeat thread may write while its main thread reads a mesh
    # a short wait: a progress line is not worth stalling the computation for a locked store
    connection = connection or sqlite3.connect(database, timeout=PROGRESS_WAIT_S,
                                               check_same_thread=False)
    with contextlib.suppress(sqlite3.Error), connection:
        connection.execute(
            "UPDATE jobs SET stage = ?, progress = ?, updated = ? WHERE id = ? AND "
            "state = 'running'", (stage, round(min(max(fraction, 0.0), 1.0), 4), time.time(),
                                  job_id))
    return connection


class JobStore:
    """Jobs in SQLite and folders under ``settings.data_dir``."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.root = Path(settings.data_dir)
        (self.root / "jobs").mkdir(parents=True, exist_ok=True)
        (self.root / "tmp").mkdir(parents=True, exist_ok=True)
        self.database = str(self.root / "jobs.sqlite")
        self.lock = threading.Lock()
        self.local = threading.local()
        # the last write probe's (monotonic time, answer), see writable()
        self._writable: tuple[float, str] | None = None
        self.connection = sqlite3.connect(self.database, check_same_thread=False,
                                          timeout=settings.store_wait_s)
        self.connection.row_factory = sqlite3.Row
        with self.lock, self.connection:
            self.connection.execute("PRAGMA journal_mode=WAL")
            # in WAL mode this cannot corrupt the database; it syncs at checkpoints only
            self.connection.execute("PRAGMA synchronous=NORMAL")
            self.connection.execute(SCHEMA)
            have = {row[1] for row in self.connection.execute("PRAGMA table_info(jobs)")}
            for column, kind in ADDED.items():
                if column not in have:
                    self.connection.execute(f"ALTER TABLE jobs ADD COLUMN {column} {kind}")

    # -- places ------------------------------------------------------------------------------

    def folder(self, job_id: str) -> Path:
        return self.root / "jobs" / job_id

    def scratch(self) -> Path:
        """A fresh folder for a request that is not a job (removed by the caller)."""
        return self.root / "tmp" / uuid.uuid4().hex

    def new_id(self) -> str:
        return uuid.uuid4().hex

    # -- reads -------------------------------------------------------------------------------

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

    def in_state(self, state: str) -> list[sqlite3.Row]:
        return self.reader().execute(
            "SELECT * FROM jobs WHERE state = ? ORDER BY created", (state,)).fetchall()

    def recent(self, ids: list[str]) -> list[sqlite3.Row]:
        marks = ",".join("?" * len(ids))
        return self.reader().execute(
            f"SELECT * FROM jobs WHERE id IN ({marks}) ORDER BY created DESC", ids).fetchall()

    def counts(self) -> dict[str, int]:
        rows = self.reader().execute(
            "SELECT state, COUNT(*) AS n FROM jobs GROUP BY state").fetchall()
        return {row["state"]: row["n"] for row in rows}

    def usage(self) -> int:
        """Bytes the jobs hold on disk (inputs of active jobs, results of finished ones)."""
        row = self.reader().execute("SELECT COALESCE(SUM(bytes), 0) FROM jobs").fetchone()
        return int(row[0])

    # -- writes ------------------------------------------------------------------------------

    def _execute(self, sql: str, values: tuple) -> int:
        with self.lock, self.connection:
            return self.connection.execute(sql, values).rowcount

    def create(self, job_id: str, mesh: str, params: dict, output_format: str,
               size: int) -> None:
        now = time.time()
        self._execute(
            "INSERT INTO jobs (id, state, created, updated, mesh, params, format, bytes) "
            "VALUES (?, 'queued', ?, ?, ?, ?, ?, ?)",
            (job_id, now, now, mesh, json.dumps(params), output_format, size))

    def transition(self, job_id: str, from_states: tuple[str, ...], to_state: str,
                   **values: Any) -> bool:
        """Move a job from one of ``from_states`` to ``to_state`` (with more columns set);
        False when it was in none of them (another request or the dispatcher won)."""
        values["state"] = to_state
        values["updated"] = time.time()
        columns = ", ".join(f"{key} = ?" for key in values)
        marks = ",".join("?" * len(from_states))
        return self._execute(f"UPDATE jobs SET {columns} WHERE id = ? AND state IN ({marks})",
                             (*values.values(), job_id, *from_states)) == 1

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

    def folder_size(self, job_id: str) -> int:
        """Bytes under a job's folder now."""
        return _tree_size(self.folder(job_id))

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
        try:
            with contextlib.closing(sqlite3.connect(self.database, timeout=0.5)) as probe, \
                    probe:
                probe.execute("CREATE TABLE IF NOT EXISTS probe (id INTEGER PRIMARY KEY, "
                              "at REAL)")
                probe.execute("INSERT OR REPLACE INTO probe VALUES (1, ?)", (time.time(),))
        except sqlite3.OperationalError as error:
            text = str(error)
            return "locked" if "locked" in text else "full" if "full" in text else \
                "unwritable"
        except sqlite3.Error:
            return "unwritable"
        return "ok"

    def drop_input(self, job_id: str) -> None:
        """A finished job keeps its result only; its row's size follows."""
        folder = self.folder(job_id)
        shutil.rmtree(folder / "input", ignore_errors=True)
        self.set_bytes(job_id, _tree_size(folder))

    def expire(self, now: float | None = None) -> int:
        """Remove finished jobs older than the results' time to live."""
        cutoff = (now or time.time()) - self.settings.result_ttl_s
        marks = ",".join("?" * len(FINISHED))
        rows = self.reader().execute(
            f"SELECT id FROM jobs WHERE state IN ({marks}) AND finished IS NOT NULL AND "
            "finished < ?", (*FINISHED, cutoff)).fetchall()
        return sum(self.delete_finished(row["id"]) for row in rows)


    def sweep_orphans(self, min_age_s: float = 0.0) -> int:
        """Remove job folders that have no row (left by a crash between a job's folder and
        its row), at least ``min_age_s`` old; returns how many."""
        removed = 0
        now = time.time()
        for path in (self.root / "jobs").iterdir():
            try:
                young = now - path.stat().st_mtime < min_age_s
            except FileNotFoundError:
                continue
            if young or self.get(path.name) is not None:
                continue
            shutil.rmtree(path, ignore_errors=True)
            removed += 1
        return removed


def _tree_size(folder: Path) -> int:
    """Bytes of the files under `folder`; 0 if it is gone, even while being walked (a
    concurrent DELETE may remove a job's folder at any moment)."""
    size = 0
    for root, _dirs, files in os.walk(folder):   # os.walk ignores vanished folders
        for name in files:
            with contextlib.suppress(FileNotFoundError):
                size += os.stat(os.path.join(root, name)).st_size
    return size
