"""One run of the product: load, clean, normals, filter, save — shared by the CLI and service."""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pymeshlab

from mahf.params import RunParams

from . import engine
from .colors import has_colors
from .engine.parallel import Workers, worker_count
from .filters import (
    compute_scalar_by_mahf_per_vertex,
    compute_scalar_by_mhw_per_vertex,
    compute_selection_by_mahf_features_per_vertex,
)
from .io import PLACEHOLDER, load_mesh
from .notes import LoadWarning, TextureWarning
from .preprocess import preprocess
from .results import save_lines, save_result


class MahfWarning(UserWarning):
    """Something a run's user should know: a texture read without, a kernel as wide as the
    mesh."""


STAGES = ("load", "clean", "filter", "save")
# progress while pymeshlab reads and cleans, from the file's size and the vertices (measured
# here: an ASCII PLY of 1.5M vertices and 3M faces, 112 MB, read in 3.9 s)
HEARTBEAT_S = 1.0
LOAD_BYTES_PER_SECOND = 20e6
CLEAN_SECONDS_PER_VERTEX = 4e-6


def lines_path(output: str | Path) -> Path:
    """Where a run with ``features`` writes the feature lines: ``<output>_lines.ply``."""
    output = Path(output)
    return output.with_name(f"{output.stem}_lines.ply")


def default_signal(mesh: pymeshlab.Mesh) -> str:
    """``"fusion"`` for a mesh with a texture (read, not pymeshlab's placeholder) or for a
    mesh or point cloud with vertex colours that vary; else ``"normals"``."""
    textures = mesh.textures()
    textured = bool(textures) and PLACEHOLDER not in textures and mesh.face_number() > 0
    return "fusion" if textured or has_colors(mesh) else "normals"


# a kernel reaching this fraction of the mesh describes the whole shape: the run warns
WIDE_KERNEL = 0.5


Stage = Callable[[str, float], None]
# Seconds, on one core of this project's machines, per kernel entry and Chebyshev step
# (chebyshev), per kernel entry and time (rational: its LUs), and per kernel entry, time,
# order and signal channel (the harmonic products); then the set-up per vertex. Fitted on
# the bundled meshes with ``python benchmarks/estimate.py`` (the README shows the table).
SECONDS_PER_STEP = 4.3e-9
SECONDS_PER_RATIONAL = 1.8e-6
SECONDS_PER_PRODUCT = 1.2e-9
# per operator entry, diffused column and Chebyshev step (one process: sparse products)
SECONDS_PER_DIFFUSION = 8e-10
# set-up (Laplacian, spectral bound, frames, tree), mostly serial; the whole-signal
# diffusions need the Laplacian and the bound only, and on a mesh whose operator is
# intrinsic Delaunay, that Laplacian after the cotangent one (fitted on the Laguerre
# columns of ``python benchmarks/poor.py``)
SECONDS_PER_VERTEX = 3.6e-5
DIFFUSION_SETUP_PER_VERTEX = 5e-6
ROBUST_SETUP_PER_VERTEX = 5e-6
# a point cloud's local Delaunay triangulations, per point (the 70k density-stepped cloud's
# on two threads: 0.45-0.56 s); and robust-laplacian's Laplacian of their triangles, three
# times a mesh's (each triangle in three triangulations: the face scan's 85k vertices as a
# cloud 1.4 s)
CLOUD_SETUP_PER_POINT = 7e-6
CLOUD_ROBUST_PER_POINT = 1.6e-5


# below this share of a core the estimate says the machine is loaded; the share is measured
# only over set-ups this long (shorter ones are too noisy to tell)
LOADED_SHARE = 0.8
SHARE_MIN_SECONDS = 0.3
MIN_SHARE = 0.02


def cpu_share(cpu_seconds: float, wall_seconds: float) -> float:
    """The share of a core a single-threaded stretch of work got: its CPU time over its wall
    time, in ``[MIN_SHARE, 1]``; 1 for stretches under :data:`SHARE_MIN_SECONDS`."""
    if wall_seconds < SHARE_MIN_SECONDS:
        return 1.0
    return float(min(1.0, max(MIN_SHARE, cpu_seconds / wall_seconds)))


@dataclass
class Estimate:
    """What a run will cost, from the mesh's size, the kernel's support, its method and
    Chebyshev degree, the times, orders and signal channels, before it runs."""

    vertices: int
    support: float
    seconds: float
    method: str = ""
    degree: int = 0
    # the fraction of the surface in the 2σ disc of the largest time (95% of the kernel)
    coverage: float = 0.0
    # the kernel set up to estimate, which the filter then uses
    kernel: engine.HeatKernel | None = field(default=None, repr=False, compare=False)
    # the length t_unit="edge" squares (engine.length_unit), and the mean edge length
    h: float = 0.0
    mean_edge: float = 0.0
    # the share of a core this process got while it loaded and set up (CPU time over wall
    # time): ``seconds`` is divided by it, so a loaded machine's estimate is a loaded one
    cpu_share: float = 1.0

    def describe(self) -> str:
        loaded = f" (this process gets {100 * self.cpu_share:.0f}% of a core now)" \
            if self.cpu_share < LOADED_SHARE else ""
        if not self.support:
            return f"{self.vertices} vertices by whole-signal diffusion: roughly " \
                   f"{self.seconds:.0f} s{loaded}"
        text = (f"about {self.support:.0f} kernel entries per vertex over {self.vertices} "
                f"vertices ({self.method}): roughly {self.seconds:.0f} s{loaded}")
        if self.seconds > 60:
            text += "; the Laguerre variant or a smaller t is faster"
        return text


def _channels(mesh: pymeshlab.Mesh, signal: str, centered: bool) -> int:
    count = {"normals": 3, "fusion": 4}.get(signal, 1)
    return count + int(centered)


def estimate(ms: pymeshlab.MeshSet, params: RunParams, *, workers: Workers = None
             ) -> Estimate:
    """What a run will cost, from the kernel's own set-up (Laplacian, merged nodes, spectral
    bound), which the returned estimate keeps for the filter to use.

    Kernel rows: the support cut at ``tol`` (the nodes within the kernel's support radius
    at the mesh's mean density, per time), the method ``auto`` picks and its Chebyshev
    degree; then the harmonic products per entry, time, order and channel. Whole-signal
    diffusion (the Laguerre variant, MHW): the diffusion's degree times the operator's
    entries times the diffused columns (monomials up to ``k`` times channels).
    """
    mesh = ms.current_mesh()
    n = mesh.vertex_number()
    workers = workers or engine.default_workers()
    processes = worker_count(workers)
    vertices = mesh.vertex_matrix()
    faces = mesh.face_matrix() if mesh.face_number() else None
    h, edge = engine.length_scales(vertices, faces)
    scale = h**2 if params.t_unit == "edge" else 1.0
    kernel = engine.HeatKernel(vertices, faces, kind=params.laplacian, method=params.method,
                               tol=params.tol, workers=workers)
    times = np.asarray(params.t, dtype=float) * scale
    channels = _channels(mesh, params.signal or "normals", params.centered)
    area = float(kernel.node_mass.sum())
    # the disc of radius 2σ = 2 sqrt(2 t) holds 95% of a Gaussian kernel's weight
    coverage = float(min(1.0, 8 * np.pi * times.max() * kernel.length_scale / max(area, 1e-300)))
    cloud = CLOUD_SETUP_PER_POINT * n if faces is None else 0.0
    if params.filter == "mhw" or params.variant == "laguerre":
        order = 0 if params.filter == "mhw" else params.k
        fields = (order + 1) * (order + 2) * (order + 3) // 6
        steps = engine.chebyshev_degree(times, kernel.bound, 1e-12)
        robust = 0.0 if kernel.kind != "robust" else \
            (ROBUST_SETUP_PER_VERTEX if faces is not None else CLOUD_ROBUST_PER_POINT) * n
        seconds = SECONDS_PER_DIFFUSION * kernel.S.nnz * fields * channels * steps \
            + DIFFUSION_SETUP_PER_VERTEX * n + robust + cloud
        return Estimate(n, 0.0, seconds, "diffusion", steps, coverage, kernel, h, edge)
    radius2 = np.array([kernel.support_radius(float(t)) ** 2 for t in times])
    supports = np.minimum(float(n), np.pi * radius2 * n / max(area, 1e-300))
    degree = kernel.degree(times)
    method = kernel.choose_method(times)
    entries = n * float(supports.max())
    if method == "rational":
        rows = SECONDS_PER_RATIONAL * entries * len(times)
    else:
        rows = SECONDS_PER_STEP * entries * degree * (1 + 0.3 * (len(times) - 1))
    products = SECONDS_PER_PRODUCT * n * float(supports.sum()) * channels * (1 + params.k)
    seconds = (rows + products) / processes + SECONDS_PER_VERTEX * n + cloud
    return Estimate(n, float(supports.max()), seconds, method, degree, coverage, kernel, h,
                    edge)


@dataclass
class Prepared:
    """A mesh loaded, cleaned and estimated, before the filter: what :func:`run` and the
    service's ``/v1/estimate`` share."""

    ms: pymeshlab.MeshSet
    cleaning: list[dict[str, Any]]
    signal: str
    cost: Estimate
    # what the user should know: the texture warnings, then a wide kernel
    notes: list[str]
    # the reasons of the texture warnings ("texture 'x.jpg' (named by m.mtl) is not beside …")
    textures: list[str]
    # each note's warning class (LoadWarning or TextureWarning from reading, else MahfWarning)
    kinds: list[type[Warning]] = field(default_factory=list)


@contextlib.contextmanager
def heartbeat(report: Stage, stage: str, expected: float, every: float | None = None
              ) -> Iterator[None]:
    """Tell ``report`` the stage's progress every ``every`` seconds (default
    :data:`HEARTBEAT_S`) while the block runs (pymeshlab's readers and filters release the
    GIL, so a thread can speak while they work): ``elapsed / expected``, at most 0.95 until
    the block ends."""
    done = threading.Event()
    started = time.monotonic()
    every = HEARTBEAT_S if every is None else every

    def beat() -> None:
        while not done.wait(every):
            report(stage, min(0.95, (time.monotonic() - started) / max(expected, 1e-3)))

    thread = threading.Thread(target=beat, name=f"mahf-{stage}", daemon=True)
    report(stage, 0.0)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


def prepare(input_path: str | Path, params: RunParams, *, stage: Stage | None = None,
            workers: Workers = None, checked: bool = False) -> Prepared:
    """Load (texture warnings collected, not shown), clean, choose the signal and estimate
    the cost; see :func:`run`. ``checked``: the input was already checked (the service's
    uploads), :func:`~pymeshlab_filters.io.check_input` is not run again."""
    report = stage or (lambda name, fraction: None)
    size = Path(input_path).stat().st_size if Path(input_path).is_file() else 0
    cpu_started, wall_started = time.process_time(), time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, \
            heartbeat(report, "load", size / LOAD_BYTES_PER_SECOND):
        warnings.simplefilter("always", LoadWarning)
        ms = load_mesh(input_path, check=not checked)
    found = [w.message for w in caught if issubclass(w.category, LoadWarning)]
    with heartbeat(report, "clean", CLEAN_SECONDS_PER_VERTEX *
                   ms.current_mesh().vertex_number()):
        cleaning = preprocess(ms, min_component_faces=params.min_component_faces,
                              repair_non_manifold=params.repair_non_manifold)
    signal = params.signal or default_signal(ms.current_mesh())
    cost = estimate(ms, params.model_copy(update={"signal": signal}), workers=workers)
    # a loaded machine: the set-up got this share of a core, and so will the filter
    share = cpu_share(time.process_time() - cpu_started, time.perf_counter() - wall_started)
    cost = dataclasses.replace(cost, seconds=cost.seconds / share, cpu_share=share)
    notes = [str(message) for message in found]
    if params.t_unit == "edge" and cost.h < cost.mean_edge:
        notes.append(f"long edges: the mean edge ({cost.mean_edge:.4g}) is "
                     f"{cost.mean_edge / cost.h:.1f} times the vertices' spacing, so t is in "
                     f"units of the spacing, h = {cost.h:.4g}, as on the same samples well "
                     "triangulated")
    if ms.current_mesh().face_number() == 0:
        defaults = RunParams()
        unused = [f"--{name.replace('_', '-')}" for name in ("min_component_faces",
                                                              "repair_non_manifold")
                  if getattr(params, name) != getattr(defaults, name)]
        if unused:
            notes.append(f"{' and '.join(unused)} act on a mesh's faces: a point cloud has "
                         "none, so they change nothing here")
    if cost.coverage > WIDE_KERNEL:
        notes.append(f"t = {max(params.t):g}{' h²' if params.t_unit == 'edge' else ''}: the "
                     f"kernel's 2σ disc covers about {100 * cost.coverage:.0f}% of the "
                     "surface, so R² describes the whole shape more than its local "
                     "variation; a smaller t is local")
    kinds = [type(message) for message in found]
    kinds += [MahfWarning] * (len(notes) - len(kinds))
    return Prepared(ms, cleaning, signal, cost, notes,
                    [message.reason for message in found if isinstance(message, TextureWarning)],
                    kinds)


def run(input_path: str | Path, output_path: str | Path, params: RunParams, *,
        stage: Stage | None = None, budget: Callable[[Estimate], None] | None = None,
        workers: Workers = None, checked: bool = False
        ) -> tuple[pymeshlab.MeshSet, dict[str, Any]]:
    """Load, clean, compute normals, filter and save; returns the MeshSet and the figures.

    ``stage(name, fraction)`` is told the progress: a stage name from :data:`STAGES` and the
    fraction of it done. ``budget(estimate)`` is shown the :class:`Estimate` before the
    filter runs, and may refuse it by raising. ``workers``: processes, or a Dask cluster's
    ``distributed.Client``, for the kernel's patches (default: the cores this process may
    use).
    """
    report = stage or (lambda name, fraction: None)
    started = time.perf_counter()
    ready = prepare(input_path, params, stage=report, workers=workers, checked=checked)
    ms, cost, signal, notes, textures = (ready.ms, ready.cost, ready.signal, ready.notes,
                                         ready.textures)
    for note, kind in zip(notes, ready.kinds, strict=True):
        # the note is the warning's whole text already (a TextureWarning adds no consequence)
        warnings.warn(kind(note, "") if issubclass(kind, TextureWarning) else kind(note),
                      stacklevel=2)
    if budget is not None:
        budget(cost)
    found = None
    if params.features:  # first: the filter after it sets the quality to its R²
        found = compute_selection_by_mahf_features_per_vertex(
            ms, laplacian=params.laplacian, method=params.method, tol=params.tol,
            workers=workers, kernel=cost.kernel)
    report("filter", 0.0)
    function = compute_scalar_by_mhw_per_vertex if params.filter == "mhw" else \
        compute_scalar_by_mahf_per_vertex
    accepted = inspect.signature(function).parameters
    # every parameter the filter takes, by the name it has in RunParams
    keywords = {name: value for name, value in params.model_dump().items() if name in accepted}
    keywords.update(signal=signal, progress=lambda done, total: report("filter", done / total))
    if "workers" in accepted:
        keywords["workers"] = workers
    keywords["kernel"] = cost.kernel  # set up once, for the estimate
    try:
        figures = function(ms, **keywords)
    except ValueError:
        if textures and signal in ("luminance", "fusion"):  # say why there is no texture
            raise ValueError(f"signal {signal!r} needs the mesh's texture: {textures[0]}"
                             ) from None
        raise
    report("save", 0.0)
    if found is not None:
        figures["attributes"] = sorted([*figures["attributes"], *found["attributes"]])
        lines = lines_path(output_path)
        save_lines(lines, ms.current_mesh().vertex_matrix(), found["lines"])
        figures.update(features=found["features"], feature_lines=len(found["lines"]),
                       lines_file=lines.name, lines=found["lines"])
    save_result(ms, output_path, figures["attributes"], colors=params.colors)
    report("save", 1.0)
    figures["cleaning"] = ready.cleaning
    figures["estimate"] = {"support": cost.support, "seconds": cost.seconds,
                           "cpu_share": cost.cpu_share}
    figures["faces"] = ms.current_mesh().face_number()
    figures["warnings"] = notes
    figures["textures"] = [name for name in ms.current_mesh().textures() if name != PLACEHOLDER]
    figures["total_seconds"] = time.perf_counter() - started
    return ms, figures
