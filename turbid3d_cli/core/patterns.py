"""Projector sequences and the images that realise them."""

from __future__ import annotations

import numpy as np

from ..models import Sequence, gray_bits_for


def graycode_sequence(projector_width, projector_height, *, columns=True, rows=True) -> Sequence:
    """Gray code for any projector size: ceil(log2(n)) bits per axis, MSB first."""
    return Sequence("graycode", projector_width, projector_height,
                    column_bits=gray_bits_for(projector_width) if columns else 0,
                    row_bits=gray_bits_for(projector_height) if rows else 0)


def line_sweep_sequence(projector_width, projector_height, *, width_px=1.0, step_px=1.0,
                        start_px=0.0, stop_px=None, lines_per_frame=1,
                        spacing_px=0.0, reverse=False) -> Sequence:
    """A line swept from `start_px` to `stop_px` (default: the last column); `reverse`:
    the same columns lit in the opposite order, from right to left (a negative step).

    With several lines per frame, frame i lights start + i*step + j*spacing; the sweep
    then only needs to cover one spacing, and the line a peak belongs to is resolved
    from the depth range in `triangulate` (see docs/sequences.md).
    """
    last = projector_width - 1 if stop_px is None else stop_px
    if lines_per_frame == 1:
        count = int(np.floor((last - start_px) / step_px + 1e-9)) + 1
    else:  # sweep one spacing, half-open, so no column is lit twice
        count = int(np.ceil(min(spacing_px, last - start_px + step_px) / step_px - 1e-9))
    if reverse:  # frame i lights what frame count - 1 - i of the forward sweep lit
        start_px, step_px = start_px + (count - 1) * step_px, -step_px
    return Sequence("line_sweep", projector_width, projector_height, width_px=width_px,
                    step_px=step_px, start_px=start_px, count=count,
                    lines_per_frame=lines_per_frame, spacing_px=spacing_px)


def gray_code(n):
    n = np.asarray(n, dtype=np.int64)
    return n ^ (n >> 1)


def gray_to_binary(g):
    """Inverse Gray code by prefix XOR."""
    g = np.asarray(g, dtype=np.int64).copy()
    shift = 1
    while shift < 64:
        g ^= g >> shift
        shift <<= 1
    return g


def graycode_bit(index, bit, nbits):
    """Bit `bit` (0 = MSB) of the Gray code of `index` (0/1 array)."""
    return (gray_code(index) >> (nbits - 1 - bit)) & 1


def frame_profile_1d(seq: Sequence, i: int):
    """(axis, values) of frame i: 'u' or 'v' and its value per projector column or row,
    or ('all', scalar) for white/black. Values are in [0, 1]; a line covers pixels by area."""
    fr = seq.frame(i)
    if fr.kind == "white":
        return "all", 1.0
    if fr.kind == "black":
        return "all", 0.0
    if fr.kind == "gray_col":
        v = graycode_bit(np.arange(seq.projector_width), fr.bit, seq.column_bits)
        return "u", (1 - v if fr.inverse else v).astype(np.float64)
    if fr.kind == "gray_row":
        v = graycode_bit(np.arange(seq.projector_height), fr.bit, seq.row_bits)
        return "v", (1 - v if fr.inverse else v).astype(np.float64)
    cols = np.arange(seq.projector_width, dtype=np.float64)
    out = np.zeros_like(cols)
    for c in fr.lines:
        lo, hi = c - seq.width_px / 2, c + seq.width_px / 2
        # Pixel k covers [k - 0.5, k + 0.5]: area of overlap with the line.
        out += np.clip(np.minimum(cols + 0.5, hi) - np.maximum(cols - 0.5, lo), 0, 1)
    return "u", np.clip(out, 0, 1)


def pattern_image(seq: Sequence, i: int, bits=8) -> np.ndarray:
    """The projector image of frame i (H, W), uint8 (or uint16 for bits > 8)."""
    axis, values = frame_profile_1d(seq, i)
    h, w = seq.projector_height, seq.projector_width
    top = (1 << bits) - 1
    dtype = np.uint8 if bits <= 8 else np.uint16
    if axis == "all":
        return np.full((h, w), int(round(values * top)), dtype=dtype)
    q = np.round(values * top).astype(dtype)
    if axis == "u":
        return np.broadcast_to(q[None, :], (h, w)).copy()
    return np.broadcast_to(q[:, None], (h, w)).copy()
