"""Reading meshes, point clouds and their textures; writing results that MeshLab, Blender and
three.js read, and that :func:`load_result` opens again with their attributes."""

from __future__ import annotations

import itertools
import mmap
import re
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pymeshlab
from numpy.typing import ArrayLike, NDArray

from mahf.formats import (
    CLOUD_SUFFIXES,
    INPUT_SUFFIXES,
    MESH_SUFFIXES,
    OUTPUT_SUFFIXES,
    TEXTURE_FORMATS,
    TEXTURE_NAMES,
    bare,
    map_file,
    mtllib_names,
)

from .attributes import set_vertex_colors
from .render import colour_range

if TYPE_CHECKING:
    from PIL import Image

# PLY vertex properties pymeshlab itself reads; any other numeric one becomes an attribute.
_KNOWN_PLY = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha", "r", "g", "b",
              "diffuse_red", "diffuse_green", "diffuse_blue", "quality", "confidence",
              "intensity", "radius", "flags", "s", "t", "u", "v", "texture_u", "texture_v",
              "texture_s", "texture_t"}
# what pymeshlab names a texture it could not read
PLACEHOLDER = "dummy.png"


class LoadWarning(UserWarning):
    """What reading a file changed or could not use, for the run's report: normals that
    were not unit length (normalised), a texture missing (:class:`TextureWarning`)."""


class TextureWarning(LoadWarning):
    """A texture the mesh names is missing or unreadable (the mesh is read without it), or
    one of several is read. ``reason`` says what, without the consequence."""

    def __init__(self, reason: str, consequence: str = "the mesh is read without it") -> None:
        super().__init__(f"{reason}; {consequence}" if consequence else reason)
        self.reason = reason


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
        return [m.group(1).decode("utf-8", "surrogateescape") for m in pattern.finditer(data)]


def _ply_header_words(path: Path, keyword: str, *, whole: bool = False) -> list[str]:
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
        for rest in _ply_header_words(path, "comment", whole=True):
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


@dataclass
class Points:
    """A text point cloud: ``points (N, 3)``, ``normals (N, 3)`` or None, ``colors (N, 3)``
    in ``[0, 1]`` or None, ``intensity (N,)`` or None."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64] | None = None
    colors: NDArray[np.float64] | None = None
    intensity: NDArray[np.float64] | None = None

    def mesh(self) -> pymeshlab.Mesh:
        """A pymeshlab point-cloud mesh of these points (zero normals where the file had
        none, which :func:`pymeshlab_filters.preprocess` then estimates)."""
        n = len(self.points)
        colors = np.ones((n, 4))
        if self.colors is not None:
            colors[:, :3] = self.colors
        normals = self.normals if self.normals is not None else np.zeros((n, 3))
        return pymeshlab.Mesh(vertex_matrix=self.points, v_normals_matrix=normals,
                              v_color_matrix=colors)


def _unit_rows(block: NDArray) -> bool:
    return bool(np.median(np.abs(np.linalg.norm(block, axis=1) - 1.0)) < 0.05)


def _normalised(block: NDArray, name: str, columns: str) -> NDArray:
    """Columns that are neither unit normals nor colours, as normals scaled to unit length
    (MeshLab writes its area- or angle-weighted normals, 2π long inside a mesh, to XYZ),
    with a :class:`LoadWarning` saying so. ValueError where a row is zero."""
    length = np.linalg.norm(block, axis=1)
    if not (length > 0).all():
        raise ValueError(f"{name}: columns {columns} are neither normals (row "
                         f"{int(np.flatnonzero(~(length > 0))[0]) + 1} is zero) nor colours")
    warnings.warn(LoadWarning(f"{name}: columns {columns} are normals of length "
                              f"{length.min():.3g} to {length.max():.3g}, normalised to unit "
                              "length"), stacklevel=3)
    return np.ascontiguousarray(block / length[:, None])


def _colors(block: NDArray) -> NDArray | None:
    if block.min() < 0:
        return None
    if block.max() > 1.0:
        return block / 255.0 if block.max() <= 255.0 else None
    return block


def read_points(path: str | Path) -> Points:
    """Read an XYZ or PTS text point cloud.

    Columns (separated by spaces, tabs, commas or semicolons; ``#`` and ``//`` lines are
    comments): ``x y z``, ``x y z nx ny nz`` (unit normals), ``x y z r g b`` (0–255 or 0–1),
    ``x y z nx ny nz r g b`` or ``x y z r g b nx ny nz``; a Leica PTS is ``x y z intensity``
    or ``x y z intensity r g b``, after an optional first line with the point count.

    Raises
    ------
    ValueError
        For another column count, a line that is not numbers, values that are neither
        normals nor colours, or no points.
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace") as handle:
        rows = (re.sub(r"[,;]", " ", line) for line in handle
                if line.strip() and not line.lstrip().startswith(("#", "//")))
        first = next(rows, None)
        if first is None:
            raise ValueError(f"{path.name} has no points")
        words = first.split()
        lines = itertools.chain(() if len(words) == 1 and words[0].isdigit() else [first], rows)
        try:
            data = np.loadtxt(lines, dtype=np.float64, ndmin=2)
        except ValueError as error:
            reason = str(error).splitlines()[0]
            raise ValueError(f"{path.name} is not a table of numbers ({reason})") from None
    if data.size == 0:
        raise ValueError(f"{path.name} has no points")
    if not np.isfinite(data).all():
        raise ValueError(f"{path.name} has values that are not finite numbers")
    columns = data.shape[1]
    points = np.ascontiguousarray(data[:, :3])
    pts = path.suffix.lower() == ".pts"
    if columns == 3:
        return Points(points)
    if pts and columns in (4, 7):
        colors = _colors(data[:, 4:7]) if columns == 7 else None
        if columns == 7 and colors is None:
            raise ValueError(f"{path.name}: columns 5-7 are not colours (0-255)")
        return Points(points, colors=colors, intensity=np.ascontiguousarray(data[:, 3]))
    if columns == 6:
        block = data[:, 3:6]
        if _unit_rows(block):
            return Points(points, normals=np.ascontiguousarray(block))
        if (colors := _colors(block)) is not None:
            return Points(points, colors=colors)
        return Points(points, normals=_normalised(block, path.name, "4-6"))
    if columns == 9:
        for normals, colours in ((data[:, 3:6], data[:, 6:9]), (data[:, 6:9], data[:, 3:6])):
            if _unit_rows(normals) and (colors := _colors(colours)) is not None:
                return Points(points, normals=np.ascontiguousarray(normals), colors=colors)
        # normals of any length (MeshLab's export) beside colours
        if (colors := _colors(data[:, 6:9])) is not None and _colors(data[:, 3:6]) is None:
            return Points(points, normals=_normalised(data[:, 3:6], path.name, "4-6"),
                          colors=colors)
        raise ValueError(f"{path.name}: of its 9 columns, 3 must be unit normals and 3 colours")
    raise ValueError(f"{path.name} has {columns} columns; expected x y z, optionally with "
                     "nx ny nz and r g b (or a PTS: x y z intensity [r g b])")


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


def quality_colors(quality: NDArray, *, colormap: str = "viridis",
                   percentiles: tuple[float, float] = (1.0, 99.0)
                   ) -> tuple[NDArray[np.float64], float, float]:
    """RGBA ``(N, 4)`` in ``[0, 1]`` of a heavy-tailed per-vertex value through a matplotlib
    colormap, ranged over the given percentiles (values beyond take the end colours), like
    MeshLab's quality mapper; and the range used."""
    from matplotlib import colormaps

    low, high = colour_range(quality, percentiles)
    rgba = colormaps[colormap](np.clip((quality - low) / (high - low), 0.0, 1.0))
    return rgba, low, high


def colour_by_quality(ms: pymeshlab.MeshSet, *, colormap: str = "viridis",
                      percentiles: tuple[float, float] = (1.0, 99.0)) -> tuple[float, float]:
    """Set vertex colours from vertex quality (see :func:`quality_colors`); returns the
    range used."""
    rgba, low, high = quality_colors(ms.current_mesh().vertex_scalar_array(),
                                     colormap=colormap, percentiles=percentiles)
    set_vertex_colors(ms, rgba[:, :3])
    return low, high


def _attribute_names(attributes: Sequence[str] | Mapping[str, Any]) -> list[str]:
    if isinstance(attributes, Mapping):  # a filter's figures
        attributes = attributes.get("attributes", [])
    names = [str(name) for name in attributes]
    for name in names:
        if not name.isidentifier():
            raise ValueError(f"attribute name {name!r} is not a plain name")
    return names


def has_colors(mesh: pymeshlab.Mesh) -> bool:
    """Whether the mesh has vertex colours that vary (pymeshlab makes them white when
    absent)."""
    return mesh.has_vertex_color() and np.ptp(mesh.vertex_color_matrix()[:, :3], axis=0
                                              ).max() > 0


def save_result(ms: pymeshlab.MeshSet, path: str | Path,
                attributes: Sequence[str] | Mapping[str, Any] = (), *,
                colors: bool = False) -> Path:
    """Write the current mesh with its quality and custom attributes, as
    :func:`load_result` reads it back.

    ``pymeshlab``'s own ``save_current_mesh`` keeps vertex quality but no custom attribute;
    this writes them.

    Parameters
    ----------
    ms : pymeshlab.MeshSet, its current mesh is written
    path : ``.ply`` (binary: ``property double quality`` and one double property per
        attribute, normals, texture coordinates, the texture beside it, and the input's
        vertex colours; with ``colors`` the colours of the quality instead), ``.obj``
        (vertex colours of the quality, the texture as MTL + image beside it) or ``.glb``
        (glTF binary: normals, vertex colours of the quality as ``COLOR_0``, the quality as
        ``_R2`` and each attribute as ``_<name>``, float32; a point cloud carries positions
        and colours only)
    attributes : names of per-vertex custom attributes, or a filter's figures (their
        ``"attributes"``)
    colors : PLY: store the quality's colours as vertex colours

    Raises
    ------
    ValueError
        For an unsupported suffix, an unknown attribute or a failed write.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise ValueError(f"unsupported output format {path.suffix or path.name!r}: use "
                         + ", ".join(OUTPUT_SUFFIXES))
    names = _attribute_names(attributes)
    mesh = ms.current_mesh()
    if suffix == ".glb":
        return save_glb(ms, path, names)
    keep_input_colors = has_colors(mesh) and not colors and suffix == ".ply"
    if colors or suffix == ".obj":
        colour_by_quality(ms)
    options: dict[str, object] = {
        "save_vertex_color": colors or suffix == ".obj" or keep_input_colors,
        "save_vertex_normal": True}
    point_cloud = mesh.face_number() == 0
    has_wedge = mesh.has_wedge_tex_coord() and not point_cloud
    if suffix == ".ply":
        options.update(binary=True, save_vertex_quality=True, save_wedge_texcoord=has_wedge,
                       save_face_color=False)
        options.update({f"__ca_vs__{name}": True for name in names})
    else:
        options.update(save_wedge_texcoord=has_wedge)
    try:
        textures = mesh.textures()
        ms.save_current_mesh(str(path), save_textures=bool(textures) and
                             PLACEHOLDER not in textures, **options)
    except pymeshlab.PyMeshLabException as error:
        raise ValueError(f"could not write {path.name}: {pymeshlab_reason(error, path)}") from None
    return path


def _attribute(mesh: pymeshlab.Mesh, name: str) -> NDArray[np.float64]:
    try:
        return np.asarray(mesh.vertex_custom_scalar_attribute_array(name), dtype=np.float64)
    except pymeshlab.PyMeshLabException:
        raise ValueError(f"the mesh has no per-vertex attribute {name!r}") from None


def save_glb(ms: pymeshlab.MeshSet, path: str | Path, attributes: Sequence[str] = ()) -> Path:
    """Write the current mesh as glTF binary with trimesh (see :func:`save_result`)."""
    import trimesh

    mesh = ms.current_mesh()
    path = Path(path)
    vertices = mesh.vertex_matrix()
    quality = mesh.vertex_scalar_array() if mesh.has_vertex_scalar() else \
        np.zeros(len(vertices))
    rgba, _, _ = quality_colors(quality)
    colors8 = np.round(rgba * 255).astype(np.uint8)
    if mesh.face_number() == 0:
        geometry = trimesh.PointCloud(vertices, colors=colors8)
    else:
        custom = {"_R2": quality.astype(np.float32)}
        custom.update({f"_{name}": _attribute(mesh, name).astype(np.float32)
                       for name in attributes})
        geometry = trimesh.Trimesh(vertices, mesh.face_matrix(), process=False,
                                   vertex_normals=mesh.vertex_normal_matrix(),
                                   vertex_colors=colors8, vertex_attributes=custom)
    data = geometry.export(file_type="glb", include_normals=mesh.face_number() > 0)
    path.write_bytes(data)
    return path


def load_result(path: str | Path) -> pymeshlab.MeshSet:
    """Open a result written by :func:`save_result` (or the ``mahf`` command, or the
    service) with its attributes: vertex quality, and each per-scale attribute
    (``mahf_r2_t10``, …) as a custom scalar attribute, which ``pymeshlab.load_new_mesh``
    alone drops.

    ``.ply`` and ``.obj`` are read by :func:`load_mesh`; ``.glb`` by trimesh (``_R2``
    becomes the quality, ``_<name>`` the attribute ``name``).

    Raises
    ------
    ValueError
        If the file holds no result: a PLY or GLB without per-vertex attributes of a filter.
    """
    path = Path(path)
    if path.suffix.lower() != ".glb":
        if path.suffix.lower() == ".ply" and path.is_file() and not any(
                name.startswith(("mahf_", "mhw_")) or "_r2_" in name or "_w2_" in name
                for name in _ply_header_words(path, "property")):
            raise ValueError(f"{path.name} holds no filter result (no per-vertex attribute "
                             "such as mahf_r2_t10)")
        return load_mesh(path)
    return _load_glb(path)


def _load_glb(path: Path) -> pymeshlab.MeshSet:
    import trimesh

    try:
        scene = trimesh.load(str(path), file_type="glb", process=False, force="scene")
    except Exception as error:
        raise ValueError(f"could not read {path.name}: {error}") from None
    geometries = list(scene.geometry.values())
    if len(geometries) != 1:
        raise ValueError(f"{path.name} holds {len(geometries)} geometries, not one result")
    geometry = geometries[0]
    vertices = np.asarray(geometry.vertices, dtype=np.float64)
    custom = {name: np.asarray(values, dtype=np.float64).reshape(len(vertices))
              for name, values in getattr(geometry, "vertex_attributes", {}).items()
              if name.startswith("_") and np.size(values) == len(vertices)}
    if "_R2" not in custom:
        raise ValueError(f"{path.name} holds no filter result (no _R2 vertex attribute)")
    ms = pymeshlab.MeshSet()
    faces = np.asarray(getattr(geometry, "faces", np.zeros((0, 3))), dtype=np.int32)
    normals = np.asarray(geometry.vertex_normals) if len(faces) else np.zeros((0, 3))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces,
                               v_normals_matrix=normals,
                               v_scalar_array=custom.pop("_R2")), path.stem)
    for name, values in custom.items():
        ms.current_mesh().add_vertex_custom_scalar_attribute(values, name[1:])
    return ms


def save_lines(path: str | Path, vertices: ArrayLike, lines: Sequence[Sequence[int]]) -> Path:
    """Write polylines (each a sequence of vertex indices) beside a result.

    ``.ply``: the vertices the lines use and an ``edge`` element (``vertex1 vertex2``), which
    MeshLab shows as edges; ``.obj``: ``v`` and ``l`` lines. Raises ValueError for another
    suffix.
    """
    from plyfile import PlyData, PlyElement

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj"):
        raise ValueError(f"unsupported lines format {path.suffix or path.name!r}: use .ply or "
                         ".obj")
    vertices = np.asarray(vertices, dtype=np.float64)
    used = np.unique(np.concatenate([np.asarray(line, dtype=np.int64) for line in lines])) \
        if lines else np.zeros(0, np.int64)
    position = np.full(len(vertices), -1, np.int64)
    position[used] = np.arange(len(used))
    if suffix == ".obj":
        with open(path, "w", encoding="ascii") as out:
            out.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in vertices[used])
            for line in lines:
                out.write("l " + " ".join(str(position[i] + 1) for i in line) + "\n")
        return path
    points = np.zeros(len(used), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    for c, axis in enumerate("xyz"):
        points[axis] = vertices[used, c]
    pairs = [(position[a], position[b]) for line in lines for a, b in itertools.pairwise(line)]
    edges = np.array(pairs, dtype=[("vertex1", "i4"), ("vertex2", "i4")])
    PlyData([PlyElement.describe(points, "vertex"), PlyElement.describe(edges, "edge")],
            byte_order="<").write(str(path))
    return path
