"""Text point clouds (XYZ, PTS): columns of positions, normals, colours and intensity."""

from __future__ import annotations

import itertools
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from .notes import LoadWarning


@dataclass
class Points:
    """A text point cloud: ``points (N, 3)``, ``normals (N, 3)`` or None, ``colors (N, 3)``
    in ``[0, 1]`` or None, ``intensity (N,)`` or None."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64] | None = None
    colors: NDArray[np.float64] | None = None
    intensity: NDArray[np.float64] | None = None

    def mesh(self) -> pymeshlab.Mesh:
        """A pymeshlab point-cloud mesh of these points (zero normals where the file had
        none, which :func:`pymeshlab_filters.preprocess` then estimates)."""
        n = len(self.points)
        colors = np.ones((n, 4))
        if self.colors is not None:
            colors[:, :3] = self.colors
        normals = self.normals if self.normals is not None else np.zeros((n, 3))
        return pymeshlab.Mesh(vertex_matrix=self.points, v_normals_matrix=normals,
                              v_color_matrix=colors)


def _unit_rows(block: NDArray) -> bool:
    return bool(np.median(np.abs(np.linalg.norm(block, axis=1) - 1.0)) < 0.05)


def _normalised(block: NDArray, name: str, columns: str) -> NDArray:
    """Columns that are neither unit normals nor colours, as normals scaled to unit length
    (MeshLab writes its area- or angle-weighted normals, 2π long inside a mesh, to XYZ),
    with a :class:`LoadWarning` saying so. ValueError where a row is zero."""
    length = np.linalg.norm(block, axis=1)
    if not (length > 0).all():
        raise ValueError(f"{name}: columns {columns} are neither normals (row "
                         f"{int(np.flatnonzero(~(length > 0))[0]) + 1} is zero) nor colours")
    warnings.warn(LoadWarning(f"{name}: columns {columns} are normals of length "
                              f"{length.min():.3g} to {length.max():.3g}, normalised to unit "
                              "length"), stacklevel=3)
    return np.ascontiguousarray(block / length[:, None])


def _colors(block: NDArray) -> NDArray | None:
    if block.min() < 0:
        return None
    if block.max() > 1.0:
        return block / 255.0 if block.max() <= 255.0 else None
    return block


def read_points(path: str | Path) -> Points:
    """Read an XYZ or PTS text point cloud.

    Columns (separated by spaces, tabs, commas or semicolons; ``#`` and ``//`` lines are
    comments): ``x y z``, ``x y z nx ny nz`` (unit normals), ``x y z r g b`` (0–255 or 0–1),
    ``x y z nx ny nz r g b`` or ``x y z r g b nx ny nz``; a Leica PTS is ``x y z intensity``
    or ``x y z intensity r g b``, after an optional first line with the point count.

    Raises
    ------
    ValueError
        For another column count, a line that is not numbers, values that are neither
        normals nor colours, or no points.
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace") as handle:
        rows = (re.sub(r"[,;]", " ", line) for line in handle
                if line.strip() and not line.lstrip().startswith(("#", "//")))
        first = next(rows, None)
        if first is None:
            raise ValueError(f"{path.name} has no points")
        words = first.split()
        lines = itertools.chain(() if len(words) == 1 and words[0].isdigit() else [first], rows)
        try:
            data = np.loadtxt(lines, dtype=np.float64, ndmin=2)
        except ValueError as error:
            reason = str(error).splitlines()[0]
            raise ValueError(f"{path.name} is not a table of numbers ({reason})") from None
    if data.size == 0:
        raise ValueError(f"{path.name} has no points")
    if not np.isfinite(data).all():
        raise ValueError(f"{path.name} has values that are not finite numbers")
    columns = data.shape[1]
    points = np.ascontiguousarray(data[:, :3])
    pts = path.suffix.lower() == ".pts"
    if columns == 3:
        return Points(points)
    if pts and columns in (4, 7):
        colors = _colors(data[:, 4:7]) if columns == 7 else None
        if columns == 7 and colors is None:
            raise ValueError(f"{path.name}: columns 5-7 are not colours (0-255)")
        return Points(points, colors=colors, intensity=np.ascontiguousarray(data[:, 3]))
    if columns == 6:
        block = data[:, 3:6]
        if _unit_rows(block):
            return Points(points, normals=np.ascontiguousarray(block))
        if (colors := _colors(block)) is not None:
            return Points(points, colors=colors)
        return Points(points, normals=_normalised(block, path.name, "4-6"))
    if columns == 9:
        for normals, colours in ((data[:, 3:6], data[:, 6:9]), (data[:, 6:9], data[:, 3:6])):
            if _unit_rows(normals) and (colors := _colors(colours)) is not None:
                return Points(points, normals=np.ascontiguousarray(normals), colors=colors)
        # normals of any length (MeshLab's export) beside colours
        if (colors := _colors(data[:, 6:9])) is not None and _colors(data[:, 3:6]) is None:
            return Points(points, normals=_normalised(data[:, 3:6], path.name, "4-6"),
                          colors=colors)
        raise ValueError(f"{path.name}: of its 9 columns, 3 must be unit normals and 3 colours")
    raise ValueError(f"{path.name} has {columns} columns; expected x y z, optionally with "
                     "nx ny nz and r g b (or a PTS: x y z intensity [r g b])")
