"""Single images (PNG previews, projector patterns)."""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import InputError
from .atomic import write_bytes


def write_png(path, image):
    """Write an 8- or 16-bit grey or BGR image as PNG, atomically."""
    write_bytes(path, encode_png(image, where=path))


def encode_png(image, *, where="image") -> bytes:
    """An 8- or 16-bit grey or BGR image as the bytes of a PNG file."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise InputError(f"{where}: could not encode PNG")
    return buf.tobytes()


def read_image(path):
    """Read an image unchanged (8/16-bit, grey or colour)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image (PNG/TIFF expected)")
    return img
