"""Pinhole + OpenCV radial/tangential distortion, rays and rigid transforms.

Pure numpy (exact forward model, iterative inverse), so the simulator and the pipeline
share one camera model. Pixel coordinates are pixel-centre based as in OpenCV.
"""

from __future__ import annotations

import numpy as np

from ..models import Device


def distort_normalized(x, y, dist):
    """Ideal normalised coordinates -> distorted normalised coordinates."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def undistort_normalized(xd, yd, dist, iterations=50, tol=1e-12):
    """Distorted -> ideal normalised coordinates by Newton iteration (converges where
    OpenCV's fixed 5-iteration default leaves corner errors)."""
    xd = np.asarray(xd, dtype=np.float64)
    yd = np.asarray(yd, dtype=np.float64)
    if not np.any(dist):
        return xd.copy(), yd.copy()
    x, y = xd.copy(), yd.copy()
    k1, k2, p1, p2, k3 = dist
    for _ in range(iterations):
        fx, fy = distort_normalized(x, y, dist)
        ex, ey = fx - xd, fy - yd
        if max(np.abs(ex).max(initial=0), np.abs(ey).max(initial=0)) < tol:
            break
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
        j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j21 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j21
        x = x - (j22 * ex - j12 * ey) / det
        y = y - (-j21 * ex + j11 * ey) / det
    return x, y


def pixel_grid(width, height):
    """(u, v) pixel-centre coordinates, each (height, width) float64."""
    return np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))


def pixels_to_rays(device: Device, u, v):
    """Unit ray directions (..., 3) in the device frame for pixel coordinates u, v."""
    K = device.K
    xd = (np.asarray(u) - K[0, 2] - K[0, 1] / K[1, 1] * (np.asarray(v) - K[1, 2])) / K[0, 0]
    yd = (np.asarray(v) - K[1, 2]) / K[1, 1]
    x, y = undistort_normalized(xd, yd, device.dist)
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def device_rays(device: Device):
    """Unit rays (H, W, 3) for every pixel of the device, in its own frame."""
    u, v = pixel_grid(device.width, device.height)
    return pixels_to_rays(device, u, v)


def project(device: Device, X):
    """Points X (..., 3) in the device frame -> (u, v, z). z <= 0 is behind the device."""
    X = np.asarray(X, dtype=np.float64)
    z = X[..., 2]
    K = device.K
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # (points at
        x = X[..., 0] / z  # infinity, NaN ones: NaN pixels, said nowhere)
        y = X[..., 1] / z
        xd, yd = distort_normalized(x, y, device.dist)
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
    return u, v, z


def transform(T, X):
    """Apply a 4x4 rigid transform to points (..., 3)."""
    X = np.asarray(X, dtype=np.float64)
    return X @ T[:3, :3].T + T[:3, 3]


def rotate(T, D):
    """Apply the rotation of a 4x4 transform to directions (..., 3)."""
    return np.asarray(D, dtype=np.float64) @ T[:3, :3].T


def in_image(device: Device, u, v, margin=0.5):
    """Whether (u, v) lies on the device's pixel area (pixel-centre convention)."""
    return ((u >= -margin) & (u <= device.width - 1 + margin)
            & (v >= -margin) & (v <= device.height - 1 + margin))


def depth_map_from_points(device: Device, X_cam1):
    """A point cloud (N, 3) in camera 1's frame as a depth map of `device`'s image:
    (z (H, W) float64, NaN where no point falls, z in the device's frame; the number of
    pixels where several points fall, which keep the nearest). Each point goes to the
    pixel its projection is nearest to (lens distortion applied); points behind the
    device, outside its image or not finite are left out."""
    X = transform(device.T_dev_cam1, np.asarray(X_cam1, np.float64).reshape(-1, 3))
    u, v, z = project(device, X)
    with np.errstate(invalid="ignore"):
        col, row = np.rint(u), np.rint(v)  # (pixel centres at whole numbers)
        ok = ((z > 0) & (col >= 0) & (col < device.width) & (row >= 0)
              & (row < device.height))  # (NaN compares False)
    idx = row[ok].astype(np.int64) * device.width + col[ok].astype(np.int64)
    depth = np.full(device.width * device.height, np.inf)
    np.minimum.at(depth, idx, z[ok])
    depth[~np.isfinite(depth)] = np.nan
    several = int((np.bincount(idx, minlength=depth.size) > 1).sum())
    return depth.reshape(device.height, device.width), several
