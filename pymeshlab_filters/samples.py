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


# -- labelled CAD parts: boolean solids sampled as point clouds (sharp-feature benchmarks) ----

CAD_PARTS = ("bored block", "chamfered block", "rounded block", "ribbed plate", "thin plate",
             "stepped shaft", "ridged block", "flatted shaft")
SHARP_ANGLE = 15.0   # degrees: a part's edge this sharp or sharper is a sharp feature
TRUTH_ROW = 0.75     # the truth: points within this many spacings of a sharp edge


def cad_part(name: str) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """A CAD solid built by boolean operations (manifold3d), as ``(vertices (N, 3), faces
    (F, 3))``, about 4 units across:

    - ``"bored block"``: a 4 x 3 x 1 block, a round bore through it and a pocket in its top;
    - ``"chamfered block"``: a 3 x 2 x 1 block with 45° chamfers along its four long edges;
    - ``"rounded block"``: a 3 x 2 x 1 block rounded along every edge (fillets of radius
      0.3, which are not sharp) with a bore through it (whose rims are);
    - ``"ribbed plate"``: a 4 x 3 x 0.2 plate with three ribs 0.12 thick and 0.6 tall;
    - ``"thin plate"``: a 3 x 2 plate 0.06 thick, with a slot through it;
    - ``"stepped shaft"``: three coaxial cylinders of radii 1, 0.6 and 0.3;
    - ``"ridged block"``: a 3 x 2 x 1 block whose top is a shallow roof, two faces meeting at
      a 16° ridge;
    - ``"flatted shaft"``: a shaft of radius 1 with two flats along it, whose edges turn by
      18° and 24° (the flats cut at 17° and 24° from the axis' plane, between facets).

    Round surfaces have 128 segments a turn (2.8° between facets), fillets 64 (5.6°).
    """
    import manifold3d as m

    box, cylinder = m.Manifold.cube, m.Manifold.cylinder
    if name == "bored block":
        solid = box((4, 3, 1), center=True) \
            - cylinder(2, 0.5, quality=128, center=True).translate((1.0, 0.0, 0.0)) \
            - box((1.6, 1.2, 1.0), center=True).translate((-0.9, 0.0, 0.5))
    elif name == "chamfered block":
        cut = box((3.2, 2.2, 2.2), center=True).rotate((45, 0, 0))
        solid = box((3, 2, 1), center=True) ^ cut.scale((1, 1.06 / 2.2 * 2, 1.06 / 2.2 * 2))
    elif name == "rounded block":
        r = 0.3
        corners = [m.Manifold.sphere(r, 64).translate((x * (1.5 - r), y * (1 - r),
                                                       z * (0.5 - r)))
                   for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
        solid = m.Manifold.batch_hull(corners) - cylinder(2, 0.4, quality=128, center=True)
    elif name == "ribbed plate":
        solid = box((4, 3, 0.2), center=True)
        for x in (-1.2, 0.0, 1.2):
            solid = solid + box((0.12, 2.6, 0.6), center=True).translate((x, 0.0, 0.35))
    elif name == "thin plate":
        solid = box((3, 2, 0.06), center=True) - box((1.2, 0.3, 1.0), center=True)
    elif name == "stepped shaft":
        solid = cylinder(1.0, 1.0, quality=128) \
            + cylinder(1.5, 0.6, quality=128).translate((0, 0, 1.0)) \
            + cylinder(1.0, 0.3, quality=128).translate((0, 0, 2.5))
    elif name == "ridged block":
        solid = box((3, 2, 1.2), center=True)
        pitch = np.radians(8.0)
        for side in (1.0, -1.0):   # keep what lies under a plane through (0, 0, 0.4)
            solid = solid.trim_by_plane((0.0, -side * np.sin(pitch), -np.cos(pitch)),
                                        -0.4 * np.cos(pitch))
    elif name == "flatted shaft":
        solid = cylinder(3.0, 1.0, quality=128, center=True)
        for angle, side in ((17.0, 1.0), (24.0, -1.0)):
            solid = solid.trim_by_plane((-side, 0.0, 0.0), -np.cos(np.radians(angle)))
    else:
        raise ValueError(f"no CAD part {name!r}; choose from {', '.join(CAD_PARTS)}")
    mesh = solid.to_mesh()
    return (np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3],
            np.asarray(mesh.tri_verts, dtype=np.int64))


def labelled_cloud(vertices: NDArray, faces: NDArray, count: int = 10000, *,
                   uneven: bool = False, noise: float = 0.0, seed: int = 0
                   ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """A mesh sampled as a point cloud with its sharp-edge labels, in the convention of the
    PCEDNet benchmark: one row of points along each edge of dihedral angle
    :data:`SHARP_ANGLE` or more (the points within :data:`TRUTH_ROW` spacings of it, as in
    the benchmark's two-plane model, measured: 0.76).

    From ``4 count`` points drawn uniformly on the faces (``seed`` decides them all: the
    same arguments give the same cloud in any process). Evenly: Poisson-disk samples, by dart
    throwing over those in a random order (about ``count``). Unevenly:
    those kept with a probability that grows eightfold from one end of the longest axis to
    the other (about ``count``). ``noise``: Gaussian noise on
    the positions, its deviation that share of the median spacing, added after labelling.
    The spacing is the median distance to the nearest neighbour, one for the whole cloud
    (the benchmark's labels are a fixed distance from the edges, however dense the points).

    Returns
    -------
    points : (count', 3) float, about ``count`` of them
    sharp : (count',) bool
    """
    from scipy.spatial import cKDTree

    from .engine.features import dihedral_angles

    rng = np.random.default_rng(seed)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    corner = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(corner[:, 1] - corner[:, 0],
                                         corner[:, 2] - corner[:, 0]), axis=1)
    pool = 4 * count
    face = rng.choice(len(faces), size=pool, p=area / area.sum())
    a, b = rng.random(pool), rng.random(pool)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    points = corner[face, 0] + a[:, None] * (corner[face, 1] - corner[face, 0]) + \
        b[:, None] * (corner[face, 2] - corner[face, 0])
    if uneven:
        axis = int(np.argmax(np.ptp(vertices, axis=0)))
        low, high = vertices[:, axis].min(), vertices[:, axis].max()
        density = 2.0 ** (3 * (points[:, axis] - low) / max(high - low, 1e-300))  # 1 to 8
        points = points[rng.random(pool) < density / density.sum() * count]
    else:
        # dart throwing over the pool in a random order: a point is kept unless one kept is
        # nearer than r (measured: r = 0.68 sqrt(area / count) keeps about count of 4 count)
        r = 0.68 * np.sqrt(area.sum() / count)
        near = cKDTree(points).query_ball_point(points, r)
        blocked = np.zeros(pool, bool)
        kept = []
        for i in rng.permutation(pool).tolist():
            if not blocked[i]:
                kept.append(i)
                blocked[near[i]] = True
        points = points[np.sort(kept)]
    edges, _, angle = dihedral_angles(vertices, faces)
    sharp_edges = edges[angle >= SHARP_ANGLE]
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    step = 0.05 * spacing
    along = []
    for a, b in vertices[sharp_edges]:
        pieces = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        along.append(a + np.linspace(0, 1, pieces + 1)[:, None] * (b - a))
    if along:
        gap = cKDTree(np.concatenate(along)).query(points)[0]
        sharp = gap <= TRUTH_ROW * spacing + 0.5 * step
    else:
        sharp = np.zeros(len(points), bool)
    if noise:
        points = points + rng.normal(scale=noise * spacing,
                                     size=points.shape)
    return points, sharp
