"""Cleaning and normals with pymeshlab: what the command line and the service run first."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pymeshlab

from .attributes import set_vertex_normals
from .engine import estimate_normals
from .engine.normals import SCALES


def _counts(ms: pymeshlab.MeshSet) -> tuple[int, int]:
    mesh = ms.current_mesh()
    return mesh.vertex_number(), mesh.face_number()


def preprocess(ms: pymeshlab.MeshSet, *, min_component_faces: int = 0,
               repair_non_manifold: bool = True, normals: bool = True) -> list[dict[str, Any]]:
    """Clean the current mesh in place and compute its vertex normals.

    Steps, in order: remove duplicate vertices, unreferenced vertices, null (zero-area) faces
    and duplicate faces; repair non-manifold edges (removing faces) and vertices (splitting
    them); with ``min_component_faces > 0`` drop connected components with fewer faces; then
    angle-weighted vertex normals; a point cloud keeps the normals its file has, else they are
    estimated from its positions (:func:`.engine.normals.estimate_normals`: multi-scale PCA,
    oriented consistently) and the report says which.

    Parameters
    ----------
    ms : pymeshlab.MeshSet, its current mesh is changed
    min_component_faces : int, components with fewer faces are removed (0 keeps all)
    repair_non_manifold : bool
    normals : bool, compute vertex normals

    Returns
    -------
    report : list of ``{"step", "removed_vertices", "removed_faces"}`` (``"added_vertices"``
        for the vertex split), one per step that ran
    """
    if min_component_faces < 0:
        raise ValueError(f"min_component_faces must be >= 0, got {min_component_faces}")
    mesh = ms.current_mesh()
    if mesh.vertex_number() == 0:
        raise ValueError("the mesh has no vertices")
    point_cloud = mesh.face_number() == 0
    steps: list[tuple[str, Callable[[], object]]] = [
        ("remove duplicate vertices", ms.meshing_remove_duplicate_vertices),
        ("remove unreferenced vertices", ms.meshing_remove_unreferenced_vertices),
        ("remove null faces", ms.meshing_remove_null_faces),
        ("remove duplicate faces", ms.meshing_remove_duplicate_faces),
    ]
    if point_cloud:
        steps = steps[:1]
    elif repair_non_manifold:
        steps += [
            ("repair non-manifold edges",
             lambda: ms.meshing_repair_non_manifold_edges(method="Remove Faces")),
            ("repair non-manifold vertices", ms.meshing_repair_non_manifold_vertices),
            # the repairs can leave vertices without faces
            ("remove unreferenced vertices", ms.meshing_remove_unreferenced_vertices),
        ]
    if min_component_faces > 0 and not point_cloud:
        steps.append((f"remove components under {min_component_faces} faces",
                      lambda: ms.meshing_remove_connected_component_by_face_number(
                          mincomponentsize=min_component_faces, removeunref=True)))
    report: list[dict[str, Any]] = []
    for name, run in steps:
        before = _counts(ms)
        run()
        after = _counts(ms)
        entry: dict[str, Any] = {"step": name, "removed_vertices": max(0, before[0] - after[0]),
                                 "removed_faces": max(0, before[1] - after[1])}
        if after[0] > before[0]:
            entry["added_vertices"] = after[0] - before[0]
        report.append(entry)
    if ms.current_mesh().vertex_number() == 0:
        raise ValueError("nothing is left of the mesh after cleaning")
    if not point_cloud and ms.current_mesh().face_number() == 0:
        raise ValueError("no face is left of the mesh after cleaning (all were degenerate)")
    ms.current_mesh().compact()
    if normals:
        if point_cloud:
            given = np.linalg.norm(ms.current_mesh().vertex_normal_matrix(), axis=1)
            if (given > 1e-12).all():
                step = "point cloud normals from the file"
            elif len(given) < 4:
                # too few points for a tangent plane: the filter refuses the cloud, saying why
                return report
            else:
                set_vertex_normals(ms, estimate_normals(ms.current_mesh().vertex_matrix()))
                step = (f"point cloud normals estimated (multi-scale PCA, {min(SCALES)} to "
                        f"{max(SCALES)} neighbours)")
            report.append({"step": step, "removed_vertices": 0, "removed_faces": 0})
        else:
            ms.compute_normal_per_vertex(weightmode="By Angle")
            report.append({"step": "angle-weighted vertex normals", "removed_vertices": 0,
                           "removed_faces": 0})
    return report
