"""Whole processes against MeshLab's (issue 27): ``mahf`` as a user runs it, against a Python
process that loads the same mesh with pymeshlab and runs MeshLab's scale-dependent quadric
fitting (SDQF) at the kernel's 2σ support (``2 sqrt(2t)``, ``t = 10 h²``), then saves it.

Each row is the best of ``--repeat`` runs of each process, the processes interleaved so that
the machine's noise falls on all alike. ``mahf --help`` is timed too (the start-up a user pays
before any work). Usage::

    python benchmarks/meshlab.py                      # bundled meshes, 3 runs each
    python benchmarks/meshlab.py --meshes bunny.obj --repeat 5
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MESHES = ("bunny.obj", "bunny10k_textured.obj", "airplane.obj", "cow.obj")
SDQF = """
import sys
import numpy as np
import pymeshlab
ms = pymeshlab.MeshSet()
ms.load_new_mesh(sys.argv[1])
m = ms.current_mesh()
v, f = m.vertex_matrix(), m.face_matrix()
h = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2).mean()
scale = 2 * np.sqrt(2 * float(sys.argv[2]) * h * h)
ms.compute_curvature_principal_directions_per_vertex(
    method="Scale Dependent Quadric Fitting", scale=pymeshlab.PureValue(scale))
ms.save_current_mesh(sys.argv[3])
"""


def seconds(command: list[str]) -> float:
    started = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", nargs="*", default=list(MESHES))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--t", type=float, default=10.0, help="t in h² (default 10)")
    args = parser.parse_args()
    from pymeshlab_filters.samples import bundled_mesh

    mahf = shutil.which("mahf") or sys.exit("the mahf command is not installed")
    folder = Path(tempfile.mkdtemp(prefix="mahf-meshlab-"))
    help_time = min(seconds([mahf, "--help"]) for _ in range(args.repeat))
    print(f"`mahf --help`: {help_time:.2f} s (best of {args.repeat})\n")
    print("| mesh | MeshLab SDQF process s | `mahf` paper s | ratio | `mahf` Laguerre s | ratio |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in args.meshes:
        source = str(bundled_mesh(name))
        commands = {
            "sdqf": [sys.executable, "-c", SDQF, source, str(args.t), str(folder / "s.ply")],
            "paper": [mahf, source, "-o", str(folder / "p.ply"), "--t", str(args.t), "-q",
                      "--force", "--no-png"],
            "laguerre": [mahf, source, "-o", str(folder / "l.ply"), "--t", str(args.t), "-q",
                         "--force", "--no-png", "--variant", "laguerre"]}
        best = dict.fromkeys(commands, float("inf"))
        for _ in range(args.repeat):
            for key, command in commands.items():
                best[key] = min(best[key], seconds(command))
        print(f"| {name} | {best['sdqf']:.2f} | {best['paper']:.2f} | "
              f"{best['paper'] / best['sdqf']:.2f} | {best['laguerre']:.2f} | "
              f"{best['laguerre'] / best['sdqf']:.2f} |", flush=True)
    shutil.rmtree(folder)


if __name__ == "__main__":
    main()
