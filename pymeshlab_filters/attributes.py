"""Writing per-vertex values into a pymeshlab mesh, which offers add-only attributes."""

from __future__ import annotations

import itertools

import numpy as np
import pymeshlab
from numpy.typing import ArrayLike, NDArray

_scratch = itertools.count()


def has_vertex_attribute(mesh: pymeshlab.Mesh, name: str) -> bool:
    """Whether the mesh has a per-vertex custom scalar attribute ``name``."""
    try:
        mesh.vertex_custom_scalar_attribute_array(name)
    except pymeshlab.PyMeshLabException:
        return False
    return True


def set_vertex_attribute(ms: pymeshlab.MeshSet, name: str, values: ArrayLike) -> None:
    """Set (add or overwrite) the current mesh's per-vertex scalar attribute ``name``.

    pymeshlab can only add attributes; an existing one is overwritten through MeshLab's
    attribute-expression filter reading a fresh scratch attribute.
    """
    mesh = ms.current_mesh()
    array = np.ascontiguousarray(values, dtype=np.float64)
    if array.shape != (mesh.vertex_number(),):
        raise ValueError(f"attribute {name!r} needs shape ({mesh.vertex_number()},), got "
                         f"{array.shape}")
    if not has_vertex_attribute(mesh, name):
        mesh.add_vertex_custom_scalar_attribute(array, name)
        return
    scratch = f"mahf_scratch_{next(_scratch)}"
    mesh.add_vertex_custom_scalar_attribute(array, scratch)
    ms.compute_new_custom_scalar_attribute_per_vertex(name=name, expr=scratch)


def set_vertex_colors(ms: pymeshlab.MeshSet, rgb: ArrayLike) -> None:
    """Set the current mesh's vertex colours from an ``(N, 3)`` array in ``[0, 1]``."""
    array = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    x, y, z = _scratch_columns(ms, 255.0 * array)
    ms.compute_color_by_function_per_vertex(x=x, y=y, z=z, a="255")


def set_vertex_normals(ms: pymeshlab.MeshSet, normals: ArrayLike) -> None:
    """Set the current mesh's vertex normals from an ``(N, 3)`` array (through scratch
    attributes and MeshLab's per-vertex normal expression, which copies them exactly)."""
    x, y, z = _scratch_columns(ms, np.asarray(normals, dtype=np.float64))
    ms.compute_normal_by_function_per_vertex(x=x, y=y, z=z)


def _scratch_columns(ms: pymeshlab.MeshSet, array: NDArray) -> list[str]:
    """The columns of an ``(N, 3)`` array as fresh scratch attributes of the current mesh,
    for MeshLab's per-vertex expressions to read: their names."""
    names = [f"mahf_scratch_{next(_scratch)}" for _ in range(3)]
    for channel, name in enumerate(names):
        set_vertex_attribute(ms, name, array[:, channel])
    return names
