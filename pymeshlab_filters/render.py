"""Headless pictures of a mesh coloured by a per-vertex value (matplotlib, no display/GPU)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mahf.choices import VIEWS

from .engine import mean_edge_length

# a point's disc, in point spacings: over √2, so that a square grid of points is covered
DISC_SPACINGS = 1.5


def view_matrix(view: str, vertices: ArrayLike | None = None,
                normals: ArrayLike | None = None, faces: ArrayLike | None = None
                ) -> NDArray[np.float64]:
    """Rows: screen right, screen up, towards the camera.

    ``"auto"`` looks along the shape's axis of least extent (principal components of the
    vertices, or with ``faces`` of the surface: the faces' centroids weighted by their areas,
    so that a finely tessellated bore does not outweigh a part's large flat faces), from the
    side most normals face, so that the two largest extents fill the
    picture (a scan face-on, a capsule from its side); on a closed shape, whose normals face
    both sides alike, from the side with more vertices (more detail: a part's pocketed top,
    not its flat back); up is the model's +y where it is not the viewing axis, else +z.
    """
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}; got {view!r}")
    if view == "auto":
        if vertices is None:
            raise ValueError("view 'auto' needs the vertices")
        points = np.asarray(vertices, dtype=float)
        if faces is not None and len(faces):
            tris = np.asarray(faces)
            corners = points[tris]
            centroid = corners.mean(axis=1)
            area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                           corners[:, 2] - corners[:, 0]), axis=1)
            weight = area / max(float(area.sum()), 1e-300)
            centred = centroid - weight @ centroid
            covariance = (centred * weight[:, None]).T @ centred
            towards = np.linalg.eigh(covariance)[1][:, 0]
        else:
            centred = points - points.mean(axis=0)
            _, _, axes = np.linalg.svd(centred[:: max(1, len(points) // 20000)],
                                       full_matrices=False)
            towards = axes[-1]
        towards = towards * _facing_side(points, None if normals is None else
                                         np.asarray(normals, dtype=float), towards)
        up = np.array([0.0, 1.0, 0.0])
        if abs(up @ towards) > 0.9:
            up = np.array([0.0, 0.0, 1.0])
    else:
        towards, up = (np.asarray(v, dtype=float) for v in VIEWS[view])
    towards = towards / np.linalg.norm(towards)
    right = np.cross(up, towards)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(towards, right), towards])


def _facing_side(points: NDArray, normals: NDArray | None, axis: NDArray) -> float:
    """+1 or -1: the side of ``axis`` to look from. The side most normals face when they
    lean one way (at least a fifth of their spread along the axis), else the side of the
    bounding box's middle holding more vertices."""
    if normals is not None and len(normals):
        along = normals @ axis
        if abs(along.sum()) >= 0.2 * np.abs(along).sum():
            return 1.0 if along.sum() >= 0 else -1.0
    middle = (points.min(axis=0) + points.max(axis=0)) / 2
    return 1.0 if np.sign((points - middle) @ axis).sum() >= 0 else -1.0


def vertex_normals(vertices: NDArray, faces: NDArray) -> NDArray[np.float64]:
    """Area-weighted unit vertex normals ``(N, 3)`` (zero where no face has area)."""
    corners = vertices[faces]
    face_normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(vertices, dtype=float)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normal)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)


def colour_range(values: NDArray, percentiles: tuple[float, float]) -> tuple[float, float]:
    """Robust colour range of heavy-tailed values."""
    low, high = np.percentile(values, percentiles)
    return float(low), float(high) if high > low else float(low) + 1.0


def bar_label(label: str, values: NDArray, low: float, high: float,
              percentiles: tuple[float, float]) -> str:
    """The colour bar's label; where values lie beyond the colour range, it says which
    percentiles the colours span and the extreme beyond (the top one for heavy-tailed R²)."""
    above, below = bool((values > high).any()), bool((values < low).any())
    if not (above or below):
        return label
    extreme = f"max {values.max():.3g}" if above else f"min {values.min():.3g}"
    return (f"{label} (colours span the {percentiles[0]:g}–{percentiles[1]:g}th percentiles; "
            f"{extreme})").strip()


def _with_line_quads(points: NDArray, tris: NDArray, colours: NDArray, lines: list[NDArray],
                     width: float, colour: Any = (0.05, 0.05, 0.05, 1.0)
                     ) -> tuple[NDArray, NDArray, NDArray]:
    """The triangles plus two dark triangles along each line segment, ``width`` wide on the
    screen and nudged towards the camera by a mean edge length, for the painter's sort."""
    a = np.concatenate([line[:-1] for line in lines])
    b = np.concatenate([line[1:] for line in lines])
    if a.size == 0:
        return points, tris, colours
    along = points[b, :2] - points[a, :2]
    across = np.stack([-along[:, 1], along[:, 0]], axis=1)
    across *= (width / 2) / np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-300)
    edge = np.linalg.norm(points[tris[:, 0]] - points[tris[:, 1]], axis=1).mean()
    corners = []
    for end in (a, b):
        for sign in (1.0, -1.0):
            corner = points[end].copy()
            corner[:, :2] += sign * across
            corner[:, 2] += edge
            corners.append(corner)
    n, m = len(points), len(a)
    quads = np.arange(m)
    first = np.stack([n + quads, n + m + quads, n + 2 * m + quads], axis=1)
    second = np.stack([n + m + quads, n + 3 * m + quads, n + 2 * m + quads], axis=1)
    from matplotlib.colors import to_rgba

    dark = np.tile(to_rgba(colour), (4 * m, 1))
    return (np.concatenate([points, *corners]), np.concatenate([tris, first, second]),
            np.concatenate([colours, dark]))


def render(vertices: ArrayLike, faces: ArrayLike | None, values: ArrayLike, path: str | Path, *,
           title: str = "", label: str = "", view: str = "auto", colormap: Any = "viridis",
           percentiles: tuple[float, float] = (1.0, 99.0), symmetric: bool = False,
           range_of: ArrayLike | None = None, normals: ArrayLike | None = None,
           lines: list[NDArray] | None = None, size: float = 6.0, dpi: int = 120,
           panels: list[tuple[ArrayLike, str]] | None = None, panel_title: str = "",
           categories: dict[float, str] | None = None, line_color: Any = "#0d0d0d",
           line_label: str = "") -> Path:
    """Render a mesh (or point cloud) coloured by ``values`` to a PNG with a colour bar.

    Triangles are drawn back to front (painter's algorithm) with Gouraud shading: colours and
    a head light interpolated from the vertices, so the signal reads more than the
    triangulation. A point cloud is drawn as depth-sorted, lit discs :data:`DISC_SPACINGS`
    point spacings wide.
    Values beyond the colour range take the end colours; the bar then shows an arrow and its
    label says which percentiles it spans and the values' extreme.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    values : (N,) float, per-vertex value
    path : output PNG
    view : one of :data:`VIEWS` (``"auto"``: chosen from the shape, see :func:`view_matrix`)
    colormap : a matplotlib colormap or its name
    percentiles : colour range, robust to outliers
    symmetric : colour range symmetric about zero (signed signals)
    range_of : (N,) bool, optional, the vertices whose values set the colour range (say, away
        from a scan's borders)
    normals : (N, 3) float, optional, for the lighting (default: from the faces; a point
        cloud without them is unlit)
    lines : list of (L,) int arrays, optional, polylines through vertices drawn on top (where
        their vertices' normals face the camera)
    panels : list of ``((N,) values, subtitle)``, optional: more panels beside the first (one
        per scale, say), in one view, each with its own colour bar; ``panel_title`` is the
        first panel's subtitle, ``title`` then the figure's
    categories : ``{value: name}``, optional: ``values`` are labels (0/1 features): a legend
        of the categories' colours instead of a colour bar (``{n}`` in a name: its count)
    line_color, line_label : the lines' colour, and their entry in that legend
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    vertices = np.asarray(vertices, dtype=float)
    tris = np.asarray(faces) if faces is not None and len(faces) else None
    if normals is None and tris is not None:
        normals = vertex_normals(vertices, tris)
    normals = None if normals is None else np.asarray(normals, dtype=float)
    rotation = view_matrix(view, vertices, normals, tris)
    shown = [(np.asarray(values, dtype=float), panel_title if panels else "")] + \
        [(np.asarray(v, dtype=float), t) for v, t in (panels or [])]
    figure, axes_list = plt.subplots(1, len(shown), figsize=(size * len(shown), size), dpi=dpi,
                                     squeeze=False)
    for number, (panel_values, subtitle) in enumerate(shown):
        _panel(figure, axes_list[0, number], vertices, tris, panel_values, rotation, normals,
               lines=lines if number == 0 else None, label=label, colormap=colormap,
               percentiles=percentiles, symmetric=symmetric, range_of=range_of, size=size,
               dpi=dpi, subtitle=subtitle or (title if len(shown) == 1 else ""),
               categories=categories if number == 0 else None, line_color=line_color,
               line_label=line_label)
    if title and len(shown) > 1:
        figure.suptitle(title, fontsize=11)
    path = Path(path)
    figure.savefig(path, bbox_inches="tight", facecolor="white")
    plt.close(figure)
    return path


def _panel(figure, axes, vertices: NDArray, tris: NDArray | None, values: NDArray,
           rotation: NDArray, normals: NDArray | None, *, lines, label: str, colormap: Any,
           percentiles: tuple[float, float], symmetric: bool, range_of, size: float, dpi: int,
           subtitle: str, categories: dict[float, str] | None, line_color: Any = "#0d0d0d",
           line_label: str = "") -> None:
    """One panel of :func:`render`: the shaded surface or discs, the lines, the colour bar
    (or the categories' legend)."""
    import matplotlib.pyplot as plt
    from matplotlib import colormaps
    from matplotlib.collections import TriMesh
    from matplotlib.colors import Normalize
    from matplotlib.patches import Patch
    from matplotlib.tri import Triangulation

    points = vertices @ rotation.T
    ranged = values if range_of is None else values[np.asarray(range_of, dtype=bool)]
    if categories:
        low, high = min(categories), max(categories)
    else:
        low, high = colour_range(ranged if ranged.size else values, percentiles)
    if symmetric:
        bound = max(abs(low), abs(high))
        low, high = -bound, bound
    norm = Normalize(low, high)
    cmap = colormaps[colormap] if isinstance(colormap, str) else colormap
    shade = np.ones(len(points))
    if normals is not None:
        shade = 0.3 + 0.7 * np.abs((normals @ rotation.T)[:, 2])
    colours = cmap(norm(values))
    colours[:, :3] *= shade[:, None]
    span = np.ptp(points[:, :2], axis=0).max() * 0.53
    centre = (points[:, :2].min(axis=0) + points[:, :2].max(axis=0)) / 2
    if tris is not None:
        drawn, drawn_tris, drawn_colours = points, tris, colours
        if lines:  # as thin dark quads sorted with the triangles: hidden where they are behind
            drawn, drawn_tris, drawn_colours = _with_line_quads(
                points, tris, colours, lines, width=1.4 * 2 * span / (0.8 * size * dpi),
                colour=line_color)
            lines = None
        order = np.argsort(drawn[drawn_tris][:, :, 2].mean(axis=1))
        surface = TriMesh(Triangulation(drawn[:, 0], drawn[:, 1], drawn_tris[order]))
        surface.set_facecolor(drawn_colours)
        surface.set_antialiased(False)
        axes.add_collection(surface, autolim=False)   # (the limits are set below)
    else:
        order = np.argsort(points[:, 2])
        # discs DISC_SPACINGS spacings wide; the axes span about 0.8 of the figure's width
        pixels = DISC_SPACINGS * mean_edge_length(vertices) / (2 * span) * 0.8 * size * dpi
        diameter = max(pixels * 72.0 / dpi, 0.5)
        axes.scatter(points[order, 0], points[order, 1], c=colours[order], s=diameter**2,
                     linewidths=0, marker="o")
    # a point cloud's lines on top, but not where they run on the far side (normals away)
    facing = np.ones(len(points), bool) if normals is None else \
        (normals @ rotation.T)[:, 2] > -0.2
    for line in lines or []:
        visible = np.where(facing[line[:-1]] & facing[line[1:]], 0.0, np.nan)
        if np.isnan(visible).all():
            continue
        segments = np.stack([points[line[:-1], :2], points[line[1:], :2],
                             np.full((len(line) - 1, 2), np.nan)], axis=1).reshape(-1, 2)
        keep = np.repeat(~np.isnan(visible), 3)
        axes.plot(segments[keep, 0], segments[keep, 1], color=line_color, linewidth=1.2)
    axes.set_xlim(centre[0] - span, centre[0] + span)
    axes.set_ylim(centre[1] - span, centre[1] + span)
    axes.set_aspect("equal")
    axes.axis("off")
    if subtitle:
        axes.set_title(subtitle, fontsize=10)
    if categories:
        # "{n}" in a name is the count of its vertices
        handles = [Patch(color=cmap(norm(value)),
                         label=name.format(n=int(np.isclose(values, value).sum())))
                   for value, name in sorted(categories.items())]
        if line_label:
            handles.append(Patch(color=line_color, label=line_label))
        axes.legend(handles=handles, loc="lower right", fontsize=9, frameon=False)
        return
    above, below = bool((values > high).any()), bool((values < low).any())
    extend = {(True, True): "both", (True, False): "max", (False, True): "min"}.get(
        (above, below), "neither")
    mappable = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    bar = figure.colorbar(mappable, ax=axes, fraction=0.04, pad=0.02, extend=extend)
    bar.set_label(bar_label(label, values, low, high, percentiles), fontsize=9)
    bar.ax.tick_params(labelsize=8)
