"""One computation, in its own process, under memory, load-time and wall-time limits.

The API process never loads a mesh: :func:`compute` runs in a child (see
:mod:`service.runner`) that sets its address-space limit, runs the pipeline on the checked
upload, writes the result and a ``status.json`` beside it, and reports progress through the
job store when it has a job id. Reading and cleaning the mesh has its own short time limit
(``SIGALRM``, whose default action ends the process even inside pymeshlab's C++ code).
"""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import signal
import threading
import time
import traceback
import zipfile
from pathlib import Path
from typing import Any

from .schemas import Estimate as EstimateAnswer
from .store import write_progress

STATUS_FILE = "status.json"
# how a computation ends when the service's disk is full (EX_TEMPFAIL): the job is queued
# again, not failed, as the client's input is not at fault
DISK_FULL_EXIT = 75
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
# how often a fork server's child checks that the service process is still there
PARENT_POLL_S = 0.5


def process_start(pid: int) -> int | None:
    """The kernel's start time of process ``pid`` (clock ticks since boot), or None.

    With the pid it names one process for good: a pid reused later has another start time.
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # the command name (field 2) may hold spaces and parentheses: split after its last ')'
    return int(stat.rsplit(")", 1)[1].split()[19])




def service_process() -> tuple[int, int | None]:
    """This process's ``(pid, start time)``, for :func:`watch_parent` in its children."""
    return os.getpid(), process_start(os.getpid())


def watch_parent(parent: tuple[int, int | None] | None) -> None:
    """End this process soon after the service process ``parent`` (pid, start time) ends.

    Computations and upload checkers are children of the fork server, not of the service
    process, so ``PR_SET_PDEATHSIG`` would wait for the fork server, and the fork server
    lives as long as any child holds its pipe (each does): a killed service left them all
    running. A thread polls the service's pid instead.
    """
    if parent is None or parent[1] is None:
        return

    def watch() -> None:
        while process_start(parent[0]) == parent[1]:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


# the output format that asks for the cost estimate only (``/v1/estimate``)
ESTIMATE = "estimate"


class TooLongError(ValueError):
    """The estimate is over a synchronous request's time limit (413: use /v1/jobs)."""


class InputGoneError(Exception):
    """A job's upload is no longer on the service's disk (410: send it again)."""


def estimate_of(cost: Any, notes: list[str], faces: int) -> dict[str, Any]:
    """An :class:`~pymeshlab_filters.pipeline.Estimate` as the JSON ``/v1/estimate`` answers;
    ``faces``: the faces of the mesh as loaded and cleaned (a PLY's triangle strips are
    faces only once read)."""
    # the answer's fields: the schema's, those the cost has
    shared = {name: getattr(cost, name) for name in EstimateAnswer.model_fields
              if hasattr(cost, name)}
    return {**shared, "faces": faces, "summary": cost.describe(), "warnings": notes}


def _limit_memory(megabytes: int) -> None:
    limit = megabytes * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees the old file or the new, never part."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def write_status(folder: Path, status: dict[str, Any]) -> None:
    """The status a computation leaves: ``{"ok": ...}`` (see :func:`read_status`)."""
    write_atomic(folder / STATUS_FILE, json.dumps(status).encode())


PROGRESS_FILE = "progress.json"


class _Progress:
    """Writes stage and fraction to the job's row (or, on a cluster's worker, to
    ``progress.json`` in the job's folder), at most every half second; ends the load-time
    limit when the filter starts."""

    def __init__(self, database: str | None, job_id: str | None,
                 folder: Path | None = None) -> None:
        self.database = database
        self.job_id = job_id
        self.folder = folder
        self.connection = None
        self.last = 0.0
        self.lock = threading.Lock()   # the pipeline's heartbeat thread calls too

    def __call__(self, stage: str, fraction: float) -> None:
        if stage == "filter":
            signal.setitimer(signal.ITIMER_REAL, 0)   # loading and cleaning are over
        with self.lock:
            now = time.monotonic()
            if now - self.last < 0.5 and fraction < 1.0:
                return
            self.last = now
            self._write(stage, fraction)

    def _write(self, stage: str, fraction: float) -> None:
        if self.folder is not None:
            write_atomic(self.folder / PROGRESS_FILE,
                         json.dumps({"stage": stage, "fraction": fraction}).encode())
        elif self.database and self.job_id:
            self.connection = write_progress(self.database, self.job_id, stage, fraction,
                                             self.connection)


def read_progress(folder: Path) -> tuple[str, float] | None:
    """The last ``(stage, fraction)`` a computation wrote to its folder, if any."""
    try:
        progress = json.loads((folder / PROGRESS_FILE).read_text())
        return str(progress["stage"]), float(progress["fraction"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def compute(folder: str, mesh: str, params: dict, output_format: str, *, memory_mb: int,
            max_support: int, database: str | None = None, job_id: str | None = None,
            max_seconds: float | None = None, load_seconds: float = 60.0, workers: int = 1,
            nice: int = 0, progress_file: bool = False,
            parent: tuple[int, int | None] | None = None, scheduler: str | None = None,
            partitions: str | None = None) -> None:
    """Run the pipeline on ``folder/input/mesh``; write ``folder/result.*`` and the status.

    Progress goes to the job store (``database``, ``job_id``), or with ``progress_file`` to
    ``folder/progress.json`` (on a cluster's worker, which has no store). With ``parent``
    (the service process's pid and start time) the computation ends when the service does.
    With ``scheduler`` and ``partitions`` (a folder every Dask worker sees) the computation
    is the cluster's client: a mesh's kernel is partitioned over its workers
    (:mod:`pymeshlab_filters.engine.partitions`), ``workers`` unused.
    """
    work = Path(folder)
    status: dict[str, Any]
    watch_parent(parent)
    try:
        if nice:
            os.nice(nice)
        _limit_memory(memory_mb)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_REAL, load_seconds)
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
        from mahf.params import RunParams
        from pymeshlab_filters.pipeline import Estimate, prepare, run

        if scheduler is not None:
            from pymeshlab_filters.engine.parallel import cluster
            from pymeshlab_filters.engine.partitions import DIRECTORY_VARIABLE

            os.environ[DIRECTORY_VARIABLE] = str(partitions)
            workers = cluster(scheduler)
        from pymeshlab_filters.results import save_result

        progress = _Progress(database, job_id, work if progress_file else None)
        options = RunParams.model_validate(params)
        source = work / "input" / mesh
        if not source.exists():
            # (a run whose ending was not recorded, on a full disk, and was taken up again)
            raise InputGoneError(f"this job's upload ({Path(mesh).name}) is no longer on the "
                                 "service's disk: send it again")

        def check_support(cost: Estimate) -> None:
            if cost.support > max_support:
                raise ValueError(
                    f"t = {max(options.t):g} would give about {cost.support:.0f} kernel entries "
                    f"per vertex (limit {max_support}): use a smaller t, or variant 'laguerre' "
                    "(linear time)")

        def budget(cost: Estimate) -> None:
            check_support(cost)
            if max_seconds is not None and cost.seconds > max_seconds:
                raise TooLongError(
                    f"this would take {cost.describe().split(': ')[1]} (limit {max_seconds:g} s "
                    "for /v1/filter): POST it to /v1/jobs, use a smaller t, or variant "
                    "'laguerre'")

        if output_format == ESTIMATE:
            ready = prepare(source, options, stage=progress, workers=workers, checked=True)
            answer = estimate_of(ready.cost, ready.notes, ready.ms.current_mesh().face_number())
            try:  # what a job would be told
                check_support(ready.cost)
                answer["refusal"] = None
            except ValueError as refusal:
                answer["refusal"] = str(refusal)
            status = {"ok": True, "estimate": answer}
        else:
            # the PLY is the result of record (the page views it); another format beside it
            ply = work / "result.ply"
            ms, outcome = run(source, ply, options, stage=progress, budget=budget,
                              workers=workers, checked=True)
            figures = outcome.report()   # the lines are in the lines file (?format=lines)
            result = ply
            if output_format == "obj":
                # the OBJ with its MTL and texture is written into a folder to zip
                folder_obj = work / "obj"
                folder_obj.mkdir(exist_ok=True)
                save_result(ms, folder_obj / f"{source.stem}_mahf.obj", outcome.attributes)
                result = work / "result.zip"
                with zipfile.ZipFile(result, "w", zipfile.ZIP_DEFLATED) as archive:
                    for item in sorted(folder_obj.iterdir()):
                        archive.write(item, item.name)
                    if figures.get("lines_file"):  # the feature lines, with the OBJ's name
                        archive.write(work / figures["lines_file"],
                                      f"{source.stem}_mahf_lines.ply")
                shutil.rmtree(folder_obj)
            elif output_format == "glb":
                result = save_result(ms, work / "result.glb", outcome.attributes)
            status = {"ok": True, "figures": figures, "result": result.name}
    except MemoryError:
        status = {"ok": False, "status": 422,
                  "detail": f"the computation needs more memory than the limit "
                            f"({memory_mb} MiB): use a smaller mesh, a smaller t or variant "
                            "'laguerre'"}
    except TooLongError as error:
        status = {"ok": False, "status": 413, "detail": str(error)}
    except InputGoneError as error:
        status = {"ok": False, "status": 410, "detail": str(error)}
    except (ValueError, FileNotFoundError) as error:
        status = {"ok": False, "status": 422, "detail": str(error)}
    except OSError as error:
        if error.errno in DISK_FULL:   # the service's disk, not the client's input
            os._exit(DISK_FULL_EXIT)
        traceback.print_exc()
        status = {"ok": False, "status": 500,
                  "detail": f"internal error ({type(error).__name__})"}
    except Exception as error:  # a bug: log it for the operator, tell the client little
        traceback.print_exc()
        status = {"ok": False, "status": 500,
                  "detail": f"internal error ({type(error).__name__})"}
    signal.setitimer(signal.ITIMER_REAL, 0)
    try:
        write_status(work, status)
    except OSError as error:
        if error.errno in DISK_FULL:
            os._exit(DISK_FULL_EXIT)
        raise


def read_status(folder: Path) -> dict[str, Any] | None:
    """The status a finished computation left, or None if it died before writing one."""
    try:
        return json.loads((folder / STATUS_FILE).read_text())
    except (OSError, ValueError):
        return None
