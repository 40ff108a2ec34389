"""Point-cloud Laplacians: robust-laplacian's ``point_cloud_laplacian`` against this project's
(the union of exact local Delaunay triangulations, ``engine.laplacian.cloud_triangles``,
then its cotangent weights, the same without the triangles' caps, or robust-laplacian's
intrinsic Delaunay Laplacian of those triangles, ``cloud_laplacian``).

    python benchmarks/cloud_laplacian.py        # about a minute

For each cloud: the first 24 non-zero eigenvalues of ``L v = λ M v`` against a reference (the
unit sphere's l(l + 1), l = 1..4; for the 28k bunny's vertices taken as a cloud, the bunny
mesh's own cotangent Laplacian), the masses' sum against the area, the top of the spectrum
in ``1 / h²`` (what sets the kernel's Chebyshev degree; h the mean edge of the triangles) and
the build's time, best of three, as a ratio to robust-laplacian's in the same run.
"""

from __future__ import annotations

import importlib
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from pymeshlab_filters.engine.cloud import without_caps


def spectrum(L: sp.spmatrix, M: np.ndarray, count: int = 24) -> np.ndarray:
    """The ``count`` smallest non-zero eigenvalues of ``L v = λ M v``."""
    values = eigsh(sp.csc_matrix(L), count + 1, sp.diags(M).tocsc(), sigma=-1e-6,
                   return_eigenvectors=False)
    return np.sort(values)[1:]


def top(L: sp.spmatrix, M: np.ndarray) -> float:
    scale = sp.diags(1 / np.sqrt(M))
    return float(eigsh(scale @ L @ scale, 1, which="LA", return_eigenvectors=False,
                       tol=1e-3)[0])


def best_of_three(build):
    times = []
    for _ in range(3):
        started = time.perf_counter()
        result = build()
        times.append(time.perf_counter() - started)
    return result, min(times)


def main() -> int:
    import pymeshlab
    import robust_laplacian

    from pymeshlab_filters import engine, samples
    from pymeshlab_filters.engine.geometry import mean_edge_length

    # the module (engine's function of the same name hides it)
    operators = importlib.import_module("pymeshlab_filters.engine.laplacian")

    rng = np.random.default_rng(7)
    degree = np.arange(1, 5)
    sphere_values = np.repeat(degree * (degree + 1), 2 * degree + 1).astype(float)
    clouds = []
    for n in (8000, 20000):
        points = rng.normal(size=(n, 3))
        points /= np.linalg.norm(points, axis=1, keepdims=True)
        clouds.append((f"sphere, {n} random points", points, sphere_values, 4 * np.pi))
    bunny = pymeshlab.MeshSet()
    bunny.load_new_mesh(str(samples.bundled_mesh("bunny.obj")))
    mesh = bunny.current_mesh()
    vertices, faces = mesh.vertex_matrix().astype(float), mesh.face_matrix()
    L, M = operators.cotan_laplacian(vertices, faces)
    area = float(M.sum())
    clouds.append(("28k bunny's vertices", vertices, spectrum(L, M), area))
    clouds.append(("70k density-stepped bunny", samples.stepped_cloud(
        bunny, np.random.default_rng(20261213))[0], None, area))
    face = pymeshlab.MeshSet()
    face.load_new_mesh(str(samples.bundled_mesh("rangemaps/face000.ply")))
    face.meshing_remove_unreferenced_vertices()
    clouds.append(("face scan's 85k vertices (a range grid)",
                   face.current_mesh().vertex_matrix().astype(float), None, None))

    print("| cloud | Laplacian | eigenvalues off, mean / max | masses / area − 1 | "
          "λmax h² | build s | ÷ robust-laplacian's |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for name, points, reference, area in clouds:
        (theirs, their_mass), baseline = best_of_three(
            lambda points=points: robust_laplacian.point_cloud_laplacian(points))
        triangles, seconds = best_of_three(
            lambda points=points: operators.cloud_triangles(points, workers=2))
        h = mean_edge_length(points, triangles[0])
        kernel = engine.HeatKernel(points, None, workers=2)
        cotan, cotan_seconds = best_of_three(
            lambda points=points, triangles=triangles: operators.cloud_laplacian(
                points, triangles, "cotan"))
        robust, robust_seconds = best_of_three(
            lambda points=points, triangles=triangles: operators.cloud_laplacian(
                points, triangles, "robust"))
        # auto: the triangles, their cotangent weights, where those leave the spectrum wide
        # the same without the caps, and where those do too robust-laplacian's of them all
        capless_seconds = 0.0
        if kernel.caps_dropped or kernel.kind == "robust":
            _, capless_seconds = best_of_three(
                lambda points=points, triangles=triangles: operators.cloud_laplacian(
                    points, without_caps(points, triangles), "cotan"))
        auto_seconds = seconds + cotan_seconds + capless_seconds + (
            robust_seconds if kernel.kind == "robust" else 0.0)
        took = kernel.kind + (f", {kernel.caps_dropped:,} caps dropped"
                              if kernel.caps_dropped else "")
        rows = [("robust-laplacian's", (theirs, np.asarray(their_mass.diagonal())), baseline),
                (f"auto (took {took})", (kernel.L, kernel.M), auto_seconds),
                ("cotan of the local triangles", cotan, seconds + cotan_seconds),
                ("robust of the local triangles", robust, seconds + robust_seconds)]
        for label, (L, M), took in rows:
            off = "—"
            if reference is not None:
                error = np.abs(spectrum(L, M) / reference - 1)
                off = f"{100 * error.mean():.2f}% / {100 * error.max():.2f}%"
            mass = f"{100 * (M.sum() / area - 1):+.2f}%" if area else "—"
            print(f"| {name} | {label} | {off} | {mass} | {top(L, M) * h * h:.1f} | "
                  f"{took:.2f} | {took / baseline:.2f} |", flush=True)
        print(f"| {name} | (the local triangles alone) | | | | {seconds:.2f} | "
              f"{seconds / baseline:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
