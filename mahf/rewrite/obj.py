"""OBJ and MTL files, rewritten from an allow-list."""

from __future__ import annotations

from pathlib import Path

from ..errors import UploadError
from ..formats import map_file, mtllib_names
from .common import INDEX, Caps, References, Writer, numbers, text_lines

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


def rewrite_obj(source: Path, target: Path | None, refs: References,
                settings: Caps) -> tuple[int, int]:
    """Rewrite an OBJ from an allow-list: ``v``/``vt``/``vn`` with numbers, ``f`` with indices
    in range, ``mtllib`` naming uploaded ``.mtl`` files, ``usemtl``/``o``/``g``/``s``; every
    other line is dropped (``call``/``csh`` refuse the upload). Returns (vertices, faces)."""
    vertices = textures = normals = faces = libraries = 0
    with Writer(target) as out:
        for number, line in text_lines(source, "OBJ"):
            words = line.split()
            key = words[0]
            if key == "v":
                vertices += 1
                if vertices > settings.max_vertices:
                    raise UploadError(413, f"the OBJ has more than {settings.max_vertices} "
                                           "vertices")
                if not numbers(words[1:], 3, 7):
                    raise UploadError(400, f"OBJ line {number}: a vertex needs 3 to 7 numbers")
            elif key in ("vt", "vn"):
                if not numbers(words[1:], 1 if key == "vt" else 3, 3):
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


