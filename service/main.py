"""``mahf-service --host H --port P --data-dir D``: run the API with uvicorn.

``mahf-service migrate``: bring the job database's schema to this version and exit (the
service does so on start unless ``MAHF_MIGRATE=false``)."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mahf-service",
                                     description="The MAHF web service (FastAPI + uvicorn). "
                                                 "Limits come from MAHF_* environment "
                                                 "variables (see service/config.py).")
    parser.add_argument("command", nargs="?", choices=("serve", "migrate"), default="serve",
                        help="serve (the default), or migrate: upgrade the job database's "
                             "schema (MAHF_DATABASE_URL, else the data folder's SQLite) and "
                             "exit")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--data-dir", help="jobs database and files (default: MAHF_DATA_DIR "
                                           "or ./mahf-data)")
    parser.add_argument("--workers", type=int, help="computations at once (default 2)")
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    import os

    import uvicorn

    from .app import create_app
    from .config import Settings
    from .security import default_hosts

    overrides: dict = {}
    if "MAHF_ALLOWED_HOSTS" not in os.environ:
        overrides["allowed_hosts"] = default_hosts(args.host)
        if args.host in ("0.0.0.0", "::"):
            print("mahf-service: note: bound to every address, answering for localhost only; "
                  "set MAHF_ALLOWED_HOSTS to the names clients use", file=sys.stderr)
    if args.data_dir:
        overrides["data_dir"] = args.data_dir
    if args.workers:
        overrides["workers"] = args.workers
    from .database import StoreError

    try:
        if args.command == "migrate":
            return _migrate(Settings(**overrides))
        settings = Settings(**overrides)
        app = create_app(settings)
    except (ValueError, OSError, StoreError) as error:
        print(f"mahf-service: error: {_one_line(error)}", file=sys.stderr)
        return 1
    from .server import protocol

    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level,
                http=protocol(settings.header_timeout_s),
                timeout_graceful_shutdown=settings.shutdown_grace_s)
    return 0


def _one_line(error: Exception) -> str:
    """A settings error as one line naming the variable (pydantic's own text is a block)."""
    from pydantic import ValidationError

    if not isinstance(error, ValidationError):
        return str(error)
    parts = []
    for item in error.errors():
        name = "MAHF_" + "_".join(str(p) for p in item["loc"]).upper() if item["loc"] else ""
        message = item["msg"].removeprefix("Value error, ")
        parts.append(f"{name}: {message}" if name else message)
    return "; ".join(parts)


def _migrate(settings) -> int:
    from .database import connect, migrate

    if settings.database_url is None:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    database = connect(settings.database_url, str(settings.data_dir / "jobs.sqlite"),
                       settings.store_wait_s)
    try:
        version = migrate(database, upgrade=True)
    finally:
        database.close()
    print(f"mahf-service: the job database's schema is at version {version}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
