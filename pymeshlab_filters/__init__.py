"""Multiscale Anisotropic Harmonic Filters for pymeshlab.

``import pymeshlab_filters`` adds ``compute_scalar_by_mahf_per_vertex`` and
``compute_scalar_by_mhw_per_vertex`` to ``pymeshlab.MeshSet``. The numerical engine
(numpy/scipy only, no pymeshlab) is :mod:`pymeshlab_filters.engine`.
"""

from . import engine
from .filters import compute_scalar_by_mahf_per_vertex, compute_scalar_by_mhw_per_vertex, register
from .preprocess import preprocess

register()

__all__ = ["compute_scalar_by_mahf_per_vertex", "compute_scalar_by_mhw_per_vertex", "engine",
           "preprocess"]
__version__ = "0.1.0"
