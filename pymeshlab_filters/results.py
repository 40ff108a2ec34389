"""Results written so that MeshLab, Blender and three.js read them (PLY with every attribute,
OBJ with its texture, glTF binary), read back with their attributes by :func:`load_result`,
and feature lines beside them."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pymeshlab
from numpy.typing import ArrayLike, NDArray

from mahf.formats import OUTPUT_SUFFIXES

from .colors import colour_by_quality, has_colors, quality_colors
from .io import PLACEHOLDER, load_mesh, ply_header_words, pymeshlab_reason


def _attribute_names(attributes: Sequence[str] | Mapping[str, Any]) -> list[str]:
    if isinstance(attributes, Mapping):  # a filter's figures
        attributes = attributes.get("attributes", [])
    names = [str(name) for name in attributes]
    for name in names:
        if not name.isidentifier():
            raise ValueError(f"attribute name {name!r} is not a plain name")
    return names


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
                for name in ply_header_words(path, "property")):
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
