"""Write (or ``--check``) ``openapi/openapi.json`` from the app: ``python -m service.openapi``."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

TARGET = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def schema_text() -> str:
    from .app import create_app
    from .config import Settings

    with tempfile.TemporaryDirectory() as folder:
        app = create_app(Settings(data_dir=Path(folder)))
        return json.dumps(app.openapi(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = schema_text()
    if argv[:1] == ["--check"]:
        if not TARGET.is_file() or TARGET.read_text() != text:
            print(f"{TARGET} is out of date: run python -m service.openapi", file=sys.stderr)
            return 1
        return 0
    TARGET.parent.mkdir(exist_ok=True)
    TARGET.write_text(text)
    print(TARGET)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
