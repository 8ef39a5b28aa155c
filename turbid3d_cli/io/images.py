"""Single images (PNG previews, projector patterns)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .atomic import atomic_path


def write_png(path, image):
    """Write an 8- or 16-bit grey or BGR image as PNG, atomically."""
    image = np.ascontiguousarray(image)
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise InputError(f"{path}: could not encode PNG")
    with atomic_path(path, suffix=".png") as tmp:
        Path(tmp).write_bytes(buf.tobytes())


def read_image(path):
    """Read an image unchanged (8/16-bit, grey or colour)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image (PNG/TIFF expected)")
    return img
