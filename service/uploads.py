"""Uploads, made safe before pymeshlab reads a byte.

A request's files land in a fresh folder under bare names. A zip is unpacked member by member
(no absolute names, ``..``, links or nested zips; caps on members, sizes and compression
ratio); OBJ ``mtllib``, MTL ``map_*`` and PLY ``TextureFile`` references are rewritten to bare
names that must be in the upload; PLY headers are checked against the file size and the
vertex/face caps; OBJ face indices are checked; texture sizes are read from their headers
before anything decodes them.
"""

from __future__ import annotations

import re
import shutil
import stat
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from .config import Settings

MESHES = {".ply", ".obj"}
IMAGES = {".png", ".jpg", ".jpeg"}
ALLOWED = MESHES | IMAGES | {".mtl"}
CHUNK = 1 << 20
_NAME = re.compile(r"^[^\x00-\x1f/\\:*?\"<>|]{1,200}$")
_MAGIC = {".png": (b"\x89PNG\r\n\x1a\n",), ".jpg": (b"\xff\xd8\xff",),
          ".jpeg": (b"\xff\xd8\xff",)}
_MTL_MAPS = ("map_ka", "map_kd", "map_ks", "map_ns", "map_d", "map_bump", "bump", "disp",
             "decal", "refl", "map_pr", "map_pm", "map_ps", "map_ke", "norm")
PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
             "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4,
             "float32": 4, "double": 8, "float64": 8}


class UploadError(Exception):
    """A refused upload: an HTTP status and a message that names no server path."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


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
    if not name or not _NAME.match(name) or name in (".", "..") or name.startswith("."):
        raise UploadError(400, f"{what} {name!r} is not a plain file name")
    return name


def _suffix(name: str) -> str:
    return PurePosixPath(name).suffix.lower()


def _check_suffix(name: str) -> None:
    if _suffix(name) not in ALLOWED:
        raise UploadError(415, f"{name!r}: unsupported file type; send .ply or .obj meshes "
                               "with .mtl and .png/.jpg textures, or one .zip of them")


def _copy_limited(source: BinaryIO, target: Path, budget: int, what: str) -> int:
    """Copy at most ``budget`` bytes; UploadError(413) beyond."""
    written = 0
    with open(target, "xb") as out:
        while chunk := source.read(CHUNK):
            written += len(chunk)
            if written > budget:
                raise UploadError(413, f"{what} is larger than the service takes")
            out.write(chunk)
    return written


def store_files(files: Iterable[tuple[str, BinaryIO]], folder: Path, settings: Settings
                ) -> Upload:
    """Write the uploaded files into ``folder`` (new, empty) and check everything in them."""
    folder.mkdir(parents=True, exist_ok=False)
    items = list(files)
    if not items:
        raise UploadError(400, "no file was uploaded (send the mesh as 'files')")
    names = [bare_name(name) for name, _ in items]
    if len(items) == 1 and _suffix(names[0]) == ".zip":
        total = _unzip(items[0][1], folder, settings)
    else:
        if len(items) > settings.max_files:
            raise UploadError(413, f"{len(items)} files in one upload (limit "
                                   f"{settings.max_files})")
        total = 0
        for name, stream in items:
            if _suffix(name) == ".zip":
                raise UploadError(400, "send one .zip alone, not beside other files")
            _check_suffix(name)
            if (folder / name).exists():
                raise UploadError(400, f"{name!r} was uploaded twice")
            total += _copy_limited(stream, folder / name, settings.max_upload_bytes - total,
                                   "the upload")
    return check_folder(folder, settings, total)


def _unzip(stream: BinaryIO, folder: Path, settings: Settings) -> int:
    archive_path = folder / ".upload.zip"
    _copy_limited(stream, archive_path, settings.max_upload_bytes, "the zip")
    try:
        archive = zipfile.ZipFile(archive_path)
    except (zipfile.BadZipFile, OSError):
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
                raise UploadError(400, f"zip member {name!r} points outside the archive")
            if stat.S_ISLNK(info.external_attr >> 16):
                raise UploadError(400, f"zip member {name!r} is a link")
            if info.is_dir():
                continue
            files += 1
            if files > settings.max_files:
                raise UploadError(413, f"the zip holds more than {settings.max_files} files")
            base = bare_name(parts[-1], what="zip member")
            if _suffix(base) == ".zip":
                raise UploadError(400, f"zip member {name!r} is itself a zip")
            _check_suffix(base)
            if info.flag_bits & 0x1:
                raise UploadError(400, f"zip member {name!r} is encrypted")
            if info.file_size > max(info.compress_size, 1) * settings.max_zip_ratio:
                raise UploadError(413, f"zip member {name!r} expands more than "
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
                    _copy_limited(member, target, info.file_size, f"zip member {name!r}")
            except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError):
                raise UploadError(400, f"zip member {name!r} could not be unpacked") from None
    archive_path.unlink()
    return total


def check_folder(folder: Path, settings: Settings, total: int) -> Upload:
    """Check and rewrite the files of an upload folder; returns the :class:`Upload`."""
    present = {p.name for p in folder.iterdir() if p.is_file()}
    meshes = sorted(n for n in present if _suffix(n) in MESHES)
    if not meshes:
        raise UploadError(415, "the upload holds no .ply or .obj mesh")
    if len(meshes) > 1:
        raise UploadError(400, f"the upload holds {len(meshes)} meshes ({', '.join(meshes)}); "
                               "send one")
    for name in sorted(present):
        if _suffix(name) in IMAGES:
            check_image(folder / name, settings)
        elif _suffix(name) == ".mtl":
            rewrite_mtl(folder / name, present)
    mesh = folder / meshes[0]
    if _suffix(mesh.name) == ".obj":
        vertices, faces = rewrite_obj(mesh, present, settings)
    else:
        vertices, faces = check_ply(mesh, present, settings)
    return Upload(folder, mesh, sorted(present), total, vertices, faces)


def check_image(path: Path, settings: Settings) -> None:
    """Magic bytes and pixel count from the header, without decoding the image."""
    from PIL import Image, UnidentifiedImageError

    with open(path, "rb") as handle:
        head = handle.read(16)
    if not head.startswith(_MAGIC[_suffix(path.name)]):
        raise UploadError(400, f"{path.name!r} is not a {_suffix(path.name)[1:].upper()} image")
    try:
        with Image.open(path) as image:  # reads the header only
            width, height = image.size
    except Image.DecompressionBombError:  # Pillow's own cap, far above ours
        raise UploadError(413, f"texture {path.name!r} has more pixels than the limit "
                               f"({settings.max_texture_pixels} pixels)") from None
    except (UnidentifiedImageError, OSError):
        raise UploadError(400, f"{path.name!r} is not a readable image") from None
    if width * height > settings.max_texture_pixels:
        raise UploadError(413, f"texture {path.name!r} is {width}x{height} pixels (limit "
                               f"{settings.max_texture_pixels} pixels)")


def _reference(raw: str, present: set[str], who: str, what: str) -> str:
    name = PurePosixPath(raw.strip().strip('"').replace("\\", "/")).name
    if name not in present:
        raise UploadError(400, f"{who} refers to {what} {name!r}, which is not in the upload")
    return name


def rewrite_mtl(path: Path, present: set[str]) -> None:
    """Point every texture map of a material library at a bare name in the upload."""
    lines = path.read_bytes().decode("latin-1").splitlines()
    out = []
    for line in lines:
        words = line.split()
        if words and words[0].lower() in _MTL_MAPS and len(words) >= 2:
            name = _reference(words[-1], present, path.name, "texture")
            _check_suffix_image(name, path.name)
            line = " ".join([*words[:-1], name])
        out.append(line)
    path.write_bytes(("\n".join(out) + "\n").encode("latin-1"))


def _check_suffix_image(name: str, who: str) -> None:
    if _suffix(name) not in IMAGES:
        raise UploadError(400, f"{who} uses {name!r} as a texture; textures are .png or .jpg")


def rewrite_obj(path: Path, present: set[str], settings: Settings) -> tuple[int, int]:
    """Rewrite ``mtllib`` to bare names, refuse ``call``/``csh``, check counts and indices."""
    vertices = faces = 0
    out = []
    with open(path, "rb") as handle:
        for number, raw in enumerate(handle, start=1):
            line = raw.decode("latin-1").rstrip("\r\n")
            words = line.split()
            if not words:
                out.append(line)
                continue
            key = words[0]
            if key == "v":
                vertices += 1
                if vertices > settings.max_vertices:
                    raise UploadError(413, f"the OBJ has more than {settings.max_vertices} "
                                           "vertices")
            elif key == "f":
                faces += 1
                if faces > settings.max_faces:
                    raise UploadError(413, f"the OBJ has more than {settings.max_faces} faces")
                if len(words) < 4:
                    raise UploadError(400, f"OBJ line {number}: a face needs 3 vertices")
                for token in words[1:]:
                    head = token.split("/")[0]
                    try:
                        index = int(head)
                    except ValueError:
                        raise UploadError(400, f"OBJ line {number}: bad vertex index "
                                               f"{head!r}") from None
                    if index == 0 or index > vertices or -index > vertices:
                        raise UploadError(400, f"OBJ line {number}: face index {index} is out "
                                               f"of range (1..{vertices})")
            elif key == "mtllib":
                names = [_reference(w, present, path.name, "material library")
                         for w in words[1:]]
                line = "mtllib " + " ".join(names)
            elif key in ("call", "csh"):
                raise UploadError(400, f"OBJ line {number}: '{key}' statements are refused")
            out.append(line)
    if vertices == 0:
        raise UploadError(400, "the OBJ has no vertices")
    path.write_bytes(("\n".join(out) + "\n").encode("latin-1"))
    return vertices, faces


def check_ply(path: Path, present: set[str], settings: Settings) -> tuple[int, int]:
    """Check a PLY header against the file size and caps; rewrite ``TextureFile`` names."""
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(65536)
    end = re.search(rb"end_header[ \t]*\r?\n", head)
    if not head.startswith(b"ply") or end is None:
        raise UploadError(400, "the PLY has no valid header (or it is over 64 KiB)")
    lines = head[: end.start()].decode("latin-1").splitlines()
    body = size - end.end()
    form = None
    elements: list[list] = []  # [name, count, [property sizes], [list count sizes]]
    header = []
    for line in lines:
        words = line.split()
        if not words:
            continue
        if words[0] == "format" and len(words) >= 2:
            form = words[1]
        elif words[0] == "element" and len(words) == 3:
            try:
                count = int(words[2])
            except ValueError:
                raise UploadError(400, f"PLY element count {words[2]!r} is not a number") \
                    from None
            if count < 0:
                raise UploadError(400, f"PLY element {words[1]!r} has a negative count")
            elements.append([words[1], count, 0, 0])
        elif words[0] == "property" and elements:
            if len(words) >= 5 and words[1] == "list":
                if words[2] not in PLY_SIZES or words[3] not in PLY_SIZES:
                    raise UploadError(400, f"PLY property type in {line!r} is unknown")
                elements[-1][3] += PLY_SIZES[words[2]]
            elif len(words) == 3 and words[1] in PLY_SIZES:
                elements[-1][2] += PLY_SIZES[words[1]]
            else:
                raise UploadError(400, f"PLY property line {line!r} is malformed")
        elif words[0] == "comment" and len(words) >= 3 and words[1].lower() == "texturefile":
            name = _reference(" ".join(words[2:]), present, path.name, "texture")
            _check_suffix_image(name, path.name)
            line = f"comment TextureFile {name}"
        header.append(line)
    if form not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise UploadError(400, f"PLY format {form!r} is unknown")
    counts = {name: count for name, count, _, _ in elements}
    vertices, faces = counts.get("vertex", 0), counts.get("face", 0)
    if vertices == 0:
        raise UploadError(400, "the PLY declares no vertices")
    if vertices > settings.max_vertices:
        raise UploadError(413, f"the PLY declares {vertices} vertices (limit "
                               f"{settings.max_vertices})")
    if faces > settings.max_faces:
        raise UploadError(413, f"the PLY declares {faces} faces (limit {settings.max_faces})")
    if form == "ascii":  # a value takes at least one character and one separator
        least = sum(count * 2 * max(1, (fixed > 0) + (lists > 0))
                    for _, count, fixed, lists in elements)
    else:
        least = sum(count * (fixed + lists) for _, count, fixed, lists in elements)
    if body < least:
        raise UploadError(400, f"the PLY header declares {vertices} vertices and {faces} faces "
                               f"but the file is too short to hold them")
    new_header = ("\n".join(header) + "\nend_header\n").encode("latin-1")
    if new_header != head[: end.end()]:
        tmp = path.with_name(path.name + ".tmp")
        with open(path, "rb") as source, open(tmp, "wb") as target:
            source.seek(end.end())
            target.write(new_header)
            shutil.copyfileobj(source, target, CHUNK)
        tmp.replace(path)
    return vertices, faces
