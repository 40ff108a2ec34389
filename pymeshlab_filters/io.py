"""Reading meshes (with extra PLY properties) and writing results that MeshLab reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from .attributes import set_vertex_colors

MESH_SUFFIXES = (".ply", ".obj")
# PLY vertex properties pymeshlab itself reads; any other numeric one becomes an attribute.
_KNOWN_PLY = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha", "r", "g", "b",
              "diffuse_red", "diffuse_green", "diffuse_blue", "quality", "confidence",
              "intensity", "radius", "flags", "s", "t", "u", "v", "texture_u", "texture_v",
              "texture_s", "texture_t"}


def load_mesh(path: str | Path) -> pymeshlab.MeshSet:
    """Load a PLY or OBJ (with its MTL and textures) into a new MeshSet.

    Extra numeric per-vertex PLY properties (which pymeshlab skips) are added as custom
    scalar attributes under their own names.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the format is not PLY/OBJ or pymeshlab cannot read the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such mesh file: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"unsupported mesh format {path.suffix!r}: use .ply or .obj")
    ms = pymeshlab.MeshSet()
    try:
        ms.load_new_mesh(str(path))
    except pymeshlab.PyMeshLabException as error:
        raise ValueError(f"could not read {path.name}: {pymeshlab_reason(error, path)}") from None
    if ms.current_mesh().vertex_number() == 0:
        raise ValueError(f"{path.name} has no vertices")
    if path.suffix.lower() == ".ply":
        for name, values in extra_ply_properties(path).items():
            if len(values) == ms.current_mesh().vertex_number():
                ms.current_mesh().add_vertex_custom_scalar_attribute(values, name)
    return ms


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


def colour_by_quality(ms: pymeshlab.MeshSet, *, colormap: str = "viridis",
                      percentiles: tuple[float, float] = (1.0, 99.0)) -> tuple[float, float]:
    """Set vertex colours from vertex quality through a matplotlib colormap.

    The range is the given percentiles of the quality (``R²`` is heavy-tailed), like MeshLab's
    quality mapper. Returns the range used.
    """
    from matplotlib import colormaps

    mesh = ms.current_mesh()
    quality = mesh.vertex_scalar_array()
    low, high = np.percentile(quality, percentiles)
    if high <= low:
        high = low + 1.0
    rgba = colormaps[colormap](np.clip((quality - low) / (high - low), 0.0, 1.0))
    set_vertex_colors(ms, rgba[:, :3])
    return float(low), float(high)


def save_result(ms: pymeshlab.MeshSet, path: str | Path, attributes: list[str], *,
                colors: bool = False) -> Path:
    """Write the current mesh with its quality and the given custom attributes.

    ``.ply``: binary, ``property double quality`` plus one double property per attribute,
    normals, texture coordinates and the texture name kept; vertex colours from the quality
    when ``colors``. ``.obj``: vertex colours from the quality, the texture (MTL + image)
    kept beside it.

    Raises
    ------
    ValueError
        For an unsupported suffix or a failed write.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"unsupported output format {path.suffix!r}: use .ply or .obj")
    mesh = ms.current_mesh()
    if colors or suffix == ".obj":
        colour_by_quality(ms)
    options: dict[str, object] = {"save_vertex_color": colors or suffix == ".obj",
                                  "save_vertex_normal": True}
    point_cloud = mesh.face_number() == 0
    has_wedge = mesh.has_wedge_tex_coord() and not point_cloud
    if suffix == ".ply":
        options.update(binary=True, save_vertex_quality=True, save_wedge_texcoord=has_wedge,
                       save_face_color=False)
        options.update({f"__ca_vs__{name}": True for name in attributes})
    else:
        options.update(save_wedge_texcoord=has_wedge)
    try:
        ms.save_current_mesh(str(path), save_textures=bool(mesh.textures()), **options)
    except pymeshlab.PyMeshLabException as error:
        raise ValueError(f"could not write {path.name}: {pymeshlab_reason(error, path)}") from None
    return path
