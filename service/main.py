"""``mahf-service --host H --port P --data-dir D``: run the API with uvicorn."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mahf-service",
                                     description="The MAHF web service (FastAPI + uvicorn). "
                                                 "Limits come from MAHF_* environment "
                                                 "variables (see service/config.py).")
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
    try:
        settings = Settings(**overrides)
        app = create_app(settings)
    except (ValueError, OSError) as error:
        print(f"mahf-service: error: {error}", file=sys.stderr)
        return 1
    from .server import protocol

    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level,
                http=protocol(settings.header_timeout_s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
