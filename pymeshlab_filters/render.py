"""Headless pictures of a mesh coloured by a per-vertex value (matplotlib, no display/GPU)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

VIEWS = {
    # name: (direction towards the camera, up)
    "front": ((0, 0, 1), (0, 1, 0)),
    "back": ((0, 0, -1), (0, 1, 0)),
    "left": ((-1, 0, 0), (0, 1, 0)),
    "right": ((1, 0, 0), (0, 1, 0)),
    "top": ((0, 1, 0), (0, 0, -1)),
    "bottom": ((0, -1, 0), (0, 0, 1)),
    "iso": ((1, 0.6, 1), (0, 1, 0)),
}


def view_matrix(view: str) -> NDArray[np.float64]:
    """Rows: screen right, screen up, towards the camera."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}; got {view!r}")
    towards, up = (np.asarray(v, dtype=float) for v in VIEWS[view])
    towards /= np.linalg.norm(towards)
    right = np.cross(up, towards)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(towards, right), towards])


def colour_range(values: NDArray, percentiles: tuple[float, float]) -> tuple[float, float]:
    """Robust colour range of heavy-tailed values."""
    low, high = np.percentile(values, percentiles)
    return float(low), float(high) if high > low else float(low) + 1.0


def render(vertices: ArrayLike, faces: ArrayLike | None, values: ArrayLike, path: str | Path, *,
           title: str = "", label: str = "", view: str = "front", colormap: str = "viridis",
           percentiles: tuple[float, float] = (1.0, 99.0), symmetric: bool = False,
           range_of: ArrayLike | None = None, size: float = 6.0, dpi: int = 120) -> Path:
    """Render a mesh (or point cloud) coloured by ``values`` to a PNG with a colour bar.

    Triangles are drawn back to front (painter's algorithm) and lit by a head light, so the
    shape reads; a point cloud is drawn as depth-sorted dots.

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (F, 3) int or None
    values : (N,) float, per-vertex value (a face takes the mean of its corners)
    path : output PNG
    view : one of :data:`VIEWS`
    percentiles : colour range, robust to outliers
    symmetric : colour range symmetric about zero (signed signals)
    range_of : (N,) bool, optional, the vertices whose values set the colour range (say, away
        from a scan's borders)
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib import colormaps
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    points = np.asarray(vertices, dtype=float) @ view_matrix(view).T
    values = np.asarray(values, dtype=float)
    ranged = values if range_of is None else values[np.asarray(range_of, dtype=bool)]
    low, high = colour_range(ranged if ranged.size else values, percentiles)
    if symmetric:
        bound = max(abs(low), abs(high))
        low, high = -bound, bound
    norm = Normalize(low, high)
    cmap = colormaps[colormap]
    figure, axes = plt.subplots(figsize=(size, size), dpi=dpi)
    if faces is not None and len(faces):
        tris = np.asarray(faces)
        corners = points[tris]
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        length = np.linalg.norm(normal, axis=1)
        normal = normal / np.where(length > 0, length, 1.0)[:, None]
        shade = 0.3 + 0.7 * np.abs(normal[:, 2])
        order = np.argsort(corners[:, :, 2].mean(axis=1))
        colours = cmap(norm(values[tris].mean(axis=1)))
        colours[:, :3] *= shade[:, None]
        polygons = PolyCollection(corners[order, :, :2], facecolors=colours[order],
                                  edgecolors="none", antialiased=False)
        axes.add_collection(polygons)
    else:
        order = np.argsort(points[:, 2])
        axes.scatter(points[order, 0], points[order, 1], c=values[order], cmap=cmap, norm=norm,
                     s=max(0.5, 4000.0 / len(points)), linewidths=0)
    span = np.ptp(points[:, :2], axis=0).max() * 0.53
    centre = (points[:, :2].min(axis=0) + points[:, :2].max(axis=0)) / 2
    axes.set_xlim(centre[0] - span, centre[0] + span)
    axes.set_ylim(centre[1] - span, centre[1] + span)
    axes.set_aspect("equal")
    axes.axis("off")
    if title:
        axes.set_title(title, fontsize=10)
    mappable = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    bar = figure.colorbar(mappable, ax=axes, fraction=0.04, pad=0.02)
    bar.set_label(label, fontsize=9)
    bar.ax.tick_params(labelsize=8)
    path = Path(path)
    figure.savefig(path, bbox_inches="tight", facecolor="white")
    plt.close(figure)
    return path
