"""Sharp features on the PCEDNet benchmark sample (``../shared/bench/pced-default``, 7 point
clouds with sharp-edge ground truth, CC BY 3.0): per-model precision, recall, MCC and Dice
and their medians, as the sample's README defines them, for ``mahf features`` and for the plain
threshold on R² (the same automatic high threshold, without suppression or hysteresis); then
the cost against the plain filter, and noise.

    python benchmarks/features.py [--bench ../shared/bench/pced-default] [--pictures docs]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from plyfile import PlyData

from pymeshlab_filters import engine
from pymeshlab_filters.engine.features import FLOOR, MIN_ANGLE, crease_r2, otsu, sharp_features

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "bench" / "pced-default"


def ground_truth(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points, normals, and the sharp-edge labels: red (168, 0, 0) or (255, 0, 0)."""
    v = PlyData.read(str(path))["vertex"]
    points = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(float)
    normals = np.stack([v["nx"], v["ny"], v["nz"]], axis=1).astype(float)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sharp = np.isin(v["red"], [168, 255]) & (v["green"] == 0) & (v["blue"] == 0)
    return points, normals, sharp


def scores(found: np.ndarray, truth: np.ndarray) -> tuple[float, float, float, float]:
    """Precision, recall, Matthews correlation and Dice of a labelling."""
    tp = float((found & truth).sum())
    fp = float((found & ~truth).sum())
    fn = float((~found & truth).sum())
    tn = float((~found & ~truth).sum())
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    denominator = np.sqrt((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
    mcc = (tp * tn - fp * fn) / denominator if denominator else 0.0
    dice = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 0.0
    return precision, recall, mcc, dice


def response(points: np.ndarray, normals: np.ndarray, t_edge: float = 1.0):
    """R² and direction of the normal field (k = 1, centered) at t = t_edge h², timed."""
    started = time.perf_counter()
    solver = engine.MahfSolver(points, None, normals)
    h = engine.mean_edge_length(points, None)
    t = t_edge * h * h
    out = solver.responses({"n": normals}, [t], 1, centered=True)
    r = out["n", t, 1]
    r2 = engine.squared_modulus(r)
    direction = engine.direction(r, solver.e1, solver.e2, 1)
    return r2, direction, time.perf_counter() - started


def plain_threshold(r2: np.ndarray) -> np.ndarray:
    """The baseline: R² over the same automatic high threshold (Otsu on log R², at least a
    20° crease's R²), without suppression, hysteresis or widths."""
    logs = np.log(np.maximum(r2, FLOOR * r2.max() + 1e-300))
    return logs >= max(otsu(logs), np.log(crease_r2(MIN_ANGLE)))


def estimated_normals(points: np.ndarray) -> np.ndarray:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points))
    ms.compute_normal_for_point_clouds(k=10, smoothiter=0)
    return ms.current_mesh().vertex_normal_matrix().copy()


def pictures(folder: Path) -> None:
    """The README's pictures: labels and lines on a CAD part (a box with a bore, made by a
    boolean difference and remeshed) and on the bundled face scan."""
    import pymeshlab

    from pymeshlab_filters.cli import main as mahf
    from pymeshlab_filters.samples import SAMPLES

    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        ms = pymeshlab.MeshSet()
        ms.create_cube(size=1.0)
        ms.create_cone(r0=0.3, r1=0.3, h=1.2, subdiv=64)
        ms.generate_boolean_difference(first_mesh=0, second_mesh=1)
        ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PercentageValue(1.0),
                                                featuredeg=30, iterations=6)
        part = Path(scratch) / "part.ply"
        ms.save_current_mesh(str(part))
        for source, name, view in ((part, "features_part", "iso"),
                                   (SAMPLES / "rangemaps" / "face000.ply", "features_face",
                                    "auto")):
            output = Path(scratch) / f"{name}.ply"
            mahf(["features", str(source), "-o", str(output), "--view", view, "-q"])
            shutil.copy(output.with_suffix(".png"), folder / f"{name}.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", type=Path, default=DEFAULT)
    parser.add_argument("--pictures", type=Path, help="also write the README's pictures here")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    if args.pictures:
        pictures(args.pictures)
    files = sorted(args.bench.glob("*.ply"))
    if not files:
        # the sample is the project's shared benchmark data, beside a clone, not in it
        print(f"skipped: no PLY in {args.bench}. The 7 PCEDNet clouds with sharp-edge ground "
              "truth come from the shared benchmark data (../shared/bench/pced-default beside "
              "the repository, CC BY 3.0); pass --bench FOLDER where they are.")
        return
    header = f"{'model':24} {'':9} {'precision':>9} {'recall':>7} {'MCC':>6} {'Dice':>6}"
    print(header)
    ours, plain, costs = [], [], []
    for path in files:
        points, normals, truth = ground_truth(path)
        r2, direction, filter_seconds = response(points, normals)
        started = time.perf_counter()
        found = sharp_features(points, r2, direction)
        costs.append((filter_seconds + time.perf_counter() - started) / filter_seconds)
        for name, labels, store in (("features", found.label, ours),
                                    ("plain R²", plain_threshold(r2), plain)):
            row = scores(labels, truth)
            store.append(row)
            print(f"{path.stem:24} {name:9} {row[0]:9.3f} {row[1]:7.3f} {row[2]:6.3f} "
                  f"{row[3]:6.3f}")
    for name, rows in (("features", ours), ("plain R²", plain)):
        median = np.median(np.array(rows), axis=0)
        print(f"{'median':24} {name:9} {median[0]:9.3f} {median[1]:7.3f} {median[2]:6.3f} "
              f"{median[3]:6.3f}")
    print(f"cost of the features over the filter alone: {np.median(costs):.2f}x (median)")

    positions_only(files)


def positions_only(files: list[Path]) -> None:
    """The median MCC and Dice from the positions alone, as the published detectors are
    measured: normals estimated by this project (multi-scale PCA) or by pymeshlab (10
    neighbours), without and with noise of 4% of the mean spacing on the positions."""
    rng = np.random.default_rng(0)
    rows: dict[str, list] = {}
    for path in files:
        points, _, truth = ground_truth(path)
        spacing = engine.mean_edge_length(points, None)
        noisy = points + rng.normal(scale=0.04 * spacing, size=points.shape)
        for label, cloud in (("", points), (", noise 4%", noisy)):
            for name, normals in (("multi-scale PCA", engine.estimate_normals(cloud)),
                                  ("pymeshlab, 10 neighbours", estimated_normals(cloud))):
                r2, direction, _ = response(cloud, normals)
                rows.setdefault(name + label, []).append(
                    scores(sharp_features(cloud, r2, direction).label, truth))
    for name, found in rows.items():
        median = np.median(np.array(found), axis=0)
        print(f"positions only, normals by {name}: median MCC {median[2]:.3f}, "
              f"Dice {median[3]:.3f}")


if __name__ == "__main__":
    main()
