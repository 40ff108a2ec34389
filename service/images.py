"""Textures, decoded once under bounds and handed on as plain PNGs.

An uploaded image is never given to pymeshlab as it came: whatever its format, it is decoded
by the one Pillow decoder its suffix names and written again as a PNG holding pixels only
(no text chunks, no trailing bytes, no metadata), so no file pymeshlab reads can carry text
that the service did not write.

What decoding may cost is decided from the header, before a pixel is decoded:

- the pixel count, under ``max_texture_pixels``;
- the decoded bytes (RGB, 3 a pixel), under :data:`MAX_EXPANSION` times the file's own
  bytes or :data:`FREE_BYTES`, whichever is larger: a 38-byte RLE file cannot claim 8000²
  pixels;
- a JPEG's scans (a progressive JPEG decodes every scan over the whole image), under
  :data:`MAX_JPEG_SCANS`;
- what the mesh can use: its luminance samples each face at a few points, so more than
  :data:`TEXELS_PER_FACE` texels a face (at least :data:`MIN_NEEDED_PIXELS`) carry nothing.
  A larger texture is downsampled to that (a JPEG by its decoder's own reduced-size decoding,
  at no extra memory); one over :data:`MAX_OVERSIZE` times that is refused.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from mahf.errors import UploadError
from mahf.formats import TEXTURE_FORMATS

MAX_EXPANSION = 1024         # decoded RGB bytes per byte of the file
FREE_BYTES = 64 << 20        # decoded bytes allowed whatever the file's size
MAX_JPEG_SCANS = 64          # a progressive JPEG has about 10
TEXELS_PER_FACE = 64
MIN_NEEDED_PIXELS = 2048 * 2048
MAX_OVERSIZE = 4             # times the needed pixels that are decoded, then downsampled
# a marker after entropy-coded data: 0xFF followed by neither a stuffed 0, a restart marker
# (0xD0-0xD7) nor another fill byte
_JPEG_MARKER = re.compile(rb"\xff(?=[^\x00\xd0-\xd7\xff])")


def jpeg_scans(path: Path) -> int:
    """The number of scans (SOS segments) of a JPEG, read from its markers without decoding.

    Raises UploadError(400) where the marker structure is broken."""
    data = path.read_bytes()
    if not data.startswith(b"\xff\xd8"):
        raise UploadError(400, f"{path.name!r} is not a readable JPEG image")
    at, scans = 2, 0
    while at < len(data):
        found = _JPEG_MARKER.search(data, at)
        if found is None:
            break
        at = found.start()
        marker = data[at + 1]
        if marker == 0xD9:  # end of image
            break
        if at + 4 > len(data):
            raise UploadError(400, f"{path.name!r}: a JPEG segment is cut short")
        length = int.from_bytes(data[at + 2:at + 4], "big")
        if length < 2:
            raise UploadError(400, f"{path.name!r}: a JPEG segment has a bad length")
        at += 2 + length
        if marker == 0xDA:  # start of scan: entropy-coded data follows, to the next marker
            scans += 1
            if scans > MAX_JPEG_SCANS:
                raise UploadError(413, f"{path.name!r} is a JPEG of more than "
                                       f"{MAX_JPEG_SCANS} scans (each decodes the whole "
                                       "image); save it as a baseline JPEG")
    return scans


def needed_pixels(faces: int) -> int:
    """The texels a mesh of ``faces`` faces can use (:data:`TEXELS_PER_FACE` a face, at
    least :data:`MIN_NEEDED_PIXELS`)."""
    return max(MIN_NEEDED_PIXELS, TEXELS_PER_FACE * faces)


def open_image(path: Path, *, max_pixels: int):
    """``path`` opened (its header read, no pixel decoded) by the one Pillow decoder its
    suffix names, its decoded cost checked against the pixel cap and the file's bytes.

    Raises UploadError: 400 for a file that is not a readable image of that format, 413 for
    one over the bounds."""
    from PIL import Image

    kind = TEXTURE_FORMATS[path.suffix.lower()]
    size = path.stat().st_size
    try:
        image = Image.open(path, formats=[kind])
    except Image.DecompressionBombError:  # Pillow's own cap, far above ours
        raise UploadError(413, f"texture {path.name!r} has more pixels than the limit "
                               f"({max_pixels} pixels)") from None
    except Exception:  # not this format, truncated, or chunks that inflate past Pillow's cap
        raise UploadError(400, f"{path.name!r} is not a readable {kind} image") from None
    width, height = image.size
    pixels = width * height
    try:
        if pixels == 0:
            raise UploadError(400, f"texture {path.name!r} has no pixels")
        if pixels > max_pixels:
            raise UploadError(413, f"texture {path.name!r} is {width}x{height} pixels (limit "
                                   f"{max_pixels} pixels)")
        if 3 * pixels > max(FREE_BYTES, MAX_EXPANSION * size):
            raise UploadError(413, f"texture {path.name!r} claims {width}x{height} pixels in "
                                   f"{size} bytes: more than {MAX_EXPANSION} times its size "
                                   "once decoded")
    except UploadError:
        image.close()
        raise
    return image


def convert_texture(source: Path, target: Path, *, max_pixels: int, faces: int) -> tuple[int, int]:
    """Decode ``source`` (the format its suffix names) within the bounds of this module and
    write it to ``target`` as an RGB PNG of pixels only. Returns the size written.

    Raises
    ------
    UploadError
        400 for a file that is not a readable image of its suffix's format, 413 for one whose
        decoding would cost more than its bytes or its mesh warrant.
    """
    kind = TEXTURE_FORMATS[source.suffix.lower()]
    if kind == "JPEG":
        jpeg_scans(source)
    image = open_image(source, max_pixels=max_pixels)
    with image:
        width, height = image.size
        pixels = width * height
        need = needed_pixels(faces)
        if kind == "JPEG" and pixels > need:
            # the decoder's own reduced-size decoding (1/2, 1/4, 1/8): no full-size pixels
            scale = math.sqrt(need / pixels)
            image.draft("RGB", (max(1, int(width * scale)), max(1, int(height * scale))))
            width, height = image.size
            pixels = width * height
        if pixels > MAX_OVERSIZE * need:
            raise UploadError(413, f"texture {source.name!r} is {width}x{height} pixels; a "
                                   f"mesh of {faces} faces uses at most about {need} "
                                   "pixels: send it downsampled")
        try:
            rgb = image.convert("RGB")
        except Exception:  # truncated or corrupt pixel data
            raise UploadError(400, f"{source.name!r} is not a readable {kind} image") from None
    if pixels > need:
        factor = math.ceil(math.sqrt(pixels / need))
        rgb = rgb.reduce(factor)
    rgb.save(target, format="PNG", compress_level=1)
    return rgb.size
