"""The ``mahf`` command: filter a mesh (by default pymeshlab's textured bunny) to PLY and PNG."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Literal, get_args, get_origin

from pydantic import ValidationError

from mahf.params import RunParams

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
    p = argparse.ArgumentParser(
        prog="mahf",
        description="Multiscale Anisotropic Harmonic Filters: colour a mesh by R² = |r|², "
                    "the strength of the variation of a signal (normals: shape edges; "
                    "luminance: texture edges). With no INPUT, pymeshlab's textured bunny. "
                    "'mahf figures OUTDIR' reproduces the paper's figures.")
    p.add_argument("input", nargs="?", help=f"PLY or OBJ mesh or point cloud (default: "
                                            f"pymeshlab's {DEFAULT_MESH})")
    p.add_argument("-o", "--output", help="output .ply (quality + attributes) or .obj "
                                          "(texture + vertex colours); default "
                                          "<name>_mahf.ply in the working directory")
    add_run_options(p)
    p.add_argument("--png", help="picture path (default: the output's name with .png)")
    p.add_argument("--no-png", action="store_true", help="do not render a picture")
    p.add_argument("--view", choices=tuple(VIEWS), default="front", help="picture view")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes for the kernel (default: the cores this process may use)")
    return p


class ProgressBar:
    """Stage progress on stderr: a tqdm bar on a terminal, else a line every
    :data:`LINE_SECONDS` (for logs and CI); nothing when quiet."""

    LINE_SECONDS = 10.0

    def __init__(self, enabled: bool, terminal: bool = True) -> None:
        self.bar = None
        self.lines = enabled and not terminal
        self.started = self.last = time.monotonic()
        if enabled and terminal:
            from tqdm import tqdm

            self.bar = tqdm(total=100, file=sys.stderr, leave=False, unit="%",
                            bar_format="{desc:<8} {bar} {percentage:3.0f}% {elapsed}<{remaining}")
        self.weights = {"load": (0, 5), "clean": (5, 10), "filter": (10, 92), "save": (92, 100)}

    def __call__(self, stage: str, fraction: float) -> None:
        if self.lines:
            now = time.monotonic()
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


def filter_command(args: argparse.Namespace) -> int:
    source = Path(args.input) if args.input else bundled_mesh()
    output = Path(args.output) if args.output else Path.cwd() / f"{source.stem}_mahf.ply"
    try:
        params = run_params(args)
    except ValidationError as error:
        first = error.errors()[0]
        flag = "--" + str(first["loc"][0]).replace("_", "-")
        print(f"mahf: error: {flag}: {first['msg']}", file=sys.stderr)
        return 2
    progress = ProgressBar(not args.quiet, sys.stderr.isatty())

    def show(cost) -> None:
        if not args.quiet and cost.seconds > 5:
            progress.write(f"mahf: {cost.describe()}")

    try:
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {args.workers}")
        ms, figures = run(source, output, params, stage=progress, budget=show,
                          workers=args.workers)
        picture = None
        if not args.no_png:
            progress("save", 0.5)
            mesh = ms.current_mesh()
            picture = Path(args.png) if args.png else output.with_suffix(".png")
            faces = mesh.face_matrix() if mesh.face_number() else None
            name = "R²" if figures["filter"] == "mahf" else "MHW w²"
            t_text = ", ".join(f"{t:g}" for t in args.t)
            render(mesh.vertex_matrix(), faces, mesh.vertex_scalar_array(), picture,
                   title=f"{source.name}: {figures['filter'].upper()} {figures['signal']}, "
                         f"k={args.k}, t={t_text} ({args.t_unit})", label=name, view=args.view)
    finally:
        progress.close()
    if args.json:
        print(json.dumps({**figures, "output": str(output),
                          "png": str(picture) if picture else None}, indent=2))
        return 0
    if not args.quiet:
        print(f"{figures['filter']} of {figures['signal']} on {source.name}: "
              f"{figures['vertices']} vertices, t = "
              + ", ".join(f"{t:.4g}" for t in figures["t"])
              + " (sigma " + ", ".join(f"{s:.4g}" for s in figures["sigma"]) + "), "
              + (f"method {figures['method']}, " if figures.get("method") else "")
              + f"{figures['total_seconds']:.1f} s")
    print(output)
    if picture:
        print(picture)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``mahf``; returns the exit status (0 ok, 1 error, 2 usage)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv[:1] == ["figures"]:
            from .figures import figures_command

            return figures_command(argv[1:])
        args = parser().parse_args(argv)
        return filter_command(args)
    except SystemExit as stop:  # argparse's usage errors and --help
        return int(stop.code or 0)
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
