"""Colours from vertex quality, as MeshLab's quality mapper shows it, and whether a mesh has
colours of its own."""

from __future__ import annotations

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from .attributes import set_vertex_colors
from .render import colour_range


def quality_colors(quality: NDArray, *, colormap: str = "viridis",
                   percentiles: tuple[float, float] = (1.0, 99.0)
                   ) -> tuple[NDArray[np.float64], float, float]:
    """RGBA ``(N, 4)`` in ``[0, 1]`` of a heavy-tailed per-vertex value through a matplotlib
    colormap, ranged over the given percentiles (values beyond take the end colours), like
    MeshLab's quality mapper; and the range used."""
    from matplotlib import colormaps

    low, high = colour_range(quality, percentiles)
    rgba = colormaps[colormap](np.clip((quality - low) / (high - low), 0.0, 1.0))
    return rgba, low, high


def colour_by_quality(ms: pymeshlab.MeshSet, *, colormap: str = "viridis",
                      percentiles: tuple[float, float] = (1.0, 99.0)) -> tuple[float, float]:
    """Set vertex colours from vertex quality (see :func:`quality_colors`); returns the
    range used."""
    rgba, low, high = quality_colors(ms.current_mesh().vertex_scalar_array(),
                                     colormap=colormap, percentiles=percentiles)
    set_vertex_colors(ms, rgba[:, :3])
    return low, high


def has_colors(mesh: pymeshlab.Mesh) -> bool:
    """Whether the mesh has vertex colours that vary (pymeshlab makes them white when
    absent)."""
    return mesh.has_vertex_color() and np.ptp(mesh.vertex_color_matrix()[:, :3], axis=0
                                              ).max() > 0
