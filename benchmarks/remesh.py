"""R² of normals on poor meshes against their own isotropic remeshes (issue 27).

For each input, pymeshlab's isotropic explicit remeshing at the input's mean edge length
makes the good mesh of the same surface; R² of the normals at ``t = 10 h²`` (the remesh's
``h``, the same absolute ``t`` on both) is computed on both (on the remesh with nothing
merged), the remesh's carried to the
input's vertices by libigl's closest points and barycentric coordinates, and compared:
relative L2 and correlation, beside the time. Each setting is run on the input, so that the
step which costs accuracy shows: the default, the stiff-edge merging off, the Laplacian forced
to cotan or to robust.

The reference has a discretization of its own: a remesh at the mean edge is as coarse as the
input. So each input is also compared with a remesh at half its mean edge (``--fine``, the
same absolute ``t``), and the row "remesh" gives the distance between the two references.
Usage::

    python benchmarks/remesh.py                 # every case, the default and the variants
    python benchmarks/remesh.py --cases airplane --settings default
    python benchmarks/remesh.py --fine 0        # against the remesh at the mean edge only

The inputs are pymeshlab's bundled meshes (public meshes nobody here made: the airplane, a
CAD-like model of 7k vertices, the cow, the bone, the textured bunny) and poor meshes
generated from the bunny and a torus: decimated unevenly, stretched to obtuse triangles, cut
in long strips as CAD exports are.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from pymeshlab_filters.samples import strip_torus

sys.path.insert(0, str(Path(__file__).resolve().parent))

SETTINGS = {"default": {}, "no merging": {"stiffness_limit": math.inf},
            "cotan": {"kind": "cotan"}, "robust": {"kind": "robust"}}


def _from(vertices, faces):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, float), np.asarray(faces, np.int32)))
    return ms


def uneven_bunny():
    """The 28k bunny decimated to about 8k vertices, its left half six times more than its
    right: density steps across the middle, slivers where the two meet."""
    import pymeshlab

    from pymeshlab_filters.samples import bundled_mesh

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(bundled_mesh("bunny.obj")))
    centre = float(np.median(ms.current_mesh().vertex_matrix()[:, 0]))
    ms.compute_selection_by_condition_per_face(condselect=f"(x0 < {centre}) && (x1 < {centre})"
                                                          f" && (x2 < {centre})")
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=20000, selected=True,
                                                qualitythr=0.0, preservetopology=True)
    ms.set_selection_none()
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=16000, qualitythr=0.1,
                                                preservetopology=True)
    return ms


def obtuse_bunny():
    """The bunny remeshed to about 8k vertices, then stretched 2.5 times along x: most of its
    triangles obtuse."""
    import pymeshlab

    from pymeshlab_filters import engine
    from pymeshlab_filters.samples import bundled_mesh

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(bundled_mesh("bunny.obj")))
    mesh = ms.current_mesh()
    h = engine.mean_edge_length(mesh.vertex_matrix(), mesh.face_matrix())
    ms.meshing_isotropic_explicit_remeshing(iterations=4, targetlen=pymeshlab.PureValue(1.9 * h))
    mesh = ms.current_mesh()
    return _from(mesh.vertex_matrix() * [2.5, 1.0, 1.0], mesh.face_matrix())


def bundled(name: str):
    def load():
        import pymeshlab

        from pymeshlab_filters.samples import bundled_mesh

        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(bundled_mesh(name)))
        return ms
    return load


CASES = {"airplane": bundled("airplane.obj"), "cow": bundled("cow.obj"),
         "bone": bundled("bone.ply"), "textured bunny": bundled("bunny10k_textured.obj"),
         "uneven bunny": uneven_bunny, "obtuse bunny": obtuse_bunny,
         "strip torus": lambda: _from(*strip_torus())}


def prepared(ms):
    """Cleaned, with angle-weighted normals: ``(vertices, faces, normals)``."""
    import pymeshlab_filters
    from pymeshlab_filters.filters import mesh_arrays

    pymeshlab_filters.preprocess(ms)
    return mesh_arrays(ms.current_mesh())


def remeshed(ms, scale: float = 1.0):
    """The input remeshed isotropically at ``scale`` times its own mean edge length."""
    import pymeshlab

    from pymeshlab_filters import engine

    mesh = ms.current_mesh()
    h = engine.mean_edge_length(mesh.vertex_matrix(), mesh.face_matrix())
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(mesh.vertex_matrix(), mesh.face_matrix()))
    out.meshing_isotropic_explicit_remeshing(iterations=6,
                                             targetlen=pymeshlab.PureValue(scale * h))
    return out


def carried(values, vertices, faces, points):
    """Per-vertex ``values`` of a mesh at the closest points of its surface to ``points``."""
    import igl

    _, face, closest = igl.point_mesh_squared_distance(points, vertices, faces)
    corners = faces[face]
    weights = igl.barycentric_coordinates(closest, *(vertices[corners[:, c]]
                                                     for c in range(3)))
    return (weights * values[corners]).sum(axis=1)


def agreement(values, reference) -> tuple[float, float]:
    """Relative L2 and correlation of ``values`` against ``reference``."""
    return (float(np.linalg.norm(values - reference) / np.linalg.norm(reference)),
            float(np.corrcoef(values, reference)[0, 1]))


def r2(vertices, faces, normals, t, variant="paper", **options):
    """R² of the normals and the filter's seconds."""
    from pymeshlab_filters import engine

    started = time.perf_counter()
    solver = engine.MahfSolver(vertices, faces, normals, **options)
    out = solver.response(normals, t, variant=variant)
    return engine.squared_modulus(out), time.perf_counter() - started


def measure(name: str, settings: list[str], variants: list[str],
            fine: float | None = None) -> list[dict]:
    """Rows of the table for one input; with ``fine``, also against a remesh at ``fine``
    times the input's mean edge (the same absolute ``t``), and that remesh's own distance
    from the remesh at the mean edge (``setting`` "remesh": how far the reference itself is
    from a finer one)."""
    from pymeshlab_filters import engine

    ms = CASES[name]()
    good = remeshed(ms)
    vertices, faces, normals = prepared(ms)
    good_v, good_f, good_n = prepared(good)
    finer = prepared(remeshed(ms, fine)) if fine else None
    h = engine.mean_edge_length(good_v, good_f)
    t = 10 * h * h
    rows = []
    for variant in variants:
        # the remesh's own R², nothing merged (the reference does not move with the merging)
        references = [carried(r2(good_v, good_f, good_n, t, variant,
                                 stiffness_limit=math.inf)[0], good_v, good_f, vertices)]
        if finer is not None:
            references.append(carried(r2(*finer, t, variant, stiffness_limit=math.inf)[0],
                                      finer[0], finer[1], vertices))
            rows.append({"case": name, "vertices": len(vertices), "variant": variant,
                         "setting": "remesh", "seconds": None,
                         "against": [None, agreement(references[0], references[1])]})
        for setting in settings:
            values, seconds = r2(vertices, faces, normals, t, variant, **SETTINGS[setting])
            rows.append({"case": name, "vertices": len(vertices), "variant": variant,
                         "setting": setting, "seconds": seconds,
                         "against": [agreement(values, r) for r in references]})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    parser.add_argument("--settings", nargs="*", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--variants", nargs="*", default=["paper", "laguerre"],
                        choices=["paper", "laguerre"])
    parser.add_argument("--fine", type=float, default=0.5,
                        help="also against a remesh at this fraction of the mean edge (0: not)")
    args = parser.parse_args()
    fine = args.fine or None
    columns = "relative L2 | correlation" + (
        f" | relative L2, remesh at {fine} h | correlation" if fine else "")
    print(f"| input | vertices | variant | setting | {columns} | filter s |")
    print("|---|---:|---|---|" + "---:|" * (5 if fine else 3))
    for name in args.cases:
        for row in measure(name, args.settings, args.variants, fine):
            # the "remesh" row (the remesh at the mean edge against the finer one) has no
            # first pair and no time
            scores = ["– | –" if pair is None else f"{pair[0]:.3f} | {pair[1]:.4f}"
                      for pair in row["against"]]
            seconds = "–" if row["seconds"] is None else f"{row['seconds']:.2f}"
            print(f"| {row['case']} | {row['vertices']} | {row['variant']} | {row['setting']} "
                  f"| {' | '.join(scores)} | {seconds} |", flush=True)


if __name__ == "__main__":
    main()
