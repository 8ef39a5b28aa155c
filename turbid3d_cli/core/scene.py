"""Analytic scene primitives and vectorised ray casting (all lengths in mm).

Every primitive answers `intersect(O, D) -> (t, normal)` for N rays at once
(t = inf where missed; the normal faces the ray) and `albedo_at(P)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import ObjectConfig
from ..models import rotation_xyz_deg

EPS = 1e-6
NO_SURFACE = -1


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


class Primitive:
    name = ""
    albedo = 0.5
    material = "lambert"
    roughness = 0.3
    specular = 0.0
    texture_kind = "none"
    texture_period = 20.0
    texture_contrast = 0.0

    def intersect(self, O, D):  # pragma: no cover - interface
        raise NotImplementedError

    def local_coords(self, P):
        """Coordinates for the solid texture (mm)."""
        return P - self.center

    def albedo_at(self, P):
        a = np.full(P.shape[:-1], self.albedo, dtype=np.float64)
        if self.texture_kind == "none" or self.texture_contrast == 0:
            return a
        q = np.floor(self.local_coords(P) / self.texture_period).astype(np.int64)
        if self.texture_kind == "stripes":
            odd = q[..., 0] % 2
        else:
            odd = q.sum(axis=-1) % 2
        return a * (1 + self.texture_contrast * np.where(odd == 1, 1.0, -1.0))

    def _set_material(self, cfg: ObjectConfig):
        self.name = cfg.name
        self.albedo = cfg.albedo
        self.material = cfg.material
        self.roughness = cfg.roughness
        self.specular = cfg.specular if cfg.material == "metal" else 0.0
        self.texture_kind = cfg.texture.kind
        self.texture_period = cfg.texture.period_mm
        self.texture_contrast = cfg.texture.contrast


class Plane(Primitive):
    """A two-sided plane; finite (a w x h rectangle) when `size` is given."""

    def __init__(self, center, normal, up=(0, 1, 0), size=None):
        self.center = np.asarray(center, dtype=np.float64)
        self.normal = _normalize(np.asarray(normal, dtype=np.float64))
        up = np.asarray(up, dtype=np.float64)
        up = up - _dot(up, self.normal) * self.normal
        if np.linalg.norm(up) < 1e-9:  # up parallel to the normal: pick any in-plane axis
            up = np.cross(self.normal, [1.0, 0, 0])
            if np.linalg.norm(up) < 1e-9:
                up = np.cross(self.normal, [0, 1.0, 0])
        self.e_h = _normalize(up)
        self.e_w = np.cross(self.e_h, self.normal)
        self.size = None if size is None else np.asarray(size, dtype=np.float64)

    def intersect(self, O, D):
        denom = D @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((self.center - O) @ self.normal) / denom
        t = np.where(np.isfinite(t) & (t > EPS), t, np.inf)
        if self.size is not None:
            P = O + D * np.where(np.isfinite(t), t, 0)[..., None]
            s, q = self.plane_coords(P)
            inside = (np.abs(s) <= self.size[0] / 2) & (np.abs(q) <= self.size[1] / 2)
            t = np.where(inside, t, np.inf)
        n = np.where((denom < 0)[..., None], self.normal, -self.normal)
        return t, n

    def plane_coords(self, P):
        rel = P - self.center
        return rel @ self.e_w, rel @ self.e_h

    def local_coords(self, P):
        s, q = self.plane_coords(P)
        return np.stack([s, q], axis=-1)


class Sphere(Primitive):
    def __init__(self, center, radius):
        self.center = np.asarray(center, dtype=np.float64)
        self.radius = float(radius)

    def intersect(self, O, D):
        oc = O - self.center
        b = _dot(oc, D) if oc.ndim > 1 else D @ oc
        c = _dot(oc, oc) - self.radius ** 2
        disc = b * b - c
        sq = np.sqrt(np.maximum(disc, 0))
        t0, t1 = -b - sq, -b + sq
        t = np.where(t0 > EPS, t0, np.where(t1 > EPS, t1, np.inf))
        t = np.where(disc >= 0, t, np.inf)
        P = O + D * np.where(np.isfinite(t), t, 0)[..., None]
        n = _normalize(P - self.center)
        n = np.where((_dot(n, D) > 0)[..., None], -n, n)
        return t, n


class Cylinder(Primitive):
    """A capped cylinder of `radius` and `length` along `axis` through `center`."""

    def __init__(self, center, axis, radius, length):
        self.center = np.asarray(center, dtype=np.float64)
        self.axis = _normalize(np.asarray(axis, dtype=np.float64))
        self.radius = float(radius)
        self.length = float(length)

    def intersect(self, O, D):
        a = self.axis
        O = np.broadcast_to(O, D.shape)
        oc = O - self.center
        oc_a = oc @ a
        d_a = D @ a
        w = oc - oc_a[:, None] * a
        dp = D - d_a[:, None] * a
        A = np.einsum("ij,ij->i", dp, dp)
        B = 2 * np.einsum("ij,ij->i", w, dp)
        C = np.einsum("ij,ij->i", w, w) - self.radius ** 2
        disc = B * B - 4 * A * C
        hit_side = disc >= 0
        best = np.full(len(D), np.inf)
        half = self.length / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            sq = np.sqrt(np.where(hit_side, disc, 0))
            for t in ((-B - sq) / (2 * A), (-B + sq) / (2 * A)):
                ok = hit_side & (t > EPS) & (np.abs(oc_a + t * d_a) <= half) & (t < best)
                best = np.where(ok, t, best)
            side = np.isfinite(best)
            for sign in (-1.0, 1.0):
                t = (sign * half - oc_a) / d_a
                rad = w + t[:, None] * dp  # radial offset at the cap plane
                ok = (t > EPS) & (np.einsum("ij,ij->i", rad, rad) <= self.radius ** 2) & (
                    t < best)
                best = np.where(ok, t, best)
                side &= ~ok
        P = O + D * np.where(np.isfinite(best), best, 0)[:, None]
        rel = P - self.center
        radial = rel - (rel @ a)[:, None] * a
        normal = np.where(side[:, None], radial / self.radius,
                          np.sign(rel @ a)[:, None] * a)
        normal = np.where((np.einsum("ij,ij->i", normal, D) > 0)[:, None], -normal, normal)
        return best, normal

    def local_coords(self, P):
        rel = P - self.center
        along = rel @ self.axis
        ref = np.cross(self.axis, [0, 0, 1.0])
        if np.linalg.norm(ref) < 1e-9:
            ref = np.cross(self.axis, [1.0, 0, 0])
        ref = ref / np.linalg.norm(ref)
        other = np.cross(self.axis, ref)
        ang = np.arctan2(rel @ other, rel @ ref) * self.radius  # arc length
        return np.stack([ang, along], axis=-1)


class Box(Primitive):
    def __init__(self, center, size, rotation_deg=(0, 0, 0)):
        self.center = np.asarray(center, dtype=np.float64)
        self.half = np.asarray(size, dtype=np.float64) / 2
        self.R = rotation_xyz_deg(*rotation_deg)

    def intersect(self, O, D):
        Ol = (O - self.center) @ self.R
        Dl = D @ self.R
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-self.half - Ol) / Dl
            t2 = (self.half - Ol) / Dl
        t1 = np.where(np.isnan(t1), -np.inf, t1)
        t2 = np.where(np.isnan(t2), np.inf, t2)
        tlo = np.minimum(t1, t2)
        thi = np.maximum(t1, t2)
        tmin = tlo.max(axis=-1)
        tmax = thi.min(axis=-1)
        hit = (tmax >= np.maximum(tmin, EPS))
        entering = tmin > EPS
        t = np.where(hit, np.where(entering, tmin, tmax), np.inf)
        axis = np.where(entering, tlo.argmax(axis=-1), thi.argmin(axis=-1))
        nl = np.zeros(D.shape)
        idx = np.arange(axis.size)
        nl.reshape(-1, 3)[idx, axis.reshape(-1)] = 1.0
        n = nl @ self.R.T
        n = np.where((_dot(n, D) > 0)[..., None], -n, n)
        return t, n


def build_primitive(cfg: ObjectConfig) -> Primitive:
    if cfg.type == "plane":
        prim = Plane(cfg.center_mm, cfg.normal, cfg.up, cfg.size_mm)
    elif cfg.type == "sphere":
        prim = Sphere(cfg.center_mm, cfg.radius_mm)
    elif cfg.type == "cylinder":
        prim = Cylinder(cfg.center_mm, cfg.axis, cfg.radius_mm, cfg.length_mm)
    elif cfg.type == "box":
        prim = Box(cfg.center_mm, cfg.size_mm, cfg.rotation_deg)
    else:  # pragma: no cover - config validation prevents this
        raise ValueError(cfg.type)
    prim._set_material(cfg)
    return prim


@dataclass
class Hit:
    t: np.ndarray  # (N,) distance along the ray, inf where nothing is hit
    normal: np.ndarray  # (N, 3), facing the ray
    obj: np.ndarray  # (N,) int, NO_SURFACE where nothing is hit
    point: np.ndarray  # (N, 3)


def cast(objects, O, D) -> Hit:
    """Nearest hit of rays (O, D) (D unit) against a list of primitives."""
    D = np.asarray(D, dtype=np.float64)
    O = np.asarray(O, dtype=np.float64)
    best = np.full(D.shape[:-1], np.inf)
    normal = np.zeros(D.shape)
    obj = np.full(D.shape[:-1], NO_SURFACE, dtype=np.int32)
    for i, prim in enumerate(objects):
        t, n = prim.intersect(O, D)
        take = t < best
        best = np.where(take, t, best)
        normal = np.where(take[..., None], n, normal)
        obj = np.where(take, i, obj)
    point = O + D * np.where(np.isfinite(best), best, 0)[..., None]
    return Hit(best, normal, obj, point)


def occluded(objects, O, D, t_max, margin=1e-3):
    """Whether anything lies on the segments O + t D, margin < t < t_max - margin."""
    blocked = np.zeros(D.shape[:-1], dtype=bool)
    for prim in objects:
        t, _ = prim.intersect(O, D)
        blocked |= (t > margin) & (t < t_max - margin)
    return blocked


def albedo_of(objects, hit: Hit):
    out = np.zeros(hit.t.shape)
    for i, prim in enumerate(objects):
        m = hit.obj == i
        if np.any(m):
            out[m] = prim.albedo_at(hit.point[m])
    return out
