"""STL, OFF and text point clouds, rewritten from an allow-list (a binary STL copied)."""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator
from pathlib import Path

from ..errors import UploadError
from .common import INDEX, Caps, References, Writer, is_count, numbers, text_lines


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
    with Writer(target) as out:
        for number, line in text_lines(source, "STL"):
            words = line.split()
            key = words[0].lower()
            if key == "solid" or key == "endsolid":
                out.write(key)
            elif key == "facet" and len(words) == 5 and words[1].lower() == "normal" and \
                    numbers(words[2:], 3, 3):
                faces += 1
                if faces > settings.max_faces:
                    raise UploadError(413, f"the STL has more than {settings.max_faces} "
                                           "triangles")
                out.write("facet normal " + " ".join(words[2:]))
            elif key == "vertex" and numbers(words[1:], 3, 3):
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
    if len(counts) < 2 or not all(INDEX.match(c) and not c.startswith("-") for c in counts[:3]):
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
    with Writer(target) as out:
        out.write(keyword)
        out.write(f"{vertices} {faces} 0")
        seen_v = seen_f = 0
        for number, words in lines:
            if seen_v < vertices:
                if not numbers(words, 3, 10):
                    raise UploadError(400, f"OFF line {number}: a vertex needs 3 to 10 numbers")
                seen_v += 1
            elif seen_f < faces:
                if not INDEX.match(words[0]) or not 3 <= int(words[0]) <= 64 or \
                        len(words) < 1 + int(words[0]):
                    raise UploadError(400, f"OFF line {number}: a face is 'n i1 … in' with "
                                           "3 to 64 corners")
                corners = int(words[0])
                for token in words[1:1 + corners]:
                    if not INDEX.match(token) or not 0 <= int(token) < vertices:
                        raise UploadError(400, f"OFF line {number}: face index {token[:20]!r} "
                                               f"is out of range (0..{vertices - 1})")
                if not numbers(words[1 + corners:], 0, 4):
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
    with Writer(target) as out:
        for number, words in _data_lines(source, "point cloud"):
            if points == 0 and columns is None and len(words) == 1 and is_count(words[0]):
                continue  # a Leica PTS count line
            if not numbers(words, 3, 10):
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


