"""The ``mahf`` command: filter a mesh (by default pymeshlab's textured bunny) to PLY and PNG."""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import numpy as np
from pydantic import ValidationError

from mahf.formats import CLOUD_SUFFIXES, INPUT_SUFFIXES, MESH_SUFFIXES, OUTPUT_SUFFIXES
from mahf.params import RunParams

from .outputs import (
    Parser,
    UsageError,
    check_output_kinds,
    check_writes,
    render_features,
    textures_written,
)
from .pipeline import run
from .render import VIEWS, render
from .samples import DEFAULT_MESH, bundled_mesh


def add_run_options(p: argparse.ArgumentParser) -> None:
    """One option per field of :class:`mahf.params.RunParams`: its name with dashes, its
    type, choices, default and description (the model is the only definition)."""
    for name, info in RunParams.model_fields.items():
        flag = "--" + name.replace("_", "-")
        kind, default = info.annotation, info.default
        text = info.description or ""
        if get_origin(kind) is Literal:
            p.add_argument(flag, choices=get_args(kind), default=default,
                           help=f"{text} (default {default})")
        elif kind is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                           help=text)
        elif get_origin(kind) is list:
            p.add_argument(flag, type=float, nargs="+", default=default, metavar="T",
                           help=f"{text} (default {' '.join(f'{v:g}' for v in default)})")
        elif kind in (int, float):
            p.add_argument(flag, type=kind, default=default,
                           help=f"{text} (default {default:g})")
        else:
            p.add_argument(flag, default=default, help=text)


def run_params(args: argparse.Namespace) -> RunParams:
    """The parsed options as :class:`RunParams` (pydantic checks every limit)."""
    return RunParams(**{name: getattr(args, name) for name in RunParams.model_fields})


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="mahf",
        description="Multiscale Anisotropic Harmonic Filters: colour a mesh by R² = |r|², "
                    "the strength of the variation of a signal (normals: shape edges; "
                    "luminance: texture edges). With no INPUT, pymeshlab's textured bunny. "
                    "'mahf figures OUTDIR' reproduces the paper's figures; 'mahf features "
                    "INPUT' labels sharp features and traces their lines.")
    p.add_argument("input", nargs="*",
                   help=f"meshes ({', '.join(MESH_SUFFIXES)}) or point clouds "
                        f"({', '.join(CLOUD_SUFFIXES)}), folders of them or glob patterns; "
                        f"several go on past a failing one and end with a table (default: "
                        f"pymeshlab's {DEFAULT_MESH})")
    p.add_argument("-o", "--output",
                   help="output file (.ply: quality + attributes; .obj: texture + vertex "
                        "colours; .glb: glTF binary for three.js, Blender, model-viewer), or "
                        "a folder (several inputs); default <name>_mahf.<format> in the "
                        "working directory")
    p.add_argument("--format", choices=[s[1:] for s in OUTPUT_SUFFIXES], default=None,
                   help="output format when -o is a folder or absent (default ply)")
    add_run_options(p)
    p.add_argument("--png", help="picture path (one input; default: the output's name with "
                                 ".png)")
    p.add_argument("--no-png", action="store_true", help="do not render a picture")
    p.add_argument("--view", choices=tuple(VIEWS), default="auto",
                   help="picture view (default auto: along the shape's thinnest axis)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes for the kernel (default: the cores this process may use)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the kernel's patches on the Dask cluster whose scheduler is at "
                        "ADDRESS (tcp://host:8786; needs the 'dask' extra)")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing output files (never the input's own files)")
    return p


class ProgressBar:
    """Stage progress on stderr: a tqdm bar on a terminal, else a line every
    :data:`LINE_SECONDS` (for logs and CI); nothing when quiet."""

    LINE_SECONDS = 10.0
    # the filter's projected seconds, past this many times the estimate, are said again, once
    # a fifth of it and REESTIMATE_AFTER seconds are done (a start is no evidence)
    REESTIMATE = 1.5
    REESTIMATE_AFTER = 5.0

    def __init__(self, enabled: bool, terminal: bool = True, clock=time.monotonic) -> None:
        self.bar = None
        self.enabled = enabled
        self.lines = enabled and not terminal
        self.clock = clock
        self.started = self.last = clock()
        # the estimate of the filter (seconds) and when the filter started: its projection
        # from the fraction done is compared with it as the run goes
        self.expected: float | None = None
        self.filter_started: float | None = None
        if enabled and terminal:
            from tqdm import tqdm

            self.bar = tqdm(total=100, file=sys.stderr, leave=False, unit="%",
                            bar_format="{desc:<8} {bar} {percentage:3.0f}% {elapsed}<{remaining}")
        self.weights = {"load": (0, 5), "clean": (5, 10), "filter": (10, 92), "save": (92, 100)}

    def reestimate(self, fraction: float) -> str | None:
        """The filter's new expected seconds in words, once its projection from the fraction
        done (at least a fifth, and :data:`REESTIMATE_AFTER` seconds) passes
        :data:`REESTIMATE` times the last estimate (a machine that became busier after the run
        started); None while it keeps to it."""
        if self.expected is None or self.filter_started is None or fraction < 0.2:
            return None
        elapsed = self.clock() - self.filter_started
        if elapsed < self.REESTIMATE_AFTER:
            return None
        projected = elapsed / fraction
        if projected <= self.REESTIMATE * self.expected:
            return None
        self.expected = projected
        return (f"mahf: the filter now expects about {projected:.0f} s in all "
                f"({100 * fraction:.0f}% done): the machine is busier than when it started")

    def __call__(self, stage: str, fraction: float) -> None:
        if stage == "filter":
            if self.filter_started is None:
                self.filter_started = self.clock()
            note = self.reestimate(fraction)
            if note and self.enabled:
                self.write(note)
        if self.lines:
            now = self.clock()
            if now - self.last >= self.LINE_SECONDS:
                self.last = now
                print(f"mahf: {stage} {100 * min(max(fraction, 0.0), 1.0):.0f}% "
                      f"({now - self.started:.0f} s)", file=sys.stderr, flush=True)
            return
        if self.bar is None:
            return
        low, high = self.weights.get(stage, (0, 100))
        self.bar.set_description_str(stage)
        self.bar.n = int(low + (high - low) * min(max(fraction, 0.0), 1.0))
        self.bar.refresh()

    def write(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def inputs(patterns: list[str]) -> list[Path]:
    """The files the command's INPUT arguments name: files as given, the meshes and point
    clouds directly in a folder (sorted), the matches of a glob pattern; no file twice.

    Raises
    ------
    FileNotFoundError
        For a name that is no file or folder and matches nothing.
    ValueError
        For a folder or pattern with no mesh in it.
    """
    found: list[Path] = []
    for pattern in patterns:
        path = Path(pattern)
        if path.is_dir():
            listed = sorted(p for p in path.iterdir()
                            if p.is_file() and p.suffix.lower() in INPUT_SUFFIXES)
            if not listed:
                raise ValueError(f"{path} is a folder with no mesh or point cloud in it")
            found += listed
        elif path.exists() or not glob.has_magic(pattern):
            if not path.exists():
                raise FileNotFoundError(f"no such file: {pattern}")
            found.append(path)
        else:
            matches = sorted(Path(p) for p in glob.glob(pattern, recursive=True)
                             if Path(p).is_file() and Path(p).suffix.lower() in INPUT_SUFFIXES)
            if not matches:
                raise FileNotFoundError(f"no mesh or point cloud matches {pattern}")
            found += matches
    unique: dict[Path, Path] = {}
    for path in found:
        unique.setdefault(path.resolve(), path)
    return list(unique.values())


def executor(args: argparse.Namespace) -> Any:
    """``--workers N`` processes, or the client of the ``--scheduler`` cluster."""
    if getattr(args, "scheduler", None):
        if args.workers is not None:
            raise ValueError("--workers and --scheduler exclude each other: a cluster has its "
                             "own workers")
        from .engine.parallel import cluster

        return cluster(args.scheduler)
    return args.workers


def title_of(source: Path, figures: dict, params: RunParams) -> str:
    """A picture's title: the file, filter, signal, order, scales in the user's unit and
    their σ = sqrt(2 t) in the mesh's units, and the variant and centring when set."""
    unit = " h²" if params.t_unit == "edge" else ""
    scales = ", ".join(f"{t:g}" for t in params.t)
    sigma = ", ".join(f"{s:.3g}" for s in figures["sigma"])
    what = "MAHF R²" if figures["filter"] == "mahf" else "MHW w²"
    parts = [f"{source.name}: {what} of {figures['signal']}"]
    if figures["filter"] == "mahf":
        parts.append(f"k = {figures['k']}")
    parts.append(f"t = {scales}{unit} (σ = {sigma})")
    if figures["filter"] == "mahf" and params.variant != "paper":
        parts.append(f"{params.variant} variant")
    if figures["filter"] == "mahf" and params.centered:
        parts.append("centered")
    return ", ".join(parts)


def scale_text(figures: dict, number: int, t_unit: str) -> str:
    """Scale ``number`` of a run in the user's unit and the mesh's: ``t = 10 h² = 1.536
    (σ = 1.753)``, or ``t = 1.536 (σ = 1.753)`` for ``--t-unit absolute``."""
    t, sigma = figures["t"][number], figures["sigma"][number]
    if t_unit == "edge":
        return f"t = {figures['t_edge'][number]:.4g} h² = {t:.4g} (σ = {sigma:.4g})"
    return f"t = {t:.4g} (σ = {sigma:.4g})"


def scale_values(mesh, figures: dict, params: RunParams) -> list[tuple[Any, str]]:
    """The per-scale R² (or w²) of the scales after the first, with their titles."""
    from .filters import _label

    kind = "r2" if figures["filter"] == "mahf" else "w2"
    prefix = "mahf" if figures["filter"] == "mahf" else "mhw"
    out = []
    for number in range(1, len(params.t)):
        name = f"{prefix}_{kind}_{_label(float(params.t[number]))}"
        out.append((mesh.vertex_custom_scalar_attribute_array(name),
                    scale_text(figures, number, params.t_unit)))
    return out


def filter_one(source: Path, output: Path, picture: Path | None, params: RunParams,
               args: argparse.Namespace, progress: ProgressBar, workers: Any) -> dict:
    """One input: run, save, render (a panel per scale, and the labels with ``--features``);
    returns the figures."""
    def show(cost) -> None:
        progress.expected = cost.seconds
        if not args.quiet and cost.seconds > 5:
            progress.write(f"mahf: {cost.describe()}")

    ms, figures = run(source, output, params, stage=progress, budget=show, workers=workers)
    if picture is not None:
        progress("save", 0.5)
        mesh = ms.current_mesh()
        faces = mesh.face_matrix() if mesh.face_number() else None
        first = [(mesh.vertex_scalar_array(), scale_text(figures, 0, params.t_unit))]
        panels = first[1:] + scale_values(mesh, figures, params)
        lines = [np.asarray(line) for line in figures["lines"]] if "lines" in figures else None
        render(mesh.vertex_matrix(), faces, first[0][0], picture,
               title=title_of(source, figures, params),
               label="R²" if figures["filter"] == "mahf" else "w²", view=args.view,
               normals=mesh.vertex_normal_matrix(),
               panels=panels or None, panel_title=first[0][1])
        if lines is not None:
            features = picture.with_name(picture.stem + "_features.png")
            render_features(mesh, lines, features, f"{source.name}: ", args.view,
                            figures.get("decided_by", "response"))
            figures["features_png"] = features.name
    figures.pop("lines", None)   # in the lines file; too long for the report
    return figures


def summary(source: Path, figures: dict, t_unit: str = "edge") -> str:
    """The run's one line: filter, signal, vertices, the scales in both units, the method,
    the normals' source, the features' counts, the seconds."""
    scales = "; ".join(scale_text(figures, n, t_unit) for n in range(len(figures["t"])))
    normals = [c["step"] for c in figures.get("cleaning", []) if "normals" in c["step"]]
    parts = [f"{figures['filter']} of {figures['signal']} on {source.name}: "
             f"{figures['vertices']} vertices, {scales}"]
    if figures.get("method"):
        parts.append(f"method {figures['method']}")
    if normals:
        parts.append(normals[-1])
    if "features" in figures:
        parts.append(f"{figures['features']} feature vertices, {figures['feature_lines']} "
                     "lines")
    return ", ".join(parts) + f", {figures['total_seconds']:.1f} s"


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
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers and --scheduler exclude each other: a cluster has its own "
                         "workers")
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
    from .pipeline import lines_path

    written = [output, *([picture] if picture else []),
               *([lines_path(output)] if params.features else []),
               *([] if output.suffix.lower() == ".glb" else
                 textures_written(source, output.parent))]
    check_writes(source, written, args.force)
    output.parent.mkdir(parents=True, exist_ok=True)
    workers = executor(args)
    progress = ProgressBar(not args.quiet, sys.stderr.isatty())
    try:
        figures = filter_one(source, output, picture, params, args, progress, workers)
    finally:
        progress.close()
    if args.json:
        print(json.dumps({**figures, "output": str(output),
                          "png": str(picture) if picture else None}, indent=2))
        return 0
    if not args.quiet:
        print(summary(source, figures, params.t_unit))
    print(output)
    if figures.get("lines_file"):
        print(output.parent / figures["lines_file"])
    for texture in written_textures(output, figures):
        print(texture)
    if picture:
        print(picture)
        if figures.get("features_png"):
            print(picture.with_name(figures["features_png"]))
    return 0


def written_textures(output: Path, figures: dict) -> list[Path]:
    """The texture images saved beside an output (PLY and OBJ keep the texture)."""
    if output.suffix.lower() == ".glb":
        return []
    return [output.parent / name for name in figures.get("textures", [])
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
            from .pipeline import lines_path

            check_writes(source, [output, *([picture] if picture else []),
                                  *([lines_path(output)] if params.features else []),
                                  *([] if suffix == ".glb" else
                                    textures_written(source, folder))], args.force)
            figures = filter_one(source, output, picture, params, args, progress, workers)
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
        rows.append((str(source), str(figures["vertices"]), f"{figures['total_seconds']:.1f}",
                     f"ok: {output}"))
        results.append({**figures, "input": str(source), "output": str(output),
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


def show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as the command's own one-line messages."""
    print(f"mahf: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``mahf``; returns the exit status (0 ok, 1 error, 2 usage)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv[:1] == ["figures"]:
            from .figures import figures_command

            return figures_command(argv[1:])
        if argv[:1] == ["features"]:
            from .features_command import features_command

            return features_command(argv[1:])
        args = parser().parse_args(argv)
        with warnings.catch_warnings():
            warnings.simplefilter("always", UserWarning)
            warnings.showwarning = show_warning
            return filter_command(args)
    except SystemExit as stop:  # argparse's usage errors and --help
        return int(stop.code or 0)
    except UsageError as error:
        print(f"mahf: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mahf: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as error:
        print(f"mahf: error: {error}", file=sys.stderr)
        return 1
    except Exception as error:  # a bug: say what, keep the traceback for MAHF_DEBUG=1
        if os.environ.get("MAHF_DEBUG"):
            raise
        print(f"mahf: internal error ({type(error).__name__}): {error}; set MAHF_DEBUG=1 "
              "for details", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
