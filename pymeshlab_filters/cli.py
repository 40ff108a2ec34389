"""The ``mahf`` command: filter a mesh (by default pymeshlab's textured bunny) to PLY and PNG."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from . import engine
from .pipeline import FILTERS, Params, run
from .render import VIEWS, render
from .signals import SIGNALS

DEFAULT_MESH = "bunny10k_textured.obj"


def bundled_mesh(name: str = DEFAULT_MESH) -> Path:
    """A mesh that ships in pymeshlab's wheel (``pymeshlab/tests/sample_meshes``)."""
    import pymeshlab

    path = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / name
    if not path.is_file():
        raise FileNotFoundError(f"pymeshlab's bundled mesh {name} is missing from {path.parent}")
    return path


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
    p.add_argument("--signal", help=f"{', '.join(SIGNALS)} or a per-vertex attribute / PLY "
                                    "property name (default: fusion for textured or coloured "
                                    "meshes, else normals)")
    p.add_argument("--t", type=float, nargs="+", default=[10.0], metavar="T",
                   help="heat time(s), several for several scales (default: 10)")
    p.add_argument("--t-unit", choices=("edge", "absolute"), default="edge",
                   help="t in mean edge lengths squared (default) or in the mesh's units²")
    p.add_argument("--k", type=int, default=1, help="harmonic order 0..8 (1 edges, 2 corners, "
                                                    "3 forks, 4 crosses; default 1)")
    p.add_argument("--beta", type=float, default=1 / 3,
                   help="weight of R²_N in the fusion R²_L + beta R²_N (default 1/3)")
    p.add_argument("--laplacian", choices=engine.KINDS, default="cotan",
                   help="Laplace–Beltrami discretization (default cotan; robust for poor scans)")
    p.add_argument("--method", choices=engine.METHODS, default="auto",
                   help="how the heat kernel is computed (default auto)")
    p.add_argument("--variant", choices=engine.VARIANTS, default="paper",
                   help="paper: heat kernel x exp(ik theta); laguerre: x (rho e^i theta)^k, "
                        "linear time")
    p.add_argument("--filter", choices=FILTERS, default="mahf",
                   help="mahf, or mhw (the isotropic Mexican-hat baseline)")
    p.add_argument("--centred", action="store_true",
                   help="filter s_j - s_i: no response to constant signals at borders and thin "
                        "parts (the paper's filter has a little)")
    p.add_argument("--tol", type=float, default=1e-4, help="kernel truncation (default 1e-4)")
    p.add_argument("--min-component-faces", type=int, default=0,
                   help="drop connected components with fewer faces (default 0: keep all)")
    p.add_argument("--no-repair", action="store_true", help="skip non-manifold repair")
    p.add_argument("--colours", action="store_true",
                   help="also store vertex colours from the quality in a PLY output")
    p.add_argument("--png", help="picture path (default: the output's name with .png)")
    p.add_argument("--no-png", action="store_true", help="do not render a picture")
    p.add_argument("--view", choices=tuple(VIEWS), default="front", help="picture view")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    return p


class ProgressBar:
    """Stage progress on stderr (tqdm), silent when quiet or not a terminal."""

    def __init__(self, enabled: bool) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=100, file=sys.stderr, leave=False, unit="%",
                            bar_format="{desc:<8} {bar} {percentage:3.0f}% {elapsed}<{remaining}")
        self.weights = {"load": (0, 5), "clean": (5, 10), "filter": (10, 92), "save": (92, 100)}

    def __call__(self, stage: str, fraction: float) -> None:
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
    params = Params(signal=args.signal, t=args.t, t_unit=args.t_unit, k=args.k, beta=args.beta,
                    laplacian=args.laplacian, method=args.method, variant=args.variant,
                    tol=args.tol, centred=args.centred, filter=args.filter,
                    min_component_faces=args.min_component_faces,
                    repair_non_manifold=not args.no_repair, colours=args.colours)
    progress = ProgressBar(not args.quiet and sys.stderr.isatty())

    def show(cost) -> None:
        if not args.quiet and cost.seconds > 10:
            progress.write(f"mahf: {cost.describe()}")

    try:
        ms, figures = run(source, output, params, stage=progress, budget=show)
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
