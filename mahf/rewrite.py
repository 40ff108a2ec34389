"""Mesh and material files rewritten from an allow-list: the input checks of every route.

Each rewriter reads an input file and writes its canonical form as a new file: the service
writes into an upload's clean folder (:mod:`service.uploads`), and the command line checks its
inputs the same way before pymeshlab reads them (:func:`pymeshlab_filters.io.check_input`).
OBJ, MTL, ASCII STL, OFF and point-cloud lines that are recognised and checked are written
out, every other line is dropped, and a line with a control character, or longer than
:data:`MAX_LINE` bytes, refuses the input. A PLY keeps its body (checked: every list count
non-negative and bounded, the body long enough) under a header rebuilt from an allow-list.
Numbers are ASCII digits only (Unicode digits that Python would accept are read otherwise by
pymeshlab).

A file reference (``mtllib``, ``map_Kd``, ``comment TextureFile``) is reduced to the bare
name of an uploaded file *of the kind it refers to* (a material library names a ``.mtl``, a
texture an image) and replaced by that file's clean name; the files referred to are what
the clean folder receives besides the mesh.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Protocol

from .errors import UploadError
from .formats import TEXTURE_FORMATS, TEXTURE_NAMES, map_file, mtllib_names

CHUNK = 1 << 20
MAX_LINE = 8192          # bytes of one OBJ or MTL line
MAX_MTLLIB = 16          # material libraries one OBJ may name
MAX_MTL_BYTES = 16 << 20
MAX_PLY_ELEMENTS = 16
MAX_PLY_PROPERTIES = 256
MAX_PLY_LIST = 256       # entries of one PLY list (a face's corners, its texture coordinates)
_CONTROL = re.compile(rb"[\x00-\x08\x0a-\x1f\x7f]")
_NUMBER = re.compile(r"^[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?$")
_INDEX = re.compile(r"^-?[0-9]{1,10}$")
_COUNT = re.compile(r"^[0-9]{1,12}$")
_PLY_WORD = re.compile(r"^[!-~]{1,64}$")
# MTL statements pymeshlab uses, in canonical spelling, with how many numbers they take
_MTL_NUMBERS = {"ka": ("Ka", 3), "kd": ("Kd", 3), "ks": ("Ks", 3), "ke": ("Ke", 3),
                "ns": ("Ns", 1), "ni": ("Ni", 1), "d": ("d", 1), "tr": ("Tr", 1),
                "illum": ("illum", 1)}
PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
             "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4,
             "float32": 4, "double": 8, "float64": 8}
PLY_DTYPES = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2",
              "ushort": "u2", "int16": "i2", "uint16": "u2", "int": "i4", "uint": "u4",
              "int32": "i4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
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
    return bool(_COUNT.match(word))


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

def text_lines(path: Path, what: str) -> Iterator[tuple[int, str]]:
    """The lines of a text file, numbered from 1, read in chunks (memory stays bounded).

    Raises UploadError for a line over :data:`MAX_LINE` bytes or with a control character
    (anything below space but tab, and DEL): readers cut words at them in ways no checker
    can follow.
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
            for raw in pieces:
                number += 1
                if not raw.strip(b" \t\r"):  # blank, or white space only
                    continue
                if raw.endswith(b"\r"):
                    raw = raw[:-1]
                if len(raw) > MAX_LINE:
                    raise UploadError(400, f"{what} line {number} is longer than {MAX_LINE} "
                                           "bytes")
                if _CONTROL.search(raw):
                    raise UploadError(400, f"{what} line {number} has a control character")
                text = raw.decode("utf-8", "surrogateescape")
                if text.split():  # not only white space (U+0085 and U+00A0 are, to split)
                    yield number, text
            if not chunk:
                return


class _Writer:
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

    def __enter__(self) -> _Writer:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self.flush()
        if self.handle is None or self.path is None:
            return
        self.handle.close()
        if kind is not None:
            self.path.unlink(missing_ok=True)


def _numbers(words: list[str], low: int, high: int) -> bool:
    return low <= len(words) <= high and all(_NUMBER.match(w) for w in words)


# -- OBJ and MTL -----------------------------------------------------------------------------

def rewrite_mtl(source: Path, target: Path | None, refs: References) -> None:
    """Rewrite a material library from an allow-list: ``newmtl``, the colour and scalar
    statements with numbers, and ``map_Kd`` naming an uploaded image, in canonical spelling;
    every other line is dropped."""
    if source.stat().st_size > MAX_MTL_BYTES:
        raise UploadError(413, f"the material library {source.name!r} is larger than "
                               f"{MAX_MTL_BYTES >> 20} MiB")
    with _Writer(target) as out:
        for _, line in text_lines(source, source.name):
            words = line.split()
            key = words[0].lower()
            if key == "newmtl" and len(words) >= 2:
                out.write("newmtl " + " ".join(words[1:]))
            elif key in _MTL_NUMBERS and _numbers(words[1:], 1, _MTL_NUMBERS[key][1]):
                out.write(" ".join([_MTL_NUMBERS[key][0], *words[1:]]))
            elif key == "map_kd":
                raw = map_file(line)
                if raw:
                    out.write("map_Kd " + refs.texture(raw, source.name))


def _face_index(token: str, counts: tuple[int, int, int], number: int) -> None:
    parts = token.split("/")
    if len(parts) > 3 or not parts[0]:
        raise UploadError(400, f"OBJ line {number}: bad face vertex {token[:40]!r}")
    for part, count, what in zip(parts, counts, ("vertex", "texture", "normal"), strict=False):
        if not part and what != "vertex":
            continue
        if not _INDEX.match(part):
            raise UploadError(400, f"OBJ line {number}: bad {what} index {part[:40]!r}")
        index = int(part)
        if index == 0 or index > count or -index > count:
            which = "face index" if what == "vertex" else f"face {what} index"
            raise UploadError(400, f"OBJ line {number}: {which} {index} is out of range "
                                   f"(1..{count})")


def rewrite_obj(source: Path, target: Path | None, refs: References,
                settings: Caps) -> tuple[int, int]:
    """Rewrite an OBJ from an allow-list: ``v``/``vt``/``vn`` with numbers, ``f`` with indices
    in range, ``mtllib`` naming uploaded ``.mtl`` files, ``usemtl``/``o``/``g``/``s``; every
    other line is dropped (``call``/``csh`` refuse the upload). Returns (vertices, faces)."""
    vertices = textures = normals = faces = libraries = 0
    with _Writer(target) as out:
        for number, line in text_lines(source, "OBJ"):
            words = line.split()
            key = words[0]
            if key == "v":
                vertices += 1
                if vertices > settings.max_vertices:
                    raise UploadError(413, f"the OBJ has more than {settings.max_vertices} "
                                           "vertices")
                if not _numbers(words[1:], 3, 7):
                    raise UploadError(400, f"OBJ line {number}: a vertex needs 3 to 7 numbers")
            elif key in ("vt", "vn"):
                if not _numbers(words[1:], 1 if key == "vt" else 3, 3):
                    raise UploadError(400, f"OBJ line {number}: bad '{key}' numbers")
                textures += key == "vt"
                normals += key == "vn"
            elif key == "f":
                faces += 1
                if faces > settings.max_faces:
                    raise UploadError(413, f"the OBJ has more than {settings.max_faces} faces")
                if len(words) < 4:
                    raise UploadError(400, f"OBJ line {number}: a face needs 3 vertices")
                for token in words[1:]:
                    _face_index(token, (vertices, textures, normals), number)
            elif key == "mtllib":
                libraries += 1
                if libraries > MAX_MTLLIB:
                    raise UploadError(400, f"OBJ line {number}: more than {MAX_MTLLIB} "
                                           "'mtllib' statements")
                rest = line.split(None, 1)[1] if len(words) > 1 else ""
                listed = [refs.resolve(name, source.name, "material library", {".mtl"})
                          for name in mtllib_names(rest, set(refs.names))]
                line = "mtllib " + " ".join(listed)
            elif key in ("call", "csh"):
                raise UploadError(400, f"OBJ line {number}: '{key}' statements are refused")
            elif key not in ("usemtl", "o", "g", "s") or len(words) < 2:
                continue
            out.write(line if key == "mtllib" else " ".join(words))
    if vertices == 0:
        raise UploadError(400, "the OBJ has no vertices")
    return vertices, faces


# -- PLY -------------------------------------------------------------------------------------

@dataclass
class _Element:
    name: str
    count: int
    # ("fixed", type) or ("list", count type, item type), in order
    properties: list[tuple[str, ...]] = field(default_factory=list)


def _ply_header(path: Path) -> tuple[bytes, int]:
    with open(path, "rb") as handle:
        head = handle.read(65536)
    end = re.search(rb"end_header[ \t]*\r?\n", head)
    if not head.startswith(b"ply") or end is None:
        raise UploadError(400, "the PLY has no valid header (or it is over 64 KiB)")
    return head[: end.start()], end.end()


def check_ply(source: Path, target: Path | None, refs: References,
              settings: Caps) -> tuple[int, int]:
    """Rebuild a PLY header from an allow-list (``format``, ``element``, ``property``,
    ``comment TextureFile`` naming an uploaded image; other comments and ``obj_info``
    dropped), check it against the file size and the caps, check the body's list counts
    (:func:`check_ply_body`) and write the new header and the body to ``target``. Returns
    (vertices, faces)."""
    size = source.stat().st_size
    raw_header, body_start = _ply_header(source)
    form = None
    elements: list[_Element] = []
    header = ["ply"]
    for number, raw in enumerate(raw_header.split(b"\n")[1:], start=2):
        raw = raw.rstrip(b"\r")
        if _CONTROL.search(raw):
            raise UploadError(400, f"PLY header line {number} has a control character")
        line = raw.decode("utf-8", "surrogateescape")
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key == "format":
            if len(words) != 3 or words[1] not in PLY_FORMATS or words[2] != "1.0" or form:
                raise UploadError(400, f"PLY format line {line[:80]!r} is not understood")
            form = words[1]
            header.append(f"format {form} 1.0")
        elif key == "element":
            if len(words) != 3 or not _PLY_WORD.match(words[1]) or not is_count(words[2]):
                raise UploadError(400, f"PLY element line {line[:80]!r} is malformed")
            count = int(words[2])
            cap = {"vertex": settings.max_vertices, "face": settings.max_faces}.get(
                words[1], max(settings.max_vertices, settings.max_faces))
            if count > cap:
                what = {"vertex": "vertices", "face": "faces"}.get(words[1],
                                                                   f"{words[1]!r} elements")
                raise UploadError(413, f"the PLY declares {count} {what} (limit {cap})")
            if len(elements) >= MAX_PLY_ELEMENTS:
                raise UploadError(400, f"the PLY declares more than {MAX_PLY_ELEMENTS} "
                                       "elements")
            elements.append(_Element(words[1], count))
            header.append(f"element {words[1]} {count}")
        elif key == "property":
            if not elements:
                raise UploadError(400, "a PLY property comes before any element")
            element = elements[-1]
            if len(words) == 5 and words[1] == "list" and words[2] in PLY_SIZES and \
                    words[3] in PLY_SIZES and _PLY_WORD.match(words[4]):
                if PLY_DTYPES[words[2]][0] == "f":
                    raise UploadError(400, f"PLY property line {line[:80]!r}: a list's count "
                                           "must be an integer type")
                element.properties.append(("list", words[2], words[3]))
            elif len(words) == 3 and words[1] in PLY_SIZES and _PLY_WORD.match(words[2]):
                element.properties.append(("fixed", words[1]))
            else:
                raise UploadError(400, f"PLY property line {line[:80]!r} is malformed")
            if len(element.properties) > MAX_PLY_PROPERTIES:
                raise UploadError(400, f"PLY element {element.name!r} has more than "
                                       f"{MAX_PLY_PROPERTIES} properties")
            header.append(" ".join(words))
        elif key == "comment" and len(words) >= 3 and words[1].lower() == "texturefile":
            rest = line.split(None, 2)[2]
            header.append(f"comment TextureFile {refs.texture(rest, source.name)}")
    if form is None:
        raise UploadError(400, "the PLY header has no format line")
    for element in elements:
        if not element.properties:
            raise UploadError(400, f"PLY element {element.name!r} has no properties")
    counts = {element.name: element.count for element in elements}
    vertices, faces = counts.get("vertex", 0), counts.get("face", 0)
    if vertices == 0:
        raise UploadError(400, "the PLY declares no vertices")
    if form == "ascii":  # a value takes at least one character and one separator
        least = sum(e.count * 2 * len(e.properties) for e in elements)
    else:
        least = sum(e.count * sum(PLY_SIZES[p[1]] for p in e.properties) for e in elements)
    if size - body_start < least:
        raise UploadError(400, f"the PLY header declares {vertices} vertices and {faces} faces "
                               f"but the file is too short to hold them")
    check_ply_body(source, body_start, form, elements, raw_header.count(b"\n") + 2)
    if target is None:
        return vertices, faces
    new_header = ("\n".join(header) + "\nend_header\n").encode("utf-8", "surrogateescape")
    with open(source, "rb") as body, open(target, "xb") as out:
        body.seek(body_start)
        out.write(new_header)
        shutil.copyfileobj(body, out, CHUNK)
    return vertices, faces


def check_ply_body(path: Path, start: int, form: str, elements: list[_Element],
                   first_line: int = 0) -> None:
    """Every list count in the body is between 0 and :data:`MAX_PLY_LIST`, and the body holds
    every element the header declares (pymeshlab's reader crashes on a negative count).

    Binary lists are checked with numpy on the assumption that an element's every record has
    the first record's counts (triangles), and record by record where that fails."""
    if form == "ascii":
        _check_ascii_body(path, start, elements, first_line)
        return
    import numpy as np

    order = "<" if form == "binary_little_endian" else ">"
    data = np.memmap(path, dtype=np.uint8, mode="r")   # pages read as they are looked at
    at = start
    for element in elements:
        if not any(p[0] == "list" for p in element.properties):
            at += element.count * sum(PLY_SIZES[p[1]] for p in element.properties)
            continue
        at = _check_binary_lists(np, data, at, order, element)
    if at > len(data):
        raise UploadError(400, "the PLY body is shorter than its header declares")


def _record(np, data, at: int, order: str, element: _Element) -> tuple[int, list[int]]:
    """One record's size and its list counts, read at ``at``."""
    size, counts = 0, []
    for prop in element.properties:
        if prop[0] == "fixed":
            size += PLY_SIZES[prop[1]]
            continue
        width = PLY_SIZES[prop[1]]
        if at + size + width > len(data):
            raise UploadError(400, f"the PLY body ends inside element {element.name!r}")
        count = int(data[at + size:at + size + width].view(order + PLY_DTYPES[prop[1]])[0])
        if not 0 <= count <= MAX_PLY_LIST:
            raise UploadError(400, f"PLY element {element.name!r} has a list of {count} "
                                   f"entries (0 to {MAX_PLY_LIST} allowed)")
        counts.append(count)
        size += width + count * PLY_SIZES[prop[2]]
    return size, counts


def _check_binary_lists(np, data, at: int, order: str, element: _Element) -> int:
    if element.count == 0:
        return at
    size, counts = _record(np, data, at, order, element)
    end = at + size * element.count
    if end <= len(data):   # fast path: every record shaped like the first
        rows = data[at:end].reshape(-1, size)
        lists = [p for p in element.properties if p[0] == "list"]
        same = True
        for prop, count in zip(lists, counts, strict=True):
            offset = _count_offset(element, prop, counts)
            width = PLY_SIZES[prop[1]]
            column = rows[:, offset:offset + width].copy().view(order + PLY_DTYPES[prop[1]])
            same = same and bool((column == count).all())
        if same:
            return end
    for _ in range(element.count):   # record by record: polygons of several sizes
        size, _ = _record(np, data, at, order, element)
        at += size
    return at


def _count_offset(element: _Element, target: tuple[str, ...], counts: list[int]) -> int:
    offset, lists = 0, iter(counts)
    for prop in element.properties:
        if prop is target:
            return offset
        if prop[0] == "fixed":
            offset += PLY_SIZES[prop[1]]
        else:
            offset += PLY_SIZES[prop[1]] + next(lists) * PLY_SIZES[prop[2]]
    raise AssertionError("the property is the element's")


def _check_ascii_body(path: Path, start: int, elements: list[_Element],
                      first_line: int) -> None:
    """An ASCII body: one record a line, ASCII numbers, list counts in bounds, as many
    values as the properties take. ``first_line`` is the body's first line number."""
    with open(path, "rb") as handle:
        handle.seek(start)
        lines = ((number, line) for number, line in enumerate(handle, first_line)
                 if line.strip())
        for element in elements:
            for _ in range(element.count):
                number, line = next(lines, (0, None))
                if line is None:
                    raise UploadError(400, f"the PLY body ends inside element "
                                           f"{element.name!r}")
                words = line.decode("ascii", "replace").split()
                at = 0
                for prop in element.properties:
                    if prop[0] == "fixed":
                        at += 1
                        continue
                    if at >= len(words) or not _INDEX.match(words[at]):
                        raise UploadError(400, f"PLY line {number}: a {element.name!r} record "
                                               "has no list count")
                    count = int(words[at])
                    if not 0 <= count <= MAX_PLY_LIST:
                        raise UploadError(400, f"PLY element {element.name!r} has a list of "
                                               f"{count} entries (0 to {MAX_PLY_LIST} allowed)")
                    at += 1 + count
                if at > len(words) or not all(_NUMBER.match(w) for w in words[:at]):
                    raise UploadError(400, f"PLY line {number}: a {element.name!r} record is "
                                           f"not {at} numbers")


# -- STL, OFF and text point clouds ----------------------------------------------------------

def check_stl(source: Path, target: Path | None, refs: References,
              settings: Caps) -> tuple[int, int]:
    """A binary STL (its size is exactly ``84 + 50 n``) with at most ``max_faces`` triangles,
    copied, or an ASCII STL rewritten from an allow-list (``solid``, ``facet normal``,
    ``outer loop``, ``vertex``, ``endloop``, ``endfacet``, ``endsolid``). Returns (corners,
    faces)."""
    size = source.stat().st_size
    with open(source, "rb") as handle:
        head = handle.read(84)
    if len(head) == 84:
        count = int.from_bytes(head[80:84], "little")
        if size == 84 + 50 * count:
            if count > settings.max_faces:
                raise UploadError(413, f"the STL has {count} triangles (limit "
                                       f"{settings.max_faces})")
            if count == 0:
                raise UploadError(400, "the STL has no triangles")
            if target is not None:
                shutil.copyfile(source, target)
            return min(3 * count, settings.max_vertices), count
    if not head.lstrip().lower().startswith(b"solid"):
        raise UploadError(400, "the STL is neither binary (84 + 50 bytes per triangle) nor "
                               "ASCII ('solid …')")
    faces = corners = 0
    with _Writer(target) as out:
        for number, line in text_lines(source, "STL"):
            words = line.split()
            key = words[0].lower()
            if key == "solid" or key == "endsolid":
                out.write(key)
            elif key == "facet" and len(words) == 5 and words[1].lower() == "normal" and \
                    _numbers(words[2:], 3, 3):
                faces += 1
                if faces > settings.max_faces:
                    raise UploadError(413, f"the STL has more than {settings.max_faces} "
                                           "triangles")
                out.write("facet normal " + " ".join(words[2:]))
            elif key == "vertex" and _numbers(words[1:], 3, 3):
                corners += 1
                if corners > 3 * faces:
                    raise UploadError(400, f"STL line {number}: a vertex outside a facet")
                out.write("vertex " + " ".join(words[1:]))
            elif [w.lower() for w in words] in (["outer", "loop"], ["endloop"], ["endfacet"]):
                out.write(" ".join(w.lower() for w in words))
            else:
                raise UploadError(400, f"STL line {number} is not understood")
    if faces == 0:
        raise UploadError(400, "the STL has no triangles")
    return min(corners, settings.max_vertices), faces


def _data_lines(path: Path, what: str) -> Iterator[tuple[int, list[str]]]:
    """The words of each line but comments (``#``, and ``//`` for point clouds) and blank
    lines, numbered."""
    for number, line in text_lines(path, what):
        stripped = line.lstrip()
        if stripped.startswith(("#", "//")):
            continue
        words = stripped.split("#", 1)[0].split() if what == "OFF" else \
            re.sub(r"[,;]", " ", stripped).split()
        if words:
            yield number, words


def rewrite_off(source: Path, target: Path | None, refs: References,
                settings: Caps) -> tuple[int, int]:
    """Rewrite an OFF (``OFF``, ``COFF``, ``NOFF``, ``NCOFF``, ``STOFF``…) with its counts checked
    against the caps and the file, its vertices numbers and its faces' indices in range;
    comments dropped. Returns (vertices, faces)."""
    lines = _data_lines(source, "OFF")
    first = next(lines, None)
    # OFF with optional texture (ST), colour (C) and normal (N) prefixes, 3D vertices only
    if first is None or not re.fullmatch(r"(ST)?[CN]{0,2}OFF", first[1][0].upper()):
        raise UploadError(400, "the OFF does not start with 'OFF' (or 'COFF', 'NOFF', …)")
    keyword, counts = first[1][0].upper(), first[1][1:]
    if not counts:
        counts = next(lines, (0, []))[1]
    if len(counts) < 2 or not all(_INDEX.match(c) and not c.startswith("-") for c in counts[:3]):
        raise UploadError(400, "the OFF has no 'vertices faces edges' counts line")
    vertices, faces = int(counts[0]), int(counts[1])
    if vertices == 0:
        raise UploadError(400, "the OFF has no vertices")
    if vertices > settings.max_vertices or faces > settings.max_faces:
        raise UploadError(413, f"the OFF declares {vertices} vertices and {faces} faces "
                               f"(limits {settings.max_vertices} and {settings.max_faces})")
    if source.stat().st_size < 6 * vertices + 8 * faces:  # 3 numbers a vertex, 4 a face
        raise UploadError(400, f"the OFF declares {vertices} vertices and {faces} faces but "
                               "the file is too short to hold them")
    with _Writer(target) as out:
        out.write(keyword)
        out.write(f"{vertices} {faces} 0")
        seen_v = seen_f = 0
        for number, words in lines:
            if seen_v < vertices:
                if not _numbers(words, 3, 10):
                    raise UploadError(400, f"OFF line {number}: a vertex needs 3 to 10 numbers")
                seen_v += 1
            elif seen_f < faces:
                if not _INDEX.match(words[0]) or not 3 <= int(words[0]) <= 64 or \
                        len(words) < 1 + int(words[0]):
                    raise UploadError(400, f"OFF line {number}: a face is 'n i1 … in' with "
                                           "3 to 64 corners")
                corners = int(words[0])
                for token in words[1:1 + corners]:
                    if not _INDEX.match(token) or not 0 <= int(token) < vertices:
                        raise UploadError(400, f"OFF line {number}: face index {token[:20]!r} "
                                               f"is out of range (0..{vertices - 1})")
                if not _numbers(words[1 + corners:], 0, 4):
                    raise UploadError(400, f"OFF line {number}: a face's colour is numbers")
                seen_f += 1
            else:
                raise UploadError(400, f"OFF line {number}: more lines than the counts declare")
            out.write(" ".join(words))
        if seen_v < vertices or seen_f < faces:
            raise UploadError(400, f"the OFF declares {vertices} vertices and {faces} faces "
                                   f"but holds {seen_v} and {seen_f}")
    return vertices, faces


def rewrite_points(source: Path, target: Path | None, refs: References,
                   settings: Caps) -> tuple[int, int]:
    """Rewrite an XYZ or PTS point cloud: numbers only, 3 to 10 a line and the same count on
    every line (a PTS may start with its point count), comments dropped. Returns
    (points, 0)."""
    points = 0
    columns = None
    with _Writer(target) as out:
        for number, words in _data_lines(source, "point cloud"):
            if points == 0 and columns is None and len(words) == 1 and is_count(words[0]):
                continue  # a Leica PTS count line
            if not _numbers(words, 3, 10):
                raise UploadError(400, f"point cloud line {number}: 3 to 10 numbers expected")
            if columns is None:
                columns = len(words)
            elif len(words) != columns:
                raise UploadError(400, f"point cloud line {number} has {len(words)} numbers, "
                                       f"the first line {columns}")
            points += 1
            if points > settings.max_vertices:
                raise UploadError(413, f"the point cloud has more than {settings.max_vertices}"
                                       " points")
            out.write(" ".join(words))
    if points == 0:
        raise UploadError(400, "the point cloud has no points")
    return points, 0


REWRITERS = {".obj": rewrite_obj, ".ply": check_ply, ".stl": check_stl, ".off": rewrite_off,
             ".xyz": rewrite_points, ".pts": rewrite_points}
