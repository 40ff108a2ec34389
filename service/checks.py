"""Upload checks, each in a process of its own, in two lanes, under time and memory limits.

Checking and rewriting an upload is pure-Python line work that may take seconds a megabyte,
so it never runs in the API process. Each check is a fresh child of the fork server (which
has the checkers' modules preloaded: a child costs a few milliseconds), killed when it passes
``check_time_limit_s``, its address space capped at ``check_memory_mb``. A request whose
bytes (unpacked, for a zip: read from the archive's directory) are at most
``small_check_bytes`` takes a slot of the *small* lane, any other one of the *large* lane:
``workers`` slots each, so small requests never wait behind large ones.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import resource
import time
import traceback
import zipfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

from mahf.errors import UploadError

from .config import Settings
from .uploads import Upload, check_upload
from .worker import service_process, watch_parent, write_atomic

POLL_S = 0.02
RESULT = "check.json"


def run_check(folder: str, settings: Settings, size: int, zipped: bool,
              max_bytes: int | None, memory_mb: int,
              parent: tuple[int, int | None] | None) -> None:
    """The child's side: check ``folder``, write ``check.json`` beside it (ok with the
    upload's figures, or the refusal's status and detail)."""
    watch_parent(parent)
    limit = memory_mb * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    path = Path(folder)
    try:
        upload = check_upload(path, settings, size, zipped, max_bytes=max_bytes)
        result: dict[str, Any] = {"ok": True, **asdict(upload)}
        result["folder"], result["mesh"] = str(upload.folder), str(upload.mesh)
    except UploadError as error:
        result = {"ok": False, "status": error.status, "detail": error.detail}
    except MemoryError:
        result = {"ok": False, "status": 413, "detail": "checking this upload needs more memory "
                  f"than the limit ({memory_mb} MiB)"}
    except Exception as error:   # a bug: logged for the operator, the client told little
        traceback.print_exc()
        result = {"ok": False, "status": 500,
                  "detail": f"internal error while checking the upload ({type(error).__name__})"}
    write_atomic(path.parent / RESULT, json.dumps(result).encode())


def unpacked_size(folder: Path, size: int, zipped: bool) -> int:
    """The bytes a check will read: the upload's, or its zip's declared members' (from the
    archive's directory; an unreadable archive counts as its own size, and is refused by the
    check)."""
    if not zipped:
        return size
    try:
        with zipfile.ZipFile(folder / ".upload.zip") as archive:
            return max(size, sum(info.file_size for info in archive.infolist()))
    except Exception:
        return size


class Checks:
    """Runs upload checks in child processes of ``context``, in two lanes."""

    def __init__(self, settings: Settings, context) -> None:
        self.settings = settings
        self.context = context
        self.lanes = {"small": asyncio.Semaphore(settings.workers),
                      "large": asyncio.Semaphore(settings.workers)}
        self.running: set[Any] = set()   # the checks' processes (tests look at them)

    def lane(self, folder: Path, size: int, zipped: bool) -> str:
        small = size <= self.settings.small_check_bytes and \
            unpacked_size(folder, size, zipped) <= self.settings.small_check_bytes
        return "small" if small else "large"

    async def check(self, folder: Path, size: int, zipped: bool,
                    max_bytes: int | None = None) -> Upload:
        """Check and rebuild the upload in ``folder`` (see :func:`service.uploads.check_upload`).

        Raises
        ------
        UploadError
            The check's refusal; 413 past the time limit; 503 when the check's process died
            (killed from outside).
        """
        settings = self.settings
        result_path = folder.parent / RESULT
        result_path.unlink(missing_ok=True)
        async with self.lanes[self.lane(folder, size, zipped)]:
            process = await asyncio.to_thread(self._start, folder, size, zipped, max_bytes)
            self.running.add(process)
            try:
                started = time.monotonic()
                while process.is_alive():
                    if time.monotonic() - started > settings.check_time_limit_s:
                        raise UploadError(413, "checking this upload took longer than "
                                               f"{settings.check_time_limit_s:g} s; send a "
                                               "smaller one")
                    await asyncio.sleep(POLL_S)
                process.join()
            finally:
                if process.is_alive():   # timed out, or the client left
                    process.kill()
                    process.join()
                self.running.discard(process)
        try:
            result = json.loads(result_path.read_text())
        except (OSError, ValueError):
            raise UploadError(503, "the upload checker stopped while reading this upload; "
                                   "send it again") from None
        finally:
            with contextlib.suppress(OSError):
                result_path.unlink()
        if not result.pop("ok"):
            raise UploadError(int(result["status"]), result["detail"])
        result["folder"], result["mesh"] = Path(result["folder"]), Path(result["mesh"])
        return Upload(**result)

    def _start(self, folder: Path, size: int, zipped: bool, max_bytes: int | None):
        process = self.context.Process(
            target=run_check, daemon=True,
            args=(str(folder), self.settings, size, zipped, max_bytes,
                  self.settings.check_memory_mb, service_process()))
        process.start()
        return process
