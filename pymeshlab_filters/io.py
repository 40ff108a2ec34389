"""Reading meshes, point clouds and their textures, after the service's input checks."""

from __future__ import annotations

import mmap
import re
import tempfile
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from mahf.formats import (
    CLOUD_SUFFIXES,
    INPUT_SUFFIXES,
    MESH_SUFFIXES,
    TEXTURE_FORMATS,
    TEXTURE_NAMES,
    bare,
    map_file,
    mtllib_names,
)

from .clouds import read_points
from .notes import LoadWarning, TextureWarning

if TYPE_CHECKING:
    from PIL import Image

# PLY vertex properties pymeshlab itself reads; any other numeric one becomes an attribute.
_KNOWN_PLY = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha", "r", "g", "b",
              "diffuse_red", "diffuse_green", "diffuse_blue", "quality", "confidence",
              "intensity", "radius", "flags", "s", "t", "u", "v", "texture_u", "texture_v",
              "texture_s", "texture_t"}
# what pymeshlab names a texture it could not read
PLACEHOLDER = "dummy.png"


def check_input(path: Path) -> None:
    """The service's input checks (:mod:`mahf.rewrite`) on a local mesh file, before
    pymeshlab reads it: face indices in range (pymeshlab aborts the process on one out of
    range), PLY list counts in bounds and bodies as long as their headers say, counts that
    match, control characters, overlong lines, ASCII numbers. References are not checked
    here (a missing texture is a warning). A text file that does not end with a line break
    may be cut short: a :class:`LoadWarning` says so.

    Raises
    ------
    ValueError
        Naming the file and what is wrong with it.
    """
    from mahf.errors import UploadError
    from mahf.rewrite import REWRITERS, Limits, LocalReferences

    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        return
    try:
        REWRITERS[suffix](path, None, LocalReferences(), Limits())
    except UploadError as error:
        raise ValueError(f"{path.name}: {error.detail}") from None
    size = path.stat().st_size
    if suffix in (".obj", ".off") or (suffix == ".stl" and size != 84 + 50 * _stl_count(path)):
        with open(path, "rb") as handle:
            handle.seek(max(0, size - 1))
            if handle.read(1) not in (b"\n", b""):
                warnings.warn(LoadWarning(f"{path.name} does not end with a line break: it "
                                          "may be cut short"), stacklevel=3)


def _stl_count(path: Path) -> int:
    with open(path, "rb") as handle:
        head = handle.read(84)
    return int.from_bytes(head[80:84], "little") if len(head) == 84 else -1


def load_mesh(path: str | Path, *, check: bool = True) -> pymeshlab.MeshSet:
    """Load a mesh (PLY, OBJ with its MTL and texture, STL, OFF) or a text point cloud (XYZ,
    PTS) into a new MeshSet.

    Textures are read with Pillow (PNG, JPEG, TGA, BMP, TIFF, WebP; pymeshlab decodes only
    PNG, TGA and BMP), also under names with spaces (``map_Kd fuze uv.jpg``) and with a
    different case; a texture that is missing or unreadable is warned about
    (:class:`TextureWarning`) and the mesh read without it. Extra numeric per-vertex PLY
    properties (which pymeshlab skips) become custom scalar attributes under their own names,
    so a result written by :func:`save_result` opens with its attributes. A point cloud's
    normals are the file's if it has them (else zero: :func:`pymeshlab_filters.preprocess`
    estimates them), its colours and PTS intensity are kept (see :func:`read_points`). A
    mesh file is first checked as the service checks uploads (:func:`check_input`; ``check``
    False skips it for a file already checked).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    IsADirectoryError
        If ``path`` is a folder.
    ValueError
        If the format is not one of :data:`mahf.formats.INPUT_SUFFIXES` or the file cannot be
        read.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a mesh file")
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    suffix = path.suffix.lower()
    if suffix not in INPUT_SUFFIXES:
        raise ValueError(f"unsupported input format {path.suffix or path.name!r}: use "
                         + ", ".join(INPUT_SUFFIXES))
    if check:
        check_input(path)
    ms = pymeshlab.MeshSet()
    if suffix in CLOUD_SUFFIXES and not _binary_points(path):
        points = read_points(path)
        ms.add_mesh(points.mesh(), path.stem)
        if points.intensity is not None:
            ms.current_mesh().add_vertex_custom_scalar_attribute(points.intensity, "intensity")
        return ms
    try:
        ms.load_new_mesh(str(path))
    except pymeshlab.PyMeshLabException as error:
        raise ValueError(f"could not read {path.name}: {pymeshlab_reason(error, path)}") from None
    if ms.current_mesh().vertex_number() == 0:
        raise ValueError(f"{path.name} has no vertices")
    if suffix == ".obj":
        _warn_missing_libraries(path)
    if suffix in (".obj", ".ply"):
        read_textures(ms, path)
    if suffix == ".ply":
        for name, values in extra_ply_properties(path).items():
            if len(values) == ms.current_mesh().vertex_number():
                ms.current_mesh().add_vertex_custom_scalar_attribute(values, name)
    return ms


def _warn_missing_libraries(path: Path) -> None:
    """A :class:`TextureWarning` for each material library an OBJ names that is not beside
    it (pymeshlab goes on without a word: no materials, no texture)."""
    present = {p.name for p in path.parent.iterdir()}
    for rest in _lines(path, b"mtllib") if path.stat().st_size else []:
        for library in mtllib_names(rest, present):
            if _find(path.parent, library) is None:
                warnings.warn(TextureWarning(
                    f"material library {library!r} (named by {path.name}) is not beside it",
                    "the mesh is read without its materials and textures"), stacklevel=3)


def _binary_points(path: Path) -> bool:
    """Whether a .pts is the binary Expe point set (``[Expe/PointSet/Binary…]``, as
    pymeshlab's bundled chameleon.pts), which pymeshlab reads itself."""
    with open(path, "rb") as handle:
        return handle.read(16).startswith(b"[Expe/PointSet")


def _find(folder: Path, name: str) -> Path | None:
    """``folder/name``, else the one entry of ``folder`` that matches it ignoring case."""
    exact = folder / name
    if exact.is_file():
        return exact
    lower = name.lower()
    matches = [p for p in folder.iterdir() if p.name.lower() == lower and p.is_file()] \
        if folder.is_dir() else []
    return matches[0] if len(matches) == 1 else None


def _lines(path: Path, keyword: bytes) -> list[str]:
    """The rest of every line of a text file that starts with ``keyword`` (any case)."""
    pattern = re.compile(rb"^[ \t]*" + re.escape(keyword) + rb"[ \t]+([^\r\n]*)",
                         re.IGNORECASE | re.MULTILINE)
    with open(path, "rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) \
            as data:
        if not _mentions(data, keyword.lower()):
            return []  # a case-blind search for the word first: 5 times faster than the lines'
        return [m.group(1).decode("utf-8", "surrogateescape") for m in pattern.finditer(data)]


def _mentions(data: mmap.mmap | bytes, word: bytes, chunk: int = 1 << 24) -> bool:
    """Whether ``data`` holds ``word`` (lower case) in any case, read in chunks that overlap
    by the word's length (memory bounded by the chunk)."""
    return any(word in data[start:start + chunk + len(word)].lower()
               for start in range(0, len(data), chunk))


def ply_header_words(path: Path, keyword: str, *, whole: bool = False) -> list[str]:
    """Of each PLY header line starting with ``keyword``: its last word (a property's
    name), or all that follows the keyword with ``whole``; read from the first 64 KiB."""
    with open(path, "rb") as handle:
        head = handle.read(65536)
    header = head[: head.find(b"end_header")].decode("utf-8", "surrogateescape")
    out = []
    for line in header.splitlines():
        words = line.split(None, 1)
        if len(words) == 2 and words[0] == keyword:
            out.append(words[1].strip() if whole else words[1].split()[-1])
    return out


def texture_references(path: str | Path) -> list[tuple[str, str, Path | None]]:
    """The textures an OBJ (through its ``mtllib`` and ``map_Kd``) or a PLY (``comment
    TextureFile``) names, in order: ``(name as written, the file naming it, the file found
    beside the mesh or None)``. Names may hold spaces; folders in them are ignored."""
    path = Path(path)
    folder = path.parent
    out: list[tuple[str, str, Path | None]] = []
    if path.suffix.lower() == ".ply":
        for rest in ply_header_words(path, "comment", whole=True):
            words = rest.split(None, 1)
            if len(words) == 2 and words[0].lower() == "texturefile":
                name = bare(words[1])
                out.append((name, path.name, _find(folder, name)))
        return out
    if path.stat().st_size == 0:
        return out
    present = {p.name for p in folder.iterdir()}
    for rest in _lines(path, b"mtllib"):
        for library in mtllib_names(rest, present):
            found = _find(folder, library)
            if found is None or found.stat().st_size == 0:
                continue
            for statement in _lines(found, b"map_Kd"):
                name = bare(map_file("map_Kd " + statement))
                if name:
                    out.append((name, found.name, _find(folder, name)))
    return out


def read_texture(path: Path) -> Image.Image:
    """A texture decoded by Pillow with the decoder its suffix names, as RGB.

    Raises ValueError for an unsupported suffix or an unreadable image."""
    from PIL import Image

    suffix = path.suffix.lower()
    if suffix not in TEXTURE_FORMATS:
        raise ValueError(f"texture {path.name!r} is not a {TEXTURE_NAMES} image")
    try:
        with Image.open(path, formats=[TEXTURE_FORMATS[suffix]]) as image:
            return image.convert("RGB")
    except Exception as error:  # Pillow's UnidentifiedImageError, truncated data, bombs
        raise ValueError(f"texture {path.name!r} could not be decoded as "
                         f"{TEXTURE_FORMATS[suffix]}: {error}") from None


def read_textures(ms: pymeshlab.MeshSet, path: Path) -> None:
    """Give the current mesh the texture its files name, as a PNG, where pymeshlab left its
    placeholder (a JPEG, TIFF or WebP, a name with spaces or another case) or read a format
    it cannot write back (TGA); warn when it is missing."""
    mesh = ms.current_mesh()
    if not (mesh.has_wedge_tex_coord() or mesh.has_vertex_tex_coord()):
        return
    textures = mesh.textures()
    # pymeshlab writes PNG textures back, not TGA: every texture is kept as a PNG
    if textures and all(name.lower().endswith(".png") and name != PLACEHOLDER
                        for name in textures):
        return
    references = texture_references(path)
    for name, named_by, found in references:
        if found is None:
            warnings.warn(TextureWarning(f"texture {name!r} (named by {named_by}) is not "
                                         f"beside {path.name}"), stacklevel=3)
            continue
        try:
            image = read_texture(found)
        except ValueError as error:
            warnings.warn(TextureWarning(str(error)), stacklevel=3)
            continue
        with tempfile.TemporaryDirectory() as scratch:
            # pymeshlab keeps the image and writes it on save, under this name
            png = Path(scratch) / (re.sub(r"\s+", "_", Path(name).stem) + ".png")
            image.save(png)
            ms.set_texture_per_mesh(textname=str(png))
        if len(references) > 1:
            warnings.warn(TextureWarning(f"{path.name} names {len(references)} textures",
                                         f"it is read with {name!r} only"), stacklevel=3)
        return


def pymeshlab_reason(error: Exception, path: Path) -> str:
    """pymeshlab's error in one line, without the folder it happened in."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    details = [line for line in lines if line.startswith("Error details:")]
    reason = details[-1].removeprefix("Error details:").strip() if details else (
        lines[0] if lines else type(error).__name__)
    for text in (str(path.resolve()), str(path), str(path.parent.resolve()), str(path.parent)):
        if text not in ("", "."):
            reason = reason.replace(text, path.name if text.endswith(path.name) else "")
    return reason


def extra_ply_properties(path: Path) -> dict[str, NDArray[np.float64]]:
    """Numeric scalar vertex properties of a PLY file beyond the ones pymeshlab reads."""
    from plyfile import PlyData

    try:
        data = PlyData.read(str(path))
    except Exception:  # pymeshlab read it; plyfile's stricter parser may not
        return {}
    if "vertex" not in data:
        return {}
    vertex = data["vertex"]
    out = {}
    for prop in vertex.properties:
        if prop.name in _KNOWN_PLY or not prop.name.isidentifier() or hasattr(prop, "len_dtype"):
            continue
        values = np.asarray(vertex[prop.name], dtype=np.float64)
        if np.isfinite(values).all():
            out[prop.name] = np.ascontiguousarray(values)
    return out
