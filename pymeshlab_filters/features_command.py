"""``mahf features INPUT``: label the vertices on sharp features and trace the lines."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from mahf.choices import FEATURE_T, VIEWS

from .outputs import (
    Parser,
    UsageError,
    check_output_kinds,
    check_writes,
    render_features,
    textures_written,
)


def features_command(argv: list[str]) -> int:
    """``mahf features INPUT``: label the vertices on sharp features and trace the lines."""
    p = Parser(prog="mahf features",
               description="Sharp features: the vertices on creases (a PLY property "
                           "mahf_feature, 1 or 0) and the crease lines (a PLY with edges), from "
                           "R² of the normal field with non-maximum suppression across the "
                           "direction of change and automatic hysteresis thresholds.")
    p.add_argument("input", help="mesh or point cloud")
    p.add_argument("-o", "--output", help="labelled result .ply/.obj/.glb (default "
                                          "<name>_features.ply in the working directory)")
    p.add_argument("--lines", help="feature lines .ply (edges) or .obj (l lines); default "
                                   "the output's name with _lines.ply")
    p.add_argument("--t", type=float, nargs="+", default=[FEATURE_T], metavar="T",
                   help="scales in mean edge lengths squared (default 1)")
    p.add_argument("--min-length", type=float, default=None, metavar="SPACINGS",
                   help="drop lines shorter than this many point spacings (default 4)")
    p.add_argument("--colors", action="store_true", help="colour the features red in the "
                                                           "output")
    p.add_argument("--no-png", action="store_true", help="do not render a picture")
    p.add_argument("--view", choices=tuple(VIEWS), default="auto", help="picture view")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing output files (never the input's own files)")
    args = p.parse_args(argv)
    from .cleaning import preprocess
    from .filters import compute_selection_by_mahf_features_per_vertex
    from .io import load_mesh
    from .results import save_lines, save_result

    if any(not t > 0 for t in args.t):
        print("mahf features: error: --t: every t must be positive", file=sys.stderr)
        return 2
    source = Path(args.input)
    if not source.is_file():
        raise FileNotFoundError(f"no such file: {source}")
    output = Path(args.output) if args.output else Path.cwd() / f"{source.stem}_features.ply"
    lines_path = Path(args.lines) if args.lines else output.with_name(
        f"{output.stem}_lines.ply")
    picture = None if args.no_png else output.with_suffix(".png")
    check_output_kinds(output, picture)
    if lines_path.suffix.lower() not in (".ply", ".obj"):
        raise UsageError(f"--lines {lines_path}: lines are written as .ply or .obj")
    check_writes(source, [output, lines_path, *([picture] if picture else []),
                          *([] if output.suffix.lower() == ".glb" else
                            textures_written(source, output.parent))], args.force)
    output.parent.mkdir(parents=True, exist_ok=True)
    import numpy as np

    started = time.perf_counter()
    ms = load_mesh(source)
    preprocess(ms)
    options = {} if args.min_length is None else {"min_length": args.min_length}
    figures = compute_selection_by_mahf_features_per_vertex(ms, t=args.t, colors=args.colors,
                                                            **options)
    mesh = ms.current_mesh()
    save_result(ms, output, figures, colors=False)
    lines = [np.asarray(line) for line in figures["lines"]]
    save_lines(lines_path, mesh.vertex_matrix(), lines)
    if picture is not None:
        render_features(mesh, lines, picture, f"{source.name}: ", args.view,
                        figures.get("decided_by", "response"))
    figures["total_seconds"] = time.perf_counter() - started
    if args.json:
        print(json.dumps({**{k: v for k, v in figures.items() if k != "lines"},
                          "line_count": len(lines), "output": str(output),
                          "lines_file": str(lines_path),
                          "png": str(picture) if picture else None}, indent=2))
        return 0
    if not args.quiet:
        print(f"features of {source.name}: {figures['features']} of {figures['vertices']} "
              f"vertices, {len(lines)} lines, {figures['total_seconds']:.1f} s")
    print(output)
    print(lines_path)
    if picture:
        print(picture)
    return 0
