"""The MAHF and MHW filters as pymeshlab filters acting on a ``MeshSet``'s current mesh.

After ``import pymeshlab_filters`` they are also ``MeshSet`` methods, so a pymeshlab script
reads ``ms.compute_scalar_by_mahf_per_vertex(signal="normals", t=10)``. Like MeshLab's own
filters they change the current mesh (vertex quality and custom attributes) and return a dict
of figures.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from mahf.choices import CREASES, DEFAULT_T, DEFAULT_TOL, FEATURE_T, T_UNITS

from . import engine
from .attributes import set_vertex_attribute, set_vertex_colors
from .engine.features import (
    MIN_LENGTH,
    cad_like,
    dihedral_angles,
    mesh_creases,
    sharp_features,
)
from .engine.kernels import make_kernel
from .engine.parallel import Workers, executor, is_client
from .signals import SIGNALS, tangent_normals, vertex_signal

Progress = Callable[[int, int], None]


def mesh_arrays(mesh: pymeshlab.Mesh) -> tuple[NDArray, NDArray | None, NDArray]:
    """Vertices ``(N, 3)``, faces ``(F, 3)`` (None for a point cloud) and tangent-frame
    normals ``(N, 3)`` of a pymeshlab mesh (see :func:`~pymeshlab_filters.signals.
    tangent_normals`: any length; a vertex whose normals cancel takes its largest face's)."""
    vertices = mesh.vertex_matrix().copy()
    faces = mesh.face_matrix().copy() if mesh.face_number() > 0 else None
    return vertices, faces, tangent_normals(mesh)


@dataclass(frozen=True)
class Scales:
    """A run's heat times, converted once.

    Attributes
    ----------
    given : (T,) float, ``t`` as given (it names the attributes: ``mahf_r2_t10``)
    absolute : (T,) float, in the mesh's units²
    h : float, the length ``t_unit="edge"`` squares; mean_edge : float, the mean edge length
    """

    given: NDArray[np.float64]
    absolute: NDArray[np.float64]
    h: float
    mean_edge: float

    def in_edges(self, t: float | Sequence[float]) -> Scales:
        """The same mesh's scales at ``t`` in units of ``h²`` (``t`` checked already)."""
        given = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return Scales(given, given * self.h**2, self.h, self.mean_edge)

    def figures(self) -> dict[str, Any]:
        """``t``, ``sigma = sqrt(2 t)``, ``t_edge = t / h²``, ``h`` and ``mean_edge_length``."""
        return {"t": self.absolute.tolist(), "sigma": np.sqrt(2 * self.absolute).tolist(),
                "t_edge": (self.absolute / self.h**2).tolist(), "h": self.h,
                "mean_edge_length": self.mean_edge}


def scales_of(t: float | Sequence[float], t_unit: str, vertices: NDArray,
              faces: NDArray | None) -> Scales:
    """The heat times in the mesh's units, with ``h`` and the mean edge length.

    ``t_unit="edge"``: ``t`` is in units of ``h²`` (the paper's 5, 10, 30 mean the same on any
    mesh): the mean edge length, or on a mesh of long edges its vertices' spacing
    (:func:`engine.length_unit`); ``"absolute"``: passed through. ``t`` is taken as checked
    (by :class:`~mahf.params.RunParams`, or by a filter's :func:`engine.as_times` at its
    entry).
    """
    if t_unit not in T_UNITS:
        raise ValueError(f"t_unit must be one of {', '.join(T_UNITS)}; got {t_unit!r}")
    times = np.atleast_1d(np.asarray(t, dtype=np.float64))
    h, edge = engine.length_scales(vertices, faces)
    return Scales(times, times * h**2 if t_unit == "edge" else times, h, edge)


def _label(t: float) -> str:
    """``t`` as an attribute-name suffix: 10 -> 't10', 2.5 -> 't2p5'."""
    return "t" + f"{t:g}".replace(".", "p").replace("-", "m").replace("+", "")


def _write_attributes(ms: pymeshlab.MeshSet, attributes: dict[str, NDArray],
                      quality: str) -> None:
    """Add the attributes to the current mesh and copy ``attributes[quality]`` to quality."""
    for name, values in attributes.items():
        set_vertex_attribute(ms, name, values)
    # pymeshlab has no quality setter: its quality function filter copies an attribute exactly.
    ms.compute_scalar_by_function_per_vertex(q=quality)


def _signals_for(mesh: pymeshlab.Mesh, signal: str) -> dict[str, NDArray]:
    if signal == "fusion":
        return {"luminance": vertex_signal(mesh, "luminance"),
                "normals": vertex_signal(mesh, "normals")}
    return {signal: vertex_signal(mesh, signal)}


def _check_common(beta: float, prefix: str, attribute: str | None) -> str:
    """Checks ``beta`` and the attribute prefix; returns the prefix (``attribute`` is its
    former name, still taken with a DeprecationWarning)."""
    if not np.isfinite(beta) or beta < 0:
        raise ValueError(f"beta must be a finite number >= 0, got {beta}")
    if attribute is not None:
        warnings.warn("attribute= is the prefix of the attributes written: it is now called "
                      "prefix=", DeprecationWarning, stacklevel=3)
        prefix = attribute
    if not prefix.isidentifier():
        raise ValueError(f"prefix must be a plain name (letters, digits, _), got {prefix!r}")
    return prefix


def _check_kernel(kernel: engine.HeatKernel | None, n: int, **settings: Any) -> None:
    """ValueError unless a given kernel is for ``n`` vertices with these settings."""
    if kernel is None:
        return
    if kernel.n != n:
        raise ValueError(f"kernel is set up for {kernel.n} vertices, the mesh has {n}")
    for name, value in settings.items():
        if getattr(kernel, name) != value:
            raise ValueError(f"kernel has {name}={getattr(kernel, name)!r}, the filter was "
                             f"asked for {value!r}")


def compute_scalar_by_mahf_per_vertex(
    ms: pymeshlab.MeshSet, *, signal: str = "normals", t: float | Sequence[float] = DEFAULT_T,
    t_unit: str = "edge", k: int = 1, beta: float = 1 / 3, laplacian: str = "auto",
    method: str = "auto", variant: str = "paper", tol: float = DEFAULT_TOL, centered: bool = False,
    prefix: str = "mahf", progress: Progress | None = None, workers: Workers = None,
    kernel: engine.HeatKernel | None = None, attribute: str | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """Multiscale anisotropic harmonic filter of a per-vertex signal; quality = ``R²``.

    Parameters
    ----------
    ms : pymeshlab.MeshSet, acts on its current mesh (vertex normals needed; see
        :func:`pymeshlab_filters.preprocess`)
    signal : {"normals", "luminance", "fusion", "quality"} or a custom per-vertex attribute
        ``"normals"`` gives ``R²_N``, ``"luminance"`` ``R²_L`` (texture or vertex colour,
        Rec. 709), ``"fusion"`` ``R²_L + beta R²_N``.
    t : float or sequence of float, > 0; several give one set of attributes per scale and the
        quality of the first
    t_unit : {"edge", "absolute"}, ``t`` in mean edge lengths squared, or in the mesh's units
    k : int in [0, 8], the harmonic order (1 edges, 2 corners, 3 forks, 4 crosses)
    beta : float >= 0, the weight of ``R²_N`` in the fusion
    laplacian : {"auto", "cotan", "robust", "knn", "graph"}; "auto" is cotan unless its
        spectrum is wide (fans, needles, slivers), then robust (intrinsic Delaunay); a point
        cloud's on its local Delaunay triangles, and between the two cotan again without
        the flat caps where the cloud ends
    method : {"auto", "exact", "chebyshev", "rational"}, how kernel rows are computed
    variant : {"paper", "laguerre"}
    tol : float, kernel truncation relative to each row's maximum
    centered : bool, filter ``s_j - s_i`` so that constant signals give exactly zero (the
        paper's filter, ``False``, responds a little to constants at borders and thin parts)
    prefix : str, the start of the custom attributes' names (``mahf_r2_t10``): run the
        filter twice with different prefixes to keep both results (``attribute=``, its
        former name, still works with a DeprecationWarning)
    progress : callable(done, total), optional, called as kernel patches complete
    workers : int or distributed.Client, optional, processes for the kernel patches (default:
        the usable cores), or a Dask cluster's client
    scheduler : str, optional, the address of a Dask scheduler (``tcp://host:8786``): the
        patches run on its cluster (instead of ``workers``)
    kernel : engine.HeatKernel, optional, already set up for this mesh with these
        ``laplacian``, ``method`` and ``tol`` (as :func:`pymeshlab_filters.pipeline.estimate`
        leaves it), so that its set-up is not done twice

    Returns
    -------
    figures : dict with ``t`` (absolute), ``sigma``, ``t_edge`` (``t / h²``), ``h`` (see
        :func:`engine.length_unit`), ``mean_edge_length``,
        ``mean_support`` (kernel entries per row, per scale), ``method``, ``vertices``,
        ``seconds`` and ``attributes`` (the names written)

    Writes
    ------
    Vertex quality: ``R²`` of the first ``t``, **replacing** the quality the mesh had (as
    every MeshLab filter that computes a scalar does: the last one owns quality). The custom
    attributes stay, and hold every result: per scale ``<prefix>_r2_<t>``; per signal
    channel ``<prefix>_re_<channel>_<t>`` and ``_im_``; the direction of the variation
    ``<prefix>_dir_{x,y,z}_<t>`` (for ``k >= 1``). An attribute of the same name from an
    earlier run is overwritten, through a scratch attribute that stays with the mesh
    (pymeshlab cannot remove one): for a sweep of many runs, load the mesh afresh for each
    (on the 28k bunny the 21st run on one mesh took 2.3 times the first). pymeshlab's
    ``save_current_mesh`` writes quality but no custom
    attribute: :func:`pymeshlab_filters.save_result` writes them, and
    :func:`pymeshlab_filters.load_result` reads them back.
    """
    started = time.perf_counter()
    prefix = _check_common(beta, prefix, attribute)
    workers = executor(workers, scheduler)
    if signal not in SIGNALS and not signal.isidentifier():
        raise ValueError(f"unknown signal {signal!r}")
    vertices, faces, normals = mesh_arrays(ms.current_mesh())
    scales = scales_of(engine.as_times(t), t_unit, vertices, faces)
    k = engine.check_order(k)
    signals = _signals_for(ms.current_mesh(), signal)   # a signal's errors first
    _check_kernel(kernel, len(vertices), tol=tol, method=method)
    # rows and patches for the paper variant, and for the Laguerre one on a cluster
    kernel = kernel or make_kernel(vertices, faces, kind=laplacian, method=method, tol=tol,
                                   workers=workers,
                                   rows=variant == "paper" or is_client(workers),
                                   normals=normals, t_max=float(scales.absolute.max()),
                                   serves="rows" if variant == "paper" else "diffusion")
    return apply_mahf(ms, scales, kernel, signal=signal, k=k, beta=beta, variant=variant,
                      centered=centered, prefix=prefix, progress=progress, started=started,
                      signals=signals)


def apply_mahf(ms: pymeshlab.MeshSet, scales: Scales, kernel: engine.HeatKernel, *,
               signal: str, k: int, beta: float, variant: str, centered: bool,
               prefix: str = "mahf", progress: Progress | None = None,
               started: float | None = None, signals: dict[str, NDArray] | None = None
               ) -> dict[str, Any]:
    """:func:`compute_scalar_by_mahf_per_vertex` on resolved scales and kernel (a run's
    :class:`~pymeshlab_filters.plan.Plan` has both); writes and returns the same.
    ``signals``: the mesh's signals, where already read (name -> (N,) or (N, C))."""
    started = time.perf_counter() if started is None else started
    mesh = ms.current_mesh()
    vertices, faces, normals = mesh_arrays(mesh)
    times = scales.absolute
    signals = signals or _signals_for(mesh, signal)
    solver = engine.MahfSolver(vertices, faces, normals, kernel=kernel)
    responses = solver.responses(signals, times, k, variant=variant, centered=centered,
                                 progress=progress)
    attributes: dict[str, NDArray] = {}
    quality = None
    for t_abs, t_user in zip(times, scales.given, strict=True):
        suffix = _label(float(t_user))
        parts = {name: responses[name, float(t_abs), k] for name in signals}
        r2 = sum((beta if (signal == "fusion" and name == "normals") else 1.0)
                 * engine.squared_modulus(value) for name, value in parts.items())
        attributes[f"{prefix}_r2_{suffix}"] = r2
        for name, value in parts.items():
            columns = value.reshape(len(vertices), -1)
            channels = "xyz" if name == "normals" else [""]
            for c, channel in enumerate(channels):
                tag = f"{name}_{channel}" if channel else name
                attributes[f"{prefix}_re_{tag}_{suffix}"] = columns[:, c].real
                attributes[f"{prefix}_im_{tag}_{suffix}"] = columns[:, c].imag
        if k >= 1:
            main = parts.get("luminance", next(iter(parts.values())))
            if signal == "fusion":
                main = np.concatenate([parts["luminance"][:, None], parts["normals"]], axis=1)
            d = engine.direction(main, *solver.frames, k)
            for c, axis in enumerate("xyz"):
                attributes[f"{prefix}_dir_{axis}_{suffix}"] = d[:, c]
        quality = quality or f"{prefix}_r2_{suffix}"
    assert quality is not None
    _write_attributes(ms, attributes, quality)
    return {
        "filter": "mahf", "signal": signal, "k": k, "variant": variant, "centered": centered,
        **scales.figures(),
        "mean_support": responses.mean_support,
        "method": responses.method, "laplacian": kernel.kind,
        "vertices": len(vertices), "seconds": time.perf_counter() - started,
        "attributes": sorted(attributes),
    }


def compute_scalar_by_mhw_per_vertex(
    ms: pymeshlab.MeshSet, *, signal: str = "normals", t: float | Sequence[float] = DEFAULT_T,
    t_unit: str = "edge", beta: float = 1 / 3, laplacian: str = "auto",
    prefix: str = "mhw", progress: Progress | None = None,
    kernel: engine.HeatKernel | None = None, attribute: str | None = None,
) -> dict[str, Any]:
    """Isotropic Mexican-hat wavelet ``t M^-1 L H_t s`` (Kirgo et al.); quality = ``sum_c w_c²``.

    The baseline the paper compares MAHF with (its Fig. 7). Parameters as
    :func:`compute_scalar_by_mahf_per_vertex`. Writes ``<prefix>_w2_<t>`` and per channel
    ``<prefix>_<channel>_<t>``, and **replaces** the vertex quality with ``w²`` of the first
    ``t``: after a MAHF run, its ``R²`` stays in ``mahf_r2_<t>``. Returns the figures.
    """
    started = time.perf_counter()
    prefix = _check_common(beta, prefix, attribute)
    vertices, faces, normals = mesh_arrays(ms.current_mesh())
    scales = scales_of(engine.as_times(t), t_unit, vertices, faces)
    signals = _signals_for(ms.current_mesh(), signal)
    _check_kernel(kernel, len(vertices))
    kernel = kernel or engine.HeatKernel(vertices, faces, kind=laplacian, tol=0.0, rows=False,
                                         normals=normals)
    return apply_mhw(ms, scales, kernel, signal=signal, beta=beta, prefix=prefix,
                     progress=progress, started=started, signals=signals)


def apply_mhw(ms: pymeshlab.MeshSet, scales: Scales, kernel: engine.HeatKernel, *,
              signal: str, beta: float, prefix: str = "mhw", progress: Progress | None = None,
              started: float | None = None, signals: dict[str, NDArray] | None = None
              ) -> dict[str, Any]:
    """:func:`compute_scalar_by_mhw_per_vertex` on resolved scales and kernel."""
    started = time.perf_counter() if started is None else started
    mesh = ms.current_mesh()
    n = mesh.vertex_number()
    signals = signals or _signals_for(mesh, signal)
    attributes: dict[str, NDArray] = {}
    quality = None
    per_signal = {name: kernel.mexican_hat(value, scales.absolute, progress=progress)
                  for name, value in signals.items()}
    for s, t_user in enumerate(scales.given):
        suffix = _label(float(t_user))
        w2 = np.zeros(n)
        for name, values in per_signal.items():
            columns = values[s].reshape(n, -1)
            weight = beta if (signal == "fusion" and name == "normals") else 1.0
            w2 += weight * (columns**2).sum(axis=1)
            channels = "xyz" if name == "normals" else [""]
            for c, channel in enumerate(channels):
                tag = f"{name}_{channel}" if channel else name
                attributes[f"{prefix}_{tag}_{suffix}"] = columns[:, c]
        attributes[f"{prefix}_w2_{suffix}"] = w2
        quality = quality or f"{prefix}_w2_{suffix}"
    assert quality is not None
    _write_attributes(ms, attributes, quality)
    return {
        "filter": "mhw", "signal": signal, **scales.figures(),
        "laplacian": kernel.kind, "vertices": n,
        "seconds": time.perf_counter() - started, "attributes": sorted(attributes),
    }


def compute_selection_by_mahf_features_per_vertex(
    ms: pymeshlab.MeshSet, *, t: float | Sequence[float] = FEATURE_T, t_unit: str = "edge",
    laplacian: str = "auto", method: str = "auto", tol: float = DEFAULT_TOL, prefix: str = "mahf",
    colors: bool = False, min_length: float = MIN_LENGTH, progress: Progress | None = None,
    workers: Workers = None, kernel: engine.HeatKernel | None = None,
    scheduler: str | None = None, creases: str = "auto",
) -> dict[str, Any]:
    """Select the vertices on sharp features (creases) and trace the feature lines.

    ``R²`` of the normal field (k = 1, centered) at each ``t``, non-maximum suppression across
    the direction of change, automatic hysteresis thresholds (see
    :mod:`pymeshlab_filters.engine.features`). For meshes and point clouds. On a CAD-like
    mesh (:func:`~pymeshlab_filters.engine.features.cad_like`: planar faces cut into
    triangles, or a smooth shape's regular tessellation) the creases are its sharp edges
    instead, by their dihedral angles (:func:`~pymeshlab_filters.engine.features.
    mesh_creases`): labels are the crease edges' vertices, lines the crease edges chained,
    corners where three meet or a crease turns; ``R²`` still gives the strength.

    Parameters
    ----------
    ms : pymeshlab.MeshSet, acts on its current mesh (vertex normals needed)
    t : float or sequence of float, the scales (default 1 h²: creases are thin)
    t_unit, laplacian, method, tol, progress, workers, kernel, scheduler : as
        :func:`compute_scalar_by_mahf_per_vertex`
    prefix : str, start of the attributes written
    colors : bool, also colour the vertices: red on features, light grey elsewhere
    min_length : float, feature lines shorter than this many point spacings are dropped
        (response decisions; a mesh's crease edges are all kept)
    creases : {"auto", "dihedral", "response"}, how a mesh's features are decided: by its
        dihedral angles where it is CAD-like (``"auto"``), always, or by the response

    Returns
    -------
    figures : dict with ``features`` (vertices labelled), ``ridge`` (ridge vertices),
        ``corners`` (corner vertices),
        ``lines`` (list of lists of vertex indices, in order along each line),
        ``spacing``, ``t``, ``vertices``, ``seconds`` and ``attributes``

    Writes
    ------
    The vertex selection: the feature vertices (replacing any selection). Attributes
    ``<prefix>_feature`` (1 on a feature, else 0), ``<prefix>_ridge`` (1 on the thin
    ridge), ``<prefix>_corner`` (1 where creases of two directions meet) and
    ``<prefix>_feature_strength`` (``R²`` over the high threshold); quality is the strength.
    """
    started = time.perf_counter()
    prefix = _check_common(0.0, prefix, None)
    workers = executor(workers, scheduler)
    if creases not in CREASES:
        raise ValueError(f"creases must be one of {', '.join(CREASES)}; got {creases!r}")
    vertices, faces, normals = mesh_arrays(ms.current_mesh())
    scales = scales_of(engine.as_times(t), t_unit, vertices, faces)
    signals = _signals_for(ms.current_mesh(), "normals")   # no normal: said before the set-up
    _check_kernel(kernel, len(vertices), tol=tol, method=method)
    kernel = kernel or make_kernel(vertices, faces, kind=laplacian, method=method, tol=tol,
                                   workers=workers, normals=normals,
                                   t_max=float(scales.absolute.max()))
    return apply_features(ms, scales, kernel, prefix=prefix, colors=colors,
                          min_length=min_length, progress=progress, creases=creases,
                          started=started, signals=signals)


def apply_features(ms: pymeshlab.MeshSet, scales: Scales, kernel: engine.HeatKernel, *,
                   prefix: str = "mahf", colors: bool = False, min_length: float = MIN_LENGTH,
                   progress: Progress | None = None, creases: str = "auto",
                   started: float | None = None, signals: dict[str, NDArray] | None = None
                   ) -> dict[str, Any]:
    """:func:`compute_selection_by_mahf_features_per_vertex` on resolved scales and
    kernel."""
    started = time.perf_counter() if started is None else started
    mesh = ms.current_mesh()
    vertices, faces, normals = mesh_arrays(mesh)
    times = scales.absolute
    solver = engine.MahfSolver(vertices, faces, normals, kernel=kernel)
    signal = (signals or _signals_for(mesh, "normals"))["normals"]
    responses = solver.responses({"normals": signal}, times, 1, centered=True,
                                 progress=progress)
    r2 = np.array([engine.squared_modulus(responses["normals", float(t_abs), 1])
                   for t_abs in times])
    e1, e2 = solver.frames
    directions = np.array([engine.direction(responses["normals", float(t_abs), 1], e1, e2, 1)
                           for t_abs in times])
    found = sharp_features(vertices, r2, directions, normals=signal, min_length=min_length)
    decided = "response"
    if faces is not None and creases != "response":
        dihedrals = dihedral_angles(vertices, faces)
        if creases == "dihedral" or cad_like(dihedrals[2]):
            sharp = mesh_creases(vertices, faces, dihedrals=dihedrals)
            found.label, found.ridge, found.corner = sharp.vertex, sharp.vertex.copy(), \
                sharp.corner
            found.lines = sharp.lines
            decided = "dihedral"
    attributes = {f"{prefix}_feature": found.label.astype(float),
                  f"{prefix}_ridge": found.ridge.astype(float),
                  f"{prefix}_corner": found.corner.astype(float),
                  f"{prefix}_feature_strength": found.strength}
    _write_attributes(ms, attributes, f"{prefix}_feature_strength")
    ms.compute_selection_by_condition_per_vertex(condselect=f"{prefix}_feature > 0.5")
    if colors:
        rgb = np.where(found.label[:, None], [[0.85, 0.1, 0.1]], [[0.8, 0.8, 0.8]])
        set_vertex_colors(ms, rgb)
    return {
        "filter": "features", "t": times.tolist(), "t_edge": (times / scales.h**2).tolist(),
        "h": scales.h, "mean_edge_length": scales.mean_edge, "laplacian": kernel.kind,
        "vertices": len(vertices),
        "features": int(found.label.sum()), "ridge": int(found.ridge.sum()),
        "decided_by": decided,
        "corners": int(found.corner.sum()),
        "lines": [line.tolist() for line in found.lines], "spacing": found.spacing,
        "seconds": time.perf_counter() - started, "attributes": sorted(attributes),
    }
