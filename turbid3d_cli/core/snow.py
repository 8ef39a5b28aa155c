"""Marine snow: suspended flocs lit by the pattern (research/optics.md §7; a model choice,
the notes found no physical model to follow).

Particles are static over a sequence, Poisson-distributed in the projector's field between
50 mm and the far end of the water, with diameters from a power law n(d) ~ d^-3 between the
configured limits. A particle is a Lambertian disc of albedo rho facing the camera: lit by
the pattern at its projector pixel through e^(-c r)/r^2, seen through e^(-c s), it adds
rho/pi * E * e^(-c s) * (pi d^2/4) / (s^2 * pixel solid angle) to the image, spread by a
Gaussian of sigma = max(0.5 px, its image radius). With a line sweep each particle flashes
in one or two frames: a sharp spike in time, as the paper describes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import MarineSnowConfig
from .geometry import in_image, pixels_to_rays, project, rotate, transform
from .render import lit_from_projector

MM = 1e-3
PATCH = 3  # splat radius in pixels


@dataclass
class Particles:
    X_rig: np.ndarray  # (N, 3) mm
    diameter_mm: np.ndarray  # (N,)
    albedo: float


def sample_particles(cfg: MarineSnowConfig, projector, T_rig_proj, rng, *, near_mm=50.0,
                     far_mm=3000.0) -> Particles:
    """Poisson number of particles uniformly in the projector's frustum [near, far]."""
    w, h = projector.width, projector.height
    # frustum volume from the undistorted field at the corners (m^3)
    corners = pixels_to_rays(projector, np.array([-0.5, w - 0.5]), np.array([-0.5, h - 0.5]))
    tx = abs(corners[1, 0] / corners[1, 2] - corners[0, 0] / corners[0, 2])
    ty = abs(corners[1, 1] / corners[1, 2] - corners[0, 1] / corners[0, 2])
    vol = tx * ty * ((far_mm * MM) ** 3 - (near_mm * MM) ** 3) / 3
    n = rng.poisson(cfg.density_per_m3 * vol)
    z = np.cbrt(rng.uniform(near_mm ** 3, far_mm ** 3, n))  # uniform in volume
    u = rng.uniform(-0.5, w - 0.5, n)
    v = rng.uniform(-0.5, h - 0.5, n)
    d = pixels_to_rays(projector, u, v)
    X = rotate(T_rig_proj, d / d[:, 2:3] * z[:, None]) + T_rig_proj[:3, 3]
    lo, hi = cfg.diameter_mm
    # inverse CDF of n(d) ~ d^-3 on [lo, hi]
    q = rng.uniform(0, 1, n)
    diam = 1.0 / np.sqrt(1.0 / lo ** 2 - q * (1.0 / lo ** 2 - 1.0 / hi ** 2))
    return Particles(X, diam, cfg.albedo)


@dataclass
class SnowView:
    """Particles as one camera sees them: splat positions and per-particle weights."""

    px: np.ndarray  # (N,) int pixel column of the splat centre
    py: np.ndarray
    kernels: np.ndarray  # (N, 2 PATCH + 1, 2 PATCH + 1) normalised Gaussian footprints
    weight: np.ndarray  # (N,) radiance scale: image = weight * pattern at (u, v)
    u: np.ndarray  # projector coordinates of the particles
    v: np.ndarray
    index: np.ndarray  # (N,) the particles' indices in `Particles` (those this camera sees)


def snow_view(particles: Particles, device, T_rig_dev, pv, c_per_m, s_end_mm) -> SnowView:
    """Project the particles into one camera; keep those in front of the surface it sees."""
    X = particles.X_rig
    T_dev_rig = np.linalg.inv(T_rig_dev)
    u_c, v_c, z = project(device, transform(T_dev_rig, X))
    ok = (z > 0) & in_image(device, u_c, v_c)
    px = np.clip(np.rint(u_c), 0, device.width - 1).astype(np.intp)
    py = np.clip(np.rint(v_c), 0, device.height - 1).astype(np.intp)
    s = np.linalg.norm(X - T_rig_dev[:3, 3], axis=1)
    ok &= s < s_end_mm[py, px]  # not behind the surface that pixel sees
    Xp = transform(pv.T_dev_rig, X)
    u_p, v_p, zp = project(pv.device, Xp)
    r = np.linalg.norm(Xp, axis=1)
    # only particles the projector's light reaches (not in a surface's shadow)
    ok &= lit_from_projector(pv, u_p, v_p, r, (zp > 0) & in_image(pv.device, u_p, v_p))
    f = math.sqrt(device.K[0, 0] * device.K[1, 1])
    omega = 1.0 / f ** 2  # pixel solid angle (sr)
    area = math.pi * (particles.diameter_mm * MM) ** 2 / 4
    s_m, r_m = s * MM, r * MM
    weight = (particles.albedo / math.pi * np.exp(-c_per_m * (r_m + s_m)) / r_m ** 2
              * area / (s_m ** 2 * omega))
    keep = np.flatnonzero(ok)
    sigma = np.clip(particles.diameter_mm[keep] / 2 * f / s[keep], 0.5, PATCH / 2)
    g = np.arange(-PATCH, PATCH + 1)
    fx_ = u_c[keep] - px[keep]
    fy_ = v_c[keep] - py[keep]
    kx = np.exp(-0.5 * ((g[None, :] - fx_[:, None]) / sigma[:, None]) ** 2)
    ky = np.exp(-0.5 * ((g[None, :] - fy_[:, None]) / sigma[:, None]) ** 2)
    k = ky[:, :, None] * kx[:, None, :]
    k /= k.sum(axis=(1, 2), keepdims=True)
    return SnowView(px[keep], py[keep], k.astype(np.float32), weight[keep].astype(np.float32),
                    u_p[keep], v_p[keep], keep)


def splat(sv: SnowView, lit: np.ndarray, shape) -> np.ndarray:
    """The marine-snow image for per-particle illumination `lit` (N,)."""
    H, W = shape
    img = np.zeros((H + 2 * PATCH, W + 2 * PATCH), np.float32)
    amp = sv.weight * lit
    for i in np.flatnonzero(amp > 0):
        y, x = sv.py[i], sv.px[i]
        img[y:y + 2 * PATCH + 1, x:x + 2 * PATCH + 1] += amp[i] * sv.kernels[i]
    return img[PATCH:PATCH + H, PATCH:PATCH + W]
