"""Uploads, made safe before pymeshlab reads a byte.

A request's files land in a fresh folder under bare names (:mod:`service.receive`). A zip
is unpacked member by member (no absolute names, ``..``, links or nested zips; caps on
members, sizes and compression ratio). Then the upload is **rebuilt in a folder of its own**,
and pymeshlab is handed that folder, which holds nothing else:

- the mesh, rewritten from an allow-list (:mod:`mahf.rewrite`): only recognised and
  checked lines reach it, so no spelling the checks do not know (a NUL inside a keyword,
  ``obj_info TextureFile``, ``TextureFile:`` without a space) can reach a reader;
- the material libraries its ``mtllib`` lines name, rewritten the same way (a ``mtllib`` may
  name only an uploaded ``.mtl``, never an image that happens to carry MTL text);
- the textures the mesh or its libraries name, decoded under bounds and written as plain
  PNGs (:mod:`service.images`): no file pymeshlab parses as text is one a client wrote.

Every file gets an ASCII name (letters, digits, ``._-``): names are safe in OBJ, MTL and PLY
lines and in the result's header. Files no reference names are left behind. Files are read
and written in chunks: memory stays bounded whatever the size.
"""

from __future__ import annotations

import re
import shutil
import stat
import unicodedata
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from mahf.errors import UploadError
from mahf.formats import INPUT_SUFFIXES, TEXTURE_NAMES
from mahf.rewrite import IMAGES, REWRITERS, References, rewrite_mtl

from .config import Settings
from .images import convert_texture, open_image

MESHES = set(INPUT_SUFFIXES)
ALLOWED = MESHES | IMAGES | {".mtl"}
CHUNK = 1 << 20
MAX_NAME_BYTES = 255     # a file name, in UTF-8 (what the file system takes)
_NAME = re.compile(r"^[^\x00-\x1f\x7f/\\:*?\"<>|]+$")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
CLEAN_SUFFIX = ".clean"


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
    """A client's file name as a bare name in NFC, or UploadError(400): no folders, ``..``,
    control characters, bytes that are not UTF-8 (a multipart filename is decoded with
    surrogate escapes) or oddities."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        raise UploadError(400, f"{what} {name.encode('utf-8', 'surrogateescape')[:40]!r} is "
                               "not valid UTF-8") from None
    name = unicodedata.normalize("NFC", name)
    if not name or not _NAME.match(name) or name.startswith(".") or name != name.strip():
        raise UploadError(400, f"{what} {name!r} is not a plain file name")
    if len(name.encode("utf-8")) > MAX_NAME_BYTES:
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


def unpack_zip(folder: Path, settings: Settings, budget: int | None = None) -> int:
    """Unpack ``folder/.upload.zip`` into ``folder`` under bare names; returns the bytes.

    The members' declared sizes are summed from the archive's directory before a byte is
    inflated: an archive over ``budget`` (default ``max_unpacked_bytes``) is refused at once,
    and no member is inflated past its declared size."""
    budget = settings.max_unpacked_bytes if budget is None else budget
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
        declared = sum(info.file_size for info in members)
        if declared > budget:
            raise UploadError(413, f"the zip expands to {declared} bytes, more than this "
                                   f"route takes ({budget} bytes)")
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
            if total > budget:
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


def clean_name(name: str, taken: set[str]) -> str:
    """An ASCII name for an uploaded file, unique in ``taken`` (and added to it): letters,
    digits and ``._-`` kept, anything else one ``_``; images get ``.png`` (they are written
    again as PNGs), other files their suffix in lower case."""
    path = PurePosixPath(name)
    kind = path.suffix.lower()
    suffix = ".png" if kind in IMAGES else kind
    # accents dropped (é -> e), then any run of other characters one "_"
    letters = "".join(c for c in unicodedata.normalize("NFKD", path.stem)
                      if not unicodedata.combining(c))
    stem = _UNSAFE.sub("_", letters).strip("._") or "file"
    stem = stem[:100]
    clean, number = stem + suffix, 1
    while clean.lower() in {t.lower() for t in taken}:
        number += 1
        clean = f"{stem}_{number}{suffix}"
    taken.add(clean)
    return clean


def check_upload(folder: Path, settings: Settings, size: int, zipped: bool, *,
                 max_bytes: int | None = None) -> Upload:
    """Unpack (``zipped``: ``folder/.upload.zip``), check and rebuild an upload folder.

    ``max_bytes`` caps the unpacked size (a route's own limit, below ``max_unpacked_bytes``),
    checked from the zip's directory before anything is inflated."""
    if max_bytes is not None and size > max_bytes:
        raise UploadError(413, f"the upload ({size} bytes) is larger than this route takes "
                               f"({max_bytes} bytes)")
    total = unpack_zip(folder, settings, max_bytes) if zipped else size
    return check_folder(folder, settings, total)


def check_folder(folder: Path, settings: Settings, total: int) -> Upload:
    """Check the files of an upload folder and rebuild it: afterwards ``folder`` holds only
    the rewritten mesh and the rewritten or re-encoded files it names, under clean names.

    The new files are written into a sibling folder, which replaces ``folder`` once every
    check has passed (and is removed if one fails)."""
    uploaded = sorted(p.name for p in folder.iterdir() if p.is_file())
    meshes = [n for n in uploaded if _suffix(n) in MESHES]
    if not meshes:
        raise UploadError(415, "the upload holds no mesh or point cloud ("
                               + ", ".join(INPUT_SUFFIXES) + ")")
    if len(meshes) > 1:
        raise UploadError(400, f"the upload holds {len(meshes)} meshes ({', '.join(meshes)}); "
                               "send one")
    taken: set[str] = set()
    # the mesh first: its name is kept as closely as the rules allow
    names = {meshes[0]: clean_name(meshes[0], taken)}
    for name in uploaded:
        if name not in names:
            names[name] = clean_name(name, taken)
    refs = References(names)
    clean = folder.with_name(folder.name + CLEAN_SUFFIX)
    shutil.rmtree(clean, ignore_errors=True)
    clean.mkdir()
    try:
        mesh = clean / names[meshes[0]]
        vertices, faces = REWRITERS[_suffix(mesh.name)](folder / meshes[0], mesh, refs,
                                                         settings)
        # the libraries the mesh named, then the textures the mesh and libraries named
        for target, name in list(refs.wanted.items()):
            if _suffix(name) == ".mtl":
                rewrite_mtl(folder / name, clean / target, refs)
        for name in uploaded:   # every image is read, those named are decoded
            if _suffix(name) in IMAGES and names[name] not in refs.wanted:
                open_image(folder / name, max_pixels=settings.max_texture_pixels).close()
        for target, name in list(refs.wanted.items()):
            if _suffix(name) in IMAGES:
                convert_texture(folder / name, clean / target,
                                max_pixels=settings.max_texture_pixels, faces=faces)
        shutil.rmtree(folder)
        clean.rename(folder)
    except BaseException:
        shutil.rmtree(clean, ignore_errors=True)
        raise
    present = sorted(p.name for p in folder.iterdir())
    return Upload(folder, folder / mesh.name, present, total, vertices, faces)
