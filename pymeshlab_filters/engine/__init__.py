"""The MAHF engine: numpy/scipy only, arrays in, arrays out, ``t`` in the mesh's units."""

from .filters import (
                      MAX_ORDER,
                      VARIANTS,
                      MahfSolver,
                      direction,
                      mahf,
                      mhw,
                      squared_modulus,
)
from .frames import azimuths, tangent_frames, unit_normals
from .geometry import mean_edge_length
from .heat import METHODS, HeatKernel, heat_operator
from .laplacian import KINDS, laplacian

__all__ = [
    "KINDS", "MAX_ORDER", "METHODS", "VARIANTS", "HeatKernel", "MahfSolver", "azimuths",
    "direction", "heat_operator", "laplacian", "mahf", "mean_edge_length",
    "mhw", "squared_modulus", "tangent_frames", "unit_normals",
]
