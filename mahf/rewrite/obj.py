"""OBJ and MTL files, rewritten from an allow-list."""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import UploadError
from ..formats import map_file, mtllib_names
from .common import INDEX, Caps, References, Writer, numbers, text_blocks, text_lines

MAX_MTLLIB = 16          # material libraries one OBJ may name
MAX_MTL_BYTES = 16 << 20
_MTLNUMBERS = {"ka": ("Ka", 3), "kd": ("Kd", 3), "ks": ("Ks", 3), "ke": ("Ke", 3),
                "ns": ("Ns", 1), "ni": ("Ni", 1), "d": ("d", 1), "tr": ("Tr", 1),
                "illum": ("illum", 1)}


def rewrite_mtl(source: Path, target: Path | None, refs: References) -> None:
    """Rewrite a material library from an allow-list: ``newmtl``, the colour and scalar
    statements with numbers, and ``map_Kd`` naming an uploaded image, in canonical spelling;
    every other line is dropped."""
    if source.stat().st_size > MAX_MTL_BYTES:
        raise UploadError(413, f"the material library {source.name!r} is larger than "
                               f"{MAX_MTL_BYTES >> 20} MiB")
    with Writer(target) as out:
        for _, line in text_lines(source, source.name):
            words = line.split()
            key = words[0].lower()
            if key == "newmtl" and len(words) >= 2:
                out.write("newmtl " + " ".join(words[1:]))
            elif key in _MTLNUMBERS and numbers(words[1:], 1, _MTLNUMBERS[key][1]):
                out.write(" ".join([_MTLNUMBERS[key][0], *words[1:]]))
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
        if not INDEX.match(part):
            raise UploadError(400, f"OBJ line {number}: bad {what} index {part[:40]!r}")
        index = int(part)
        if index == 0 or index > count or -index > count:
            which = "face index" if what == "vertex" else f"face {what} index"
            raise UploadError(400, f"OBJ line {number}: {which} {index} is out of range "
                                   f"(1..{count})")


@dataclass
class _Counts:
    """What an OBJ has declared so far."""

    vertices: int = 0
    textures: int = 0
    normals: int = 0
    faces: int = 0
    libraries: int = 0


def rewrite_obj(source: Path, target: Path | None, refs: References,
                settings: Caps) -> tuple[int, int]:
    """Rewrite an OBJ from an allow-list: ``v``/``vt``/``vn`` with numbers, ``f`` with indices
    in range, ``mtllib`` naming uploaded ``.mtl`` files, ``usemtl``/``o``/``g``/``s``; every
    other line is dropped (``call``/``csh`` refuse the upload). Returns (vertices, faces).

    A block of plain lines is checked whole (:func:`_plain_block`: one regular expression
    over the block, the face indices as lists of integers); a block it does not take, and
    every refusal, goes line by line (:func:`_line`), which says where and what is wrong.
    """
    counts = _Counts()
    with Writer(target) as out:
        for first, block, plain in text_blocks(source, "OBJ"):
            for start, lines in _runs(block) if plain else [(0, block)]:
                if plain and _plain_block(lines, counts, out if target is not None else None,
                                          settings):
                    continue
                for at, line in enumerate(lines):
                    if line and not line.isspace():
                        _line(first + start + at, line, counts, out, refs, settings,
                              source.name)
    if counts.vertices == 0:
        raise UploadError(400, "the OBJ has no vertices")
    return counts.vertices, counts.faces


def _line(number: int, line: str, counts: _Counts, out: Writer, refs: References,
          settings: Caps, who: str) -> None:
    """Check and write one OBJ line (the reference the block checks are held to)."""
    words = line.split()
    key = words[0]
    if key == "v":
        counts.vertices += 1
        if counts.vertices > settings.max_vertices:
            raise UploadError(413, f"the OBJ has more than {settings.max_vertices} vertices")
        if not numbers(words[1:], 3, 7):
            raise UploadError(400, f"OBJ line {number}: a vertex needs 3 to 7 numbers")
    elif key in ("vt", "vn"):
        if not numbers(words[1:], 1 if key == "vt" else 3, 3):
            raise UploadError(400, f"OBJ line {number}: bad '{key}' numbers")
        counts.textures += key == "vt"
        counts.normals += key == "vn"
    elif key == "f":
        counts.faces += 1
        if counts.faces > settings.max_faces:
            raise UploadError(413, f"the OBJ has more than {settings.max_faces} faces")
        if len(words) < 4:
            raise UploadError(400, f"OBJ line {number}: a face needs 3 vertices")
        for token in words[1:]:
            _face_index(token, (counts.vertices, counts.textures, counts.normals), number)
    elif key == "mtllib":
        counts.libraries += 1
        if counts.libraries > MAX_MTLLIB:
            raise UploadError(400, f"OBJ line {number}: more than {MAX_MTLLIB} 'mtllib' "
                                   "statements")
        rest = line.split(None, 1)[1] if len(words) > 1 else ""
        listed = [refs.resolve(name, who, "material library", {".mtl"})
                  for name in mtllib_names(rest, set(refs.names))]
        out.write("mtllib " + " ".join(listed))
        return
    elif key in ("call", "csh"):
        raise UploadError(400, f"OBJ line {number}: '{key}' statements are refused")
    elif key not in ("usemtl", "o", "g", "s") or len(words) < 2:
        return
    out.write(" ".join(words))


# A block of plain lines is checked by one regular expression over it: every line one of the
# kinds below with the reference's rules. Its quantifiers are possessive (no backtracking), so
# that it runs in one pass. A line that starts with white space (but for a blank one), or in
# which a key is followed by a tab, is left to the reference.
_NUMBER = r"[+-]?+(?:[0-9]++(?:\.[0-9]*+)?+|\.[0-9]++)(?:[eE][+-]?+[0-9]++)?+"
_INDEX = r"-?+[0-9]{1,10}+"
_FACE_VERTEX = rf"{_INDEX}(?:/(?:{_INDEX})?+){{0,2}}+(?![^ \t\n])"


def _words(key: str, word: str, low: int, high: int | None) -> str:
    """A line ``key`` then ``low`` to ``high`` (or more) words ``word``."""
    more = "" if high is None else high - 1
    return rf"{key} [ \t]*+{word}(?:[ \t]++{word}){{{low - 1},{more}}}+[ \t]*+"


_LINE = "|".join([_words("v", _NUMBER, 3, 7), _words("vt", _NUMBER, 1, 3),
                  _words("vn", _NUMBER, 3, 3), _words("f", _FACE_VERTEX, 3, None),
                  r"[ \t]*+",  # blank
                  # any other first word: what the reference drops or writes unchecked
                  r"(?!(?:v|vt|vn|f|mtllib|call|csh)(?:[ \t\n]|\Z))[^ \t\n][^\n]*+"])
_BLOCK = re.compile(rf"(?:(?:{_LINE})\n)*+(?:{_LINE})")
_KEPT = {"v", "vt", "vn", "f", "usemtl", "o", "g", "s"}


def _runs(lines: list[str]) -> list[tuple[int, list[str]]]:
    """A block's lines cut before and after each ``mtllib``/``call``/``csh`` line (each
    alone in its run, for the reference): ``(offset, lines)``."""
    text = "\n".join(lines)
    if "mtllib" not in text and "call" not in text and "csh" not in text:
        return [(0, lines)]
    cuts = [at for at, line in enumerate(lines)
            if line.split(None, 1)[:1] in (["mtllib"], ["call"], ["csh"])]
    edges = sorted({0, len(lines), *cuts, *(at + 1 for at in cuts)})
    return [(start, lines[start:stop]) for start, stop in itertools.pairwise(edges)]


def _plain_block(lines: list[str], counts: _Counts, out: Writer | None,
                 settings: Caps) -> bool:
    """Check (and write, to ``out``) a block of plain lines whole; ``False``, with nothing
    counted nor written, where any line is one the reference (:func:`_line`) should see:
    ``mtllib``/``call``/``csh``, an error, a cap passed, an index past what was declared
    before the block's first face."""
    text = "\n" + "\n".join(lines)
    if not _BLOCK.fullmatch(text, 1):
        return False
    # every line is of its kind from its first two or three characters on (the expression
    # says so), so lines are counted by those
    first = text.find("\nf ")
    head = text if first < 0 else text[:first]
    declared = {key: head.count(f"\n{key} ") for key in ("v", "vt", "vn")}
    added = {key: text.count(f"\n{key} ") for key in ("v", "vt", "vn", "f")}
    if (counts.vertices + added["v"] > settings.max_vertices
            or counts.faces + added["f"] > settings.max_faces):
        return False
    if first >= 0:
        # indices against what was declared before the block's first face (enough for a
        # file that declares before it refers; the reference decides the others)
        faces = "\n".join(line[2:] for line in lines if line[:2] == "f ")
        parts = _face_parts(faces)
        if parts is None:
            return False
        for index, count in zip(parts, (counts.vertices + declared["v"],
                                        counts.textures + declared["vt"],
                                        counts.normals + declared["vn"]), strict=True):
            if index and (0 in index or max(map(abs, index)) > count):
                return False
    counts.vertices += added["v"]
    counts.textures += added["vt"]
    counts.normals += added["vn"]
    counts.faces += added["f"]
    if out is not None:
        for line in lines:
            words = line.split()
            if len(words) >= 2 and words[0] in _KEPT:
                out.write(" ".join(words))
    return True


def _face_parts(faces: str) -> list[list[int]] | None:
    """The vertex, texture and normal indices of face vertices (checked words) where every
    one is written alike, ``a``, ``a/b``, ``a//c`` or ``a/b/c``; ``None`` for a mixture or an
    empty part (``a/``), which the reference reads."""
    words = faces.split()
    slashes, doubles = faces.count("/"), faces.count("//")
    if not slashes:
        return [list(map(int, words)), [], []]
    if ("/ " in faces or "/\t" in faces or "/\n" in faces or faces.endswith("/")
            or sum("/" in word for word in words) < len(words)):
        return None  # an empty last part, or words without a slash among others
    # every word has one or two slashes (two at most: the expression says so)
    if slashes == 2 * len(words) and doubles == len(words):        # a//c
        numbers = list(map(int, faces.replace("//", " ").split()))
        return [numbers[0::2], [], numbers[1::2]]
    if doubles:
        return None
    numbers = list(map(int, faces.replace("/", " ").split()))
    if slashes == len(words):                                      # a/b
        return [numbers[0::2], numbers[1::2], []]
    if slashes == 2 * len(words):                                  # a/b/c
        return [numbers[0::3], numbers[1::3], numbers[2::3]]
    return None
