"""The file formats the product reads and writes, and how OBJ, MTL and PLY files name their
textures: one definition for the command line, the pymeshlab loader and the service's upload
checks (pure Python: the service's API process imports it)."""

from __future__ import annotations

import re

# surface meshes pymeshlab reads (STL: binary or ASCII; OFF: with or without colours)
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off")
# text point clouds read by :func:`pymeshlab_filters.clouds.read_points` (x y z, optional
# normals, colours and a Leica PTS count line)
CLOUD_SUFFIXES = (".xyz", ".pts")
INPUT_SUFFIXES = MESH_SUFFIXES + CLOUD_SUFFIXES
OUTPUT_SUFFIXES = (".ply", ".obj", ".glb")
# texture images, read with Pillow (pymeshlab's own build decodes PNG, TGA and BMP only),
# by suffix: the one Pillow decoder allowed to open such a file
TEXTURE_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".tga": "TGA",
                   ".bmp": "BMP", ".tif": "TIFF", ".tiff": "TIFF", ".webp": "WEBP"}
TEXTURE_NAMES = "PNG, JPEG, TGA, BMP, TIFF or WebP"

_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
# texture-map options (MTL spec) and how many arguments each takes at most
MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
               "-imfchan": 1, "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}
_OPTION_WORDS = ("on", "off", "r", "g", "b", "m", "l", "z")


def suffix(name: str) -> str:
    """The lower-case suffix of a file name: ``"Fuze UV.JPG"`` -> ``".jpg"``."""
    dot = name.rfind(".")
    return name[dot:].lower() if dot > 0 and "/" not in name[dot:] else ""


def map_file(line: str) -> str:
    """The file name of an MTL ``map_*`` statement: what follows the keyword and its options
    (``-o 0 0 0``, ``-clamp on``, …). It may contain spaces (``map_Kd fuze uv.png``)."""
    tokens = list(re.finditer(r"\S+", line))[1:]
    at = 0
    while at < len(tokens) and tokens[at].group().lower() in MAP_OPTIONS:
        most = MAP_OPTIONS[tokens[at].group().lower()]
        at += 1
        taken = 0
        while at < len(tokens) - 1 and taken < most and (
                _NUMBER.match(tokens[at].group()) or tokens[at].group().lower() in _OPTION_WORDS):
            at += 1
            taken += 1
    return line[tokens[at].start():].strip() if at < len(tokens) else ""


def bare(raw: str) -> str:
    """A referenced file's bare name: quotes, folders (``/`` or ``\\``) and ``./`` dropped."""
    return raw.strip().strip('"').strip("'").replace("\\", "/").rsplit("/", 1)[-1]


def mtllib_names(rest: str, present: set[str] | None = None) -> list[str]:
    """The libraries an OBJ ``mtllib`` line names (``rest``: what follows the keyword).

    The spec separates names by spaces, but exporters write one name with spaces
    (``mtllib fuze uv.mtl``): the whole rest is taken as one name when it is in ``present``
    (the files there are) or when its words are not each a ``.mtl`` name."""
    whole = bare(rest)
    words = rest.split()
    if present is not None and whole in present:
        return [whole]
    if len(words) > 1 and all(suffix(w) == ".mtl" for w in words):
        return [bare(w) for w in words]
    return [whole] if whole else []
