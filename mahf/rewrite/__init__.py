"""Mesh and material files rewritten from an allow-list: the input checks of every route.

Each rewriter reads an input file and writes its canonical form as a new file: the service
writes into an upload's clean folder (:mod:`service.uploads`), and the command line checks its
inputs the same way before pymeshlab reads them (:func:`pymeshlab_filters.io.check_input`).
OBJ, MTL, ASCII STL, OFF and point-cloud lines that are recognised and checked are written
out, every other line is dropped, and a line with a control character, or longer than
:data:`MAX_LINE` bytes, refuses the input. A PLY keeps its body (checked: every list count
non-negative and bounded, the body long enough) under a header rebuilt from an allow-list.
Numbers are ASCII digits only (Unicode digits that Python would accept are read otherwise by
pymeshlab).

A file reference (``mtllib``, ``map_Kd``, ``comment TextureFile``) is reduced to the bare
name of an uploaded file *of the kind it refers to* (a material library names a ``.mtl``, a
texture an image) and replaced by that file's clean name; the files referred to are what
the clean folder receives besides the mesh.
"""

from __future__ import annotations

from .common import IMAGES, Caps, Limits, LocalReferences, References, is_count, text_lines
from .obj import rewrite_mtl, rewrite_obj
from .others import check_stl, rewrite_off, rewrite_points
from .ply import check_ply, check_ply_body

REWRITERS = {".obj": rewrite_obj, ".ply": check_ply, ".stl": check_stl, ".off": rewrite_off,
             ".xyz": rewrite_points, ".pts": rewrite_points}
__all__ = ["IMAGES", "REWRITERS", "Caps", "Limits", "LocalReferences", "References",
           "check_ply", "check_ply_body", "check_stl", "is_count", "rewrite_mtl", "rewrite_obj",
           "rewrite_off", "rewrite_points", "text_lines"]
