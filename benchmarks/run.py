"""Time and memory of the MAHF engine on pymeshlab's bundled meshes.

Each case runs in a fresh process (so its peak memory is its own): load + clean + normals with
pymeshlab, then the Laplacian, then kernel + filter of the normal field (k = 1, paper variant),
and, as the baseline measured in the same process, the isotropic MHW of the same signal (one
heat diffusion of the whole signal). Usage::

    python benchmarks/run.py                       # 5k, 28k, 86k at t = 5, 10, 30 h²
    python benchmarks/run.py --meshes bunny.obj --t 10
    python benchmarks/run.py --meshes rangemaps/face000.ply@2 --t 10 --variant laguerre

``NAME@K`` is the bundled mesh subdivided K times (midpoint: 4^K times the faces): face000@2
has about 1.34 million vertices.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

MESHES = ("bunny10k_textured.obj", "bunny.obj", "rangemaps/face000.ply")


def load(mesh: str) -> tuple:
    """``NAME`` or ``NAME@K`` (subdivided K times), cleaned, with normals:
    ``(vertices (N, 3), faces (F, 3), normals (N, 3))``."""
    import pymeshlab

    import pymeshlab_filters
    from pymeshlab_filters.samples import bundled_mesh

    name, _, times = mesh.partition("@")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(bundled_mesh(name)))
    pymeshlab_filters.preprocess(ms, normals=False)
    if times:
        ms.meshing_surface_subdivision_midpoint(iterations=int(times),
                                                threshold=pymeshlab.PercentageValue(0))
    pymeshlab_filters.preprocess(ms)
    m = ms.current_mesh()
    return m.vertex_matrix(), m.face_matrix(), m.vertex_normal_matrix()


def case(mesh: str, t_edge: float, variant: str, laplacian: str) -> dict:
    from pymeshlab_filters import engine

    vertices, faces, normals = load(mesh)
    h = engine.mean_edge_length(vertices, faces)
    t = t_edge * h * h
    started = time.perf_counter()
    solver = engine.MahfSolver(vertices, faces, normals, kind=laplacian)
    setup = time.perf_counter() - started
    started = time.perf_counter()
    out = solver.responses({"normals": normals}, t, 1, variant=variant)
    filtering = time.perf_counter() - started
    response = out["normals", float(t), 1]
    assert response.shape == normals.shape
    started = time.perf_counter()
    solver.mhw(normals, t)
    baseline = time.perf_counter() - started
    del response
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    method = out.method
    if method.startswith(("chebyshev diffusion", "rational diffusion")):
        method = "diffusion"  # the Laguerre variant: whole-signal heat diffusions
    return {"mesh": mesh, "vertices": len(vertices), "t_edge": t_edge, "variant": variant,
            "laplacian": laplacian, "method": method,
            "support": (out.mean_support or [0])[0],
            "setup_s": setup, "filter_s": filtering, "mhw_s": baseline,
            "peak_mb": max(peak, children)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", nargs="+", default=list(MESHES))
    parser.add_argument("--t", type=float, nargs="+", default=[5.0, 10.0, 30.0])
    parser.add_argument("--variant", default="paper", choices=("paper", "laguerre"))
    parser.add_argument("--laplacian", default="auto")
    parser.add_argument("--case", nargs=2, metavar=("MESH", "T"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(case(args.case[0], float(args.case[1]), args.variant, args.laplacian)))
        return 0
    header = (f"{'mesh':<24}{'N':>8}{'t/h²':>6}{'method':>11}{'pairs/row':>10}{'setup s':>9}"
              f"{'filter s':>10}{'MHW s':>8}{'filter/MHW':>11}{'peak MB':>9}")
    print(header)
    print("-" * len(header))
    for mesh in args.meshes:
        for t in args.t:
            out = subprocess.run([sys.executable, __file__, "--case", mesh, str(t), "--variant",
                                  args.variant, "--laplacian", args.laplacian],
                                 capture_output=True, text=True, cwd=Path(__file__).parent)
            if out.returncode:
                print(f"{mesh:<24} t={t:g}: failed: {out.stderr.strip().splitlines()[-1:]}")
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{Path(mesh).name:<24}{r['vertices']:>8}{t:>6g}{r['method']:>11}"
                  f"{r['support']:>10.0f}{r['setup_s']:>9.2f}{r['filter_s']:>10.2f}"
                  f"{r['mhw_s']:>8.2f}{r['filter_s'] / max(r['mhw_s'], 1e-9):>11.1f}"
                  f"{r['peak_mb']:>9.0f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
