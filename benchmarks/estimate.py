"""How well the cost estimate printed before a run predicts its time.

    python benchmarks/estimate.py            # bundled meshes, several t / k / signals

Each case runs the whole filter (kernel + harmonic products) in a fresh process and prints
the estimate, the measured filter seconds and their ratio. The target is a ratio within 2×.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CASES = [
    ("bunny10k_textured.obj", "normals", [10], 1),
    ("bunny10k_textured.obj", "fusion", [10], 1),
    ("bunny.obj", "normals", [10], 1),
    ("bunny.obj", "normals", [5], 1),
    ("bunny.obj", "normals", [30], 1),
    ("bunny.obj", "normals", [5, 10], 2),
    ("bunny.obj", "normals", [2, 3, 4, 5, 6, 7, 8, 9], 8),
    ("rangemaps/face000.ply", "normals", [10], 1),
]

CHILD = """
import json, sys, time
from pathlib import Path
import pymeshlab
from mahf.params import RunParams
from pymeshlab_filters import preprocess
from pymeshlab_filters.filters import compute_scalar_by_mahf_per_vertex
from pymeshlab_filters.plan import estimate
name, signal, t, k = json.loads(sys.argv[1])
ms = pymeshlab.MeshSet()
ms.load_new_mesh(str(Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / name))
preprocess(ms)
params = RunParams(signal=signal, t=t, k=k)
started = time.perf_counter()
cost = estimate(ms, params)
estimate_seconds = time.perf_counter() - started
figures = compute_scalar_by_mahf_per_vertex(ms, signal=signal, t=t, k=k)
print(json.dumps({"estimate": cost.seconds, "estimate_cost": estimate_seconds,
                  "seconds": figures["seconds"], "method": figures["method"],
                  "vertices": figures["vertices"]}))
"""


def main() -> int:
    argparse.ArgumentParser(description=__doc__).parse_args()
    print("| mesh | signal | t (h²) | k | vertices | method | estimate s | filter s | ratio |")
    print("|---|---|---|---:|---:|---|---:|---:|---:|")
    worst = 1.0
    for case in CASES:
        out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(case)],
                             capture_output=True, text=True, check=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        ratio = row["estimate"] / row["seconds"]
        worst = max(worst, ratio, 1 / ratio)
        name, signal, t, k = case
        print(f"| {name} | {signal} | {','.join(map(str, t))} | {k} | {row['vertices']} | "
              f"{row['method']} | {row['estimate']:.1f} | {row['seconds']:.1f} | "
              f"{ratio:.2f} |", flush=True)
    print(f"worst ratio (either way): {worst:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
