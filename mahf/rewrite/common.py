"""What every rewriter shares: the caps, references to the upload's files, line reading
with its refusals, the canonical writer, and ASCII numbers."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Protocol

from ..errors import UploadError
from ..formats import TEXTURE_FORMATS, TEXTURE_NAMES

CHUNK = 1 << 20
MAX_LINE = 8192          # bytes of one OBJ or MTL line
CONTROL = re.compile(rb"[\x00-\x08\x0a-\x1f\x7f]")
# what a plain block of lines is made of: printable ASCII, tabs and line breaks
PLAIN = bytes(range(0x20, 0x7f)) + b"\t\n"
NUMBER = re.compile(r"^[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?$")
INDEX = re.compile(r"^-?[0-9]{1,10}$")
COUNT = re.compile(r"^[0-9]{1,12}$")
IMAGES = set(TEXTURE_FORMATS)


class Caps(Protocol):
    """The caps a check enforces (the service's settings, or :class:`Limits`)."""

    max_vertices: int
    max_faces: int


@dataclass(frozen=True)
class Limits:
    """Caps for a local run: none but what the formats' counts can say."""

    max_vertices: int = 2**31 - 1
    max_faces: int = 2**31 - 1


def is_count(word: str) -> bool:
    """Whether ``word`` is a count in ASCII digits (``str.isdigit`` takes ``³`` and ``٣``)."""
    return bool(COUNT.match(word))


@dataclass
class References:
    """The upload's files by the names a reference may use (``names``: name as uploaded ->
    clean name), and the clean names referred to so far, with what each is (``wanted``)."""

    names: dict[str, str]
    wanted: dict[str, str] = field(default_factory=dict)

    def resolve(self, raw: str, who: str, what: str, suffixes: set[str]) -> str:
        """The clean name of the uploaded file ``raw`` names, or UploadError: it must be in
        the upload and be of one of ``suffixes``."""
        name = PurePosixPath(raw.strip().strip('"').strip("'").replace("\\", "/")).name
        if name not in self.names:
            raise UploadError(400, f"{who} refers to {what} {name!r}, which is not in the "
                                   "upload")
        if PurePosixPath(name).suffix.lower() not in suffixes:
            raise UploadError(400, f"{who} uses {name!r} as a {what}; that must be a "
                                   + ("material library (.mtl)" if suffixes == {".mtl"} else
                                      f"{TEXTURE_NAMES} image"))
        clean = self.names[name]
        self.wanted[clean] = name
        return clean

    def texture(self, raw: str, who: str) -> str:
        return self.resolve(raw, who, "texture", IMAGES)


class LocalReferences(References):
    """References of a local file, kept as written: the command line checks a file's
    structure, and the loader warns about a texture it cannot find."""

    def __init__(self) -> None:
        super().__init__({})

    def resolve(self, raw: str, who: str, what: str, suffixes: set[str]) -> str:
        return raw.strip()


# -- lines ---------------------------------------------------------------------------------

def text_blocks(path: Path, what: str
                ) -> Iterator[tuple[int, list[str] | Iterator[str], bool]]:
    """The lines of a text file in blocks of about :data:`CHUNK` bytes: ``(number of the
    first, lines, plain)``, memory bounded by the block.

    Every line is checked as :func:`text_lines` says (the refusals are the same, at the same
    line). The lines of a block that is not plain come one at a time, each checked when it is
    read (so that an earlier line's refusal comes first), a blank one or one of white space
    as ``""``, so that the numbers run on. ``plain``: the block is ASCII without any control
    character (tab aside), so its words are what ``str.split`` finds between spaces and tabs,
    which a reader of whole blocks (one regular expression over the block, not one per word)
    relies on; its blank lines may be spaces and tabs.
    """
    number = 0
    carry = b""
    with open(path, "rb") as handle:
        while True:
            chunk = handle.read(CHUNK)
            pieces = (carry + chunk).split(b"\n")
            carry = pieces.pop() if chunk else b""
            if len(carry) > MAX_LINE:
                raise UploadError(400, f"{what} line {number + len(pieces) + 1} is longer than "
                                       f"{MAX_LINE} bytes")
            if pieces:
                block = b"\n".join(pieces).replace(b"\r\n", b"\n")
                plain = (not block.translate(None, PLAIN)
                         and max(map(len, pieces)) <= MAX_LINE)
                if plain:
                    lines = block.decode("ascii").split("\n")
                else:  # checked as they are read: a refusal comes at its line
                    lines = _checked_lines(pieces, what, number + 1)
                yield number + 1, lines, plain
                number += len(pieces)
            if not chunk:
                return


def _checked_lines(pieces: list[bytes], what: str, first: int) -> Iterator[str]:
    for at, raw in enumerate(pieces):
        yield _checked(raw, what, first + at)


def _checked(raw: bytes, what: str, number: int) -> str:
    """One line as :func:`text_lines` checks it: ``""`` if blank or white space only."""
    if not raw.strip(b" \t\r"):
        return ""
    if raw.endswith(b"\r"):
        raw = raw[:-1]
    if len(raw) > MAX_LINE:
        raise UploadError(400, f"{what} line {number} is longer than {MAX_LINE} bytes")
    if CONTROL.search(raw):
        raise UploadError(400, f"{what} line {number} has a control character")
    text = raw.decode("utf-8", "surrogateescape")
    return text if text.split() else ""  # U+0085 and U+00A0 are white space to split


def text_lines(path: Path, what: str) -> Iterator[tuple[int, str]]:
    """The lines of a text file, numbered from 1, read in chunks (memory stays bounded).

    Raises UploadError for a line over :data:`MAX_LINE` bytes or with a control character
    (anything below space but tab, and DEL): readers cut words at them in ways no checker
    can follow. Blank lines, and lines of white space only, are left out.
    """
    for first, lines, _ in text_blocks(path, what):
        for at, line in enumerate(lines):
            if line and not line.isspace():
                yield first + at, line


class Writer:
    """Buffered line output to a new file ``path`` (removed if the rewriting fails), or to
    nowhere for ``None`` (a check only)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.handle = open(path, "xb") if path is not None else None  # noqa: SIM115
        self.lines: list[str] = []

    def write(self, line: str) -> None:
        self.lines.append(line)
        if len(self.lines) >= 8192:
            self.flush()

    def flush(self) -> None:
        if self.lines and self.handle is not None:
            self.handle.write(("\n".join(self.lines) + "\n").encode("utf-8", "surrogateescape"))
        self.lines.clear()

    def __enter__(self) -> Writer:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self.flush()
        if self.handle is None or self.path is None:
            return
        self.handle.close()
        if kind is not None:
            self.path.unlink(missing_ok=True)


def numbers(words: list[str], low: int, high: int) -> bool:
    return low <= len(words) <= high and all(NUMBER.match(w) for w in words)

