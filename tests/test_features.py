"""Sharp features: labels and lines on CAD-like shapes with known creases, clean and noisy, as
a point cloud and as a mesh; the pymeshlab filter, the files and the command."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pymeshlab
import pytest
from plyfile import PlyData

import pymeshlab_filters
from pymeshlab_filters.cli import main
from pymeshlab_filters.engine.features import otsu, sharp_features
from pymeshlab_filters.results import save_lines

SIDE = 1.0


def mcc(found: np.ndarray, truth: np.ndarray) -> float:
    tp, tn = float((found & truth).sum()), float((~found & ~truth).sum())
    fp, fn = float((found & ~truth).sum()), float((~found & truth).sum())
    return (tp * tn - fp * fn) / np.sqrt((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))


def cube_cloud(per_side: int = 40, jitter: float = 0.2, seed: int = 3):
    """A scanned cube: a jittered grid on each face, exact normals, and the truth: points
    within 0.75 spacings of a crease (the 12 edges, dihedral 90°)."""
    rng = np.random.default_rng(seed)
    spacing = SIDE / per_side
    u, v = np.meshgrid((np.arange(per_side) + 0.5) * spacing, (np.arange(per_side) + 0.5) * spacing)
    u, v = u.ravel(), v.ravel()
    points, normals, border = [], [], []
    for axis in range(3):
        for side in (0.0, SIDE):
            a = np.clip(u + rng.uniform(-jitter, jitter, u.size) * spacing, 0, SIDE)
            b = np.clip(v + rng.uniform(-jitter, jitter, v.size) * spacing, 0, SIDE)
            p = np.zeros((u.size, 3))
            others = [c for c in range(3) if c != axis]
            p[:, axis], p[:, others[0]], p[:, others[1]] = side, a, b
            n = np.zeros((u.size, 3))
            n[:, axis] = 1.0 if side else -1.0
            points.append(p)
            normals.append(n)
            border.append(np.minimum.reduce([a, SIDE - a, b, SIDE - b]))
    points, normals, border = map(np.concatenate, (points, normals, border))
    return points, normals, border <= 0.75 * spacing, spacing


def cloud_meshset(points: np.ndarray, normals: np.ndarray | None) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    if normals is None:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points))
        ms.compute_normal_for_point_clouds(k=10, smoothiter=0)
    else:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points, v_normals_matrix=normals))
    return ms


@pytest.fixture(scope="module")
def cube():
    return cube_cloud()


def test_the_creases_of_a_scanned_cube_are_found(cube):
    points, normals, truth, _ = cube
    ms = cloud_meshset(points, normals)
    figures = ms.compute_selection_by_mahf_features_per_vertex()
    mesh = ms.current_mesh()
    label = mesh.vertex_custom_scalar_attribute_array("mahf_feature") > 0.5
    # 0.981 when written; 0.909 since the labels are one row 0.8 median nearest-neighbour
    # distances wide (the benchmark's), narrower than this cube's truth of 0.75 grid steps
    assert mcc(label, truth) > 0.9, mcc(label, truth)
    # the selection is the label
    assert mesh.selected_vertex_number() == label.sum() == figures["features"]
    np.testing.assert_array_equal(mesh.vertex_selection_array(), label)
    # the lines run along the 12 edges: their length adds up to about 12 sides
    lines = [np.asarray(line) for line in figures["lines"]]
    length = sum(np.linalg.norm(np.diff(points[line], axis=0), axis=1).sum() for line in lines)
    assert 0.75 * 12 * SIDE < length < 1.6 * 12 * SIDE, length
    # and every line point lies near an edge (no line crosses a face)
    on_line = np.unique(np.concatenate(lines))
    assert truth[on_line].mean() > 0.9


def test_noise_of_four_percent_of_the_spacing_loses_little(cube):
    points, _, truth, spacing = cube
    scores = []
    for sigma in (0.0, 0.04):
        noisy = points + np.random.default_rng(5).normal(scale=sigma * spacing,
                                                         size=points.shape)
        ms = cloud_meshset(noisy, None)   # normals estimated from the noisy points
        ms.compute_selection_by_mahf_features_per_vertex()
        scores.append(mcc(ms.current_mesh().vertex_selection_array(), truth))
    assert scores[1] > scores[0] - 0.05, scores


def box_mesh(subdivisions: int = 4) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.create_cube(size=SIDE)
    for _ in range(subdivisions):
        ms.meshing_surface_subdivision_midpoint(iterations=1,
                                                threshold=pymeshlab.PercentageValue(0))
    ms.compute_normal_per_vertex(weightmode="By Angle")
    return ms


def crease_vertices(mesh: pymeshlab.Mesh, angle: float = 30.0) -> np.ndarray:
    """The truth for a mesh: vertices of edges whose dihedral angle is over ``angle`` degrees."""
    faces = mesh.face_matrix()
    normals = mesh.face_normal_matrix()
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]),
                    axis=1)
    owner = np.tile(np.arange(len(faces)), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges, owner = edges[order], owner[order]
    same = np.all(edges[1:] == edges[:-1], axis=1)
    first, second = owner[:-1][same], owner[1:][same]
    cosine = np.einsum("ij,ij->i", normals[first], normals[second])
    sharp = edges[:-1][same][cosine < np.cos(np.radians(angle))]
    truth = np.zeros(mesh.vertex_number(), bool)
    truth[sharp.ravel()] = True
    return truth


def test_a_box_mesh_gives_its_dihedral_creases():
    ms = box_mesh()
    mesh = ms.current_mesh()
    truth = crease_vertices(mesh)
    assert truth.sum() > 100
    ms.compute_selection_by_mahf_features_per_vertex(colors=True)
    label = ms.current_mesh().vertex_selection_array()
    assert mcc(label, truth) > 0.9, mcc(label, truth)   # 1.0 when written
    colours = ms.current_mesh().vertex_color_matrix()
    assert (colours[label, 0] > 0.8).all() and (colours[~label, 0] < 0.81).all()


def test_a_cylinder_side_is_smooth_not_sharp():
    ms = pymeshlab.MeshSet()
    ms.create_cone(r0=0.5, r1=0.5, h=1.0, subdiv=96)   # a cylinder with flat caps
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PercentageValue(1.5),
                                            featuredeg=40)
    ms.compute_normal_per_vertex(weightmode="By Angle")
    mesh = ms.current_mesh()
    truth = crease_vertices(mesh)   # the rims of the caps only
    ms.compute_selection_by_mahf_features_per_vertex()
    label = ms.current_mesh().vertex_selection_array()
    from scipy.spatial import cKDTree

    vertices = mesh.vertex_matrix()
    away = cKDTree(vertices[truth]).query(vertices)[0] > 0.15  # the side and the caps' middles
    assert away.sum() > 3000
    assert label[away].mean() < 0.02, label[away].mean()
    assert label[truth].mean() > 0.9, label[truth].mean()   # 1.0 when written


def test_otsu_splits_two_populations():
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(0, 1, 9000), rng.normal(10, 1, 1000)])
    assert 3 < otsu(values) < 7


@pytest.mark.parametrize(("r2", "directions", "message"), [
    (np.zeros(5), np.zeros((5, 3)), r"r2 must be \(T, 6\) and directions \(T, 6, 3\)"),
    (np.zeros(6), np.zeros((6, 2)), r"r2 must be \(T, 6\) and directions \(T, 6, 3\)"),
])
def test_mismatched_inputs_are_refused(r2, directions, message):
    with pytest.raises(ValueError, match=message):
        sharp_features(np.zeros((6, 3)), r2, directions)


def test_lines_are_written_as_ply_edges_and_obj_lines(tmp_path):
    vertices = np.arange(30, dtype=float).reshape(10, 3)
    lines = [np.array([0, 1, 2, 3]), np.array([5, 7])]
    ply = PlyData.read(str(save_lines(tmp_path / "l.ply", vertices, lines)))
    assert len(ply["vertex"]) == 6 and len(ply["edge"]) == 4
    used = np.array([0, 1, 2, 3, 5, 7])
    np.testing.assert_array_equal(ply["vertex"]["x"], vertices[used, 0])
    pairs = {(int(a), int(b)) for a, b in zip(ply["edge"]["vertex1"], ply["edge"]["vertex2"],
                                              strict=True)}
    assert pairs == {(0, 1), (1, 2), (2, 3), (4, 5)}
    obj = save_lines(tmp_path / "l.obj", vertices, lines).read_text().splitlines()
    assert obj[-2:] == ["l 1 2 3 4", "l 5 6"] and sum(1 for x in obj if x[0] == "v") == 6
    with pytest.raises(ValueError, match=r"unsupported lines format '\.stl'"):
        save_lines(tmp_path / "l.stl", vertices, lines)


def test_mahf_features_command_writes_labels_lines_and_a_picture(tmp_path, capsys):
    points, normals, truth, _ = cube_cloud(per_side=24)
    source = tmp_path / "cube.xyz"
    np.savetxt(source, np.hstack([points, normals]), fmt="%.7f")
    output = tmp_path / "cube_features.ply"
    assert main(["features", str(source), "-o", str(output), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    vertex = PlyData.read(str(output))["vertex"]
    label = np.asarray(vertex["mahf_feature"]) > 0.5
    assert label.sum() == figures["features"] and figures["line_count"] > 0
    assert PlyData.read(figures["lines_file"])["edge"].count > 0
    assert (tmp_path / "cube_features.png").is_file()
    # the labels keep the input's order: the truth applies as is
    assert mcc(label, truth) > 0.6
    assert main(["features", str(source), "--t", "0"]) == 2
    assert capsys.readouterr().err.strip() == \
        "mahf features: error: --t: every t must be positive"


def test_the_filter_is_a_meshset_method():
    assert pymeshlab.MeshSet.compute_selection_by_mahf_features_per_vertex is \
        pymeshlab_filters.compute_selection_by_mahf_features_per_vertex


def test_a_run_with_features_keeps_r2_as_quality_and_writes_the_lines(tmp_path, monkeypatch):
    import pymeshlab_filters.engine.operators as heat
    from mahf.params import RunParams
    from pymeshlab_filters.pipeline import run

    source = tmp_path / "box.ply"
    box_mesh().save_current_mesh(str(source))
    built: list[str] = []
    real = heat.laplacian
    monkeypatch.setattr(heat, "laplacian",
                        lambda v, f, *, kind: built.append(kind) or real(v, f, kind=kind))
    _, figures = run(source, tmp_path / "box_mahf.ply", RunParams(features=True, t=[3]))
    assert built == ["cotan"]   # the features use the run's kernel
    vertex = PlyData.read(str(tmp_path / "box_mahf.ply"))["vertex"]
    np.testing.assert_array_equal(vertex["quality"], vertex["mahf_r2_t3"])
    assert int(np.asarray(vertex["mahf_feature"]).sum()) == figures.features > 100
    assert figures.lines_file == "box_mahf_lines.ply"
    edges = PlyData.read(str(tmp_path / "box_mahf_lines.ply"))["edge"]
    assert edges.count > 12 and figures.feature_lines >= 1


def test_lines_behind_the_surface_are_hidden_in_pictures(tmp_path):
    from PIL import Image

    from pymeshlab_filters.render import render

    ms = box_mesh(3)
    mesh = ms.current_mesh()
    vertices, faces = mesh.vertex_matrix(), mesh.face_matrix()
    # seen from (1, 0.6, 1): the edge y = z = 0.5 is in front, y = z = -0.5 behind the box
    def edge_line(side: float) -> np.ndarray:
        on = np.flatnonzero((np.abs(vertices[:, 1] - side) < 1e-9)
                            & (np.abs(vertices[:, 2] - side) < 1e-9))
        return on[np.argsort(vertices[on, 0])]

    def darkness(line: np.ndarray) -> float:
        path = render(vertices, faces, np.zeros(len(vertices)), tmp_path / "l.png",
                      view="iso", lines=[line], colormap="Greys", percentiles=(0, 100))
        image = np.asarray(Image.open(path).convert("L"), dtype=float)
        return float((image < 40).mean())

    empty = darkness(np.zeros(0, np.int64))
    assert len(edge_line(0.5)) > 5
    front = darkness(edge_line(0.5)) - empty
    behind = darkness(edge_line(-0.5)) - empty
    # in front: drawn; behind the box: hidden, but for its ends on the silhouette
    assert front > 5e-4 and behind < 0.2 * front, (front, behind)


def test_a_crease_is_found_and_a_fillet_is_not():
    """A plate folded sharply along x = 0 (a 53° crease: z = |x| / 2) and rounded along
    y = 0 (a fillet of radius 0.15, 6 spacings: z = sqrt(y² + r²) / 2)."""
    n = 81
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    z = 0.5 * np.abs(x) + 0.5 * np.sqrt(y**2 + 0.15**2)
    vertices = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    quads = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([quads, quads + 1, quads + n + 1], 1),
                            np.stack([quads, quads + n + 1, quads + n], 1)])
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    ms.compute_normal_per_vertex(weightmode="By Angle")
    ms.compute_selection_by_mahf_features_per_vertex()
    label = ms.current_mesh().vertex_selection_array()
    spacing = 2 / (n - 1)
    inner = (np.abs(vertices[:, 0]) < 0.9) & (np.abs(vertices[:, 1]) < 0.9)  # off the border
    crease = inner & (np.abs(vertices[:, 0]) < 0.6 * spacing)
    fillet = inner & (np.abs(vertices[:, 1]) < 0.15) & (np.abs(vertices[:, 0]) > 3 * spacing)
    assert label[crease].mean() > 0.9, label[crease].mean()
    assert label[fillet].mean() < 0.02, label[fillet].mean()
    # one straight crease: no corner along it
    corner = ms.current_mesh().vertex_custom_scalar_attribute_array("mahf_corner") > 0.5
    assert not corner[inner].any()


def corner_clusters(points: np.ndarray, radius: float) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(points), len(points)))
    return connected_components(graph, directed=False)[0]


@pytest.mark.parametrize("shape", ["cloud", "cloud, estimated normals", "mesh"])
def test_the_eight_corners_of_a_cube_are_labelled(cube, shape):
    from scipy.spatial import cKDTree

    points, normals, _, spacing = cube
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    if shape == "mesh":
        ms, corners, spacing = box_mesh(), corners - 0.5, SIDE / 16
    else:
        ms = cloud_meshset(points, normals if shape == "cloud" else None)
    figures = ms.compute_selection_by_mahf_features_per_vertex()
    mesh = ms.current_mesh()
    corner = mesh.vertex_custom_scalar_attribute_array("mahf_corner") > 0.5
    at = mesh.vertex_matrix()[corner]
    assert figures["corners"] == corner.sum() >= 8
    assert corner_clusters(at, 3 * spacing) == 8             # one group per corner
    if shape == "mesh":   # decided by the dihedral angles: the corner vertices themselves
        assert figures["decided_by"] == "dihedral" and corner.sum() == 8
        assert cKDTree(corners).query(at)[0].max() < 1e-9
    gap, nearest = cKDTree(corners).query(at)
    assert len(set(nearest)) == 8 and gap.max() < 4 * spacing  # each at its corner


# -- CAD parts as they are exported: STL of long thin triangles (issue 25) --------------------

def cad_part(path, *, pockets=((-0.5, 0.0, 2.0, 1.0),), bores=((1.3, 0.0, 0.3),),
             segments=48) -> pymeshlab.MeshSet:
    """A 4 x 3 x 1 block with rectangular pockets (x, y, width, depth in y) 0.6 deep from its
    top and round bores (x, y, radius) through it, by pymeshlab's booleans, saved as STL and
    read back (the long thin triangles of a CAD export: edge ratios of 50)."""
    ms = pymeshlab.MeshSet()

    def placed(create, scale=None, rotate=False, at=(0, 0, 0)) -> int:
        create()
        if scale is not None:
            ms.compute_matrix_from_scaling_or_normalization(axisx=scale[0], axisy=scale[1],
                                                           axisz=scale[2], uniformflag=False)
        if rotate:
            ms.compute_matrix_from_rotation(rotaxis="X axis", angle=90)
        ms.compute_matrix_from_translation(traslmethod="XYZ translation", axisx=at[0],
                                           axisy=at[1], axisz=at[2])
        return ms.current_mesh_id()

    body = placed(lambda: ms.create_cube(size=1.0), (4, 3, 1))
    cutters = [placed(lambda: ms.create_cube(size=1.0), (w, d, 0.6), at=(x, y, 0.5))
               for x, y, w, d in pockets]
    cutters += [placed(lambda r=r: ms.create_cone(r0=r, r1=r, h=2, subdiv=segments),
                       rotate=True, at=(x, y, 0)) for x, y, r in bores]
    for cutter in cutters:
        ms.generate_boolean_difference(first_mesh=body, second_mesh=cutter)
        body = ms.current_mesh_id()
    ms.save_current_mesh(str(path))
    read = pymeshlab.MeshSet()
    read.load_new_mesh(str(path))
    return read


def crease_truth(mesh: pymeshlab.Mesh, angle: float = 30.0) -> set[tuple[int, int]]:
    from pymeshlab_filters.engine.features import dihedral_angles

    edges, _, angles = dihedral_angles(mesh.vertex_matrix(), mesh.face_matrix())
    return {tuple(e) for e in edges[angles >= angle].tolist()}


def line_edges(figures: dict) -> set[tuple[int, int]]:
    return {(min(a, b), max(a, b)) for line in figures["lines"]
            for a, b in itertools.pairwise(line)}


@pytest.mark.parametrize("pockets,bores,corners,lines", [
    (((-0.5, 0.0, 2.0, 1.0),), ((1.3, 0.0, 0.3),), 16, 26),
    (((-1.0, -0.6, 1.2, 0.8), (0.8, 0.6, 1.0, 0.8)), ((1.4, -0.8, 0.25), (-1.2, 0.9, 0.2)),
     24, 40),
])
def test_every_sharp_edge_of_a_long_triangle_stl_part_is_found(tmp_path, pockets, bores,
                                                                corners, lines):
    """Box and pocket edges at 90°, bore rims: every edge a CAD user calls sharp is a
    feature line, and nothing else is (the R² decision found the hole rims only)."""
    ms = cad_part(tmp_path / "part.stl", pockets=pockets, bores=bores)
    mesh = ms.current_mesh()
    v, f = mesh.vertex_matrix(), mesh.face_matrix()
    e = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2)
    assert np.median(e.max(axis=1) / e.min(axis=1)) > 10      # long thin triangles
    truth = crease_truth(mesh)
    figures = ms.compute_selection_by_mahf_features_per_vertex(workers=1)
    assert figures["decided_by"] == "dihedral"
    assert line_edges(figures) == truth
    assert figures["corners"] == corners      # 8 of the block, 8 of each open pocket
    # 12 of the block, 12 a pocket (4 rim, 4 floor, 4 walls), 2 a bore
    assert len(figures["lines"]) == lines
    label = mesh.vertex_selection_array()
    on_crease = np.zeros(len(v), bool)
    on_crease[np.array(sorted(truth)).ravel()] = True
    np.testing.assert_array_equal(label, on_crease)


def test_a_capsule_and_a_faceted_cylinder_have_no_false_features():
    """A smooth capsule (a sphere stretched by a band of long triangles) has no crease: the
    R² decision gave its poles hundreds of feature vertices. A 16-sided cylinder's 22.5°
    facets are not creases, its rims are."""
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=4)
    v = ms.current_mesh().vertex_matrix().copy()
    v[:, 2] += np.where(v[:, 2] >= 0, 2.0, -2.0)
    capsule = pymeshlab.MeshSet()
    capsule.add_mesh(pymeshlab.Mesh(v, ms.current_mesh().face_matrix()))
    capsule.compute_normal_per_vertex()
    figures = capsule.compute_selection_by_mahf_features_per_vertex(workers=1)
    assert figures["decided_by"] == "dihedral"
    assert figures["features"] == 0 and figures["lines"] == []
    cylinder = pymeshlab.MeshSet()
    cylinder.create_cone(r0=1, r1=1, h=3, subdiv=16)
    figures = cylinder.compute_selection_by_mahf_features_per_vertex(workers=1)
    mesh = cylinder.current_mesh()
    p = mesh.vertex_matrix()
    rims = (np.abs(np.abs(p[:, 1]) - 1.5) < 1e-9) & (np.hypot(p[:, 0], p[:, 2]) > 0.5)
    label = mesh.vertex_selection_array()
    assert label[rims].all() and not label[~rims].any()
    assert len(figures["lines"]) == 2 and figures["corners"] == 0


def test_a_scan_is_still_decided_by_the_response():
    """Every edge of a scan turns a little (no flat faces, irregular angles): its creases are
    the response's, not every edge over 20°."""
    from conftest import load_sample

    from pymeshlab_filters.engine.features import cad_like, dihedral_angles

    for name in ("rangemaps/face000.ply", "bunny.obj"):
        vertices, faces, _ = load_sample(name)
        assert not cad_like(dihedral_angles(vertices, faces)[2]), name


def test_the_command_line_draws_a_parts_creases_from_its_top(tmp_path, capsys):
    """The picture of a part's features: the crease lines on the pocketed side (its flat
    back was shown), the counts in the legend and the summary."""
    from PIL import Image

    from pymeshlab_filters.cli import main

    cad_part(tmp_path / "part.stl")
    assert main(["features", str(tmp_path / "part.stl"), "-o", str(tmp_path / "p.ply")]) == 0
    assert "features of part.stl: 214 of 214 vertices, 26 lines" in capsys.readouterr().out
    picture = np.asarray(Image.open(tmp_path / "p.png").convert("RGB")).astype(int)
    red = (picture[..., 0] > 180) & (picture[..., 1] < 90) & (picture[..., 2] < 90)
    rows = np.flatnonzero(red.any(axis=1))
    # the pocket's and the bore's rims are inside the outline, seen from above
    inside = red[rows.min() + 20: rows.max() - 20, :]
    assert inside.any(axis=1).mean() > 0.5


# -- creases located to one row, from positions alone (issue 28) -----------------------------

def fold_cloud(count: int = 6000, seed: int = 4):
    """Points drawn at random on two unit squares meeting at 90° along the y axis (the
    benchmark's TwoPlane90, generated), their distance to the fold, and the spacing."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    half = count // 2
    a, b = rng.random((half, 2)), rng.random((half, 2))
    points = np.r_[np.c_[a[:, 0], a[:, 1], np.zeros(half)],
                   np.c_[np.zeros(half), b[:, 1], b[:, 0]]]
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    return points, np.hypot(points[:, 0], points[:, 2]), spacing


def positions_only(points: np.ndarray) -> tuple[np.ndarray, dict]:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points))    # no normals: the filter estimates them
    figures = ms.compute_selection_by_mahf_features_per_vertex()
    return ms.current_mesh().vertex_selection_array(), figures


def test_a_crease_is_labelled_as_one_row_of_points_from_the_positions_alone():
    points, gap, spacing = fold_cloud()
    label, _ = positions_only(points)
    inner = (points[:, 1] > 0.05) & (points[:, 1] < 0.95) & (gap < 0.9)   # off the borders
    truth = gap <= 0.75 * spacing         # one row: the benchmark's convention
    found = label & inner
    # every label within the row's width of the fold (0.762 spacings when written); the old
    # band reached 2.3 spacings, twice the truth's count
    assert gap[found].max() <= 0.8 * spacing + 1e-12, gap[found].max() / spacing
    assert 0.75 < found.sum() / (truth & inner).sum() <= 1.05, found.sum() / (truth & inner).sum()
    assert mcc(found, truth & inner) > 0.8, mcc(found, truth & inner)   # 0.871


def test_locate_creases_keeps_a_fold_and_leaves_a_cylinder():
    """The two-plane test itself, with exact normals: on a 90° fold the points within 0.8
    spacings of the intersection, on a cylinder of 8 spacings' radius none (two planes meet
    at over 20° on its 20-point neighbourhoods, but a quadric fits them exactly)."""
    from scipy.spatial import cKDTree

    from pymeshlab_filters.engine.location import ROW, locate_creases

    points, gap, spacing = fold_cloud()
    normals = np.where(points[:, [2]] == 0, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    across = np.tile([[1.0, 0.0, -1.0]], (len(points), 1)) / np.sqrt(2)
    inner = np.flatnonzero((points[:, 1] > 0.05) & (points[:, 1] < 0.95) & (gap < 5 * spacing))
    on = locate_creases(points, inner, across[inner], spacing, normals=normals, min_angle=20)
    assert gap[inner][on].max() <= ROW * spacing + 1e-12
    near = gap[inner] <= 0.6 * spacing
    assert on[near].mean() > 0.9, on[near].mean()
    assert not on[gap[inner] > 1.2 * spacing].any()

    rng = np.random.default_rng(0)
    angle, height = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(0, 2, 4000)
    radius = 0.065
    cylinder = np.c_[radius * np.cos(angle), radius * np.sin(angle), height]
    outward = np.c_[np.cos(angle), np.sin(angle), np.zeros(4000)]
    tangent = np.c_[-np.sin(angle), np.cos(angle), np.zeros(4000)]
    middle = np.flatnonzero((height > 0.2) & (height < 1.8))
    spacing = float(np.median(cKDTree(cylinder).query(cylinder, k=2)[0][:, 1]))
    assert 7 * spacing < radius < 10 * spacing, radius / spacing
    assert not locate_creases(cylinder, middle, tangent[middle], spacing, normals=outward,
                              min_angle=20).any()


def test_the_third_fit_asks_a_noisy_neighbourhood_for_a_significant_kink(monkeypatch):
    """On 10 points noise of 10% of the spacing fits two planes about as well as a crease
    does: on the cylinder above (8 spacings' radius, exact normals) the first two fits label
    147 of 3,178 points, and a third fit on the 10 nearest adds 17 with its kink's
    significance (at least 10 standard errors) and 50 without it (when written)."""
    from scipy.spatial import cKDTree

    import pymeshlab_filters.engine.location as location

    rng = np.random.default_rng(0)
    angle, height = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(0, 2, 4000)
    cylinder = np.c_[0.065 * np.cos(angle), 0.065 * np.sin(angle), height]
    outward = np.c_[np.cos(angle), np.sin(angle), np.zeros(4000)]
    tangent = np.c_[-np.sin(angle), np.cos(angle), np.zeros(4000)]
    middle = np.flatnonzero((height > 0.2) & (height < 1.8))
    spacing = float(np.median(cKDTree(cylinder).query(cylinder, k=2)[0][:, 1]))
    noisy = cylinder + rng.normal(scale=0.1 * spacing, size=cylinder.shape)

    def labels(tight: int) -> int:
        return int(location.locate_creases(noisy, middle, tangent[middle], spacing,
                                           normals=outward, min_angle=20, tight=tight).sum())

    two_fits = labels(0)
    assert labels(location.TIGHT) <= two_fits + 25, (labels(location.TIGHT), two_fits)
    monkeypatch.setattr(location, "TIGHT_SIGNIFICANCE", 0.0)
    assert labels(location.TIGHT) >= two_fits + 35, (labels(location.TIGHT), two_fits)


@pytest.fixture(scope="module")
def parts():
    from pymeshlab_filters.samples import cad_part, labelled_cloud

    return {name: labelled_cloud(*cad_part(name), count, seed=2)
            for name, count in (("chamfered block", 6000), ("rounded block", 10000))}


def precision_recall(found: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    hit = float((found & truth).sum())
    return hit / max(found.sum(), 1), hit / truth.sum()


def test_a_chamfered_block_gives_its_chamfers_edges_from_positions(parts):
    points, truth = parts["chamfered block"]
    label, figures = positions_only(points)
    precision, recall = precision_recall(label, truth)
    assert precision > 0.9 and recall > 0.85, (precision, recall)   # 0.962, 0.938
    assert figures["lines"]


def test_a_filleted_block_gives_its_bores_rims_and_not_its_fillets(parts):
    """Fillets of radius 0.3 (8 spacings) on every edge; the bore's two rims are the only
    sharp edges."""
    points, truth = parts["rounded block"]
    label, _ = positions_only(points)
    precision, recall = precision_recall(label, truth)
    assert precision > 0.8 and recall > 0.85, (precision, recall)
    rim = np.abs(np.hypot(points[:, 0], points[:, 1]) - 0.4) < 0.05
    assert label[~rim].mean() < 0.005, label[~rim].mean()


def test_generated_parts_are_labelled_in_the_benchmarks_convention():
    from scipy.spatial import cKDTree

    from pymeshlab_filters.samples import TRUTH_ROW, cad_part, labelled_cloud

    vertices, faces = cad_part("chamfered block")
    points, truth = labelled_cloud(vertices, faces, 3000, uneven=True, seed=1)
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    # the truth hugs the block's edges: it reaches its faces' extremes and no further
    ends = np.abs(points[truth]).max(axis=0)
    assert np.allclose(ends, [1.5, 1.0, 0.5], atol=TRUTH_ROW * spacing + 1e-9)
    assert 0.03 < truth.mean() < 0.1, truth.mean()
    # uneven: eight times denser at one end of the x axis than at the other
    ends = np.histogram(points[:, 0], bins=[-1.5, -1.0, 1.0, 1.5])[0]
    assert 4 < ends[2] / ends[0] < 12, ends
    with pytest.raises(ValueError, match="no CAD part 'sphere'; choose from bored block"):
        cad_part("sphere")


@pytest.mark.parametrize("shape", ["plate", "blade"])
def test_thin_parts_have_no_labels_off_their_edges(shape):
    """A plate 4.3 spacings thick and a blade whose faces meet at 19°: neighbourhoods near
    one face hold the other, but no point more than 3 spacings from a sharp edge is labelled
    (precision 0.94 and 0.93, recall 0.92 and 0.74 when written)."""
    import manifold3d
    from scipy.spatial import cKDTree

    from pymeshlab_filters.samples import labelled_cloud

    solid = manifold3d.Manifold.cube((2, 1.5, 0.12), center=True) if shape == "plate" else \
        manifold3d.Manifold.extrude(manifold3d.CrossSection([[(0, 0), (0.5, 0), (0.25, 1.5)]]),
                                    2.0)
    mesh = solid.to_mesh()
    points, truth = labelled_cloud(np.asarray(mesh.vert_properties)[:, :3],
                                   np.asarray(mesh.tri_verts), 5000, seed=3)
    label, _ = positions_only(points)
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    gap = cKDTree(points[truth]).query(points)[0]
    assert not (label & (gap > 3 * spacing)).any()
    precision, recall = precision_recall(label, truth)
    assert precision > 0.9 and recall > (0.9 if shape == "plate" else 0.7), (precision, recall)


def test_a_plate_thinner_than_three_spacings_has_its_rims_located():
    """The generated thin plate (0.06 thick: 2.3 spacings at 10,000 points): the 20 nearest
    points of a rim point hold the plate's other face too, so two planes fit them badly and
    the rims were missed (MCC 0.149 from the positions, precision 0.46, recall 0.064); the
    14 nearest often hold three faces still (0.389, 0.75, 0.23 with that second fit), the 10
    nearest two: with the third fit, 0.549, 0.82 and 0.40 when written. What it labels off
    the rims is as before: 23 points over 3 spacings from an edge, in all three versions
    (the speckle of a plate's faces)."""
    from scipy.spatial import cKDTree

    from pymeshlab_filters.samples import cad_part, labelled_cloud

    points, truth = labelled_cloud(*cad_part("thin plate"), 10000, seed=1)
    label, _ = positions_only(points)
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    assert 2.0 < 0.06 / spacing < 2.6, 0.06 / spacing
    precision, recall = precision_recall(label, truth)
    assert mcc(label, truth) > 0.5 and precision > 0.78 and recall > 0.35, \
        (mcc(label, truth), precision, recall)
    gap = cKDTree(points[truth]).query(points)[0]
    assert (label & (gap > 3 * spacing)).sum() <= 23


def shallow_scores(part: str, noise: float = 0.0) -> dict[str, tuple]:
    """A generated part from its positions (normals estimated, the response at the
    detector's default ``t = h²``), labelled with the defaults and with ``min_angle=20``: per
    setting, the labels, the truth, the truth along its edges under 20°, and the points over
    3 spacings from the truth."""
    from scipy.spatial import cKDTree

    from pymeshlab_filters import engine
    from pymeshlab_filters.engine.features import dihedral_angles
    from pymeshlab_filters.samples import cad_part, labelled_cloud

    vertices, faces = cad_part(part)
    points, truth = labelled_cloud(vertices, faces, 10000, seed=1, noise=noise)
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    edges, _, angle = dihedral_angles(vertices, faces)
    shallow_edges = vertices[edges[(angle >= 15) & (angle < 20)]]
    if len(shallow_edges):
        along = np.concatenate([a + np.linspace(0, 1, 400)[:, None] * (b - a)
                                for a, b in shallow_edges])
        shallow = truth & (cKDTree(along).query(points)[0] <= 0.8 * spacing)
    else:
        shallow = np.zeros(len(points), bool)
    far = cKDTree(points[truth]).query(points)[0] > 3 * spacing
    normals = engine.estimate_normals(points)
    solver = engine.MahfSolver(points, None, normals)
    t = engine.mean_edge_length(points, None) ** 2
    r = solver.responses({"n": normals}, [t], 1, centered=True)["n", t, 1]
    r2, direction = engine.squared_modulus(r), engine.direction(r, solver.e1, solver.e2, 1)
    return {setting: (sharp_features(points, r2, direction, normals=normals, **keywords).label,
                      truth, shallow, far)
            for setting, keywords in (("default", {}), ("20°", {"min_angle": 20.0}))}


def test_a_shallow_crease_is_labelled_where_its_kink_stands_out_of_the_noise():
    """Creases of 16–18° (a roof's ridge, the 18° edge of a flat on a round shaft), from the
    positions, clean: with ``min_angle=20`` 3 of the ridge's 74 true points and 83 of the
    flat's 142 are labelled (when written); with the defaults (12°, and the kink test under
    20°) 67 and 130, at the same precision (0.946 and 0.886, against 0.949 and 0.886). The
    lines where the rounded block's fillets meet its faces (two planes at 13–18°, where a
    quadric fits worse than they do) stay unlabelled: no label over 3 spacings from an edge,
    as with 20° (a plain floor of 12°, without the kink test, gave 94)."""
    for part, before, after in (("ridged block", 10, 60), ("flatted shaft", 100, 120)):
        scores = shallow_scores(part)
        for setting, most in (("20°", before), ("default", None)):
            label, truth, shallow, far = scores[setting]
            found = int((label & shallow).sum())
            if most is not None:
                assert found <= most, (part, setting, found, shallow.sum())
            else:
                assert found >= after, (part, setting, found, shallow.sum())
            assert (label & far).sum() <= 3, (part, setting, (label & far).sum())
        precision = [precision_recall(scores[s][0], scores[s][1])[0] for s in ("20°", "default")]
        assert precision[1] > precision[0] - 0.01, (part, precision)
    label, truth, _, far = shallow_scores("rounded block")["default"]
    assert (label & far).sum() == 0 and precision_recall(label, truth)[0] > 0.85   # 0.890


def test_with_noise_a_shallow_crease_is_not_told_from_a_fillet():
    """Noise of 10% of the spacing: the kink of a 16° ridge no longer stands out of its
    fit's noise, and the defaults label what ``min_angle=20`` labels, give or take a few
    points (measured: the same labels on the ridged block, 3 of 313 more on the rounded
    block); the fillets' speckle is no worse than with 20° (199 labels over 3 spacings from
    an edge against 196)."""
    for part in ("ridged block", "rounded block"):
        scores = shallow_scores(part, noise=0.1)
        default, clear = scores["default"][0], scores["20°"][0]
        far = scores["default"][3]
        assert (default != clear).sum() <= 0.05 * clear.sum(), (part, (default != clear).sum())
        assert (default & far).sum() <= (clear & far).sum() + 5, part
