"""A point cloud's normals from its positions alone (issue 28: normals are the filter's
business): multi-scale PCA, oriented consistently, against the truth and against pymeshlab's
own estimate (``compute_normal_for_point_clouds``, 10 neighbours), and every route that takes
a cloud without normals."""

from __future__ import annotations

import numpy as np
import pymeshlab
import pytest

import pymeshlab_filters
from pymeshlab_filters import engine


def sphere_points(n: int, noise: float, rng: np.random.Generator) -> tuple:
    """``n`` random points on the unit sphere, moved by ``noise`` spacings: (points, truth)."""
    truth = rng.normal(size=(n, 3))
    truth /= np.linalg.norm(truth, axis=1, keepdims=True)
    spacing = np.sqrt(4 * np.pi / n)
    return truth + rng.normal(scale=noise * spacing, size=truth.shape), truth


def pymeshlab_normals(points: np.ndarray) -> np.ndarray:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points))
    ms.compute_normal_for_point_clouds(k=10, smoothiter=0)
    normals = ms.current_mesh().vertex_normal_matrix()
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def angles(normals: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Degrees between unoriented directions."""
    cosine = np.abs(np.einsum("ij,ij->i", normals, truth))
    return np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0)))


@pytest.mark.parametrize("noise, ours_at_most, ratio", [(0.1, 1.2, 2.5), (0.3, 3.0, 3.0)])
def test_a_noisy_spheres_normals_are_several_times_nearer_than_pymeshlabs(rng, noise,
                                                                          ours_at_most, ratio):
    """8,000 points on the unit sphere moved by 10% and 30% of their spacing. Measured
    (20,000 points): median error 0.77° and 2.15° against pymeshlab's 2.99° and 9.52°; every
    normal points out."""
    points, truth = sphere_points(8000, noise, rng)
    ours = engine.estimate_normals(points)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=1), 1.0, atol=1e-12)
    median, theirs = np.median(angles(ours, truth)), np.median(angles(pymeshlab_normals(points),
                                                                       truth))
    assert median <= ours_at_most and theirs >= ratio * median, (median, theirs)
    assert (np.einsum("ij,ij->i", ours, truth) > 0).mean() >= 0.999


def box_points(size: tuple[float, float, float], rng: np.random.Generator) -> tuple:
    """Points on the surface of a box, one per unit of area: (points, outward normals)."""
    points, normals = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        count = int(size[u] * size[v])
        for side in (0.0, 1.0):
            q = np.zeros((count, 3))
            q[:, u] = rng.uniform(0, size[u], count)
            q[:, v] = rng.uniform(0, size[v], count)
            q[:, axis] = side * size[axis]
            n = np.zeros((count, 3))
            n[:, axis] = 1.0 if side else -1.0
            points.append(q)
            normals.append(n)
    return np.concatenate(points), np.concatenate(normals)


def test_a_boxs_normals_point_out_and_its_faces_are_flat(rng):
    """A 30 x 30 x 4 box sampled at one point per unit² (its creases at 90°): every normal on
    the outer side, and those over two spacings from an edge within a degree of the face's
    (a crease's neighbours pull the others, the flattest neighbourhood is the smallest)."""
    points, truth = box_points((30.0, 30.0, 4.0), rng)
    normals = engine.estimate_normals(points)
    assert (np.einsum("ij,ij->i", normals, truth) > 0).mean() >= 0.99
    edge = np.minimum.reduce([np.minimum(points[:, a], (30, 30, 4)[a] - points[:, a])
                              + 1e9 * (np.abs(truth[:, a]) > 0.5) for a in range(3)])
    inside = edge > 2.0
    assert inside.sum() > 0.5 * len(points)
    assert np.percentile(angles(normals[inside], truth[inside]), 95) < 1.0


def test_bad_points_are_refused_by_name():
    with pytest.raises(ValueError, match=r"^points must be \(N, 3\) with N >= 4, got shape "
                                         r"\(3, 3\)$"):
        engine.estimate_normals(np.eye(3))
    bad = np.random.default_rng(0).normal(size=(10, 3))
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"^points must be finite$"):
        engine.estimate_normals(bad)
    with pytest.raises(ValueError, match=r"^scales must be at least 4 points, got \(2, 10\)$"):
        engine.estimate_normals(np.nan_to_num(bad), scales=(2, 10))


def test_a_cloud_without_normals_is_filtered_not_refused(rng):
    """The pymeshlab filter on a cloud that has no normals estimates them (it refused it
    before: "N vertices have no normal"), and gives what it gives the same cloud with those
    normals; ``preprocess`` writes them into the mesh and says so."""
    points, _ = sphere_points(3000, 0.0, rng)
    bare = pymeshlab.MeshSet()
    bare.add_mesh(pymeshlab.Mesh(vertex_matrix=points))
    bare.compute_scalar_by_mahf_per_vertex(signal="normals", t=[10], workers=1)
    estimated = engine.estimate_normals(points)
    given = pymeshlab.MeshSet()
    given.add_mesh(pymeshlab.Mesh(vertex_matrix=points, v_normals_matrix=estimated))
    given.compute_scalar_by_mahf_per_vertex(signal="normals", t=[10], workers=1)
    np.testing.assert_allclose(bare.current_mesh().vertex_scalar_array(),
                               given.current_mesh().vertex_scalar_array(), rtol=1e-12)
    cleaned = pymeshlab.MeshSet()
    cleaned.add_mesh(pymeshlab.Mesh(vertex_matrix=points))
    report = pymeshlab_filters.preprocess(cleaned)
    assert report[-1]["step"] == ("point cloud normals estimated (multi-scale PCA, 10 to 40 "
                                  "neighbours)")
    np.testing.assert_allclose(cleaned.current_mesh().vertex_normal_matrix(), estimated,
                               atol=1e-12)
