"""The ``mahf`` command: filter a mesh (by default pymeshlab's textured bunny) to PLY and PNG.

``mahf [INPUT ...]`` is :mod:`.filter_command`; ``mahf features`` :mod:`.features_command`;
``mahf figures`` :mod:`.figures`. This module parses and reports errors as one line.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from mahf.choices import DEFAULT_MESH, VIEWS
from mahf.formats import CLOUD_SUFFIXES, MESH_SUFFIXES, OUTPUT_SUFFIXES

from .cli_options import add_run_options
from .outputs import Parser, UsageError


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
            from .filter_command import filter_command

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
