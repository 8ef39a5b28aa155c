"""Projector coordinates of board corners from decoded Gray code maps (DESIGN §2).

The projector is calibrated as an inverse camera: for every board corner seen by a
camera, its projector pixel is interpolated from the decoded (column, row) of the
camera pixels around it. The board is planar, so around a corner the camera-to-
projector map is a homography (lens distortion is negligible over a patch). The
homography is fitted with RANSAC, so that mis-decoded pixels (edges, specular spots,
scatter) are rejected, and the corner is only used when enough pixels decoded.
Decoded values are projector pixel indices, i.e. unbiased estimates (+-0.5 uniform) of
the continuous projector coordinate of each camera pixel's centre.
"""

from __future__ import annotations

import cv2
import numpy as np


def patch_half_size(spacing_px: float) -> int:
    """Half-size of the patch around a corner: half a square, within [5, 25] px."""
    return int(np.clip(round(0.5 * spacing_px), 5, 25))


def projector_corners(corners, usable, col, row, valid, *, half=None, spacing_px=20.0,
                      min_fraction=0.15, ransac_px=1.5):
    """Projector (u, v) of each camera corner.

    Parameters
    ----------
    corners : (N, 2) camera px; usable : (N,) bool
    col, row : (H, W) decoded projector column / row (int, -1 invalid); valid : (H, W) bool
    half : patch half-size (px), default from `spacing_px`
    min_fraction : fraction of the patch that must decode for the corner to count

    Returns
    -------
    proj : (N, 2) float64 (NaN where not found); ok : (N,) bool;
    n_pixels : (N,) int decoded pixels used (RANSAC inliers); rms : (N,) float, the
    inliers' RMS residual (projector px).
    """
    corners = np.asarray(corners, np.float64)
    n = len(corners)
    h_img, w_img = valid.shape
    half = patch_half_size(spacing_px) if half is None else int(half)
    need = max(16, int(min_fraction * (2 * half + 1) ** 2))
    proj = np.full((n, 2), np.nan)
    ok = np.zeros(n, bool)
    n_pix = np.zeros(n, np.int64)
    rms = np.full(n, np.nan)
    for k in range(n):
        if not usable[k]:
            continue
        u, v = corners[k]
        x0, x1 = int(round(u)) - half, int(round(u)) + half  # inclusive
        y0, y1 = int(round(v)) - half, int(round(v)) + half
        if x0 < 0 or y0 < 0 or x1 >= w_img or y1 >= h_img:
            continue
        m = valid[y0:y1 + 1, x0:x1 + 1]
        if m.sum() < need:
            continue
        ys, xs = np.nonzero(m)
        src = np.stack([xs + x0 - u, ys + y0 - v], 1).astype(np.float64)  # centred: conditioning
        dst = np.stack([col[y0:y1 + 1, x0:x1 + 1][m], row[y0:y1 + 1, x0:x1 + 1][m]],
                       1).astype(np.float64)
        H, inl = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px, maxIters=500,
                                    confidence=0.995)
        if H is None:
            continue
        inl = inl.ravel().astype(bool)
        if inl.sum() < need:
            continue
        p = cv2.perspectiveTransform(np.zeros((1, 1, 2)), H)[0, 0]
        pred = cv2.perspectiveTransform(src[inl][:, None], H)[:, 0]
        proj[k] = p
        ok[k] = True
        n_pix[k] = int(inl.sum())
        rms[k] = float(np.sqrt(np.mean(np.sum((pred - dst[inl]) ** 2, axis=1))))
    return proj, ok, n_pix, rms
