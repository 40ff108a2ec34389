"""Settings from the environment (prefix ``MAHF_``), with documented defaults."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Limits and places of the service; each field is the env var ``MAHF_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="MAHF_")

    data_dir: Path = Field(Path("mahf-data"), description="jobs' inputs and results (and "
                           "the SQLite job database); with several replicas, storage they "
                           "all reach")
    database_url: str | None = Field(None, description="postgresql://user@host:port/db: "
                                     "the job database several API replicas share (default: "
                                     "SQLite in the data folder, for one process)")
    replica_id: str | None = Field(None, description="this replica's name in the jobs it "
                                   "runs; a stable one lets a restarted replica take its "
                                   "jobs back at once (default: host name and pid)")
    heartbeat_s: float = Field(5.0, gt=0, description="how often a replica renews the "
                               "leases of the jobs it runs")
    lease_s: float = Field(30.0, gt=0, description="a running job whose heartbeat is this "
                           "old is taken over by another replica (queued again, or failed "
                           "after max_attempts); its own replica stops it at half that")
    migrate: bool = Field(True, description="upgrade the job database's schema on start "
                          "(false: refuse to start until `mahf-service migrate` has run)")
    workers: int = Field(2, ge=1, le=64, description="computations run at once")
    max_upload_bytes: int = Field(200 * 2**20, ge=1, description="total size of one request")
    max_files: int = Field(32, ge=1, description="files in one upload, zip members included")
    max_unpacked_bytes: int = Field(500 * 2**20, ge=1, description="total size once unzipped")
    max_zip_ratio: float = Field(100.0, ge=1, description="largest compression ratio allowed")
    max_vertices: int = Field(2_000_000, ge=3, description="vertices a mesh may declare")
    max_faces: int = Field(4_000_000, ge=1, description="faces a mesh may declare")
    max_texture_pixels: int = Field(64 * 2**20, ge=1, description="pixels of one texture")
    max_support: int = Field(20_000, ge=10, description="kernel entries per vertex allowed")
    sync_max_bytes: int = Field(20 * 2**20, ge=1,
                                description="largest upload /v1/filter takes (else use jobs)")
    sync_max_vertices: int = Field(100_000, ge=3,
                                   description="largest mesh /v1/filter takes (else use jobs)")
    memory_limit_mb: int = Field(6144, ge=256, description="address space of one computation")
    time_limit_s: float = Field(1800.0, gt=0, description="wall time of one computation")
    sync_time_limit_s: float = Field(120.0, gt=0, description="wall time of /v1/filter")
    result_ttl_s: float = Field(7 * 24 * 3600.0, gt=0, description="results kept this long")
    max_attempts: int = Field(2, ge=1, description="runs of a job interrupted by a restart")
    load_time_limit_s: float = Field(60.0, gt=0, description="wall time of reading and "
                                     "cleaning one mesh, within the computation's")
    slot_wait_s: float = Field(30.0, gt=0, description="how long /v1/filter waits for a free "
                               "worker before answering 503")
    engine_workers: int | None = Field(None, ge=1, le=256, description="processes one "
                                       "computation uses (default: cores / workers)")
    worker_nice: int = Field(0, ge=0, le=19, description="niceness of computations (0: a "
                             "fair share of the cores beside other programs)")
    max_data_bytes: int = Field(20 * 2**30, ge=1, description="disk the jobs may hold in "
                                "all; new work is refused with 507 when it is reached")
    store_wait_s: float = Field(10.0, gt=0, description="how long a write waits for the job "
                                "store's lock (held by another process) before 503")
    min_free_bytes: int = Field(16 * 2**20, ge=0, description="free disk below which "
                                "/healthz reports the store full (503)")
    shutdown_grace_s: float = Field(10.0, gt=0, description="on SIGTERM, how long requests "
                                    "in progress may take before they are cut off (jobs "
                                    "are kept, and resume on the next start)")
    header_timeout_s: float = Field(10.0, gt=0, description="time to send a request's "
                                    "headers before the connection is closed")
    body_timeout_s: float = Field(20.0, gt=0, description="longest pause while a request "
                                  "body arrives before 408")
    scheduler: str | None = Field(None, description="address of a Dask scheduler "
                                  "(tcp://host:8786): jobs run on its workers (at most as "
                                  "many at once as it has worker threads)")
    partitions_dir: Path | None = Field(None, description="with a scheduler, a folder this "
                                        "machine and every Dask worker see: each job then "
                                        "runs here as the cluster's client, its mesh "
                                        "partitioned over the workers through files there, "
                                        "instead of whole on one worker")
    check_time_limit_s: float = Field(300.0, gt=0, description="wall time of checking and "
                                      "rewriting one upload (413 beyond)")
    check_memory_mb: int = Field(2048, ge=768, description="address space of one upload "
                                 "check (decoding its textures included)")
    small_check_bytes: int = Field(4 * 2**20, ge=0, description="uploads of at most this "
                                   "many bytes (unpacked) are checked in a lane of their own, "
                                   "never behind large ones")
    allowed_hosts: list[str] | None = Field(None, description="Host header values served "
                                            "(JSON list; '*' for any); default: the bound "
                                            "address, localhost, 127.0.0.1 and ::1")
    cors_origins: list[str] = Field([], description="origins whose pages may call the API "
                                    "(JSON list); default none: a cross-origin write is "
                                    "refused with 403")
    public_url: str | None = Field(None, description="absolute base URL for result links "
                                   "(default: links relative to the service's root)")

    @model_validator(mode="after")
    def _lease_outlives_heartbeats(self) -> Settings:
        if self.lease_s < 4 * self.heartbeat_s:
            raise ValueError(f"MAHF_LEASE_S ({self.lease_s:g}) must be at least 4 heartbeats "
                             f"(MAHF_HEARTBEAT_S = {self.heartbeat_s:g})")
        return self
