"""Single images (PNG previews, projector patterns, another method's depth maps)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import tifffile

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


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the empty IEND chunk every PNG ends with


def png_is_whole(path) -> bool:
    """Whether a file begins as a PNG and ends with its closing IEND chunk (a copy cut
    short does not); no pixel is decoded."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_PNG_SIGNATURE))
            fh.seek(0, 2)
            if fh.tell() < len(_PNG_SIGNATURE) + len(_PNG_END):
                return False
            fh.seek(-len(_PNG_END), 2)
            return head == _PNG_SIGNATURE and fh.read() == _PNG_END
    except OSError:
        return False


def read_depth_map(path):
    """A depth map as float64 (rows, cols): a .npy array, a TIFF (any numeric type, one
    page) or another image OpenCV reads unchanged (a 16-bit PNG in mm, as depth cameras
    write). The values as stored; what they mean is the caller's."""
    p = Path(path)
    suffix = p.suffix.lower()
    try:
        if suffix == ".npy":
            a = np.load(p, allow_pickle=False)
        elif suffix in (".tif", ".tiff"):
            a = tifffile.imread(p)
        else:
            a = read_image(p)
    except (OSError, ValueError, tifffile.TiffFileError) as exc:
        raise InputError(f"{path}: not a readable depth map ({exc}); write it as a float "
                         f"TIFF or a .npy array") from None
    a = np.asarray(a)
    if a.ndim == 3 and 1 in (a.shape[0], a.shape[-1]):  # (1, H, W) or (H, W, 1)
        a = a.reshape(a.shape[1:] if a.shape[0] == 1 else a.shape[:-1])
    if a.ndim != 2 or a.dtype.kind not in "fiu":
        raise InputError(f"{path}: a depth map is one 2-D array of numbers (rows x cols), "
                         f"this is {a.dtype} of shape {a.shape}")
    return a.astype(np.float64)


def read_image(path):
    """Read an image unchanged (8/16-bit, grey or colour)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image (PNG/TIFF expected)")
    return img
