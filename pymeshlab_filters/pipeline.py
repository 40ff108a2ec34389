"""One run of the product: load, clean, normals, filter, save — shared by the CLI and service."""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pymeshlab

from mahf.choices import FEATURE_T
from mahf.params import RunParams
from mahf.results import RunResult

from .cleaning import preprocess
from .colors import has_colors
from .engine.parallel import Workers
from .filters import apply_features, apply_mahf, apply_mhw
from .io import PLACEHOLDER, load_mesh
from .notes import LoadWarning, TextureWarning
from .plan import Estimate, Plan, cpu_share, resolve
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


@dataclass
class Prepared:
    """A mesh loaded, cleaned and estimated, before the filter: what :func:`run` and the
    service's ``/v1/estimate`` share."""

    ms: pymeshlab.MeshSet
    cleaning: list[dict[str, Any]]
    signal: str
    plan: Plan
    # what the user should know: the texture warnings, then a wide kernel
    notes: list[str]
    # the reasons of the texture warnings ("texture 'x.jpg' (named by m.mtl) is not beside …")
    textures: list[str]
    # each note's warning class (LoadWarning or TextureWarning from reading, else MahfWarning)
    kinds: list[type[Warning]] = field(default_factory=list)

    @property
    def cost(self) -> Estimate:
        """The plan's estimate."""
        return self.plan.cost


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
    plan = resolve(ms, params.model_copy(update={"signal": signal}), workers=workers)
    # a loaded machine: the set-up got this share of a core, and so will the filter
    share = cpu_share(time.process_time() - cpu_started, time.perf_counter() - wall_started)
    cost = dataclasses.replace(plan.cost, seconds=plan.cost.seconds / share, cpu_share=share)
    plan = dataclasses.replace(plan, cost=cost)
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
    return Prepared(ms, cleaning, signal, plan, notes,
                    [message.reason for message in found if isinstance(message, TextureWarning)],
                    kinds)


def run(input_path: str | Path, output_path: str | Path, params: RunParams, *,
        stage: Stage | None = None, budget: Callable[[Estimate], None] | None = None,
        workers: Workers = None, checked: bool = False
        ) -> tuple[pymeshlab.MeshSet, RunResult]:
    """Load, clean, compute normals, filter and save; returns the MeshSet and the result.

    ``stage(name, fraction)`` is told the progress: a stage name from :data:`STAGES` and the
    fraction of it done. ``budget(estimate)`` is shown the :class:`Estimate` before the
    filter runs, and may refuse it by raising. ``workers``: processes, or a Dask cluster's
    ``distributed.Client``, for the kernel's patches (default: the cores this process may
    use). The run's :class:`~pymeshlab_filters.plan.Plan` is resolved once, in
    :func:`prepare`, and its kernel serves the features and the filter.
    """
    report = stage or (lambda name, fraction: None)
    started = time.perf_counter()
    ready = prepare(input_path, params, stage=report, workers=workers, checked=checked)
    ms, plan, signal, notes, textures = (ready.ms, ready.plan, ready.signal, ready.notes,
                                         ready.textures)
    for note, kind in zip(notes, ready.kinds, strict=True):
        # the note is the warning's whole text already (a TextureWarning adds no consequence)
        warnings.warn(kind(note, "") if issubclass(kind, TextureWarning) else kind(note),
                      stacklevel=2)
    if budget is not None:
        budget(plan.cost)
    found = None
    if params.features:  # first: the filter after it sets the quality to its R²
        found = apply_features(ms, plan.scales.in_edges(FEATURE_T), plan.kernel)
    report("filter", 0.0)

    def progress(done: int, total: int) -> None:
        report("filter", done / total)

    try:
        if params.filter == "mhw":
            figures = apply_mhw(ms, plan.scales, plan.kernel, signal=signal, beta=params.beta,
                                progress=progress)
        else:
            figures = apply_mahf(ms, plan.scales, plan.kernel, signal=signal, k=params.k,
                                 beta=params.beta, variant=params.variant,
                                 centered=params.centered, progress=progress)
    except ValueError:
        if textures and signal in ("luminance", "fusion"):  # say why there is no texture
            raise ValueError(f"signal {signal!r} needs the mesh's texture: {textures[0]}"
                             ) from None
        raise
    report("save", 0.0)
    extra: dict[str, Any] = {}
    if found is not None:
        figures["attributes"] = sorted([*figures["attributes"], *found["attributes"]])
        lines = lines_path(output_path)
        save_lines(lines, ms.current_mesh().vertex_matrix(), found["lines"])
        extra = {"features": found["features"], "feature_lines": len(found["lines"]),
                 "lines_file": lines.name, "lines": found["lines"],
                 "decided_by": found["decided_by"]}
    save_result(ms, output_path, figures["attributes"], colors=params.colors)
    report("save", 1.0)
    cost = plan.cost
    return ms, RunResult(
        **figures, **extra, cleaning=ready.cleaning,
        estimate={"support": cost.support, "seconds": cost.seconds, "cpu_share": cost.cpu_share},
        faces=ms.current_mesh().face_number(), warnings=notes,
        textures=[name for name in ms.current_mesh().textures() if name != PLACEHOLDER],
        total_seconds=time.perf_counter() - started)
