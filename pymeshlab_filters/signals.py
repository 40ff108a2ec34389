"""Per-vertex signals read off a pymeshlab mesh: normals, luminance, quality, attributes."""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from mahf.choices import SIGNALS

from .colors import has_colors
from .engine import estimate_normals, face_areas

# Rec. 709 luma weights of gamma-encoded R, G, B.
REC709 = np.array([0.2126, 0.7152, 0.0722])
# Barycentric points that sample each corner's third of a triangle (the corner first): the
# texture is averaged over the part of each face nearest the vertex, not read at one texel.
_CORNER_SAMPLES = np.array([[1.0, 0.0, 0.0], [2 / 3, 1 / 6, 1 / 6], [0.5, 0.5, 0.0],
                            [0.5, 0.0, 0.5], [4 / 9, 5 / 18, 5 / 18]])


def texture_pixels(mesh: pymeshlab.Mesh) -> NDArray[np.float64]:
    """The mesh's first texture as an ``(H, W, 3)`` float array in ``[0, 1]``.

    Raises
    ------
    ValueError
        If the mesh has no texture or the texture could not be read.
    """
    from PIL import Image

    textures = mesh.textures()
    if not textures:
        raise ValueError("the mesh has no texture")
    name, image = next(iter(textures.items()))
    # pymeshlab puts a placeholder named dummy.png where it could not read a texture file
    if name == "dummy.png" or image.width() <= 0 or image.height() <= 0:
        raise ValueError("the mesh's texture is pymeshlab's placeholder: its file is missing "
                         "or in a format pymeshlab does not decode (JPEG, TIFF, WebP); "
                         "pymeshlab_filters.load_mesh reads those and names a missing file")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "texture.png"
        image.save(str(path))
        with Image.open(path) as opened:
            return np.asarray(opened.convert("RGB"), dtype=np.float64) / 255.0


def bilinear(pixels: NDArray[np.float64], uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sample an image at texture coordinates, ``v`` up.

    Inside ``[0, 1]`` the border texels are clamped; coordinates outside wrap (repeat).

    Parameters
    ----------
    pixels : (H, W, C) float
    uv : (K, 2) float

    Returns
    -------
    values : (K, C) float
    """
    height, width = pixels.shape[:2]
    u, v = uv[:, 0], uv[:, 1]
    u = np.where((u < 0) | (u > 1), np.mod(u, 1.0), u)
    v = np.where((v < 0) | (v > 1), np.mod(v, 1.0), v)
    x = np.clip(u * width - 0.5, 0, width - 1)
    y = np.clip((1.0 - v) * height - 0.5, 0, height - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x1, y1 = np.minimum(x0 + 1, width - 1), np.minimum(y0 + 1, height - 1)
    top = pixels[y0, x0] * (1 - fx) + pixels[y0, x1] * fx
    bottom = pixels[y1, x0] * (1 - fx) + pixels[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def texture_luminance(mesh: pymeshlab.Mesh) -> NDArray[np.float64]:
    """Rec. 709 luma of the texture, averaged over each vertex's share of its faces.

    Each face corner's third of the triangle is sampled at a few barycentric points (bilinear
    texture look-ups at the interpolated wedge coordinates) and the samples are weighted by the
    face area, which filters the texture at the mesh's resolution instead of aliasing it.

    Returns
    -------
    luminance : (N,) float in ``[0, 1]``
    """
    if not mesh.has_wedge_tex_coord() and not mesh.has_vertex_tex_coord():
        raise ValueError("the mesh has a texture but no texture coordinates")
    pixels = texture_pixels(mesh)
    faces = mesh.face_matrix()
    if mesh.has_wedge_tex_coord():
        wedge = mesh.wedge_tex_coord_matrix().reshape(len(faces), 3, 2)
    else:
        wedge = mesh.vertex_tex_coord_matrix()[faces]
    area = face_areas(mesh.vertex_matrix(), faces)
    total = np.zeros(mesh.vertex_number())
    weight = np.zeros(mesh.vertex_number())
    for corner in range(3):
        order = [corner, (corner + 1) % 3, (corner + 2) % 3]
        for sample in _CORNER_SAMPLES:
            uv = np.einsum("k,fkd->fd", sample, wedge[:, order])
            luma = bilinear(pixels, uv) @ REC709
            np.add.at(total, faces[:, corner], area * luma)
            np.add.at(weight, faces[:, corner], area)
    if (weight == 0).any():
        raise ValueError(f"{int((weight == 0).sum())} vertices belong to no face with area")
    return total / weight


def luminance(mesh: pymeshlab.Mesh) -> NDArray[np.float64]:
    """Luminance of the texture at the vertices, else of the vertex colours.

    Raises
    ------
    ValueError
        If the mesh has neither a texture nor varying vertex colours, or its texture file
        is missing.
    """
    if mesh.textures() and mesh.face_number() > 0:
        return texture_luminance(mesh)
    # pymeshlab gives every mesh built from arrays white colours: constant is no signal
    if has_colors(mesh):
        return np.clip(mesh.vertex_color_matrix()[:, :3], 0.0, 1.0) @ REC709
    raise ValueError("signal 'luminance' needs a texture or vertex colours that vary; the "
                     "mesh has neither")


def custom_attribute(mesh: pymeshlab.Mesh, name: str) -> NDArray[np.float64]:
    """A per-vertex custom scalar attribute by name, else ValueError naming the signal."""
    try:
        values = mesh.vertex_custom_scalar_attribute_array(name)
    except Exception as error:  # pymeshlab raises its own exception type
        raise ValueError(f"unknown signal {name!r}: not one of {', '.join(SIGNALS)} nor a "
                         f"per-vertex attribute of the mesh") from error
    return np.asarray(values, dtype=np.float64).copy()


def tangent_normals(mesh: pymeshlab.Mesh) -> NDArray[np.float64]:
    """The mesh's vertex normals ``(N, 3)``, as pymeshlab holds them (any length: its loaded
    normals are area- or angle-weighted, 2π long inside), where the angle-weighted normals of
    a vertex cancel (two faces folded back on each other along an edge) the normal of its
    largest face, so that every vertex of a surface has a tangent plane. A point cloud
    without any normal gets them from its positions (:func:`.engine.normals.estimate_normals`)
    instead of a refusal."""
    normals = mesh.vertex_normal_matrix().copy()
    if normals.shape[0] != mesh.vertex_number():
        raise ValueError("the mesh has no vertex normals")
    weak = ~(np.linalg.norm(normals, axis=1) > 1e-12)
    if mesh.face_number() == 0 and weak.all() and mesh.vertex_number() >= 4:
        # a point cloud without normals: the filter's business (as preprocess does)
        return _estimated(np.ascontiguousarray(mesh.vertex_matrix(), np.float64).tobytes())
    if weak.any() and mesh.face_number() > 0:
        vertices, faces = mesh.vertex_matrix(), mesh.face_matrix()
        corners = vertices[faces]
        face_normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        order = np.argsort(np.linalg.norm(face_normal, axis=1))  # larger faces written last
        best = np.zeros_like(normals)
        for corner in range(3):
            best[faces[order, corner]] = face_normal[order]
        normals[weak] = best[weak]
    return normals


@functools.lru_cache(maxsize=2)
def _estimated_normals(points: bytes) -> NDArray[np.float64]:
    normals = estimate_normals(np.frombuffer(points).reshape(-1, 3))
    normals.flags.writeable = False
    return normals


def _estimated(points: bytes) -> NDArray[np.float64]:
    """A cloud's normals from its positions (``(N, 3)`` as bytes), estimated once for the
    few calls of one run (the signal, the frames)."""
    return _estimated_normals(points).copy()


def unit_normals(mesh: pymeshlab.Mesh) -> NDArray[np.float64]:
    """The normal *signal*: :func:`tangent_normals` scaled to unit length ``(N, 3)``.

    R² of the normal field is only meaningful for unit normals (R² of normals 2π long is
    about 40 times too large), so every route normalises them here.

    Raises
    ------
    ValueError
        Where a vertex has no normal at all (a point cloud without normals).
    """
    normals = tangent_normals(mesh)
    length = np.linalg.norm(normals, axis=1)
    zero = ~(length > 1e-300)
    if zero.any() and mesh.face_number() > 0:
        alone = np.ones(len(normals), dtype=bool)
        alone[mesh.face_matrix().ravel()] = False
        if alone[zero].all():
            raise ValueError(f"{int(zero.sum())} vertices belong to no face (first: vertex "
                             f"{int(np.flatnonzero(zero)[0])}), so they have no normal: remove "
                             "them first (ms.meshing_remove_unreferenced_vertices())")
    if zero.any():
        raise ValueError(f"{int(zero.sum())} vertices have no normal (first: vertex "
                         f"{int(np.flatnonzero(zero)[0])}); compute vertex normals first "
                         "(ms.compute_normal_per_vertex(), or for a point cloud "
                         "ms.compute_normal_for_point_clouds())")
    return normals / length[:, None]


def vertex_signal(mesh: pymeshlab.Mesh, name: str) -> NDArray[np.float64]:
    """The per-vertex signal ``name`` (not ``"fusion"``, which combines two responses).

    Returns
    -------
    signal : (N, 3) for ``"normals"`` (unit length, see :func:`unit_normals`), (N,) otherwise
    """
    if name == "normals":
        return unit_normals(mesh)
    if name == "luminance":
        return luminance(mesh)
    if name == "quality":
        if not mesh.has_vertex_scalar():
            raise ValueError("signal 'quality' needs vertex quality; the mesh has none")
        return mesh.vertex_scalar_array().astype(np.float64).copy()
    return custom_attribute(mesh, name)
