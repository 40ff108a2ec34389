"""Request bodies streamed straight into the request's own folder.

A multipart body is parsed as it arrives (python-multipart's push parser): each file part is
written once, into the request's folder under its checked bare name, with the size budget
enforced as bytes come in; the ``params`` field is kept in memory up to
:data:`MAX_PARAMS_BYTES`. Nothing is spooled elsewhere and the API process holds at most one
network chunk of a part at a time, whatever is uploaded.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from python_multipart import MultipartParser
from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import parse_options_header
from starlette.requests import Request

from .config import Settings
from .uploads import UploadError, bare_name, check_suffix

MAX_PARAMS_BYTES = 64 << 10
ZIP_NAME = ".upload.zip"


@dataclass
class Body:
    """What a multipart body held: the file names written into ``folder`` (a zip as
    :data:`ZIP_NAME`), the bytes written, and the ``params`` text."""

    folder: Path
    names: list[str] = field(default_factory=list)
    size: int = 0
    params: str = "{}"
    zipped: bool = False


class _Parts:
    """python-multipart callbacks that write file parts into the folder as they come."""

    def __init__(self, body: Body, settings: Settings, limit: int) -> None:
        self.body = body
        self.settings = settings
        self.limit = limit
        self.header_name = bytearray()
        self.header_value = bytearray()
        self.headers: dict[bytes, bytes] = {}
        self.target: IO[bytes] | None = None
        self.params: bytearray | None = None
        self.seen_params = False

    def callbacks(self) -> dict[str, Any]:
        return {"on_part_begin": self.part_begin, "on_header_field": self.header_field,
                "on_header_value": self.header_value_data, "on_header_end": self.header_end,
                "on_headers_finished": self.headers_finished, "on_part_data": self.part_data,
                "on_part_end": self.part_end}

    def part_begin(self) -> None:
        self.headers = {}

    def header_field(self, data: bytes, start: int, end: int) -> None:
        self.header_name += data[start:end]

    def header_value_data(self, data: bytes, start: int, end: int) -> None:
        self.header_value += data[start:end]

    def header_end(self) -> None:
        self.headers[bytes(self.header_name).lower()] = bytes(self.header_value)
        self.header_name.clear()
        self.header_value.clear()

    def headers_finished(self) -> None:
        disposition, options = parse_options_header(self.headers.get(b"content-disposition",
                                                                     b""))
        if disposition != b"form-data" or b"name" not in options:
            raise UploadError(400, "a multipart part has no form-data name")
        name = options[b"name"].decode("utf-8", "replace")
        if name == "params":
            if self.seen_params:
                raise UploadError(400, "the form field 'params' was sent twice")
            self.seen_params = True
            self.params = bytearray()
            return
        if name != "files":
            raise UploadError(400, f"unexpected form field {name[:40]!r} (send 'files' and "
                                   "'params')")
        filename = options.get(b"filename", b"").decode("utf-8", "surrogateescape")
        filename = bare_name(filename)
        body = self.body
        if len(body.names) >= self.settings.max_files:
            raise UploadError(413, f"more than {self.settings.max_files} files in one upload")
        if body.zipped or (body.names and filename.lower().endswith(".zip")):
            raise UploadError(400, "send one .zip alone, not beside other files")
        if filename.lower().endswith(".zip"):
            body.zipped = True
            stored = ZIP_NAME
        else:
            check_suffix(filename)
            stored = filename
            if stored in body.names:
                raise UploadError(400, f"{filename!r} was uploaded twice")
        body.names.append(stored)
        self.target = open(body.folder / stored, "xb")  # noqa: SIM115 (closed at part end)

    def part_data(self, data: bytes, start: int, end: int) -> None:
        size = end - start
        if self.params is not None:
            if len(self.params) + size > MAX_PARAMS_BYTES:
                raise UploadError(413, f"params is longer than {MAX_PARAMS_BYTES} bytes")
            self.params += data[start:end]
            return
        if self.target is None:
            return
        self.body.size += size
        if self.body.size > self.limit:
            raise UploadError(413, f"the upload is larger than this route takes ({self.limit} "
                                   "bytes)" + (": POST it to /v1/jobs" if self.limit <
                                               self.settings.max_upload_bytes else ""))
        self.target.write(data[start:end])

    def part_end(self) -> None:
        if self.params is not None:
            self.body.params = self.params.decode("utf-8", "replace")
            self.params = None
        self.close()

    def close(self) -> None:
        if self.target is not None:
            self.target.close()
            self.target = None


async def receive_body(request: Request, folder: Path, settings: Settings,
                       max_bytes: int | None = None) -> Body:
    """Stream a ``multipart/form-data`` body into ``folder`` (created here, must not exist),
    its files at most ``max_bytes`` (default ``max_upload_bytes``) in all.

    Raises
    ------
    UploadError
        415 for another content type, 400 for a malformed body, 413 over the limits.
    """
    kind, options = parse_options_header(request.headers.get("content-type", ""))
    boundary = options.get(b"boundary")
    if kind != b"multipart/form-data" or not boundary:
        raise UploadError(415, "send multipart/form-data with the mesh as 'files' and the "
                               "parameters as 'params'")
    folder.mkdir(parents=True, exist_ok=False)
    body = Body(folder)
    limit = settings.max_upload_bytes if max_bytes is None else \
        min(max_bytes, settings.max_upload_bytes)
    parts = _Parts(body, settings, limit)
    parser = MultipartParser(boundary, parts.callbacks())
    try:
        async for chunk in request.stream():
            if chunk:
                parser.write(chunk)
        parser.finalize()
    except MultipartParseError:
        raise UploadError(400, "the multipart body is malformed") from None
    finally:
        parts.close()
    if not body.names:
        raise UploadError(400, "no file was uploaded (send the mesh as 'files')")
    return body


def parse_json_object(text: str) -> dict[str, Any]:
    """``params`` (at most :data:`MAX_PARAMS_BYTES`, enforced as it arrives) as a dict, or
    UploadError(422) saying what is wrong with it."""
    try:
        data = json.loads(text or "{}")
    except (ValueError, RecursionError):
        raise UploadError(422, "params is not valid JSON (or nested too deeply)") from None
    if not isinstance(data, dict):
        raise UploadError(422, "params must be a JSON object")
    return data
