"""``mahf [INPUT ...]``: filter meshes to PLY/OBJ/GLB and a picture, one or a batch."""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from mahf.formats import OUTPUT_SUFFIXES
from mahf.params import RunParams
from mahf.results import RunResult

from .cli_options import ProgressBar, executor, inputs, run_params
from .outputs import (
    UsageError,
    check_output_kinds,
    check_writes,
    render_features,
    textures_written,
)
from .pipeline import lines_path, run
from .render import render
from .samples import bundled_mesh


def title_of(source: Path, result: RunResult, params: RunParams) -> str:
    """A picture's title: the file, filter, signal, order, scales in the user's unit and
    their σ = sqrt(2 t) in the mesh's units, and the variant and centring when set."""
    unit = " h²" if params.t_unit == "edge" else ""
    scales = ", ".join(f"{t:g}" for t in params.t)
    sigma = ", ".join(f"{s:.3g}" for s in result.sigma)
    what = "MAHF R²" if result.filter == "mahf" else "MHW w²"
    parts = [f"{source.name}: {what} of {result.signal}"]
    if result.filter == "mahf":
        parts.append(f"k = {result.k}")
    parts.append(f"t = {scales}{unit} (σ = {sigma})")
    if result.filter == "mahf" and params.variant != "paper":
        parts.append(f"{params.variant} variant")
    if result.filter == "mahf" and params.centered:
        parts.append("centered")
    return ", ".join(parts)


def scale_text(result: RunResult, number: int, t_unit: str) -> str:
    """Scale ``number`` of a run in the user's unit and the mesh's: ``t = 10 h² = 1.536
    (σ = 1.753)``, or ``t = 1.536 (σ = 1.753)`` for ``--t-unit absolute``."""
    t, sigma = result.t[number], result.sigma[number]
    if t_unit == "edge":
        return f"t = {result.t_edge[number]:.4g} h² = {t:.4g} (σ = {sigma:.4g})"
    return f"t = {t:.4g} (σ = {sigma:.4g})"


def scale_values(mesh, result: RunResult, params: RunParams) -> list[tuple[Any, str]]:
    """The per-scale R² (or w²) of the scales after the first, with their titles."""
    from .filters import _label

    kind = "r2" if result.filter == "mahf" else "w2"
    prefix = "mahf" if result.filter == "mahf" else "mhw"
    out = []
    for number in range(1, len(params.t)):
        name = f"{prefix}_{kind}_{_label(float(params.t[number]))}"
        out.append((mesh.vertex_custom_scalar_attribute_array(name),
                    scale_text(result, number, params.t_unit)))
    return out


def filter_one(source: Path, output: Path, picture: Path | None, params: RunParams,
               args: argparse.Namespace, progress: ProgressBar, workers: Any) -> RunResult:
    """One input: run, save, render (a panel per scale, and the labels with ``--features``);
    returns the result (with the features' picture)."""
    def show(cost) -> None:
        progress.expected = cost.seconds
        if not args.quiet and cost.seconds > 5:
            progress.write(f"mahf: {cost.describe()}")

    ms, result = run(source, output, params, stage=progress, budget=show, workers=workers)
    if picture is not None:
        progress("save", 0.5)
        mesh = ms.current_mesh()
        faces = mesh.face_matrix() if mesh.face_number() else None
        first = [(mesh.vertex_scalar_array(), scale_text(result, 0, params.t_unit))]
        panels = first[1:] + scale_values(mesh, result, params)
        lines = None if result.lines is None else [np.asarray(line) for line in result.lines]
        render(mesh.vertex_matrix(), faces, first[0][0], picture,
               title=title_of(source, result, params),
               label="R²" if result.filter == "mahf" else "w²", view=args.view,
               normals=mesh.vertex_normal_matrix(),
               panels=panels or None, panel_title=first[0][1])
        if lines is not None:
            features = picture.with_name(picture.stem + "_features.png")
            render_features(mesh, lines, features, f"{source.name}: ", args.view,
                            result.decided_by or "response")
            result = result.model_copy(update={"features_png": features.name})
    return result


def summary(source: Path, result: RunResult, t_unit: str = "edge") -> str:
    """The run's one line: filter, signal, vertices, the scales in both units, the method,
    the normals' source, the features' counts, the seconds."""
    scales = "; ".join(scale_text(result, n, t_unit) for n in range(len(result.t)))
    normals = [c.step for c in result.cleaning if "normals" in c.step]
    parts = [f"{result.filter} of {result.signal} on {source.name}: "
             f"{result.vertices} vertices, {scales}"]
    if result.method:
        parts.append(f"method {result.method}")
    if normals:
        parts.append(normals[-1])
    if result.features is not None:
        parts.append(f"{result.features} feature vertices, {result.feature_lines} lines")
    return ", ".join(parts) + f", {result.total_seconds:.1f} s"


def filter_command(args: argparse.Namespace) -> int:
    try:
        params = run_params(args)
    except ValidationError as error:
        first = error.errors()[0]
        flag = "--" + str(first["loc"][0]).replace("_", "-")
        print(f"mahf: error: {flag}: {first['msg']}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"mahf: error: --workers must be at least 1, got {args.workers}", file=sys.stderr)
        return 2
    if args.workers is not None and args.scheduler:   # a usage error, before any input is read
        try:
            executor(args)
        except ValueError as error:
            raise UsageError(str(error)) from None
    sources = inputs(args.input) if args.input else [bundled_mesh()]
    batch = len(sources) > 1 or any(Path(p).is_dir() or (glob.has_magic(p) and not
                                                          Path(p).exists())
                                    for p in args.input)
    suffix = "." + (args.format or "ply")
    if batch:
        if args.png:
            print("mahf: error: --png names one picture; with several inputs the pictures "
                  "are named after the outputs", file=sys.stderr)
            return 2
        folder = Path(args.output) if args.output else Path.cwd()
        if folder.suffix.lower() in OUTPUT_SUFFIXES and not folder.is_dir():
            print(f"mahf: error: -o {folder} is a file; with several inputs it names a "
                  "folder", file=sys.stderr)
            return 2
        folder.mkdir(parents=True, exist_ok=True)
        return batch_command(sources, folder, suffix, params, args, executor(args))
    source = sources[0]
    if args.output and (Path(args.output).is_dir() or args.output.endswith(("/", os.sep))):
        Path(args.output).mkdir(parents=True, exist_ok=True)
        output = Path(args.output) / f"{source.stem}_mahf{suffix}"
    else:
        output = Path(args.output) if args.output else Path.cwd() / f"{source.stem}_mahf{suffix}"
    picture = None if args.no_png else (Path(args.png) if args.png else
                                        output.with_suffix(".png"))
    # everything the run will write, checked before the mesh is read
    check_output_kinds(output, picture)

    written = [output, *([picture] if picture else []),
               *([lines_path(output)] if params.features else []),
               *([] if output.suffix.lower() == ".glb" else
                 textures_written(source, output.parent))]
    check_writes(source, written, args.force)
    output.parent.mkdir(parents=True, exist_ok=True)
    workers = executor(args)
    progress = ProgressBar(not args.quiet, sys.stderr.isatty())
    try:
        result = filter_one(source, output, picture, params, args, progress, workers)
    finally:
        progress.close()
    if args.json:
        print(json.dumps({**result.report(), "output": str(output),
                          "png": str(picture) if picture else None}, indent=2))
        return 0
    if not args.quiet:
        print(summary(source, result, params.t_unit))
    print(output)
    if result.lines_file:
        print(output.parent / result.lines_file)
    for texture in written_textures(output, result):
        print(texture)
    if picture:
        print(picture)
        if result.features_png:
            print(picture.with_name(result.features_png))
    return 0


def written_textures(output: Path, result: RunResult) -> list[Path]:
    """The texture images saved beside an output (PLY and OBJ keep the texture)."""
    if output.suffix.lower() == ".glb":
        return []
    return [output.parent / name for name in result.textures
            if (output.parent / name).is_file()]


def batch_command(sources: list[Path], folder: Path, suffix: str, params: RunParams,
                  args: argparse.Namespace, workers: Any) -> int:
    """Filter every input into ``folder``, going on past failures; print a table (file,
    vertices, seconds, status) and return 1 if any failed."""
    rows: list[tuple[str, str, str, str]] = []
    used: set[str] = set()
    results = []
    for number, source in enumerate(sources, start=1):
        # a.obj and a.stl give a_mahf and a_stl_mahf
        name, copy = f"{source.stem}_mahf", 1
        while name.lower() in used:
            copy += 1
            name = f"{source.stem}_{source.suffix[1:].lower()}_mahf" + \
                (f"_{copy - 1}" if copy > 2 else "")
        used.add(name.lower())
        output = folder / f"{name}{suffix}"
        picture = None if args.no_png else output.with_suffix(".png")
        if not args.quiet:
            print(f"mahf: [{number}/{len(sources)}] {source}", file=sys.stderr, flush=True)
        progress = ProgressBar(not args.quiet, sys.stderr.isatty())
        started = time.perf_counter()
        try:
            check_writes(source, [output, *([picture] if picture else []),
                                  *([lines_path(output)] if params.features else []),
                                  *([] if suffix == ".glb" else
                                    textures_written(source, folder))], args.force)
            result = filter_one(source, output, picture, params, args, progress, workers)
        except KeyboardInterrupt:
            raise
        except Exception as error:  # one bad file does not stop the batch
            reason = str(error) if isinstance(error, (ValueError, OSError)) else \
                f"internal error ({type(error).__name__}): {error}"
            # the row names the file already: a reason that starts with its name drops it
            reason = reason.removeprefix(f"{source.name}: ")
            progress.close()
            print(f"mahf: error: {source}: {reason}", file=sys.stderr)
            rows.append((str(source), "", f"{time.perf_counter() - started:.1f}",
                         f"failed: {reason}"))
            results.append({"input": str(source), "error": reason})
            continue
        progress.close()
        rows.append((str(source), str(result.vertices), f"{result.total_seconds:.1f}",
                     f"ok: {output}"))
        results.append({**result.report(), "input": str(source), "output": str(output),
                        "png": str(picture) if picture else None})
    failed = sum(row[3].startswith("failed") for row in rows)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        header = ("file", "vertices", "seconds", "status")
        widths = [max(len(r[c]) for r in [header, *rows]) for c in range(3)]
        for row in [header, *rows]:
            print("  ".join([row[0].ljust(widths[0]), row[1].rjust(widths[1]),
                             row[2].rjust(widths[2]), row[3]]).rstrip())
        print(f"{len(rows) - failed} of {len(rows)} done"
              + (f", {failed} failed" if failed else ""))
    return 1 if failed else 0
