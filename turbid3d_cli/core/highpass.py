"""The spatiotemporal high-pass filter of `scan` (paper Fig. 8, step 1).

Design
------
A pixel's time trace holds a sharp ballistic peak (the lit column passes the surface
point), a broad backscatter hump (the light sheet sweeping along the pixel's ray through
the water) and forward-scatter glow from bright objects nearby. In one frame, the
ballistic line is a thin, near-vertical curve in the image (columns of the projector are
planes that contain the vertical; the baseline is horizontal), while backscatter and the
wide tail of the forward-scatter glow are smooth across the row. The filter is two
*guarded ring means*, in time and then along the row:

    u(m, n, p) = x(m, n, p) - mean{ x(m', n, q) : g_t < |q - p| <= W_t, |m' - m| <= r }
    y(m, n, p) = u(m, n, p) - mean{ max(u(m, n', p), 0) : g_x < |n' - n| <= W_x }

* the **guards** exclude the samples the line itself occupies (in frames, and in camera
  pixels across the row), so a peak does not raise its own baseline: its amplitude after
  filtering is its height above the local envelope, and it stays sharp;
* the **rings** estimate the envelope from both sides: a linear trend cancels exactly;
  curvature leaves ``f'' (W^2 + W g + g^2) / 6``, small against a hump tens of frames or
  pixels wide. The spatial ring also removes glow that lights many pixels of a row in the
  same frame (a bright object's halo): it is what makes dark objects next to bright ones
  detectable and what removes most halo peaks in open water;
* the row ring averages only the *positive* part of u: a neighbour's own line leaves
  negative side lobes in u (its peak sits in its temporal ring), and a linear row filter
  would turn those into positive false peaks beside every bright line. With the positive
  part the row ring can only lower a value, never create a peak;
* optional **rows** ``|m' - m| <= r`` average the temporal ring along the line (default
  r = 0: it only lowers the baseline noise slightly and blurs horizontal edges).

The row ring needs only the temporally filtered row of the current frame, so the compiled
version applies it on the fly.

Parameters follow from the line and the optics (no turbidity, no scene). With the line
width w, the projector's optical blur b (columns), the step s (columns per frame) and
the footprint f = f_projector / f_camera (projector columns per camera pixel):

    sigma_t^2 = (w^2 / 12 + b^2 + f^2 / 12) / s^2          [frames; s < 0 sweeps leftwards]
    sigma_x^2 = (w^2 / 12 + b^2) / f^2 + 1 / 12            [camera px]

``g = ceil(3 sigma)``, ``W = g + 8``: 16 ring samples give a baseline that adds ~3 % to
the filtered noise, while W stays short against the envelope.

`highpass_reference` is a plain numpy version for tests and documentation; the streaming
compiled version is fused with peak finding in `core.peaks` (one pass over the data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RING_FRAMES = 8  # frames on each side of the guard that estimate the envelope


@dataclass(frozen=True)
class HighPassDesign:
    """Guarded ring-mean high-pass parameters (frames and image rows)."""

    guard: int  # frames |q - p| <= guard are excluded from the baseline
    half_window: int  # frames |q - p| <= half_window (beyond the guard) form the baseline
    rows_half: int = 0  # rows |m' - m| <= rows_half are averaged along the line
    cols_guard: int = 0  # columns |n' - n| <= cols_guard are excluded from the row ring
    cols_half: int = 0  # columns |n' - n| <= cols_half form it (0: no spatial ring)
    sigma_frames: float = 0.0  # the predicted temporal sigma of a ballistic peak
    sigma_cols: float = 0.0  # the predicted width (sigma, camera px) of the line's image

    def __post_init__(self):
        if self.guard < 1:
            raise ValueError("`guard` must be at least 1 frame")
        if self.half_window <= self.guard:
            raise ValueError("`half_window` must exceed `guard`")
        if self.rows_half < 0:
            raise ValueError("`rows_half` must be >= 0")
        if self.cols_half and not self.cols_half > self.cols_guard >= 1:
            raise ValueError("`cols_half` must exceed `cols_guard` >= 1 (or be 0)")

    @property
    def span(self) -> int:
        """Frames a streaming filter must hold to produce one output frame."""
        return 2 * self.half_window + 2

    def to_dict(self) -> dict:
        return {"guard_frames": self.guard, "half_window_frames": self.half_window,
                "rows_half": self.rows_half, "cols_guard_px": self.cols_guard,
                "cols_half_px": self.cols_half, "peak_sigma_frames": self.sigma_frames,
                "line_sigma_px": self.sigma_cols}


def peak_sigma_frames(*, width_px, step_px, blur_px, footprint_px):
    """Predicted temporal sigma (frames) of a ballistic peak; see the module docstring."""
    if not step_px:  # (negative: a sweep from right to left, the same peak in frames)
        raise ValueError("`step_px` must not be 0")
    var = width_px ** 2 / 12.0 + blur_px ** 2 + footprint_px ** 2 / 12.0
    return math.sqrt(var) / abs(step_px)


def line_sigma_cols(*, width_px, blur_px, footprint_px):
    """Predicted sigma (camera px) of the line's image across the row (module docstring)."""
    var = (width_px ** 2 / 12.0 + blur_px ** 2) / footprint_px ** 2 + 1.0 / 12.0
    return math.sqrt(var)


def design_highpass(*, width_px, step_px, blur_px, footprint_px, rows_half=0,
                    spatial=True, ring=RING_FRAMES) -> HighPassDesign:
    """The filter for a line sweep: guards from the peak's widths, rings of `ring` samples.

    >>> d = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    >>> d.guard, d.half_window, d.cols_guard, d.cols_half
    (2, 10, 3, 11)
    """
    sigma = peak_sigma_frames(width_px=width_px, step_px=step_px, blur_px=blur_px,
                              footprint_px=footprint_px)
    guard = max(1, int(math.ceil(3.0 * sigma - 1e-9)))
    sx = line_sigma_cols(width_px=width_px, blur_px=blur_px, footprint_px=footprint_px)
    cols_guard = max(1, int(math.ceil(3.0 * sx - 1e-9))) if spatial else 0
    return HighPassDesign(guard=guard, half_window=guard + int(ring), rows_half=int(rows_half),
                          cols_guard=cols_guard, cols_half=cols_guard + int(ring) if spatial
                          else 0, sigma_frames=sigma, sigma_cols=sx)


def highpass_reference(cube, design: HighPassDesign):
    """Filter a whole (frames, rows, cols) cube in memory (reference implementation).

    Near the first and last frames and rows the ring is truncated to what exists.
    Returns float64 of the same shape.
    """
    x = np.asarray(cube, dtype=np.float64)
    if x.ndim != 3:
        raise ValueError(f"`cube` must be (frames, rows, cols), got shape {x.shape}")
    n, h, _ = x.shape
    r = design.rows_half
    # sum over rows m-r..m+r (clipped), per frame
    cs = np.cumsum(np.pad(x, ((0, 0), (1, 0), (0, 0))), axis=1)
    lo = np.clip(np.arange(h) - r, 0, h)
    hi = np.clip(np.arange(h) + r + 1, 0, h)
    rows = cs[:, hi] - cs[:, lo]
    nrows = (hi - lo)[None, :, None]
    ct = np.cumsum(np.pad(rows, ((1, 0), (0, 0), (0, 0))), axis=0)

    def window(half):
        a = np.clip(np.arange(n) - half, 0, n)
        b = np.clip(np.arange(n) + half + 1, 0, n)
        return ct[b] - ct[a], (b - a)[:, None, None]

    so, no = window(design.half_window)
    si, ni = window(design.guard)
    u = x - (so - si) / ((no - ni) * nrows)
    if not design.cols_half:
        return u
    w = x.shape[2]
    cp = np.cumsum(np.pad(np.maximum(u, 0), ((0, 0), (0, 0), (1, 0))), axis=2)

    def cols(half):
        a = np.clip(np.arange(w) - half, 0, w)
        b = np.clip(np.arange(w) + half + 1, 0, w)
        return cp[..., b] - cp[..., a], (b - a)

    so, no = cols(design.cols_half)
    si, ni = cols(design.cols_guard)
    return u - (so - si) / (no - ni)
