"""The job store's database: SQLite in the data folder (the default: one service process owns
the jobs) or PostgreSQL at ``MAHF_DATABASE_URL`` (several API replicas share them).

Both speak the same SQL, written with ``?`` placeholders (PostgreSQL's driver is given
``%s``), upserts as ``ON CONFLICT … DO UPDATE`` and ``RETURNING``, which SQLite has had since
3.35. What differs is here: connections, the claim's row lock, the write probe, and the schema's
versioned migrations (:func:`migrate`).

PostgreSQL is reached with psycopg 3 and its connection pool: connections broken by a server
restart are checked and replaced before use, and a request waits at most the store's
``wait_s`` for one.
"""

from __future__ import annotations

import contextlib
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

Row = Any  # sqlite3.Row or a dict: both are read as row["column"]

# every version's steps, in order; a database records the versions applied in
# schema_version, so an upgrade adds what is missing and never needs a wiped database
TABLE_V1 = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, stage TEXT,
    progress DOUBLE PRECISION NOT NULL DEFAULT 0, created DOUBLE PRECISION NOT NULL,
    updated DOUBLE PRECISION NOT NULL, attempts INTEGER NOT NULL DEFAULT 0, mesh TEXT NOT NULL,
    params TEXT NOT NULL, format TEXT NOT NULL, figures TEXT, error TEXT,
    error_status INTEGER, result TEXT, finished DOUBLE PRECISION, pid INTEGER)
"""
# (version, what it adds: columns of jobs, or statements)
MIGRATIONS: list[tuple[int, list[tuple[str, str] | str]]] = [
    (1, [TABLE_V1]),
    (2, [("pid_start", "BIGINT"), ("bytes", "BIGINT NOT NULL DEFAULT 0")]),
    # several replicas: who runs a job (owner), the token of its current run (lease), and
    # when that run last showed it was alive (heartbeat)
    (3, [("owner", "TEXT"), ("lease", "TEXT"), ("heartbeat", "DOUBLE PRECISION"),
         "CREATE INDEX IF NOT EXISTS jobs_state_created ON jobs (state, created)",
         "CREATE TABLE IF NOT EXISTS probe (id INTEGER PRIMARY KEY, at DOUBLE PRECISION)"]),
]
SCHEMA_VERSION = MIGRATIONS[-1][0]
# any constant: the lock PostgreSQL replicas take while one of them migrates
MIGRATION_LOCK = 0x6D616866


class StoreError(RuntimeError):
    """The job database cannot be used: it does not answer, or its schema is not the one
    this service works with."""


class Database(Protocol):
    """What the job store needs of its database."""

    url: str
    #: whether other service processes may share the jobs (and the data folder)
    shared: bool

    def execute(self, sql: str, values: Sequence[Any] = (), timeout: float | None = None
                ) -> int:
        """Run one statement in a transaction of its own; the rows it changed. ``timeout``:
        the longest wait for a connection (PostgreSQL), else the store's."""
        ...

    def fetch(self, sql: str, values: Sequence[Any] = ()) -> list[Row]:
        """The rows of a query (or of a statement's ``RETURNING``), committed."""
        ...

    def transaction(self) -> contextlib.AbstractContextManager[Callable[..., list[Row]]]:
        """A transaction: yields ``run(sql, values) -> rows``, committed at the end."""
        ...

    def columns(self, run: Callable[..., list[Row]], table: str) -> set[str]:
        """The columns ``table`` has (inside a transaction's ``run``)."""
        ...

    def probe(self) -> str:
        """``"ok"`` if a row can be written now, else ``"full"``, ``"locked"``,
        ``"unreachable"`` or ``"unwritable"``."""
        ...

    def reason(self) -> str:
        """Why the database cannot be reached now (empty if it can)."""
        ...

    def close(self) -> None: ...


PROBE = ("INSERT INTO probe (id, at) VALUES (1, ?) ON CONFLICT (id) DO UPDATE SET "
         "at = excluded.at")


class SQLiteDatabase:
    """``jobs.sqlite`` in WAL mode: one writer connection behind a lock, and a connection
    per reading thread (WAL readers wait for no writer)."""

    shared = False

    def __init__(self, path: str, wait_s: float) -> None:
        self.url = path
        self.lock = threading.Lock()
        self.local = threading.local()
        self.connection = sqlite3.connect(path, check_same_thread=False, timeout=wait_s)
        self.connection.row_factory = sqlite3.Row
        with self.lock, self.connection:
            self.connection.execute("PRAGMA journal_mode=WAL")
            # in WAL mode this cannot corrupt the database; it syncs at checkpoints only
            self.connection.execute("PRAGMA synchronous=NORMAL")

    def _reader(self) -> sqlite3.Connection:
        connection = getattr(self.local, "connection", None)
        if connection is None:
            connection = sqlite3.connect(self.url, timeout=10)
            connection.row_factory = sqlite3.Row
            self.local.connection = connection
        return connection

    def execute(self, sql: str, values: Sequence[Any] = (), timeout: float | None = None
                ) -> int:
        with self.lock, self.connection:
            return self.connection.execute(sql, values).rowcount

    def fetch(self, sql: str, values: Sequence[Any] = ()) -> list[Row]:
        if sql.lstrip().upper().startswith("SELECT"):
            return self._reader().execute(sql, values).fetchall()
        with self.lock, self.connection:   # a write with RETURNING
            return self.connection.execute(sql, values).fetchall()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Callable[..., list[Row]]]:
        with self.lock, self.connection:
            yield lambda sql, values=(): self.connection.execute(sql, values).fetchall()

    def columns(self, run: Callable[..., list[Row]], table: str) -> set[str]:
        return {row[1] for row in run(f"PRAGMA table_info({table})")}

    def probe(self) -> str:
        try:
            with contextlib.closing(sqlite3.connect(self.url, timeout=0.5)) as probe, probe:
                probe.execute(PROBE, (time.time(),))
        except sqlite3.OperationalError as error:
            text = str(error)
            return "locked" if "locked" in text else "full" if "full" in text else \
                "unwritable"
        except sqlite3.Error:
            return "unwritable"
        return "ok"

    def reason(self) -> str:
        return ""

    def close(self) -> None:
        with contextlib.suppress(sqlite3.Error):
            self.connection.close()


class PostgresDatabase:
    """A PostgreSQL server, through a psycopg connection pool (autocommit statements; a
    transaction where several must hold together)."""

    shared = True

    def __init__(self, url: str, wait_s: float, max_connections: int = 8) -> None:
        try:
            import psycopg
            from psycopg.rows import dict_row
            from psycopg_pool import ConnectionPool
        except ImportError:
            raise StoreError("MAHF_DATABASE_URL names PostgreSQL, but psycopg is not "
                              "installed: pip install 'pymeshlab-mahf[postgres]'") from None
        self.url = url
        self.read_only = psycopg.errors.ReadOnlySqlTransaction
        self.full = psycopg.errors.DiskFull
        self.lock_timeout = psycopg.errors.LockNotAvailable
        self.pool = ConnectionPool(
            url, min_size=1, max_size=max_connections, timeout=wait_s, open=False,
            check=ConnectionPool.check_connection,
            kwargs={"autocommit": True, "row_factory": dict_row, "connect_timeout": 3,
                    # no statement of the store waits long for a row another one holds
                    "options": "-c lock_timeout=10s -c statement_timeout=30s"})
        self.pool.open(wait=False)

    @staticmethod
    def _sql(sql: str) -> str:
        return sql.replace("%", "%%").replace("?", "%s")

    def execute(self, sql: str, values: Sequence[Any] = (), timeout: float | None = None
                ) -> int:
        with self.pool.connection(timeout=timeout) as connection:
            return connection.execute(self._sql(sql), values).rowcount

    def fetch(self, sql: str, values: Sequence[Any] = ()) -> list[Row]:
        with self.pool.connection() as connection:
            cursor = connection.execute(self._sql(sql), values)
            return cursor.fetchall() if cursor.description else []

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Callable[..., list[Row]]]:
        with self.pool.connection() as connection, connection.transaction():
            def run(sql: str, values: Sequence[Any] = ()) -> list[Row]:
                cursor = connection.execute(self._sql(sql), values)
                return cursor.fetchall() if cursor.description else []

            yield run

    def columns(self, run: Callable[..., list[Row]], table: str) -> set[str]:
        rows = run("SELECT column_name FROM information_schema.columns WHERE table_name = ? "
                   "AND table_schema = current_schema()", (table,))
        return {row["column_name"] for row in rows}

    def probe(self) -> str:
        try:
            with self.pool.connection(timeout=2.0) as connection:
                connection.execute(self._sql(PROBE), (time.time(),))
        except self.full:
            return "full"
        except self.read_only:
            return "unwritable"
        except self.lock_timeout:
            return "locked"
        except Exception:   # the pool's timeout, a refused or broken connection
            return "unreachable"
        return "ok"

    def reason(self) -> str:
        import psycopg

        try:   # outside the pool, whose timeout hides the server's answer
            psycopg.connect(self.url, connect_timeout=3).close()
        except psycopg.Error as error:
            return str(error).strip()
        return ""

    def close(self) -> None:
        self.pool.close(timeout=2)


def connect(url: str | None, sqlite_path: str, wait_s: float) -> Database:
    """The database at ``url`` (``postgresql://…``), or SQLite at ``sqlite_path``."""
    if url is None:
        return SQLiteDatabase(sqlite_path, wait_s)
    if url.startswith(("postgresql://", "postgres://")):
        return PostgresDatabase(url, wait_s)
    raise StoreError(f"MAHF_DATABASE_URL must be a postgresql:// URL (got {url.split(':')[0]}"
                      ":…); leave it unset for SQLite in the data folder")


def migrate(database: Database, upgrade: bool = True) -> int:
    """Bring the schema to :data:`SCHEMA_VERSION` (with ``upgrade``), or check that it is
    there; returns the version. StoreError if it is newer than this service knows, or
    older and ``upgrade`` is off. On PostgreSQL the steps run in one transaction under an
    advisory lock, so replicas starting together migrate once."""
    try:
        return _migrate(database, upgrade)
    except StoreError:
        raise
    except Exception as error:   # the server's own: refused, down, no such database or role
        text = database.reason() or str(error).strip() or type(error).__name__
        raise StoreError(f"the job database cannot be used: {text.splitlines()[0]}") from None


def _migrate(database: Database, upgrade: bool) -> int:
    with database.transaction() as run:
        if isinstance(database, PostgresDatabase):
            run("SELECT pg_advisory_xact_lock(?)", (MIGRATION_LOCK,))
        run("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY, "
            "applied DOUBLE PRECISION NOT NULL)")
        current = int(run("SELECT COALESCE(MAX(version), 0) AS v FROM schema_version")[0]["v"])
        if current > SCHEMA_VERSION:
            raise StoreError(f"the job database's schema is at version {current}, newer than "
                              f"this service's {SCHEMA_VERSION}: upgrade mahf-service")
        if current < SCHEMA_VERSION and not upgrade:
            raise StoreError(f"the job database's schema is at version {current}, this "
                              f"service needs {SCHEMA_VERSION}: run `mahf-service migrate`")
        for version, steps in MIGRATIONS:
            if version <= current:
                continue
            for step in steps:
                if isinstance(step, str):
                    run(step)
                elif step[0] not in database.columns(run, "jobs"):
                    run(f"ALTER TABLE jobs ADD COLUMN {step[0]} {step[1]}")
            run("INSERT INTO schema_version (version, applied) VALUES (?, ?)",
                (version, time.time()))
    return SCHEMA_VERSION
