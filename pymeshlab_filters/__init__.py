"""Multiscale Anisotropic Harmonic Filters for pymeshlab.

``import pymeshlab_filters`` adds ``compute_scalar_by_mahf_per_vertex``,
``compute_scalar_by_mhw_per_vertex`` and ``compute_selection_by_mahf_features_per_vertex``
(sharp features) to ``pymeshlab.MeshSet``. :func:`load_mesh` reads meshes,
point clouds and textures pymeshlab alone cannot (JPEG, names with spaces, XYZ/PTS);
:func:`save_result` writes the results with their attributes (PLY, OBJ, glTF binary) and
:func:`load_result` reads them back. The numerical engine (numpy/scipy only, no pymeshlab) is
:mod:`pymeshlab_filters.engine`.
"""

from . import engine
from .clouds import read_points
from .filters import (
    compute_scalar_by_mahf_per_vertex,
    compute_scalar_by_mhw_per_vertex,
    compute_selection_by_mahf_features_per_vertex,
    register,
)
from .io import load_mesh
from .notes import LoadWarning, TextureWarning
from .pipeline import MahfWarning
from .preprocess import preprocess
from .results import load_result, save_result

register()

__all__ = ["LoadWarning", "MahfWarning", "TextureWarning", "compute_scalar_by_mahf_per_vertex",
           "compute_scalar_by_mhw_per_vertex", "compute_selection_by_mahf_features_per_vertex",
           "engine", "load_mesh", "load_result",
           "preprocess", "read_points", "save_result"]
__version__ = "0.1.0"
