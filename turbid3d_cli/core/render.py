"""Image formation for one camera of the rig in turbid water (research/optics.md, recipe R).

Each frame is the sum of, in radiance units where a projector pixel has unit intensity
and distances are in metres:

* direct light: the pattern on the surface, Beer-Lambert on both legs, inverse square,
  incidence angle, albedo and a specular lobe, projector shadowing, camera occlusion;
* projector-side forward scatter: the pattern spread by the small-angle line spread
  function of the projector->surface path (weight exp(-G r) - exp(-c r));
* camera-side forward scatter: the surface radiance spread by the range-dependent point
  spread function of the surface->camera path (sharp core, wide tail);
* backscatter: single scattering of the ballistic light sheet along each camera ray
  (closed form for lines, quadrature for area patterns), plus the backscatter of the
  forward-broadened sheet (quadrature at low resolution), with the Fournier-Forand
  phase function.

`sensor.py` turns radiance into electrons and digital numbers. Geometry is computed once
per (scene, camera) in `CameraView`; kernels once per (water, camera) in `WaterKernels`;
a frame is then a few vectorised passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..models import Device, Sequence
from . import kernels as K
from . import render_kernels as RK
from .geometry import device_rays, in_image, pixels_to_rays, project, rotate, transform
from .mathutil import box_blur_profile
from .patterns import frame_profile_1d
from .scene import albedo_of, cast, occluded
from .water import IOP, REFERENCE_C_PER_M, phase_lut

MM = 1e-3  # mm -> m
NEAR_MM = 20.0  # backscatter starts this far along the ray (port / near clip)
FINE = 8  # samples per projector pixel of the 1-D pattern profiles


@dataclass
class ProjectorView:
    """The projector seen as an inverse camera, in the rig frame."""

    device: Device
    T_rig_dev: np.ndarray
    T_dev_rig: np.ndarray
    range_map_mm: np.ndarray  # (Hp, Wp) distance to the first surface (inf: open water)
    blur_px: float

    @property
    def centre(self):
        return self.T_rig_dev[:3, 3]


def projector_view(device: Device, T_rig_dev, objects, blur_px) -> ProjectorView:
    rays = device_rays(device)
    D = rotate(T_rig_dev, rays.reshape(-1, 3))
    O = T_rig_dev[:3, 3]
    hit = cast(objects, O, D)
    rng = hit.t.reshape(device.height, device.width)
    return ProjectorView(device, T_rig_dev, np.linalg.inv(T_rig_dev), rng, blur_px)


def projector_coords(pv: ProjectorView, X_rig):
    """(u, v, r_mm, inside) of rig-frame points in the projector."""
    Xp = transform(pv.T_dev_rig, X_rig)
    u, v, z = project(pv.device, Xp)
    r = np.linalg.norm(Xp, axis=-1)
    inside = (z > 0) & in_image(pv.device, u, v)
    return u, v, r, inside


def lit_from_projector(pv: ProjectorView, u, v, r_mm, inside, margin_mm=2.0):
    """Whether points in the water at projector coords (u, v), distance r, are reached by
    the projector's light (nothing nearer along that projector ray)."""
    iu = np.clip(np.rint(np.nan_to_num(u)), 0, pv.device.width - 1).astype(np.intp)
    iv = np.clip(np.rint(np.nan_to_num(v)), 0, pv.device.height - 1).astype(np.intp)
    return inside & (r_mm < pv.range_map_mm[iv, iu] - margin_mm)


@dataclass
class CameraView:
    """Per-pixel geometry of one camera against one scene (rig frame, mm)."""

    device: Device
    height: int
    width: int
    surface: np.ndarray  # bool (H, W)
    obj: np.ndarray  # int (H, W), -1: open water
    s_mm: np.ndarray  # range along the ray to the surface (inf: none)
    point_rig: np.ndarray  # (H, W, 3)
    albedo: np.ndarray  # (H, W) supersampled
    u_s: np.ndarray  # projector coords of the surface point
    v_s: np.ndarray
    r_p_mm: np.ndarray  # surface -> projector distance
    lit: np.ndarray  # bool: inside the projector's field, facing it, not shadowed
    illum_geom: np.ndarray  # cos(i) / r_p^2 (1/m^2) where lit, else 0
    brdf: np.ndarray  # (H, W) reflectance towards the camera (1/sr)
    origin_rig: np.ndarray  # (3,)
    dirs_rig: np.ndarray  # (H, W, 3)
    # sheet geometry (projector frame): X(s) = A + s B, s in mm
    A_proj: np.ndarray
    B_proj: np.ndarray  # (H, W, 3)
    s_end_mm: np.ndarray  # end of the water column along each ray


def camera_view(device: Device, T_rig_dev, objects, pv: ProjectorView, *, supersample=2,
                extent_mm=3000.0) -> CameraView:
    H, W = device.height, device.width
    rays = device_rays(device)
    D = rotate(T_rig_dev, rays.reshape(-1, 3))
    O = T_rig_dev[:3, 3].copy()
    hit = cast(objects, O, D)
    surface = np.isfinite(hit.t)
    albedo = _supersampled_albedo(device, T_rig_dev, objects, hit, supersample)

    X = hit.point
    # open-water pixels get a far point so that no coordinate is undefined
    X_safe = np.where(surface[:, None], X, O + D * extent_mm)
    u_s, v_s, r_p, inside = projector_coords(pv, X_safe)
    off_field = ~surface | ~np.isfinite(u_s) | ~np.isfinite(v_s)
    u_s = np.where(off_field, -1e4, u_s)
    v_s = np.where(off_field, -1e4, v_s)
    to_proj = (pv.centre - X) / np.maximum(r_p, 1e-9)[:, None]
    cos_i = np.einsum("ij,ij->i", hit.normal, to_proj)
    facing = cos_i > 0
    cand = surface & inside & facing
    shadow = np.zeros_like(cand)
    idx = np.flatnonzero(cand)
    if idx.size:
        shadow[idx] = occluded(objects, X[idx] + hit.normal[idx] * 1e-3, to_proj[idx],
                               r_p[idx])
    lit = cand & ~shadow
    r_m = np.maximum(r_p, 1.0) * MM
    illum_geom = np.where(lit, cos_i / r_m ** 2, 0.0)

    to_cam = -D
    brdf = albedo / math.pi
    spec = np.zeros(len(D))
    for i, prim in enumerate(objects):
        m = (hit.obj == i) & surface
        if prim.specular > 0 and np.any(m):
            h = to_proj[m] + to_cam[m]
            h /= np.linalg.norm(h, axis=-1, keepdims=True)
            nh = np.clip(np.einsum("ij,ij->i", hit.normal[m], h), 0, 1)
            n_exp = 2.0 / prim.roughness ** 2 - 2.0
            # Blinn-Phong normalised as a BRDF ((n + 8) / 8 pi): directional albedo ~1
            spec[m] = prim.specular * (n_exp + 8) / (8 * math.pi) * nh ** n_exp
    brdf = np.where(surface, brdf + spec, 0.0)

    A = transform(pv.T_dev_rig, O)
    B = rotate(pv.T_dev_rig, D)
    s_end = np.where(surface, hit.t, extent_mm)
    sh = (H, W)
    return CameraView(
        device=device, height=H, width=W, surface=surface.reshape(sh),
        obj=hit.obj.reshape(sh), s_mm=hit.t.reshape(sh), point_rig=X.reshape(H, W, 3),
        albedo=albedo.reshape(sh), u_s=u_s.reshape(sh), v_s=v_s.reshape(sh),
        r_p_mm=r_p.reshape(sh), lit=lit.reshape(sh),
        illum_geom=illum_geom.reshape(sh).astype(np.float32),
        brdf=brdf.reshape(sh).astype(np.float32), origin_rig=O,
        dirs_rig=D.reshape(H, W, 3), A_proj=A, B_proj=B.reshape(H, W, 3),
        s_end_mm=s_end.reshape(sh))


def _supersampled_albedo(device, T_rig_dev, objects, centre_hit, ss):
    """Mean albedo over ss x ss sub-pixel rays that hit the same object as the centre ray
    (antialiased texture and board edges; no blending across depth discontinuities)."""
    base = albedo_of(objects, centre_hit)
    # only textured surfaces vary within a pixel (silhouettes average one object only)
    textured = [i for i, o in enumerate(objects) if _is_textured(o)]
    idx = np.flatnonzero(np.isin(centre_hit.obj, textured))
    if ss <= 1 or idx.size == 0:
        return base
    W = device.width
    u = (idx % W).astype(np.float64)
    v = (idx // W).astype(np.float64)
    total = np.zeros(idx.size)
    count = np.zeros(idx.size)
    O = T_rig_dev[:3, 3]
    for dy in (np.arange(ss) + 0.5) / ss - 0.5:
        for dx in (np.arange(ss) + 0.5) / ss - 0.5:
            d = pixels_to_rays(device, u + dx, v + dy)
            hit = cast(objects, O, rotate(T_rig_dev, d))
            same = (hit.obj == centre_hit.obj[idx]) & np.isfinite(hit.t)
            total += np.where(same, albedo_of(objects, hit), 0)
            count += same
    out = base.copy()
    out[idx] = np.where(count > 0, total / np.maximum(count, 1), base[idx])
    return out


def _is_textured(prim):
    return hasattr(prim, "board") or (prim.texture_kind != "none"
                                      and prim.texture_contrast > 0)


# --------------------------------------------------------------------------- kernels


@dataclass
class WaterKernels:
    """Forward-scatter kernels of one water for one camera and the projector."""

    iop: IOP
    cam_bins_m: np.ndarray
    cam_k0: np.ndarray  # (H, W) tent index into cam_bins
    cam_w: np.ndarray  # (H, W) tent weight on k0 + 1
    psf_core: np.ndarray | None  # full-resolution core shape (unit sum); None if unsplit
    psf_core_weight: np.ndarray  # per range bin: the core's share of the scattered light
    psf_tail_fft: list  # per range bin: tail (or whole kernel) rfft2 on the padded grid
    tail_factor: int
    pad_shape: tuple
    proj_bins_m: np.ndarray
    proj_k0: np.ndarray  # tent index of r_p per pixel
    proj_w: np.ndarray
    lsf_u: np.ndarray  # (bins, n) scattered line spread along u on the FINE grid
    lsf_v: np.ndarray  # (bins, n) along v
    lsf_half: int  # half width in projector pixels
    # the same for light reaching the water along the camera rays (backscatter), whose
    # projector distances span the whole water column, not only the lit surfaces
    water_bins_m: np.ndarray = None
    lsf_u_water: np.ndarray = None
    lsf_v_water: np.ndarray = None

    @property
    def scatters(self) -> bool:
        return self.iop.b > 0


def water_kernels(iop: IOP, view: CameraView, pv: ProjectorView, *, range_bins=6,
                  lsf_half=None, extent_mm=3000.0) -> WaterKernels:
    dev = view.device
    H, W = view.height, view.width
    s = view.s_mm[view.surface] * MM
    r = view.r_p_mm[view.lit] * MM
    s_lo, s_hi = (s.min(), s.max()) if s.size else (0.5, 1.0)
    r_lo, r_hi = (r.min(), r.max()) if r.size else (0.5, 1.0)

    def nbins(lo, hi):
        return int(min(range_bins, max(2, math.ceil(math.log(hi / lo) / math.log(1.15)) + 1)))

    cam_bins = K.range_bins(s_lo, s_hi, nbins(s_lo, s_hi))
    proj_bins = K.range_bins(r_lo, r_hi, nbins(r_lo, r_hi))
    cam_k0, cam_w = K.tent_weights(cam_bins, np.where(view.surface, view.s_mm * MM, s_lo))
    proj_k0, proj_w = K.tent_weights(proj_bins, np.where(view.lit, view.r_p_mm * MM, r_lo))
    pw = pv.device
    lsf_half = lsf_half or int(pw.width)
    tail_factor = max(1, W // 320)
    pad = (_fast_len(2 * H // tail_factor), _fast_len(2 * W // tail_factor))
    cores, tails, core_sums = [], [], []
    lsf_u = np.zeros((len(proj_bins), 2 * lsf_half * FINE + 1), np.float32)
    lsf_v = np.zeros_like(lsf_u)
    water_bins = K.range_bins(NEAR_MM * MM, extent_mm * MM, max(8, range_bins))
    lsf_u_water = np.zeros((len(water_bins), lsf_u.shape[1]), np.float32)
    lsf_v_water = np.zeros_like(lsf_u_water)
    if iop.b > 0:
        for k, R in enumerate(water_bins):
            lsf_u_water[k] = K.line_spread(iop, R, 1.0 / pw.K[0, 0], lsf_half, oversample=FINE)[1]
            lsf_v_water[k] = K.line_spread(iop, R, 1.0 / pw.K[1, 1], lsf_half, oversample=FINE)[1]
        pitch_cam = 1.0 / math.sqrt(dev.K[0, 0] * dev.K[1, 1])
        size = int(2 ** math.ceil(math.log2(2 * max(H, W))))
        for R in cam_bins:
            psf = K.psf_2d(iop, R, pitch_cam, size).astype(np.float32)
            core, tail_fft = _split_psf(psf, tail_factor, pad, H, W)
            if core is not None:
                core_sums.append(float(core.sum()))
                cores.append(core / max(core_sums[-1], 1e-30))
            tails.append(tail_fft)
        for k, R in enumerate(proj_bins):
            _, lu = K.line_spread(iop, R, 1.0 / pw.K[0, 0], lsf_half, oversample=FINE)
            _, lv = K.line_spread(iop, R, 1.0 / pw.K[1, 1], lsf_half, oversample=FINE)
            lsf_u[k] = lu
            lsf_v[k] = lv
    # The sharp cores of the range bins differ in weight far more than in shape: one
    # mean shape, applied once per frame to the weight-mixed image (docs/physics.md).
    core_shape = np.mean(cores, axis=0).astype(np.float32) if cores else None
    return WaterKernels(iop, cam_bins, cam_k0, cam_w, core_shape,
                        np.array(core_sums, np.float32), tails, tail_factor, pad,
                        proj_bins, proj_k0, proj_w, lsf_u, lsf_v, lsf_half, water_bins,
                        lsf_u_water, lsf_v_water)


def _fast_len(n):
    return cv2.getOptimalDFTSize(int(n))


def _split_psf(psf, factor, pad, H, W, core_radius=8):
    """Full-resolution core (or the whole kernel when factor == 1) and the rfft2 of the
    low-resolution tail on the padded grid."""
    c = psf.shape[0] // 2
    if factor == 1:
        hh, hw = min(c, pad[0] // 2), min(c, pad[1] // 2)
        kern = psf[c - hh:c + hh, c - hw:c + hw]
        return None, _kernel_fft(kern, pad)
    core = psf[c - core_radius:c + core_radius + 1, c - core_radius:c + core_radius + 1].copy()
    tail = psf.copy()
    tail[c - core_radius:c + core_radius + 1, c - core_radius:c + core_radius + 1] = 0
    n = (psf.shape[0] // factor - 1) * factor  # one block less: room to centre them
    off = c - (n // 2 // factor) * factor - factor // 2  # blocks centred on the kernel
    t = tail[off:off + n, off:off + n].reshape(n // factor, factor, n // factor, factor)
    low = t.sum(axis=(1, 3))  # energy-preserving pooling
    lc = low.shape[0] // 2
    hh, hw = min(lc, pad[0] // 2), min(lc, pad[1] // 2)
    return core, _kernel_fft(low[lc - hh:lc + hh, lc - hw:lc + hw], pad)


def _kernel_fft(kern, pad):
    """rfft2 of a centred kernel placed with its centre at (0, 0) of the padded grid."""
    grid = np.zeros(pad, np.float32)
    kh, kw = kern.shape
    cy, cx = kh // 2, kw // 2
    grid[:kh - cy, :kw - cx] = kern[cy:, cx:]
    grid[-cy:, :kw - cx] = kern[:cy, cx:] if cy else grid[-cy:, :kw - cx]
    grid[:kh - cy, -cx:] = kern[cy:, :cx] if cx else grid[:kh - cy, -cx:]
    if cy and cx:
        grid[-cy:, -cx:] = kern[:cy, :cx]
    return np.fft.rfft2(grid)


# --------------------------------------------------------------------------- backscatter


@dataclass
class BackscatterGeometry:
    """Static per-ray quantities for the backscatter terms."""

    # quadrature samples at low resolution: (h, w, S)
    factor: int
    low_shape: tuple
    u: np.ndarray
    v: np.ndarray
    r_m: np.ndarray  # projector distance of each sample (m)
    du: np.ndarray  # projector columns (rows) a sample's segment of the ray spans: lookups
    dv: np.ndarray  # average over it, so no sample shows as a spike of its own
    k0: np.ndarray
    w: np.ndarray
    weight_ballistic: np.ndarray  # b p(theta) exp(-c r - G s) / r^2 ds  (per unit pattern)
    weight_broad: np.ndarray  # b p(theta) exp(-G s) / r^2 ds (times the scattered profile)


def backscatter_geometry(view: CameraView, pv: ProjectorView, wk: WaterKernels,
                         samples=24) -> BackscatterGeometry:
    iop = wk.iop
    H, W = view.height, view.width
    f = max(1, int(round(max(H, W) / 80)))
    h, w = (H + f - 1) // f, (W + f - 1) // f
    ys = np.minimum(np.arange(h) * f + f // 2, H - 1)
    xs = np.minimum(np.arange(w) * f + f // 2, W - 1)
    d = view.dirs_rig[np.ix_(ys, xs)]
    s_end = np.minimum(view.s_end_mm[np.ix_(ys, xs)], 1e9)
    s0 = NEAR_MM
    # stratified samples in log-distance (backscatter is strongest near the rig)
    t = (np.arange(samples) + 0.5) / samples
    span = np.maximum(s_end - s0, 1.0)
    ls = np.log(s0) + t[None, None, :] * (np.log(s0 + span) - np.log(s0))[..., None]
    s = np.exp(ls)  # (h, w, S)
    ds = s * (np.log(s0 + span) - np.log(s0))[..., None] / samples
    X = view.origin_rig + d[:, :, None, :] * s[..., None]
    u, v, r, inside = projector_coords(pv, X)
    ends = [projector_coords(pv, view.origin_rig + d[:, :, None, :] * (s + sign * ds / 2)[
        ..., None]) for sign in (-1.0, 1.0)]
    du = np.abs(np.nan_to_num(ends[1][0] - ends[0][0]))
    dv = np.abs(np.nan_to_num(ends[1][1] - ends[0][1]))
    inside = lit_from_projector(pv, u, v, r, inside)
    inc = (X - pv.centre) / np.maximum(r, 1e-9)[..., None]
    cos_t = np.einsum("hwsi,hwi->hws", inc, -d)
    cgrid, p = phase_lut(iop.backscatter_fraction)
    ph = np.interp(cos_t, cgrid, p)
    r_m = np.maximum(r, 1.0) * MM
    base = iop.b * ph * ds * MM / r_m ** 2 * inside
    w_bal = base * np.exp(-iop.c * r_m - iop.G * s * MM)  # as the sheet: smooth glow kept
    w_brd = base * np.exp(-iop.G * s * MM)
    k0, tw = K.tent_weights(wk.water_bins_m, r_m)
    return BackscatterGeometry(
        factor=f, low_shape=(h, w), u=u.astype(np.float32),
        v=v.astype(np.float32), r_m=r_m.astype(np.float32), du=du.astype(np.float32),
        dv=dv.astype(np.float32), k0=k0, w=tw,
        weight_ballistic=w_bal.astype(np.float32), weight_broad=w_brd.astype(np.float32))


def sheet_backscatter(view: CameraView, pv: ProjectorView, iop: IOP, column, width_px):
    """Closed-form single scattering of a thin vertical sheet (one lit projector column of
    `width_px` at `column`) along every camera ray (research/optics.md §4.2).

    With lens distortion a projector column is a curved surface, not a plane. Along one
    camera ray the undistorted projector row y/z barely changes, so the column is solved
    as the plane x/z = x_u(column, y) at the ray's own y/z, refined twice."""
    P = pv.device.K
    fx, cx = P[0, 0], P[0, 2]
    A, B = view.A_proj, view.B_proj
    dist = pv.device.dist
    xd = (column - cx) / fx
    with np.errstate(divide="ignore", invalid="ignore"):
        y_n = B[..., 1] / B[..., 2]
        for _ in range(2):
            a = _undistort_x(xd, y_n, dist)  # plane x = a z in the projector frame
            s = (a * A[2] - A[0]) / (B[..., 0] - a * B[..., 2])
            X = A + B * s[..., None]
            y_n = np.where(X[..., 2] > 0, X[..., 1] / X[..., 2], y_n)
        z = X[..., 2]
        # |du/ds| in projector columns per mm: pinhole derivative times the distortion's
        # d x_d / d x at the crossing (the projector row is constant along the ray)
        dudz = fx * np.abs(B[..., 0] * A[2] - A[0] * B[..., 2]) / (A[2] + s * B[..., 2]) ** 2
        dudz = dudz * _dxd_dx(a, y_n, dist)
        ds_mm = width_px / dudz
        _, v, _ = project(pv.device, X)
    ok = ((s > NEAR_MM) & (s < view.s_end_mm) & (z > 0) & (v >= -0.5)
          & (v <= pv.device.height - 0.5) & np.isfinite(ds_mm))
    r = np.linalg.norm(X, axis=-1)
    ok = lit_from_projector(pv, np.full_like(v, column), np.nan_to_num(v), r, ok)
    inc = X / np.maximum(r, 1e-9)[..., None]
    cos_t = -np.einsum("hwi,hwi->hw", inc, B)
    cgrid, p = phase_lut(iop.backscatter_fraction)
    ph = np.interp(np.nan_to_num(cos_t), cgrid, p)
    r_m = r * MM
    with np.errstate(invalid="ignore", over="ignore"):
        # the camera leg keeps the light forward-scattered within the smooth sheet glow
        L = iop.b * ph * np.exp(-iop.c * r_m - iop.G * s * MM) / r_m ** 2 * ds_mm * MM
    return np.where(ok, L, 0.0).astype(np.float32)


def _dxd_dx(x, y, dist):
    """d x_distorted / d x at undistorted (x, y)."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dr = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    return radial + 2 * x * x * dr + 2 * p1 * y + 6 * p2 * x


def _undistort_x(xd, y, dist, iterations=4):
    """Undistorted x whose distorted x (at undistorted y) is xd: 1-D Newton."""
    x = np.full(np.shape(y), xd, dtype=np.float64)
    k1, k2, p1, p2, k3 = dist
    if not np.any(dist):
        return x
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        f = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
        dr = k1 + r2 * (2 * k2 + 3 * k3 * r2)
        df = radial + 2 * x * x * dr + 2 * p1 * y + 6 * p2 * x
        x = x - f / df
    return x


# --------------------------------------------------------------------------- frames


@dataclass
class FrameComponents:
    direct: np.ndarray  # ballistic direct light (radiance)
    forward: np.ndarray  # projector- and camera-side forward scatter
    back: np.ndarray  # backscatter
    snow: np.ndarray | float = 0.0  # marine snow

    @property
    def total(self):
        return self.direct + self.forward + self.back + self.snow


class FrameRenderer:
    """Renders any frame of a sequence for one camera, one scene, one water."""

    def __init__(self, view: CameraView, pv: ProjectorView, wk: WaterKernels,
                 bs: BackscatterGeometry | None, snow=None):
        self.snow = snow  # core.snow.SnowView or None
        self.view = view
        self.pv = pv
        self.wk = wk
        self.bs = bs
        iop = wk.iop
        v = view
        self.cam_att = np.where(v.surface, np.exp(-iop.c * v.s_mm * MM), 0).astype(np.float32)
        self.proj_att = np.where(v.lit, np.exp(-iop.c * v.r_p_mm * MM), 0).astype(np.float32)
        self.radiance_scale = (v.brdf * v.illum_geom).astype(np.float32)
        self._cam_bin_weight = _tent_bin_weights(wk.cam_k0, wk.cam_w, len(wk.cam_bins_m))
        self._proj_bin_weight = _tent_bin_weights(wk.proj_k0, wk.proj_w, len(wk.proj_bins_m))
        # contiguous per-pixel inputs of the compiled kernels
        # the sheet backscatter is smooth across the image: large sensors evaluate it on
        # every other pixel and interpolate
        f = self._sheet_factor = 2 if v.width > 640 else 1
        self._B = [np.ascontiguousarray(v.B_proj[::f, ::f, k]) for k in range(3)]
        self._s_end = np.ascontiguousarray(v.s_end_mm[::f, ::f], dtype=np.float64)
        Pk = pv.device.K
        self._Kp = np.array([Pk[0, 0], Pk[0, 2], Pk[1, 1], Pk[1, 2]])
        self._range_map = np.ascontiguousarray(np.minimum(pv.range_map_mm, 1e12))
        self._cos_grid, self._phase = phase_lut(iop.backscatter_fraction)
        self._u_s = np.ascontiguousarray(v.u_s, dtype=np.float64)
        self._lit = np.ascontiguousarray(v.lit)
        # offsets (fine grid) of the 1-D profiles
        self._fine_u = (np.arange(pv.device.width * FINE) + 0.5) / FINE - 0.5
        self._fine_v = (np.arange(pv.device.height * FINE) + 0.5) / FINE - 0.5

    # -- projector side
    def _illumination_line(self, columns, width_px):
        """(ballistic, scattered) irradiance factors per pixel for line frames."""
        v, wk, pv = self.view, self.wk, self.pv
        bal = np.empty(v.u_s.shape, np.float32)
        sca = np.empty(v.u_s.shape, np.float32)
        table = (self.line_scatter_table(width_px) if wk.scatters
                 else np.zeros((2, 2), np.float32))
        RK.line_illumination_kernel(self._u_s, self._lit, wk.proj_k0, wk.proj_w,
                                    np.asarray(columns, np.float64), float(width_px),
                                    float(pv.blur_px), table, float(wk.lsf_half * FINE),
                                    float(FINE), bal, sca, wk.scatters)
        return bal, sca

    def _sheet(self, column, width_px):
        out = np.empty(self._s_end.shape, np.float32)
        iop, pv = self.wk.iop, self.pv
        RK.sheet_backscatter_kernel(self._B[0], self._B[1], self._B[2], self._s_end,
                                    np.asarray(self.view.A_proj, np.float64), float(column),
                                    float(width_px), self._Kp, pv.device.dist,
                                    pv.device.height, self._range_map, self._cos_grid,
                                    self._phase, iop.b, iop.c, iop.G, NEAR_MM, out)
        if self._sheet_factor > 1:
            H, W = self.view.height, self.view.width
            f = self._sheet_factor
            big = cv2.resize(out, (out.shape[1] * f, out.shape[0] * f),
                             interpolation=cv2.INTER_LINEAR)
            out = np.ascontiguousarray(big[:H, :W])
        return out

    def line_scatter_table(self, width_px, water=False):
        """Scattered irradiance of one projected line (box of `width_px`, optics blur)
        against the offset from its centre, per projector range bin (the surfaces' bins,
        or the water column's with `water`), on the FINE grid: the line spread function
        convolved with the line's own profile."""
        cache = self.__dict__.setdefault("_line_tables", {})
        key = (width_px, water)
        if key not in cache:
            wk, pv = self.wk, self.pv
            half = int(math.ceil(width_px / 2 + 5 * max(pv.blur_px, 0.3)))
            x = np.arange(-half * FINE, half * FINE + 1) / FINE
            prof = box_blur_profile(x, width_px, pv.blur_px) / FINE
            rows = wk.lsf_u_water if water else wk.lsf_u
            cache[key] = np.stack([
                _fft_convolve_same(row.astype(np.float64), prof) for row in rows
            ]).astype(np.float32)
        return cache[key]

    def _area_profiles(self, axis, values, water=False):
        """Pattern profile on the fine grid: (ballistic blurred, per-bin scattered)."""
        wk, pv = self.wk, self.pv
        vals = np.repeat(values, FINE).astype(np.float64)
        sig = pv.blur_px * FINE
        if sig > 0:
            r = int(math.ceil(4 * sig))
            g = np.exp(-0.5 * (np.arange(-r, r + 1) / sig) ** 2)
            bal = np.convolve(np.pad(vals, r, mode="edge"), g / g.sum(), mode="valid")
        else:
            bal = vals
        sca = []
        if wk.scatters:
            if water:
                table = wk.lsf_u_water if axis == "u" else wk.lsf_v_water
            else:
                table = wk.lsf_u if axis == "u" else wk.lsf_v
            for k in range(table.shape[0]):
                # the table is per pixel: x 1/FINE to integrate over the fine grid
                sca.append(_fft_convolve_same(vals, table[k].astype(np.float64)) / FINE)
        return bal, sca

    def _illumination_area(self, axis, values):
        v = self.view
        coord = v.u_s if axis == "u" else v.v_s
        grid = self._fine_u if axis == "u" else self._fine_v
        bal_prof, sca_prof = self._area_profiles(axis, values)
        bal = np.interp(coord, grid, bal_prof).astype(np.float32)
        sca = np.zeros(coord.shape, np.float32)
        for wgt, prof in zip(self._proj_bin_weight, sca_prof):
            if wgt is not None:
                sca += wgt * np.interp(coord, grid, prof).astype(np.float32)
        return bal, sca

    # -- camera side
    def _camera_scatter(self, L_surf):
        wk = self.wk
        if not wk.scatters:
            return np.zeros_like(L_surf)
        H, W = L_surf.shape
        f = wk.tail_factor
        acc = None
        core_in = np.zeros_like(L_surf) if f > 1 else None
        for k in range(len(wk.cam_bins_m)):
            wgt = self._cam_bin_weight[k]
            if wgt is None:
                continue
            img = L_surf * wgt
            if f > 1:
                core_in += img * wk.psf_core_weight[k]
                img = cv2.resize(img, (W // f, H // f), interpolation=cv2.INTER_AREA) * (f * f)
            grid = np.zeros(wk.pad_shape, np.float32)
            grid[:img.shape[0], :img.shape[1]] = img
            spec = np.fft.rfft2(grid) * wk.psf_tail_fft[k]
            acc = spec if acc is None else acc + spec
        if acc is None:
            return np.zeros_like(L_surf)
        out = np.fft.irfft2(acc, s=wk.pad_shape).astype(np.float32)
        if f > 1:
            low = out[:H // f, :W // f] / (f * f)
            core = cv2.filter2D(core_in, -1, wk.psf_core, borderType=cv2.BORDER_CONSTANT)
            return core + cv2.resize(low, (W, H), interpolation=cv2.INTER_LINEAR)
        return out[:H, :W]

    # -- backscatter
    def _quadrature_backscatter(self, pattern_lookup_bal, pattern_lookup_sca):
        bs = self.bs
        if bs is None:
            return 0.0
        L = np.zeros(bs.low_shape, np.float32)
        if pattern_lookup_bal is not None:
            L += (bs.weight_ballistic * pattern_lookup_bal(bs)).sum(axis=-1)
        if pattern_lookup_sca is not None:
            L += (bs.weight_broad * pattern_lookup_sca(bs)).sum(axis=-1)
        H, W = self.view.height, self.view.width
        f = bs.factor
        big = cv2.resize(L, (L.shape[1] * f, L.shape[0] * f), interpolation=cv2.INTER_LINEAR)
        # samples sit at pixel f*j + f//2, upsampling puts them at f*j + (f-1)/2: a half-pixel
        # offset for even f, negligible for this smooth field
        return big[:H, :W]

    def render(self, seq: Sequence, i: int) -> FrameComponents:
        v, wk = self.view, self.wk
        fr = seq.frame(i)
        if fr.kind == "line":
            bal, sca = self._illumination_line(fr.lines, seq.width_px)
            back = np.zeros(bal.shape, np.float32)
            if wk.scatters:
                for c in fr.lines:
                    back += self._sheet(c, seq.width_px)

                cum = self._cumulative(self.line_scatter_table(seq.width_px, water=True))

                def broad(bs):
                    acc = np.zeros(bs.u.shape, np.float32)
                    for c in fr.lines:
                        acc += _binned_footprint_mean(cum, bs.k0, bs.w, (bs.u - c) * FINE
                                                      + wk.lsf_half * FINE, bs.du * FINE / 2)
                    return acc

                back += self._quadrature_backscatter(None, broad)
        else:
            axis, values = frame_profile_1d(seq, i)
            if axis == "all":
                bal = np.full(v.u_s.shape, values, np.float32)
                r_m = np.where(v.lit, v.r_p_mm * MM, 1.0)
                sca = np.where(v.lit, values * K.scattered_weight(wk.iop, r_m), 0)
                sca = sca.astype(np.float32)
            else:
                bal, sca = self._illumination_area(axis, values)
            back = np.zeros(bal.shape, np.float32)
            if wk.scatters and np.any(values):
                back += self._area_backscatter(axis, values)
        snow = self._snow(seq, fr, i) if self.snow is not None else 0.0
        # sca already carries exp(-G r) - exp(-c r); bal needs exp(-c r)
        E_bal = self.radiance_scale * self.proj_att * bal
        E_sca = self.radiance_scale * np.where(v.lit, sca, 0)
        direct = E_bal * self.cam_att
        L_surf = E_bal + E_sca
        forward = E_sca * self.cam_att + self._camera_scatter(L_surf)
        return FrameComponents(direct.astype(np.float32), forward.astype(np.float32),
                               np.asarray(back, np.float32), snow)

    def _snow(self, seq, fr, i):
        from .snow import splat

        sv, pv = self.snow, self.pv
        if fr.kind == "line":
            lit = sum(box_blur_profile(sv.u - c, seq.width_px, pv.blur_px) for c in fr.lines)
        else:
            axis, values = frame_profile_1d(seq, i)
            if axis == "all":
                lit = np.full(sv.u.shape, values)
            else:
                coord = sv.u if axis == "u" else sv.v
                n = len(values)
                idx = np.clip(np.rint(coord), 0, n - 1).astype(np.intp)
                inside = (coord > -0.5) & (coord < n - 0.5)
                lit = np.where(inside, values[idx], 0.0)
        inside = ((sv.u > -0.5) & (sv.u < pv.device.width - 0.5) & (sv.v > -0.5)
                  & (sv.v < pv.device.height - 0.5))
        return splat(sv, np.where(inside, lit, 0).astype(np.float32),
                     (self.view.height, self.view.width))

    @staticmethod
    def _cumulative(table):
        """Running integrals of table rows (in FINE samples), edges at i - 1/2."""
        t = np.atleast_2d(np.asarray(table, np.float64))
        return np.concatenate([np.zeros((t.shape[0], 1)), np.cumsum(t, axis=1)], axis=1)

    def _area_backscatter(self, axis, values):
        bs = self.bs
        if bs is None:
            return 0.0
        if axis == "all":
            def bal(b):
                return np.full(b.u.shape, values, np.float32)

            def sca(b):
                # uniform field: the scattered part is the whole scattered weight, which
                # weight_broad already attenuates by exp(-G s); per-bin weight at range r
                return np.full(b.u.shape, values, np.float32) * self._broad_total(b)
            return self._quadrature_backscatter(bal, sca)
        bal_prof, sca_prof = self._area_profiles(axis, values, water=True)
        bal_cum = self._cumulative(bal_prof)[0]
        sca_cum = self._cumulative(np.array(sca_prof))
        coord_name = "u" if axis == "u" else "v"

        def fine_coords(b):
            x = getattr(b, coord_name) * FINE + (FINE - 1) / 2  # fine-grid index
            h = (b.du if axis == "u" else b.dv) * FINE / 2
            return x, h

        def bal(b):
            return _footprint_mean(bal_cum, *fine_coords(b))

        def sca(b):
            return _binned_footprint_mean(sca_cum, b.k0, b.w, *fine_coords(b))
        return self._quadrature_backscatter(bal, sca)

    def _broad_total(self, b):
        # a uniform field scatters its whole small-angle weight: exp(-G r) - exp(-c r)
        return K.scattered_weight(self.wk.iop, b.r_m).astype(np.float32)


def _tent_bin_weights(k0, w, nbins):
    """Per range bin, the tent weight of every pixel (None where a bin has none)."""
    out = []
    for k in range(nbins):
        wgt = (np.where(k0 == k, 1 - w, 0) + np.where(k0 == k - 1, w, 0)).astype(np.float32)
        out.append(wgt if np.any(wgt) else None)
    return out


def _footprint_mean(cum, x, h):
    """Mean of a sampled profile over [x - h, x + h] (in sample units), from its running
    integral `cum` (edges at i - 1/2); zero outside the profile."""
    return _binned_footprint_mean(cum[None, :], np.zeros(np.shape(x), np.intp), None, x, h)


def _binned_footprint_mean(cum, k0, w, x, h):
    """_footprint_mean over rows k0 and k0 + 1 of `cum`, mixed with weight w on k0 + 1
    (tent weights over range bins); w None: row k0 only."""
    h = np.maximum(h, 0.5)
    n = cum.shape[1]

    def integral(rows, y):  # running integral at y (uniform edges: no search needed)
        p = np.clip(y + 0.5, 0, n - 1)
        i0 = np.minimum(p.astype(np.intp), n - 2)
        f = p - i0
        return cum[rows, i0] * (1 - f) + cum[rows, i0 + 1] * f

    def mean(rows):
        return (integral(rows, x + h) - integral(rows, x - h)) / (2 * h)

    out = mean(k0)
    if w is not None:
        out = out * (1 - w) + mean(k0 + 1) * w
    return out.astype(np.float32)


def _fft_convolve_same(a, kern):
    n = len(a) + len(kern) - 1
    m = 1 << (n - 1).bit_length()
    out = np.fft.irfft(np.fft.rfft(a, m) * np.fft.rfft(kern, m), m)[:n]
    start = (len(kern) - 1) // 2
    return out[start:start + len(a)]


def reference_radiance():
    """Radiance of a fully lit white Lambertian plane at 1 m from projector and camera,
    in clear water (c = REFERENCE_C_PER_M): the sensor's white level."""
    return (1.0 / math.pi) * math.exp(-2 * REFERENCE_C_PER_M * 1.0)
