"""Uploads, made safe before pymeshlab reads a byte.

A request's files land in a fresh folder under bare names (:mod:`service.receive`). A zip
is unpacked member by member (no absolute names, ``..``, links or nested zips; caps on
members, sizes and compression ratio). Then every file pymeshlab will read is **rewritten
from an allow-list**: OBJ, MTL and PLY-header lines that are recognised and checked are
written out in canonical form, with every file reference reduced to a bare name that is in
the upload; every other line is dropped, and a line with a control character, or longer
than :data:`MAX_LINE` bytes, refuses the upload. No spelling the checks do not know (a NUL
inside a keyword, ``obj_info TextureFile``, ``TextureFile:`` without a space) can reach a
reader, because only the canonical lines do.

PLY headers are checked against the file size and the caps (every element needs a property,
so a body must hold what the header declares); OBJ counts and face indices are checked;
texture sizes are read from their headers before anything decodes them. Files are read and
written in chunks: memory stays bounded whatever the size.
"""

from __future__ import annotations

import re
import shutil
import stat
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from mahf.formats import INPUT_SUFFIXES, TEXTURE_FORMATS, TEXTURE_NAMES, map_file, mtllib_names

from .config import Settings

MESHES = set(INPUT_SUFFIXES)
IMAGES = set(TEXTURE_FORMATS)
ALLOWED = MESHES | IMAGES | {".mtl"}
CHUNK = 1 << 20
MAX_LINE = 8192          # bytes of one OBJ or MTL line
MAX_NAME_BYTES = 255     # a file name, in UTF-8 (what the file system takes)
MAX_MTLLIB = 16          # material libraries one OBJ may name
MAX_MTL_BYTES = 16 << 20
MAX_PLY_ELEMENTS = 16
MAX_PLY_PROPERTIES = 256
_NAME = re.compile(r"^[^\x00-\x1f\x7f/\\:*?\"<>|]+$")
_CONTROL = re.compile(rb"[\x00-\x08\x0a-\x1f\x7f]")
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_INDEX = re.compile(r"^-?\d{1,10}$")
_PLY_WORD = re.compile(r"^[!-~]{1,64}$")
# MTL statements pymeshlab uses, in canonical spelling, with how many numbers they take
_MTL_NUMBERS = {"ka": ("Ka", 3), "kd": ("Kd", 3), "ks": ("Ks", 3), "ke": ("Ke", 3),
                "ns": ("Ns", 1), "ni": ("Ni", 1), "d": ("d", 1), "tr": ("Tr", 1),
                "illum": ("illum", 1)}
PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
             "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4,
             "float32": 4, "double": 8, "float64": 8}
PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")


class UploadError(Exception):
    """A refused upload: an HTTP status and a message that names no server path."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail

    def __reduce__(self):  # raised in a checker process, re-raised in the API process
        return (UploadError, (self.status, self.detail))


@dataclass
class Upload:
    """A checked upload in ``folder``: ``mesh`` is its one mesh file."""

    folder: Path
    mesh: Path
    names: list[str] = field(default_factory=list)
    size: int = 0
    vertices: int = 0
    faces: int = 0


def bare_name(name: str, *, what: str = "file name") -> str:
    """A client's file name as a bare name, or UploadError: no folders, ``..`` or oddities."""
    if not name or not _NAME.match(name) or name.startswith(".") or name != name.strip():
        raise UploadError(400, f"{what} {name!r} is not a plain file name")
    if len(name.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES:
        raise UploadError(400, f"{what} {name[:40]!r}… is longer than {MAX_NAME_BYTES} bytes")
    return name


def _suffix(name: str) -> str:
    return PurePosixPath(name).suffix.lower()


def check_suffix(name: str) -> None:
    """UploadError(415) unless ``name`` is a mesh, material library or texture."""
    if _suffix(name) not in ALLOWED:
        raise UploadError(415, f"{name!r}: unsupported file type; send a mesh or point "
                               f"cloud ({', '.join(INPUT_SUFFIXES)}), with .mtl and "
                               f"{TEXTURE_NAMES} textures, or one .zip of them")


def copy_limited(source: BinaryIO, target: Path, budget: int, what: str) -> int:
    """Copy at most ``budget`` bytes into a new file; UploadError(413) beyond."""
    written = 0
    with open(target, "xb") as out:
        while chunk := source.read(CHUNK):
            written += len(chunk)
            if written > budget:
                raise UploadError(413, f"{what} is larger than the service takes")
            out.write(chunk)
    return written


def unpack_zip(folder: Path, settings: Settings) -> int:
    """Unpack ``folder/.upload.zip`` into ``folder`` under bare names; returns the bytes."""
    archive_path = folder / ".upload.zip"
    try:
        # names are decoded as the archive is opened: invalid UTF-8 fails here
        archive = zipfile.ZipFile(archive_path)
    except Exception:
        raise UploadError(400, "the .zip is not a readable zip archive") from None
    total = 0
    with archive:
        members = archive.infolist()
        if len(members) > settings.max_files * 4:
            raise UploadError(413, f"the zip has {len(members)} entries (limit "
                                   f"{settings.max_files * 4})")
        files = 0
        for info in members:
            name = info.filename
            parts = PurePosixPath(name.replace("\\", "/")).parts
            if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name) or ".." in parts:
                raise UploadError(400, f"zip member {name[:80]!r} points outside the archive")
            if stat.S_ISLNK(info.external_attr >> 16):
                raise UploadError(400, f"zip member {name[:80]!r} is a link")
            if not parts:
                raise UploadError(400, f"zip member {name[:80]!r} has no file name")
            if name.endswith(("/", "\\")):
                continue
            files += 1
            if files > settings.max_files:
                raise UploadError(413, f"the zip holds more than {settings.max_files} files")
            base = bare_name(parts[-1], what="zip member")
            if _suffix(base) == ".zip":
                raise UploadError(400, f"zip member {name[:80]!r} is itself a zip")
            check_suffix(base)
            if info.flag_bits & 0x1:
                raise UploadError(400, f"zip member {name[:80]!r} is encrypted")
            if info.file_size > max(info.compress_size, 1) * settings.max_zip_ratio:
                raise UploadError(413, f"zip member {name[:80]!r} expands more than "
                                       f"{settings.max_zip_ratio:g} times")
            total += info.file_size
            if total > settings.max_unpacked_bytes:
                raise UploadError(413, "the zip expands beyond the size the service takes")
            target = folder / base
            if target.exists():
                raise UploadError(400, f"two zip members are named {base!r}")
            try:
                with archive.open(info) as member:
                    # the declared size is not trusted: the copy stops at it
                    copy_limited(member, target, info.file_size, f"zip member {name[:80]!r}")
            except UploadError:
                raise
            except Exception:  # corrupt deflate, bzip2 or lzma data, bad CRC, odd methods
                raise UploadError(400, f"zip member {name[:80]!r} could not be unpacked"
                                  ) from None
    archive_path.unlink()
    return total


def safe_names(folder: Path) -> dict[str, str]:
    """Rename files whose names have white space (which OBJ/MTL/PLY lines cannot carry) to
    names with ``_``; returns every present name mapped to its name on disk."""
    mapping = {}
    taken = {p.name for p in folder.iterdir()}
    for path in sorted(folder.iterdir()):
        if not path.is_file():
            continue
        name = path.name
        if re.search(r"\s", name):
            stem, suffix = PurePosixPath(name).stem, PurePosixPath(name).suffix
            base = re.sub(r"\s+", "_", stem)
            safe, number = base + suffix, 1
            while safe in taken:
                number += 1
                safe = f"{base}_{number}{suffix}"
            path.rename(folder / safe)
            taken.add(safe)
            mapping[name] = safe
        else:
            mapping[name] = name
    return mapping


def check_upload(folder: Path, settings: Settings, size: int, zipped: bool) -> Upload:
    """Unpack (``zipped``: ``folder/.upload.zip``), check and rewrite an upload folder."""
    total = unpack_zip(folder, settings) if zipped else size
    return check_folder(folder, settings, total)


def check_folder(folder: Path, settings: Settings, total: int) -> Upload:
    """Check and rewrite the files of an upload folder; returns the :class:`Upload`."""
    names = safe_names(folder)
    present = set(names.values())
    meshes = sorted(n for n in present if _suffix(n) in MESHES)
    if not meshes:
        raise UploadError(415, "the upload holds no mesh or point cloud ("
                               + ", ".join(INPUT_SUFFIXES) + ")")
    if len(meshes) > 1:
        raise UploadError(400, f"the upload holds {len(meshes)} meshes ({', '.join(meshes)}); "
                               "send one")
    for name in sorted(present):
        if _suffix(name) in IMAGES:
            check_image(folder / name, settings)
        elif _suffix(name) == ".mtl":
            rewrite_mtl(folder / name, names)
    mesh = folder / meshes[0]
    check = {".obj": rewrite_obj, ".ply": check_ply, ".stl": check_stl, ".off": rewrite_off,
             ".xyz": rewrite_points, ".pts": rewrite_points}[_suffix(mesh.name)]
    vertices, faces = check(mesh, names, settings)
    return Upload(folder, mesh, sorted(present), total, vertices, faces)


def check_image(path: Path, settings: Settings) -> None:
    """Pixel count from the header, without decoding: opened by the one Pillow decoder its
    suffix names (a PNG named .jpg, or any other file, is refused)."""
    from PIL import Image

    kind = TEXTURE_FORMATS[_suffix(path.name)]
    try:
        with Image.open(path, formats=[kind]) as image:  # reads the header only
            width, height = image.size
    except Image.DecompressionBombError:  # Pillow's own cap, far above ours
        raise UploadError(413, f"texture {path.name!r} has more pixels than the limit "
                               f"({settings.max_texture_pixels} pixels)") from None
    except Exception:  # not this format, truncated, or chunks that inflate past Pillow's cap
        raise UploadError(400, f"{path.name!r} is not a readable {kind} image") from None
    if width * height > settings.max_texture_pixels:
        raise UploadError(413, f"texture {path.name!r} is {width}x{height} pixels (limit "
                               f"{settings.max_texture_pixels} pixels)")


# -- line-by-line rewriting -----------------------------------------------------------------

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
    """Buffered line output to ``path.tmp``, moved over ``path`` when done."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.tmp = path.with_name(path.name + ".tmp")
        self.handle = open(self.tmp, "wb")  # noqa: SIM115 (closed in __exit__)
        self.lines: list[str] = []

    def write(self, line: str) -> None:
        self.lines.append(line)
        if len(self.lines) >= 8192:
            self.flush()

    def flush(self) -> None:
        if self.lines:
            self.handle.write(("\n".join(self.lines) + "\n").encode("utf-8", "surrogateescape"))
            self.lines.clear()

    def __enter__(self) -> _Writer:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self.flush()
        self.handle.close()
        if kind is None:
            self.tmp.replace(self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def reference(raw: str, names: dict[str, str], who: str, what: str) -> str:
    """A file reference reduced to the bare name it has in the upload, or UploadError."""
    name = PurePosixPath(raw.strip().strip('"').strip("'").replace("\\", "/")).name
    if name not in names:
        raise UploadError(400, f"{who} refers to {what} {name!r}, which is not in the upload")
    return names[name]


def _texture(raw: str, names: dict[str, str], who: str) -> str:
    name = reference(raw, names, who, "texture")
    if _suffix(name) not in IMAGES:
        raise UploadError(400, f"{who} uses {name!r} as a texture; textures are "
                               f"{TEXTURE_NAMES} images")
    return name


def _numbers(words: list[str], low: int, high: int) -> bool:
    return low <= len(words) <= high and all(_NUMBER.match(w) for w in words)


def rewrite_mtl(path: Path, names: dict[str, str]) -> None:
    """Rewrite a material library from an allow-list: ``newmtl``, the colour and scalar
    statements with numbers, and ``map_Kd`` with a bare texture name in the upload, in
    canonical spelling; every other line is dropped."""
    if path.stat().st_size > MAX_MTL_BYTES:
        raise UploadError(413, f"the material library {path.name!r} is larger than "
                               f"{MAX_MTL_BYTES >> 20} MiB")
    with _Writer(path) as out:
        for _, line in text_lines(path, path.name):
            words = line.split()
            key = words[0].lower()
            if key == "newmtl" and len(words) >= 2:
                out.write("newmtl " + " ".join(words[1:]))
            elif key in _MTL_NUMBERS and _numbers(words[1:], 1, _MTL_NUMBERS[key][1]):
                out.write(" ".join([_MTL_NUMBERS[key][0], *words[1:]]))
            elif key == "map_kd":
                raw = map_file(line)
                if raw:
                    out.write("map_Kd " + _texture(raw, names, path.name))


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


def rewrite_obj(path: Path, names: dict[str, str], settings: Settings) -> tuple[int, int]:
    """Rewrite an OBJ from an allow-list: ``v``/``vt``/``vn`` with numbers, ``f`` with indices
    in range, ``mtllib`` with bare names in the upload, ``usemtl``/``o``/``g``/``s``; every
    other line is dropped (``call``/``csh`` refuse the upload). Returns (vertices, faces)."""
    vertices = textures = normals = faces = libraries = 0
    with _Writer(path) as out:
        for number, line in text_lines(path, "OBJ"):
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
                listed = [reference(name, names, path.name, "material library")
                          for name in mtllib_names(rest, set(names))]
                line = "mtllib " + " ".join(listed)
            elif key in ("call", "csh"):
                raise UploadError(400, f"OBJ line {number}: '{key}' statements are refused")
            elif key not in ("usemtl", "o", "g", "s") or len(words) < 2:
                continue
            out.write(line if key == "mtllib" else " ".join(words))
    if vertices == 0:
        raise UploadError(400, "the OBJ has no vertices")
    return vertices, faces


def _ply_header(path: Path) -> tuple[bytes, int]:
    with open(path, "rb") as handle:
        head = handle.read(65536)
    end = re.search(rb"end_header[ \t]*\r?\n", head)
    if not head.startswith(b"ply") or end is None:
        raise UploadError(400, "the PLY has no valid header (or it is over 64 KiB)")
    return head[: end.start()], end.end()


def check_ply(path: Path, names: dict[str, str], settings: Settings) -> tuple[int, int]:
    """Rebuild a PLY header from an allow-list (``format``, ``element``, ``property``,
    ``comment TextureFile`` with a bare name in the upload; other comments and ``obj_info``
    dropped), check it against the file size and the caps. Returns (vertices, faces)."""
    size = path.stat().st_size
    raw_header, body_start = _ply_header(path)
    form = None
    elements: list[list] = []  # [name, count, fixed bytes, list-count bytes, properties]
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
            if len(words) != 3 or not _PLY_WORD.match(words[1]) or not words[2].isdigit():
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
            elements.append([words[1], count, 0, 0, 0])
            header.append(f"element {words[1]} {count}")
        elif key == "property":
            if not elements:
                raise UploadError(400, "a PLY property comes before any element")
            element = elements[-1]
            if len(words) == 5 and words[1] == "list" and words[2] in PLY_SIZES and \
                    words[3] in PLY_SIZES and _PLY_WORD.match(words[4]):
                element[3] += PLY_SIZES[words[2]]
            elif len(words) == 3 and words[1] in PLY_SIZES and _PLY_WORD.match(words[2]):
                element[2] += PLY_SIZES[words[1]]
            else:
                raise UploadError(400, f"PLY property line {line[:80]!r} is malformed")
            element[4] += 1
            if element[4] > MAX_PLY_PROPERTIES:
                raise UploadError(400, f"PLY element {element[0]!r} has more than "
                                       f"{MAX_PLY_PROPERTIES} properties")
            header.append(" ".join(words))
        elif key == "comment" and len(words) >= 3 and words[1].lower() == "texturefile":
            rest = line.split(None, 2)[2]
            header.append(f"comment TextureFile {_texture(rest, names, path.name)}")
    if form is None:
        raise UploadError(400, "the PLY header has no format line")
    for name, _, _, _, properties in elements:
        if properties == 0:
            raise UploadError(400, f"PLY element {name!r} has no properties")
    counts = {name: count for name, count, *_ in elements}
    vertices, faces = counts.get("vertex", 0), counts.get("face", 0)
    if vertices == 0:
        raise UploadError(400, "the PLY declares no vertices")
    if vertices > settings.max_vertices:
        raise UploadError(413, f"the PLY declares {vertices} vertices (limit "
                               f"{settings.max_vertices})")
    if faces > settings.max_faces:
        raise UploadError(413, f"the PLY declares {faces} faces (limit {settings.max_faces})")
    if form == "ascii":  # a value takes at least one character and one separator
        least = sum(count * 2 * properties for _, count, _, _, properties in elements)
    else:
        least = sum(count * (fixed + lists) for _, count, fixed, lists, _ in elements)
    if size - body_start < least:
        raise UploadError(400, f"the PLY header declares {vertices} vertices and {faces} faces "
                               f"but the file is too short to hold them")
    new_header = ("\n".join(header) + "\nend_header\n").encode("utf-8", "surrogateescape")
    tmp = path.with_name(path.name + ".tmp")
    with open(path, "rb") as source, open(tmp, "wb") as target:
        source.seek(body_start)
        target.write(new_header)
        shutil.copyfileobj(source, target, CHUNK)
    tmp.replace(path)
    return vertices, faces


# -- STL, OFF and text point clouds ----------------------------------------------------------

def check_stl(path: Path, names: dict[str, str], settings: Settings) -> tuple[int, int]:
    """A binary STL (its size is exactly ``84 + 50 n``) with at most ``max_faces`` triangles,
    or an ASCII STL rewritten from an allow-list (``solid``, ``facet normal``, ``outer loop``,
    ``vertex``, ``endloop``, ``endfacet``, ``endsolid``). Returns (corners, faces)."""
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(84)
    if len(head) == 84:
        count = int.from_bytes(head[80:84], "little")
        if size == 84 + 50 * count:
            if count > settings.max_faces:
                raise UploadError(413, f"the STL has {count} triangles (limit "
                                       f"{settings.max_faces})")
            if count == 0:
                raise UploadError(400, "the STL has no triangles")
            return min(3 * count, settings.max_vertices), count
    if not head.lstrip().lower().startswith(b"solid"):
        raise UploadError(400, "the STL is neither binary (84 + 50 bytes per triangle) nor "
                               "ASCII ('solid …')")
    faces = corners = 0
    with _Writer(path) as out:
        for number, line in text_lines(path, "STL"):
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


def rewrite_off(path: Path, names: dict[str, str], settings: Settings) -> tuple[int, int]:
    """Rewrite an OFF (``OFF``, ``COFF``, ``NOFF``, ``NCOFF``, ``STOFF``…) with its counts checked
    against the caps and the file, its vertices numbers and its faces' indices in range;
    comments dropped. Returns (vertices, faces)."""
    lines = _data_lines(path, "OFF")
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
    if path.stat().st_size < 6 * vertices + 8 * faces:  # 3 numbers a vertex, 4 a face
        raise UploadError(400, f"the OFF declares {vertices} vertices and {faces} faces but "
                               "the file is too short to hold them")
    with _Writer(path) as out:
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


def rewrite_points(path: Path, names: dict[str, str], settings: Settings) -> tuple[int, int]:
    """Rewrite an XYZ or PTS point cloud: numbers only, 3 to 10 a line and the same count on
    every line (a PTS may start with its point count), comments dropped. Returns
    (points, 0)."""
    points = 0
    columns = None
    with _Writer(path) as out:
        for number, words in _data_lines(path, "point cloud"):
            if points == 0 and columns is None and len(words) == 1 and words[0].isdigit():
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
