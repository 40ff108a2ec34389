"""Multiscale Anisotropic Harmonic Filters for pymeshlab.

``import pymeshlab_filters`` adds ``compute_scalar_by_mahf_per_vertex``,
``compute_scalar_by_mhw_per_vertex`` and ``compute_selection_by_mahf_features_per_vertex``
(sharp features) to ``pymeshlab.MeshSet``. :func:`load_mesh` reads meshes,
point clouds and textures pymeshlab alone cannot (JPEG, names with spaces, XYZ/PTS);
:func:`save_result` writes the results with their attributes (PLY, OBJ, glTF binary) and
:func:`load_result` reads them back. The numerical engine (numpy/scipy only, no pymeshlab) is
:mod:`pymeshlab_filters.engine`.

Nothing heavy is imported here (``mahf --help`` takes the time of Python and pydantic): each
name below is imported when it is first used, and the filters are bound onto ``MeshSet`` as
lazy attributes, now if pymeshlab is imported already, else when it is.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

from ._binding import bind_when_imported

_NAMES = {"engine": ".engine", "read_points": ".clouds",
          "compute_scalar_by_mahf_per_vertex": ".filters",
          "compute_scalar_by_mhw_per_vertex": ".filters",
          "compute_selection_by_mahf_features_per_vertex": ".filters",
          "load_mesh": ".io", "LoadWarning": ".notes", "TextureWarning": ".notes",
          "MahfWarning": ".pipeline", "preprocess": ".cleaning", "load_result": ".results",
          "save_result": ".results"}

__all__ = ["LoadWarning", "MahfWarning", "TextureWarning", "compute_scalar_by_mahf_per_vertex",
           "compute_scalar_by_mhw_per_vertex", "compute_selection_by_mahf_features_per_vertex",
           "engine", "load_mesh", "load_result",
           "preprocess", "read_points", "save_result"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    """The public names, imported on first use (PEP 562)."""
    if name not in _NAMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(_NAMES[name], __name__)
    value = module if name == "engine" else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_NAMES})


bind_when_imported(sys.modules)
