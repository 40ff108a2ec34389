"""Every set of choices and every shared default, written once (the standard library only).

The engine, the pymeshlab filters, :class:`mahf.params.RunParams` (hence the command line and
the service's OpenAPI document) all read them from here.
"""

from __future__ import annotations

SIGNALS = ("normals", "luminance", "fusion", "quality")
T_UNITS = ("edge", "absolute")
KINDS = ("cotan", "robust", "knn", "graph")
LAPLACIANS = ("auto", *KINDS)
METHODS = ("auto", "exact", "chebyshev", "rational")
VARIANTS = ("paper", "laguerre")
FILTERS = ("mahf", "mhw")
FORMATS = ("ply", "obj", "glb")
CREASES = ("auto", "dihedral", "response")
MAX_ORDER = 8
MAX_TIMES = 8
# kernel truncation relative to each row's maximum, and the kernel rows' accuracy
DEFAULT_TOL = 1e-4
# the filter's heat time and the sharp features' (creases are thin), in h²
DEFAULT_T = 10.0
FEATURE_T = 1.0
# the pictures' views: (direction towards the camera, up); "auto" is chosen from the shape
VIEWS = {
    "auto": None,
    "front": ((0, 0, 1), (0, 1, 0)),
    "back": ((0, 0, -1), (0, 1, 0)),
    "left": ((-1, 0, 0), (0, 1, 0)),
    "right": ((1, 0, 0), (0, 1, 0)),
    "top": ((0, 1, 0), (0, 0, -1)),
    "bottom": ((0, -1, 0), (0, 0, 1)),
    "iso": ((1, 0.6, 1), (0, 1, 0)),
}
# the mesh `mahf` filters when given none (one of pymeshlab's bundled meshes)
DEFAULT_MESH = "bunny10k_textured.obj"
