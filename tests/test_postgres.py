"""The job store on a real PostgreSQL server (Debian's package, started here by
:mod:`postgres`), shared by several API replicas; and the schema's versioned migrations, on
SQLite and PostgreSQL."""

from __future__ import annotations

import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from helpers import free_port, problem_of, sphere_obj, start_service, stop_service, wait_for
from plyfile import PlyData
from postgres import PostgresServer

from service.config import Settings
from service.database import SCHEMA_VERSION, StoreError, connect, migrate
from service.store import JobStore

PARAMS = '{"t": [2], "method": "exact"}'


@pytest.fixture(scope="module")
def postgres():
    server = PostgresServer(free_port())
    yield server
    server.close()


@pytest.fixture
def database(postgres):
    postgres.reset()
    return postgres.url


def store(tmp_path, url: str, name: str) -> JobStore:
    return JobStore(Settings(data_dir=tmp_path / "data", database_url=url, replica_id=name))


# -- schema --------------------------------------------------------------------------------

FIRST_RELEASE = """
CREATE TABLE jobs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, stage TEXT, progress REAL NOT NULL DEFAULT 0,
    created REAL NOT NULL, updated REAL NOT NULL, attempts INTEGER NOT NULL DEFAULT 0,
    mesh TEXT NOT NULL, params TEXT NOT NULL, format TEXT NOT NULL,
    figures TEXT, error TEXT, error_status INTEGER, result TEXT, finished REAL, pid INTEGER)
"""


def test_an_old_sqlite_database_is_upgraded_in_place_and_keeps_its_jobs(tmp_path):
    folder = tmp_path / "data"
    folder.mkdir()
    with sqlite3.connect(folder / "jobs.sqlite") as old:   # as the first release left it
        old.execute(FIRST_RELEASE)
        old.execute("INSERT INTO jobs (id, state, created, updated, mesh, params, format, "
                    "figures, result, finished) VALUES (?, 'done', 1, 1, 'm.obj', '{}', 'ply', "
                    "'{}', 'result.ply', 2)", ("a" * 32,))
    settings = Settings(data_dir=folder, migrate=False)
    with pytest.raises(StoreError, match=r"schema is at version 0, this service needs "
                                         rf"{SCHEMA_VERSION}: run `mahf-service migrate`"):
        JobStore(settings)
    done = subprocess.run([sys.executable, "-c", "from service.main import main; "
                           "raise SystemExit(main())", "migrate", "--data-dir", str(folder)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == (f"mahf-service: the job database's schema is at version "
                                   f"{SCHEMA_VERSION}")
    jobs = JobStore(settings)   # now it starts, with the old job as it was
    row = jobs.get("a" * 32)
    assert (row["state"], row["result"], row["bytes"], row["owner"]) == ("done", "result.ply",
                                                                         0, None)
    versions = [r[0] for r in sqlite3.connect(folder / "jobs.sqlite").execute(
        "SELECT version FROM schema_version ORDER BY version")]
    assert versions == list(range(1, SCHEMA_VERSION + 1))
    jobs.close()


def test_a_database_from_a_newer_service_is_refused(tmp_path, database):
    for url in (None, database):
        db = connect(url, str(tmp_path / "jobs.sqlite"), 5)
        migrate(db)
        with db.transaction() as run:
            run("INSERT INTO schema_version (version, applied) VALUES (?, 0)",
                (SCHEMA_VERSION + 1,))
        with pytest.raises(StoreError, match=rf"at version {SCHEMA_VERSION + 1}, newer than "
                                             rf"this service's {SCHEMA_VERSION}"):
            migrate(db)
        db.close()


def test_replicas_starting_together_migrate_once(tmp_path, database):
    with ThreadPoolExecutor(4) as pool:
        stores = list(pool.map(lambda i: store(tmp_path, database, f"r{i}"), range(4)))
    rows = stores[0].db.fetch("SELECT version FROM schema_version ORDER BY version")
    assert [row["version"] for row in rows] == list(range(1, SCHEMA_VERSION + 1))
    for each in stores:
        each.close()


def test_an_unreachable_server_is_named_at_start(tmp_path):
    port = free_port()   # nothing listens there
    done = subprocess.run([sys.executable, "-c", "from service.main import main; "
                           "raise SystemExit(main())", "--data-dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "MAHF_DATABASE_URL":
                               f"postgresql://postgres@127.0.0.1:{port}/mahf",
                               "MAHF_STORE_WAIT_S": "2"})
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert lines[-1].startswith("mahf-service: error: the job database cannot be used: "
                                "connection failed: ")
    assert f'port {port} failed: Connection refused' in lines[-1]


# -- claims and leases ---------------------------------------------------------------------

def test_two_dispatchers_racing_for_one_job_one_wins(tmp_path, database):
    first, second = store(tmp_path, database, "a"), store(tmp_path, database, "b")
    for round_ in range(30):
        job_id = f"{round_:032x}"
        first.create(job_id, "m.obj", {}, "ply", 1)
        barrier = threading.Barrier(2)

        def claim(jobs: JobStore, barrier: threading.Barrier = barrier):
            barrier.wait()
            return jobs.claim()

        with ThreadPoolExecutor(2) as pool:
            claims = list(pool.map(claim, (first, second)))
        won = [c for c in claims if c is not None]
        assert len(won) == 1 and won[0]["id"] == job_id, claims
        row = first.get(job_id)
        assert (row["state"], row["attempts"], row["lease"]) == ("running", 1, won[0]["lease"])
        assert row["owner"] == ("a" if claims[0] is not None else "b")
    # many queued jobs, two claimers until the queue is empty: each job exactly once
    for index in range(40):
        first.create(f"{100 + index:032x}", "m.obj", {}, "ply", 1)

    def drain(jobs: JobStore) -> list[str]:
        mine = []
        while (row := jobs.claim()) is not None:
            mine.append(row["id"])
        return mine

    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(drain, (first, second))
    assert not set(a) & set(b) and len(a) + len(b) == 40
    first.close()
    second.close()


def test_a_lease_decides_who_records_a_job(tmp_path, database):
    jobs = store(tmp_path, database, "a")
    jobs.create("c" * 32, "m.obj", {}, "ply", 1)
    run = jobs.claim()
    assert jobs.renew({run["id"]: run["lease"]}, {run["id"]: ("filter", 0.25)}) == {run["id"]}
    row = jobs.get(run["id"])
    assert (row["stage"], row["progress"]) == ("filter", 0.25)
    assert jobs.stale(time.time() - 60) == []
    assert [r["id"] for r in jobs.stale(time.time() + 1)] == [run["id"]]
    # a take-over decided on a heartbeat that has been renewed since is refused
    beat = jobs.get(run["id"])["heartbeat"]
    assert not jobs.transition(run["id"], ("running",), "queued", held_by=run["lease"],
                               beat_before=beat, owner=None, lease=None)
    # taken over: queued again; the old run's heartbeat and ending are refused
    assert jobs.transition(run["id"], ("running",), "queued", held_by=run["lease"],
                           beat_before=beat + 1, owner=None, lease=None)
    assert jobs.renew({run["id"]: run["lease"]}) == set()
    assert not jobs.transition(run["id"], ("queued", "running"), "done", held_by=run["lease"])
    again = jobs.claim()
    assert again["attempts"] == 2 and again["lease"] != run["lease"]
    assert jobs.transition(again["id"], ("running",), "done", held_by=again["lease"])
    jobs.close()


# -- replicas ------------------------------------------------------------------------------

def submit(base: str, mesh: bytes) -> str:
    response = httpx.post(f"{base}/v1/jobs", files=[("files", ("ball.obj", mesh))],
                          data={"params": PARAMS}, timeout=60)
    assert response.status_code == 202, response.text
    return response.json()["job_id"]


def quality_of(ply: bytes) -> np.ndarray:
    """The R² of a result PLY (its vertices' quality)."""
    return PlyData.read(io.BytesIO(ply))["vertex"]["quality"]


def state_of(base: str, job_id: str) -> dict:
    return httpx.get(f"{base}/v1/jobs/{job_id}", timeout=30).json()


def replica(tmp_path, url: str, name: str, **settings: str):
    port = free_port()
    process = start_service(tmp_path / "data", port, log=tmp_path / f"{name}.log",
                            database_url=url, replica_id=name, workers="2", **settings)
    return process, f"http://127.0.0.1:{port}"


def session_alive(sid: int) -> list[int]:
    """Processes of session ``sid`` still running (a killed replica's computations)."""
    alive = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
                if os.getsid(int(entry)) == sid and state != "Z":
                    alive.append(int(entry))
            except OSError:
                continue
    return alive


def replica_logs(tmp_path) -> dict[str, list[str]]:
    """The last lines the replicas logged (at warning level: what a failure's message
    shows)."""
    return {log.stem: log.read_text(errors="replace").splitlines()[-20:]
            for log in sorted(tmp_path.glob("*.log"))}


@pytest.mark.slow
def test_fifty_jobs_on_two_replicas_one_killed_mid_run(tmp_path, database):
    leases = {"lease_s": "6", "heartbeat_s": "0.5"}
    (a, base_a), (b, base_b) = (replica(tmp_path, database, "a", **leases),
                                replica(tmp_path, database, "b", **leases))
    mesh = sphere_obj()
    try:
        # twenty jobs through both replicas; the other thirty through b while a is killed, so
        # that the queue is not empty then, however slow the machine is
        with ThreadPoolExecutor(8) as pool:
            ids = list(pool.map(lambda i: submit((base_a, base_b)[i % 2], mesh), range(20)))
        feeding = ThreadPoolExecutor(4)
        later = feeding.map(lambda i: submit(base_b, mesh), range(30))
        probe = JobStore(Settings(data_dir=tmp_path / "data", database_url=database))

        def running_on_a():
            return [r["id"] for r in probe.in_state("running") if r["owner"] == "a"]

        wait_for(lambda: running_on_a() and any(r["owner"] == "a" for r in
                                                probe.in_state("done")), 120,
                 "replica a running a job, one of its jobs done", every=0.05)
        os.kill(a.pid, signal.SIGKILL)   # a crash: the replica's process alone
        a.wait()
        victims = running_on_a()   # what it held when it died (its lease has 6 s to run)
        assert victims
        # its computations end with it (they watch it), so none can finish a second time
        wait_for(lambda: not session_alive(a.pid), 10, "the killed replica's computations end")
        ids += list(later)
        feeding.shutdown()
        finals = {job_id: wait_for(lambda j=job_id: (s := state_of(base_b, j))["state"] in
                                   ("done", "failed", "cancelled") and s, 300,
                                   f"job {job_id} ending") for job_id in ids}
        rows = {r["id"]: r for r in probe.db.fetch("SELECT * FROM jobs")}
        unfinished = {j: (s["state"], s.get("error"), rows[j]["attempts"], rows[j]["owner"])
                      for j, s in finals.items() if s["state"] != "done"}
        assert not unfinished, (unfinished, victims, replica_logs(tmp_path))
        assert len(rows) == 50
        # the jobs a was running ran again, on b, and once more only
        runs = {j: (rows[j]["attempts"], rows[j]["owner"]) for j in ids}
        assert all(runs[v] == (2, "b") for v in victims), (runs, replica_logs(tmp_path))
        assert all(runs[j][0] == 1 for j in ids if j not in victims), (
            runs, victims, replica_logs(tmp_path))
        owners = {rows[j]["owner"] for j in ids}
        assert owners == {"a", "b"}   # both replicas ran jobs to the end
        # every result is served by the replica that is left, the same for the same input
        r2 = set()
        for job_id in ids:
            result = httpx.get(f"{base_b}/v1/jobs/{job_id}/result", timeout=30)
            assert result.status_code == 200
            r2.add(quality_of(result.content).tobytes())
        assert len(r2) == 1
        probe.close()
    finally:
        if a.poll() is None:
            a.kill()
        stop_service(b)


@pytest.mark.slow
def test_postgres_restart_while_jobs_run(tmp_path, postgres, database):
    settings = {"lease_s": "20", "heartbeat_s": "0.5", "store_wait_s": "2"}
    (process, base), (other, other_base) = (replica(tmp_path, database, "a", **settings),
                                            replica(tmp_path, database, "b", **settings))
    mesh = sphere_obj()
    try:
        ids = [submit(base, mesh) for _ in range(8)]
        wait_for(lambda: any(state_of(base, j)["state"] == "running" for j in ids), 60,
                 "a job running", every=0.05)
        postgres.stop("fast")   # every connection the replica holds is broken
        try:
            health = httpx.get(f"{base}/healthz", timeout=30)
            assert health.status_code == 503
            assert (health.json()["status"], health.json()["store"],
                    health.json()["database"]) == ("degraded", "unreachable", "postgresql")
            detail = problem_of(httpx.get(f"{base}/v1/jobs/{ids[-1]}", timeout=30), 503)
            assert detail == "the job database cannot be reached right now; retry later"
        finally:
            postgres.start()
        for each in (base, other_base):
            wait_for(lambda each=each: httpx.get(f"{each}/healthz", timeout=30)
                     .status_code == 200, 60, "/healthz back to 200 once the server is back")
        finals = [wait_for(lambda j=job_id: (s := state_of(base, j))["state"] in
                           ("done", "failed") and s, 300, "the job ending") for job_id in ids]
        assert [f["state"] for f in finals] == ["done"] * 8
        # the outage was shorter than the lease: no job was run twice, on either replica
        probe = JobStore(Settings(data_dir=tmp_path / "data", database_url=database))
        assert [r["attempts"] for r in probe.in_state("done")] == [1] * 8
        probe.close()
    finally:
        stop_service(process)
        stop_service(other)


def test_a_stale_job_is_taken_over_or_failed_with_the_reason(tmp_path, database):
    from service.dispatcher import Dispatcher
    from service.runner import Runner

    for max_attempts, state in ((2, "queued"), (1, "failed")):
        settings = Settings(data_dir=tmp_path / "data", database_url=database,
                            replica_id="b", lease_s=0.4, heartbeat_s=0.1,
                            max_attempts=max_attempts)
        dead = store(tmp_path, database, "a")
        job_id = f"{max_attempts:032x}"
        dead.create(job_id, "m.obj", {}, "ply", 1)
        assert dead.claim()["id"] == job_id   # replica a runs it, then says nothing more
        other = JobStore(settings)
        dispatcher = Dispatcher(other, Runner(settings))
        dispatcher._heartbeat()
        assert other.get(job_id)["state"] == "running"   # its lease has not lapsed yet
        time.sleep(0.5)
        dispatcher._heartbeat()
        row = other.get(job_id)
        assert (row["state"], row["owner"]) == (state, None if state == "queued" else "a")
        if state == "failed":
            assert row["error"] == ("the replica running this job stopped answering for "
                                    "0.4 s, 1 times")
        dead.db.execute("DELETE FROM jobs")
        dead.close()
        other.close()


def test_an_ending_drops_the_input_only_once_recorded_under_its_run(tmp_path, database):
    """A computation has ended; until its ending is recorded, the job is running in the store
    and keeps its input: a replica that dies then leaves the job for another to run again
    (before, the input went first, and the run taken over failed on a missing file). A run
    taken over meanwhile records nothing and leaves the input to the run that holds it."""
    import multiprocessing

    from service.dispatcher import Dispatcher
    from service.runner import Runner

    settings = Settings(data_dir=tmp_path / "data", database_url=database, replica_id="a",
                        lease_s=0.4, heartbeat_s=0.1)
    jobs, runner = JobStore(settings), Runner(settings)
    dispatcher = Dispatcher(jobs, runner)
    ended = multiprocessing.get_context("spawn").Process(target=int)
    ended.start()
    ended.join()
    for job_id in ("e" * 32, "f" * 32):
        jobs.create(job_id, "m.obj", {}, "ply", 1)
        run = jobs.claim()
        folder = jobs.folder(job_id)
        (folder / "input").mkdir(parents=True)
        (folder / "input" / "m.obj").write_bytes(b"v 0 0 0\n" * 1000)
        (folder / "result.ply").write_bytes(b"p" * 300)
        (folder / "status.json").write_text('{"ok": true, "figures": {}, "result": '
                                            '"result.ply"}')
        assert runner.acquire()
        dispatcher.running[job_id] = (ended, time.monotonic(), run["lease"])
        dispatcher._reap()
        # ended, not yet recorded: what a replica killed now leaves for another
        assert (folder / "input" / "m.obj").is_file()
        assert jobs.get(job_id)["state"] == "running"
        if job_id == "f" * 32:
            # its replica stalled past its lease: b gives the job back and runs it
            time.sleep(0.5)
            other = JobStore(Settings(data_dir=tmp_path / "data", database_url=database,
                                      replica_id="b", lease_s=0.4, heartbeat_s=0.1))
            Dispatcher(other, Runner(other.settings))._heartbeat()
            assert other.claim()["id"] == job_id
        dispatcher._record()
        row = jobs.get(job_id)
        if job_id == "e" * 32:
            assert row["state"] == "done" and not (folder / "input").exists()
            assert row["bytes"] == 300 + (folder / "status.json").stat().st_size
        else:   # b's run: nothing recorded by a, the input kept for b
            assert (row["state"], row["owner"], row["attempts"]) == ("running", "b", 2)
            assert (folder / "input" / "m.obj").is_file()
            other.close()
    assert dispatcher.unrecorded == {}
    jobs.db.execute("DELETE FROM jobs")
    jobs.close()


def test_a_run_whose_upload_is_gone_fails_with_410_naming_no_path(tmp_path):
    """Alone on SQLite, a full disk drops a job's input before its ending can be recorded;
    if the service then dies, the job is run again without it: it fails with 410 and a
    reason that names the upload, not the service's folders."""
    folder = tmp_path / "jobs" / "g"
    folder.mkdir(parents=True)
    code = ("import sys; from service.worker import compute; "
            "compute(sys.argv[1], 'ball.obj', {}, 'ply', memory_mb=2048, max_support=10**6)")
    subprocess.run([sys.executable, "-c", code, str(folder)], check=True, timeout=120)
    status = json.loads((folder / "status.json").read_text())
    assert status == {"ok": False, "status": 410, "detail": "this job's upload (ball.obj) is "
                      "no longer on the service's disk: send it again"}


def test_a_replica_that_cannot_renew_its_leases_stops_its_jobs(tmp_path, database):
    import multiprocessing

    from service.dispatcher import Dispatcher
    from service.runner import Runner

    settings = Settings(data_dir=tmp_path / "data", database_url=database, replica_id="a",
                        lease_s=2.0, heartbeat_s=0.5, store_wait_s=0.5)
    jobs = JobStore(settings)
    jobs.create("d" * 32, "m.obj", {}, "ply", 1)
    run = jobs.claim()
    runner = Runner(settings)
    dispatcher = Dispatcher(jobs, runner)
    assert runner.acquire()
    computation = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(60,))
    computation.start()
    dispatcher.running[run["id"]] = (computation, time.monotonic(), run["lease"])
    jobs.db.pool.close()   # the database is gone for this replica
    dispatcher._heartbeat()   # a lapse under half the lease: the job keeps running
    assert computation.is_alive() and dispatcher.store_down
    dispatcher.renewed -= settings.lease_s / 2   # no renewal for half the lease
    dispatcher._heartbeat()
    computation.join(timeout=10)
    assert not computation.is_alive() and dispatcher.running == {}
    assert runner.acquire() and runner.acquire()   # its slot is free again
