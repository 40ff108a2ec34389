"""Sample inputs: the meshes that ship in pymeshlab's wheel, and poor ones made from them.

The poor ones are the cases a filter meets on real scans and exports, generated so that tests
and benchmarks need no download: slivers and near-duplicate vertices (decimation without
quality constraints, faces split next to a corner), long fans, and a point cloud whose density
steps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from mahf.choices import DEFAULT_MESH

from .engine import mean_edge_length

SAMPLES = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes"


def bundled_mesh(name: str = DEFAULT_MESH) -> Path:
    """A mesh that ships in pymeshlab's wheel (``pymeshlab/tests/sample_meshes``)."""
    path = SAMPLES / name
    if not path.is_file():
        raise FileNotFoundError(f"pymeshlab's bundled mesh {name} is missing from {path.parent}")
    return path


def sliver_bunny() -> pymeshlab.MeshSet:
    """The 28k bunny decimated without quality constraints: 23,882 vertices, slivers and
    near-duplicate vertices (``λmax h²`` 585 with intrinsic Delaunay weights, 21.6 before)."""
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(bundled_mesh("bunny.obj")))
    # one call stops at 47,760 faces
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=14000, qualitythr=0.0,
                                                preservenormal=False, planarquadric=False)
    return ms


def near_duplicates(vertices: NDArray, faces: NDArray, count: int, rng: np.random.Generator,
                    share: float = 0.01) -> tuple[NDArray, NDArray]:
    """``count`` faces split in three at a point ``share`` away from a corner (towards the two
    others): a vertex almost on another, two slivers and a tiny triangle each, the surface
    unchanged.

    Returns
    -------
    vertices : (N + count, 3) float
    faces : (F + 2 count, 3) int
    """
    chosen = rng.choice(len(faces), count, replace=False)
    corners = faces[chosen]
    points = (1 - 2 * share) * vertices[corners[:, 0]] + share * (
        vertices[corners[:, 1]] + vertices[corners[:, 2]])
    new = len(vertices) + np.arange(count)
    a, b, c = corners.T
    split = np.concatenate([np.c_[a, b, new], np.c_[b, c, new], np.c_[c, a, new]])
    keep = np.delete(faces, chosen, axis=0)
    return np.vstack([vertices, points]), np.vstack([keep, split])


def fan_strips(n: int, width: int) -> NDArray[np.int64]:
    """Faces of a square ``n x n`` vertex grid (row-major), each row strip cut into fans
    ``width`` columns wide: triangles ``width`` spacings long and one high.

    Returns
    -------
    faces : (2 (n - 1)², 3) int
    """
    faces = []
    for r in range(n - 1):
        for c0 in range(0, n - 1, width):
            c1 = min(c0 + width, n - 1)
            mid = (c0 + c1) // 2
            low, high = r * n, (r + 1) * n
            faces += [(high + mid, low + i, low + i + 1) for i in range(c0, c1)]
            faces += [(low + c0, high + i + 1, high + i) for i in range(c0, mid)]
            faces += [(low + c1, high + i, high + i + 1) for i in range(mid, c1)]
    return np.array(faces, dtype=np.int64)


def stepped_cloud(ms: pymeshlab.MeshSet, rng: np.random.Generator, jitter: float = 0.05
                  ) -> tuple[NDArray, NDArray]:
    """Points of a mesh with four times the density on one side (``x`` above the median):
    the vertices of its midpoint subdivision there, its own vertices elsewhere, jittered by
    ``jitter`` mean edge lengths.

    Returns
    -------
    points : (P, 3) float
    normals : (P, 3) float, the mesh's vertex normals
    """
    coarse = pymeshlab.MeshSet()
    coarse.add_mesh(ms.current_mesh())
    coarse.compute_normal_per_vertex(weightmode="By Angle")
    fine = pymeshlab.MeshSet()
    fine.add_mesh(coarse.current_mesh())
    fine.meshing_surface_subdivision_midpoint(iterations=1, threshold=pymeshlab.PureValue(0.0))
    fine.compute_normal_per_vertex(weightmode="By Angle")
    c, f = coarse.current_mesh(), fine.current_mesh()
    cv, fv = c.vertex_matrix(), f.vertex_matrix()
    cut = np.median(cv[:, 0])
    points = np.r_[fv[fv[:, 0] > cut], cv[cv[:, 0] <= cut]]
    normals = np.r_[f.vertex_normal_matrix()[fv[:, 0] > cut],
                    c.vertex_normal_matrix()[cv[:, 0] <= cut]]
    h = mean_edge_length(cv, c.face_matrix())
    return points + rng.normal(scale=jitter * h, size=points.shape), normals


def strip_torus(around: int = 24, along: int = 320) -> tuple[NDArray, NDArray]:
    """A torus (radii 3 and 1) cut in long strips, as a CAD export cuts a swept surface:
    ``around`` x ``along`` vertices, triangles 3.3 to 4.4 times longer than wide, every short
    edge stiff (``(vertices (around * along, 3), faces (2 around along, 3))``)."""
    u = 2 * np.pi * np.arange(along) / along
    v = 2 * np.pi * np.arange(around) / around
    uu, vv = np.meshgrid(u, v, indexing="ij")
    points = np.stack([(3 + np.cos(vv)) * np.cos(uu), (3 + np.cos(vv)) * np.sin(uu),
                       np.sin(vv)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(along), np.arange(around), indexing="ij")
    a = i * around + j
    b = ((i + 1) % along) * around + j
    c = ((i + 1) % along) * around + (j + 1) % around
    d = i * around + (j + 1) % around
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return points, faces
