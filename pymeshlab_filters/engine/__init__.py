"""The MAHF engine: numpy/scipy only, arrays in, arrays out, ``t`` in the mesh's units."""

from .expm import chebyshev_degree
from .features import Features, sharp_features
from .frames import azimuths, tangent_frames, unit_normals
from .geometry import lattice_spacing, length_scales, length_unit, mean_edge_length
from .harmonic import (
                      MAX_ORDER,
                      VARIANTS,
                      MahfSolver,
                      Responses,
                      check_order,
                      direction,
                      mahf,
                      mhw,
                      squared_modulus,
)
from .heat import LAPLACIANS, METHODS, HeatKernel, as_times, heat_operator
from .laplacian import KINDS, face_areas, laplacian
from .normals import estimate_normals
from .parallel import default_workers

__all__ = [
    "KINDS", "LAPLACIANS", "MAX_ORDER", "METHODS", "VARIANTS", "Features", "HeatKernel",
    "MahfSolver", "Responses",
    "as_times", "azimuths", "chebyshev_degree", "check_order", "default_workers", "direction",
    "estimate_normals",
    "face_areas", "heat_operator", "laplacian", "lattice_spacing", "length_scales", "length_unit",
    "mahf",
    "mean_edge_length", "mhw",
    "sharp_features", "squared_modulus", "tangent_frames", "unit_normals",
]
