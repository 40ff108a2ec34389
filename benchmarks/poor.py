"""Good and poor meshes and point clouds: time, estimate and memory of the whole filter.

    python benchmarks/poor.py                 # the table of the README (about 13 minutes)
    python benchmarks/poor.py --before        # also the previous default (cotan, no merging)
    python benchmarks/poor.py --large         # also the 1.34M-vertex subdivided face scan

Every case runs in a fresh process: the product's load and clean, the cost estimate printed
before a run, then ``compute_scalar_by_mahf_per_vertex`` of the normal field at t = 10 h²
(k = 1, two worker processes), then the Laguerre variant (best of five runs: they take
a second or two), then MeshLab's scale-dependent
quadric fitting (SDQF) with the kernel's support radius as its scale, in a process of its
own that is stopped after ``--timeout`` seconds. Times per vertex are given as ratios to the
clean 28k bunny's, measured in the same run. The poor inputs are generated
(:mod:`pymeshlab_filters.samples`), so the table needs no download.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, resource, sys, time
import numpy as np
import pymeshlab
from mahf.params import RunParams
from pymeshlab_filters import engine
from pymeshlab_filters.filters import compute_scalar_by_mahf_per_vertex, mesh_arrays
from pymeshlab_filters.io import load_mesh
from pymeshlab_filters.plan import estimate
from pymeshlab_filters.cleaning import preprocess
path, before, t, unit = sys.argv[1], sys.argv[2] == "1", float(sys.argv[3]), sys.argv[4]
ms = load_mesh(path)
preprocess(ms, min_component_faces=0)
params = RunParams(signal="normals", t=t, t_unit=unit)
cost = estimate(ms, params, workers=2)
figures = compute_scalar_by_mahf_per_vertex(ms, signal="normals", t=t, t_unit=unit, workers=2)
# the best of five: a run of a second or two is mostly the shared machine's noise
laguerre = min((compute_scalar_by_mahf_per_vertex(ms, signal="normals", t=t, t_unit=unit,
                                                  variant="laguerre", workers=2)
                for _ in range(5)), key=lambda figures: figures["seconds"])
lag_cost = estimate(ms, params.model_copy(update={"variant": "laguerre"}), workers=2)
mesh = ms.current_mesh()
kernel = engine.HeatKernel(mesh.vertex_matrix(), mesh.face_matrix() if mesh.face_number()
                           else None, workers=1)
out = {"vertices": figures["vertices"], "method": figures["method"],
       "estimate": cost.seconds, "seconds": figures["seconds"],
       "laguerre": laguerre["seconds"], "laguerre_estimate": lag_cost.seconds,
       "nodes": len(kernel.nodes),
       "radius": kernel.support_radius(figures["t"][0]),
       "peak_mb": max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                      resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024}
if before:
    vertices, faces, normals = mesh_arrays(mesh)
    started = time.perf_counter()
    solver = engine.MahfSolver(vertices, faces, normals, kind="cotan", stiffness_limit=np.inf,
                               workers=2)
    solver.responses({"n": normals}, figures["t"][0], 1)
    out["before"] = time.perf_counter() - started
print(json.dumps(out))
"""

SDQF = """
import sys, time
import pymeshlab
ms = pymeshlab.MeshSet()
ms.load_new_mesh(sys.argv[1])
started = time.perf_counter()
ms.compute_curvature_principal_directions_per_vertex(
    method="Scale Dependent Quadric Fitting", scale=pymeshlab.PureValue(float(sys.argv[2])))
print(time.perf_counter() - started)
"""


def make_inputs(folder: Path, large: bool) -> list[tuple[str, Path, float, str]]:
    """Write every case's input to ``folder``; returns (description, path, t, t_unit)."""
    import numpy as np
    import pymeshlab

    from pymeshlab_filters import samples

    rng = np.random.default_rng(20261213)
    cases = [("bunny, clean (28k)", samples.bundled_mesh("bunny.obj")),
             ("textured bunny, slivers (5k)", samples.bundled_mesh("bunny10k_textured.obj")),
             ("cow, 53% obtuse (2.9k)", samples.bundled_mesh("cow.obj"))]
    ms = samples.sliver_bunny()
    ms.save_current_mesh(str(folder / "sliver_bunny.ply"))
    cases.append(("bunny decimated, no quality (24k)", folder / "sliver_bunny.ply"))
    bunny = pymeshlab.MeshSet()
    bunny.load_new_mesh(str(samples.bundled_mesh("bunny.obj")))
    mesh = bunny.current_mesh()
    vertices, faces = samples.near_duplicates(mesh.vertex_matrix(), mesh.face_matrix(), 3000,
                                              rng)
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(vertices, faces))
    out.save_current_mesh(str(folder / "near_duplicates.ply"))
    cases.append(("bunny, 3000 near-duplicates (31k)", folder / "near_duplicates.ply"))
    n = 120
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x, y = j.ravel() / (n - 1), i.ravel() / (n - 1)
    z = 0.08 * np.maximum(0, 1 - np.abs(x - 0.15 - 0.15 * y) / 0.08) + 0.05 * np.exp(
        -((x - 0.25) ** 2 + (y - 0.3) ** 2) / 0.003)
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(np.c_[x, y, z], samples.fan_strips(n, 20)))
    out.save_current_mesh(str(folder / "fans.ply"))
    cases.append(("height field in long fans (14k)", folder / "fans.ply"))
    # the spokes make the mean edge 3.9 grid spacings: t = 10 h² is 150 spacings²
    cases.append(("same, t = 10 grid spacings²", folder / "fans.ply", 10 / (n - 1) ** 2,
                  "absolute"))
    points, normals = samples.stepped_cloud(bunny, rng)
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(points, v_normals_matrix=normals))
    out.save_current_mesh(str(folder / "stepped_cloud.ply"))
    cases.append(("cloud, density steps 4x (68k)", folder / "stepped_cloud.ply"))
    # two meshes' vertices with their normals, as a scanner's cloud would come
    for name, description in [("bunny.obj", "cloud, the bunny's vertices (28k)"),
                              ("rangemaps/face000.ply", "cloud, the face scan's vertices (85k)")]:
        source = pymeshlab.MeshSet()
        source.load_new_mesh(str(samples.bundled_mesh(name)))
        source.meshing_remove_unreferenced_vertices()
        source.compute_normal_per_vertex()
        mesh = source.current_mesh()
        out = pymeshlab.MeshSet()
        out.add_mesh(pymeshlab.Mesh(mesh.vertex_matrix(),
                                    v_normals_matrix=mesh.vertex_normal_matrix()))
        path = folder / f"{Path(name).stem}_cloud.ply"
        out.save_current_mesh(str(path))
        cases.append((description, path))
    cases.append(("face scan (86k)", samples.bundled_mesh("rangemaps/face000.ply")))
    if large:
        scan = pymeshlab.MeshSet()
        scan.load_new_mesh(str(samples.bundled_mesh("rangemaps/face000.ply")))
        scan.meshing_remove_unreferenced_vertices()
        scan.meshing_surface_subdivision_midpoint(iterations=2,
                                                  threshold=pymeshlab.PercentageValue(0))
        scan.save_current_mesh(str(folder / "face_x16.ply"))
        cases.append(("face scan subdivided (1.34M)", folder / "face_x16.ply"))
    return [case if len(case) == 4 else (*case, 10.0, "edge") for case in cases]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", action="store_true",
                        help="also time the previous default (cotan weights, nothing merged)")
    parser.add_argument("--large", action="store_true", help="also the 1.34M-vertex scan")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="seconds before a case (or SDQF) is stopped")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as temporary:
        cases = make_inputs(Path(temporary), args.large)
        print("| input | vertices | method | estimate s | filter s | per vertex ÷ bunny "
              "| Laguerre est. s | Laguerre s | ÷ bunny | SDQF s | peak MB |"
              + (" before s |" if args.before else ""))
        print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"
              + ("---:|" if args.before else ""))
        base = None
        for description, path, t, unit in cases:
            try:
                out = subprocess.run([sys.executable, "-c", CHILD, str(path),
                                      "1" if args.before else "0", str(t), unit],
                                     capture_output=True,
                                     text=True, timeout=args.timeout * 3)
            except subprocess.TimeoutExpired:
                print(f"| {description} | stopped after {args.timeout * 3:.0f} s |")
                continue
            if out.returncode:
                print(f"| {description} | failed: {out.stderr.strip().splitlines()[-1:]} |")
                continue
            row = json.loads(out.stdout.strip().splitlines()[-1])
            per_vertex = row["seconds"] / row["vertices"], row["laguerre"] / row["vertices"]
            base = base or per_vertex
            sdqf = "—"
            if "cloud" not in description:
                try:
                    timed = subprocess.run([sys.executable, "-c", SDQF, str(path),
                                            str(row["radius"])], capture_output=True, text=True,
                                           timeout=args.timeout)
                    sdqf = f"{float(timed.stdout.strip().splitlines()[-1]):.1f}" \
                        if timed.returncode == 0 else "failed"
                except subprocess.TimeoutExpired:
                    sdqf = f"> {args.timeout:.0f}"
            before = f" {row['before']:.1f} |" if args.before else ""
            print(f"| {description} | {row['vertices']} | {row['method']} | "
                  f"{row['estimate']:.1f} | {row['seconds']:.1f} | "
                  f"{per_vertex[0] / base[0]:.2f} | {row['laguerre_estimate']:.2f} | "
                  f"{row['laguerre']:.2f} | "
                  f"{per_vertex[1] / base[1]:.2f} | {sdqf} | {row['peak_mb']:.0f} |{before}",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
