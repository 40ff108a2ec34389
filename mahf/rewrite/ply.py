"""PLY files: the header rebuilt from an allow-list, the body's list counts checked."""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import UploadError
from .common import CHUNK, CONTROL, INDEX, NUMBER, Caps, References, is_count

MAX_PLY_ELEMENTS = 16
MAX_PLY_PROPERTIES = 256
MAX_PLY_LIST = 256       # entries of one PLY list (a face's corners, its texture coordinates)
_PLY_WORD = re.compile(r"^[!-~]{1,64}$")
PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
             "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4,
             "float32": 4, "double": 8, "float64": 8}
PLY_DTYPES = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "i2",
              "ushort": "u2", "int16": "i2", "uint16": "u2", "int": "i4", "uint": "u4",
              "int32": "i4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")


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
        if CONTROL.search(raw):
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
                    if at >= len(words) or not INDEX.match(words[at]):
                        raise UploadError(400, f"PLY line {number}: a {element.name!r} record "
                                               "has no list count")
                    count = int(words[at])
                    if not 0 <= count <= MAX_PLY_LIST:
                        raise UploadError(400, f"PLY element {element.name!r} has a list of "
                                               f"{count} entries (0 to {MAX_PLY_LIST} allowed)")
                    at += 1 + count
                if at > len(words) or not all(NUMBER.match(w) for w in words[:at]):
                    raise UploadError(400, f"PLY line {number}: a {element.name!r} record is "
                                           f"not {at} numbers")


