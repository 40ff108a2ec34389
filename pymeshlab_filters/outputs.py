"""What the ``mahf`` commands share: usage errors, the argument parser's one-line errors, the
checks of every file a run will write, and the features' picture."""

from __future__ import annotations

import argparse
import difflib
import functools
import re
from pathlib import Path
from typing import NoReturn

from mahf.formats import OUTPUT_SUFFIXES


class UsageError(ValueError):
    """A command line that cannot run as given (exit status 2), found before any work."""


def textures_written(source: Path, folder: Path) -> list[Path]:
    """The texture files a result of ``source`` written into ``folder`` will carry: each
    texture the mesh names, as a PNG (a PNG keeps its name; another format is converted, its
    name's white space made ``_``), as :func:`pymeshlab_filters.io.read_textures` names them."""
    if source.suffix.lower() not in (".obj", ".ply") or not source.is_file():
        return []
    names = []
    for name, _, _ in _references(str(source), source.stat().st_mtime_ns):
        png = name if name.lower().endswith(".png") else \
            re.sub(r"\s+", "_", Path(name).stem) + ".png"
        names.append(folder / png)
    return names


@functools.lru_cache(maxsize=8)
def _references(path: str, mtime_ns: int) -> list:
    """:func:`~pymeshlab_filters.io.texture_references` of a file, read once however many
    checks ask (a large OBJ is scanned for its ``mtllib`` lines)."""
    from .io import texture_references

    return texture_references(path)


def check_writes(source: Path, written: list[Path], force: bool) -> None:
    """Before any work: every file the run will write has a supported kind, is not one of
    its input's files (the mesh, its MTL and textures: never, even with ``--force``), and
    does not exist unless ``force``.

    Raises
    ------
    UsageError
        Naming the file and what to do.
    """
    inputs = {source.resolve()}
    if source.suffix.lower() in (".obj", ".ply") and source.is_file():
        inputs |= {found.resolve() for _, _, found in
                   _references(str(source), source.stat().st_mtime_ns) if found}
        if source.suffix.lower() == ".obj":
            inputs |= {p.resolve() for p in source.parent.glob("*") if p.suffix.lower() ==
                       ".mtl"}
    for path in written:
        if path.resolve() in inputs:
            raise UsageError(f"{path} is one of the input's files; the result would replace "
                             "it: write into another folder (-o)")
        if path.exists() and not force:
            raise UsageError(f"{path} exists; --force overwrites it (or -o names another "
                             "file or folder)")


def check_output_kinds(output: Path, picture: Path | None) -> None:
    """UsageError unless ``output`` is .ply, .obj or .glb and ``picture`` a .png."""
    if output.suffix.lower() not in OUTPUT_SUFFIXES:
        raise UsageError(f"-o {output}: unsupported output format "
                         f"{output.suffix or output.name!r}; use "
                         + ", ".join(OUTPUT_SUFFIXES))
    if picture is not None and picture.suffix.lower() != ".png":
        raise UsageError(f"--png {picture}: pictures are written as .png")


class Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors: the error, a close option if one was mistyped,
    and where the help is."""

    def error(self, message: str) -> NoReturn:
        unknown = re.match(r"unrecognized arguments: (\S+)", message)
        if unknown:
            options = [o for action in self._actions for o in action.option_strings]
            close = difflib.get_close_matches(unknown.group(1).split("=")[0], options, n=1)
            if close:
                message += f" (did you mean {close[0]}?)"
        self.exit(2, f"{self.prog}: error: {message}; see {self.prog} --help\n")


def render_features(mesh, lines: list, path: Path, title: str, view: str, decided_by: str
                    ) -> None:
    """The features' picture: labelled vertices red on grey with the lines black, or, where
    a mesh's sharp edges decided (every vertex of a CAD tessellation may lie on one), the
    crease lines red on a grey surface; a legend of the counts."""
    import numpy as np

    from .render import render

    label = mesh.vertex_custom_scalar_attribute_array("mahf_feature")
    faces = mesh.face_matrix() if mesh.face_number() else None
    title += f"{int(label.sum())} feature vertices, {len(lines)} lines"
    if decided_by == "dihedral":
        render(mesh.vertex_matrix(), faces, np.zeros(len(label)), path,
               colormap=feature_colors(), title=title + " (dihedral angles)", view=view,
               normals=mesh.vertex_normal_matrix(), lines=lines,
               categories={0.0: "surface"}, line_color="#d42a2a",
               line_label=f"crease lines ({len(lines)})")
        return
    render(mesh.vertex_matrix(), faces, label, path, colormap=feature_colors(), title=title,
           view=view, normals=mesh.vertex_normal_matrix(), lines=lines,
           categories=FEATURE_CATEGORIES)


def feature_colors():
    """The feature pictures' colours: a grey surface, red features (black lines)."""
    from matplotlib.colors import ListedColormap

    return ListedColormap(["#d4d4d4", "#d42a2a"], name="mahf-features")


# the feature pictures: a legend of the two labels and their counts, not a colour bar
FEATURE_CATEGORIES = {0.0: "surface ({n})", 1.0: "sharp feature ({n})"}


