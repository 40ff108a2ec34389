"""A real PostgreSQL server for the tests: Debian's ``postgresql`` binaries, a cluster made by
``initdb`` in a temporary folder, started with ``pg_ctl`` on a loopback port.

PostgreSQL refuses to run as root: as root, the server runs as the ``postgres`` user that
Debian's package creates (through ``runuser``), in a folder that user owns.
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest


def binaries() -> Path | None:
    """The folder of ``initdb`` and ``pg_ctl``: on PATH, or Debian's versioned folder."""
    found = shutil.which("initdb")
    if found:
        return Path(os.path.realpath(found)).parent
    folders = sorted(glob.glob("/usr/lib/postgresql/*/bin"))
    return Path(folders[-1]) if folders else None


def require() -> Path:
    """The binaries' folder; skipped without PostgreSQL, except under CI (which installs
    it: there, its absence is a failure)."""
    folder = binaries()
    if folder is None or (os.geteuid() == 0 and not _has_user("postgres")):
        message = "PostgreSQL is not installed (apt-get install postgresql)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return folder


def _has_user(name: str) -> bool:
    try:
        pwd.getpwnam(name)
    except KeyError:
        return False
    return True


class PostgresServer:
    """A PostgreSQL cluster of its own on ``127.0.0.1:port`` (trust authentication on
    loopback only), with a database ``mahf``; :attr:`url` is its connection URL."""

    def __init__(self, port: int) -> None:
        self.bin = require()
        self.port = port
        self.root = Path(tempfile.mkdtemp(prefix="mahf-pg-"))
        self.data = self.root / "data"
        self.log = self.root / "server.log"
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            user = pwd.getpwnam("postgres")
            os.chown(self.root, user.pw_uid, user.pw_gid)
            self.as_user = ["runuser", "-u", "postgres", "--"]
        self._run("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres",
                  "--no-sync", "-E", "UTF8")
        self.start()
        self._run("createdb", "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "mahf")
        self.url = f"postgresql://postgres@127.0.0.1:{port}/mahf"

    def _run(self, program: str, *args: str) -> None:
        done = subprocess.run([*self.as_user, str(self.bin / program), *args],
                              capture_output=True, text=True, cwd=self.root)
        if done.returncode != 0:
            raise RuntimeError(f"{program} failed: {done.stderr[-2000:]}")

    def start(self) -> None:
        # fsync off: a test's database is not worth the disk's time
        self._run("pg_ctl", "-D", str(self.data), "-l", str(self.log), "-w", "-t", "60",
                  "-o", f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1 "
                  "-c fsync=off -c max_connections=100", "start")

    def stop(self, mode: str = "fast") -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", mode, "-w", "stop")

    def close(self) -> None:
        with contextlib.suppress(RuntimeError):   # already stopped
            self.stop("immediate")
        shutil.rmtree(self.root, ignore_errors=True)

    def reset(self) -> None:
        """An empty ``mahf`` database again."""
        for program, args in (("dropdb", ("--force",)), ("createdb", ())):
            self._run(program, "-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres",
                      *args, "mahf")


