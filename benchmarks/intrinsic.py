"""Sharp & Crane's intrinsic Delaunay Laplacian of a mesh: robust-laplacian's
``mesh_laplacian`` (one flip at a time, from a queue) against this project's rounds of
simultaneous flips (``engine.intrinsic.tufted_laplacian``), and the merged nodes of the
result (``engine.coarsen.aggregate_stiff``), on good and poor meshes.

    python benchmarks/intrinsic.py          # about half a minute

For each mesh: the build's time, best of five, for both, and their ratio; the rounds of
flips; how far the two matrices are apart (Frobenius norm of the difference over the
reference's, and the masses' largest relative difference); then the stiff-edge merging's
time on the result.
"""

from __future__ import annotations

import time
from functools import partial

import numpy as np
import scipy.sparse as sp


def best_of(build, runs: int = 5):
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        result = build()
        times.append(time.perf_counter() - started)
    return result, min(times)


def meshes() -> list[tuple[str, np.ndarray, np.ndarray]]:
    import pymeshlab

    from pymeshlab_filters import samples

    out = []
    for name, path in (("cow, 53% obtuse", "cow.obj"),
                       ("textured bunny, slivers", "bunny10k_textured.obj"),
                       ("bunny, clean", "bunny.obj"),
                       ("face scan", "rangemaps/face000.ply")):
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(samples.bundled_mesh(path)))
        ms.meshing_remove_unreferenced_vertices()
        mesh = ms.current_mesh()
        out.append((name, mesh.vertex_matrix(), mesh.face_matrix()))
    sliver = samples.sliver_bunny()
    mesh = sliver.current_mesh()
    out.insert(3, ("bunny decimated, no quality", mesh.vertex_matrix(), mesh.face_matrix()))
    bunny = out[2]
    vertices, faces = samples.near_duplicates(bunny[1], bunny[2], 3000,
                                              np.random.default_rng(20261213))
    out.insert(4, ("bunny, 3000 near-duplicates", vertices, faces))
    n = 120
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x, y = j.ravel() / (n - 1), i.ravel() / (n - 1)
    z = 0.08 * np.maximum(0, 1 - np.abs(x - 0.15 - 0.15 * y) / 0.08)
    out.insert(5, ("height field in long fans", np.c_[x, y, z], samples.fan_strips(n, 20)))
    return out


def main() -> int:
    import robust_laplacian

    from pymeshlab_filters.engine.coarsen import aggregate_stiff
    from pymeshlab_filters.engine.intrinsic import _Cover, tufted_laplacian

    print("| mesh | vertices | robust-laplacian ms | rounds of flips ms | ratio | rounds | "
          "‖ΔL‖ / ‖L‖ | max ΔM / M | merging ms |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, vertices, faces in meshes():
        faces = faces.astype(np.int64)
        (reference, mass), before = best_of(
            partial(robust_laplacian.mesh_laplacian, vertices, faces, mollify_factor=1e-5))
        (L, M), after = best_of(partial(tufted_laplacian, vertices, faces))
        rounds = _Cover(vertices, faces, 1e-5).flip_to_delaunay()
        apart = sp.linalg.norm(L - reference) / sp.linalg.norm(reference)
        masses = float(np.abs(M / mass.diagonal() - 1).max())
        _, merging = best_of(partial(aggregate_stiff, L, M, vertices))
        print(f"| {name} | {len(vertices)} | {1e3 * before:.1f} | {1e3 * after:.1f} | "
              f"{after / before:.2f} | {rounds} | {apart:.1e} | {masses:.1e} | "
              f"{1e3 * merging:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
