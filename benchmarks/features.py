"""Sharp features from positions alone, as the published detectors are measured, on the
PCEDNet benchmark sample (``../shared/bench/pced-default``, 7 point clouds with sharp-edge
ground truth, CC BY 3.0) and on generated CAD parts (boolean solids sampled evenly and
unevenly, labelled in the benchmark's convention), each clean and with noise on the positions:
per-model precision, recall, MCC and Dice, the cost per point (the features step, and all of
normals, filter and features), and their medians. The default set is also scored with the
files' normals, against the plain threshold on R².

    python benchmarks/features.py [--bench ../shared/bench/pced-default] [--noise 0.1]
                                  [--points 10000] [--pictures docs]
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
from scipy.spatial import cKDTree

from pymeshlab_filters import engine
from pymeshlab_filters.engine.features import CLEAR_ANGLE, FLOOR, crease_r2, otsu, sharp_features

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
    return logs >= max(otsu(logs), np.log(crease_r2(CLEAR_ANGLE)))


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


def generated(count: int = 10000, seed: int = 1):
    """The generated CAD parts (:data:`pymeshlab_filters.samples.CAD_PARTS`), each sampled
    evenly and unevenly: ``(name, points, truth)``."""
    from pymeshlab_filters.samples import CAD_PARTS, cad_part, labelled_cloud

    for part in CAD_PARTS:
        vertices, faces = cad_part(part)
        for uneven in (False, True):
            points, truth = labelled_cloud(vertices, faces, count, uneven=uneven, seed=seed)
            yield f"{part}, {'uneven' if uneven else 'even'}", points, truth


def positions_only(models, noise: float, rows: dict, *, pymeshlab_normals: bool = False,
                   verbose: bool = True) -> None:
    """Score each ``(name, points, truth)`` from its positions alone, clean and with Gaussian
    noise of ``noise`` spacings: normals by :func:`engine.estimate_normals` (and by
    pymeshlab's 10 neighbours too, if asked), the filter's defaults. Appends ``(precision,
    recall, MCC, Dice, µs a point of the features step, µs a point in all)`` to
    ``rows[setting]``."""
    rng = np.random.default_rng(0)
    for name, points, truth in models:
        spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
        noisy = points + rng.normal(scale=noise * spacing, size=points.shape)
        for label, cloud in (("clean", points), (f"noise {noise:.0%}", noisy)):
            estimators = [("multi-scale PCA", engine.estimate_normals)]
            if pymeshlab_normals:
                estimators.append(("pymeshlab k=10", estimated_normals))
            for how, estimate in estimators:
                started = time.perf_counter()
                normals = estimate(cloud)
                r2, direction, _ = response(cloud, normals)
                step = time.perf_counter()
                found = sharp_features(cloud, r2, direction, normals=normals)
                done = time.perf_counter()
                row = (*scores(found.label, truth), 1e6 * (done - step) / len(cloud),
                       1e6 * (done - started) / len(cloud))
                rows.setdefault(f"{label}, normals by {how}", []).append(row)
                if verbose and how == "multi-scale PCA":
                    print(f"{name:28} {label:10} " + " ".join(f"{v:6.3f}" for v in row[:4]) +
                          f" {row[4]:7.1f} {row[5]:7.1f}")


def medians(title: str, rows: dict) -> None:
    print(f"\n{title}: medians")
    for setting, found in rows.items():
        m = np.median(np.array(found), axis=0)
        print(f"  {setting:40} P {m[0]:.3f} R {m[1]:.3f} MCC {m[2]:.3f} Dice {m[3]:.3f} "
              f"features {m[4]:.1f} µs/point, all {m[5]:.0f} µs/point")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", type=Path, default=DEFAULT)
    parser.add_argument("--pictures", type=Path, help="also write the README's pictures here")
    parser.add_argument("--noise", type=float, default=0.1,
                        help="noise on the positions, a share of the spacing (default 0.1)")
    parser.add_argument("--points", type=int, default=10000,
                        help="points of each generated part (default 10000)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    if args.pictures:
        pictures(args.pictures)
    files = sorted(args.bench.glob("*.ply"))
    header = (f"{'model':28} {'':10} {'P':>6} {'R':>6} {'MCC':>6} {'Dice':>6} "
              f"{'feat µs':>7} {'all µs':>7}")
    if not files:
        # the sample is the project's shared benchmark data, beside a clone, not in it
        print(f"skipped: no PLY in {args.bench}. The 7 PCEDNet clouds with sharp-edge ground "
              "truth come from the shared benchmark data (../shared/bench/pced-default beside "
              "the repository, CC BY 3.0); pass --bench FOLDER where they are.")
    else:
        print("The PCEDNet default set, with the files' normals (plain R²: the same high "
              "threshold, no suppression or location)")
        exact: dict = {}
        for path in files:
            points, normals, truth = ground_truth(path)
            r2, direction, _ = response(points, normals)
            found = sharp_features(points, r2, direction, normals=normals)
            exact.setdefault("features", []).append((*scores(found.label, truth), 0, 0))
            exact.setdefault("plain R²", []).append((*scores(plain_threshold(r2), truth), 0, 0))
        for setting, found in exact.items():
            m = np.median(np.array(found), axis=0)
            print(f"  {setting:10} median P {m[0]:.3f} R {m[1]:.3f} MCC {m[2]:.3f} "
                  f"Dice {m[3]:.3f}")
        print("\nThe PCEDNet default set, positions only")
        print(header)
        rows: dict = {}
        positions_only(((path.stem, *ground_truth(path)[::2]) for path in files), args.noise,
                       rows, pymeshlab_normals=True)
        medians("The PCEDNet default set, positions only", rows)
    print("\nGenerated CAD parts (pymeshlab_filters.samples.cad_part), positions only")
    print(header)
    rows = {}
    positions_only(generated(args.points), args.noise, rows)
    medians("Generated CAD parts, positions only", rows)


if __name__ == "__main__":
    main()
