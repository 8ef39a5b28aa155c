"""Inherent optical properties of turbid water and the Fournier-Forand phase function.

See research/optics.md §1-§3 (and docs/physics.md). Lengths here are in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..config import WaterConfig

#: clear-water attenuation that defines the sensor's reference exposure (1/m)
REFERENCE_C_PER_M = 0.05


@dataclass(frozen=True)
class IOP:
    """Optical properties at one turbidity (1/m)."""

    ntu: float
    a: float  # absorption
    b: float  # scattering
    c: float  # beam attenuation a + b
    b_f: float  # scattering inside the small-angle cone (forward-scatter kernels)
    G: float  # effective attenuation of the small-angle field: a + b (1 - F(cutoff))
    backscatter_fraction: float
    ff_n: float
    ff_mu: float
    cutoff_rad: float

    def as_dict(self):
        return {"ntu": self.ntu, "a_per_m": self.a, "b_per_m": self.b, "c_per_m": self.c,
                "b_forward_per_m": self.b_f, "G_per_m": self.G,
                "backscatter_fraction": self.backscatter_fraction,
                "fournier_forand_n": self.ff_n, "fournier_forand_mu": self.ff_mu,
                "small_angle_cutoff_deg": math.degrees(self.cutoff_rad)}


def ff_phase(theta, n, mu):
    """Fournier-Forand phase function p(theta) in 1/sr (normalised over the sphere)."""
    theta = np.asarray(theta, dtype=np.float64)
    nu = (3.0 - mu) / 2.0
    s2 = np.sin(theta / 2) ** 2
    d = 4.0 * s2 / (3.0 * (n - 1) ** 2)
    d180 = 4.0 / (3.0 * (n - 1) ** 2)
    d = np.maximum(d, 1e-300)
    dn = d ** nu
    with np.errstate(divide="ignore", invalid="ignore"):
        first = (nu * (1 - d) - (1 - dn) + (d * (1 - dn) - nu * (1 - d)) / s2) / (
            4 * np.pi * (1 - d) ** 2 * dn)
    second = (1 - d180 ** nu) / (16 * np.pi * (d180 - 1) * d180 ** nu) * (
        3 * np.cos(theta) ** 2 - 1)
    return first + second


def ff_backscatter_fraction(n, mu):
    nu = (3.0 - mu) / 2.0
    d90 = 4.0 * math.sin(math.pi / 4) ** 2 / (3.0 * (n - 1) ** 2)
    return 1 - (1 - d90 ** (nu + 1) - 0.5 * (1 - d90 ** nu)) / ((1 - d90) * d90 ** nu)


@lru_cache(maxsize=32)
def ff_parameters(B):
    """(n, mu) of the Mobley et al. (2002) one-parameter FF family with backscatter
    fraction B: n = 1.01 + 0.1542 (mu - 3), solved by bisection."""
    lo, hi = 3.0001, 5.5
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if ff_backscatter_fraction(1.01 + 0.1542 * (mid - 3), mid) < B:
            lo = mid
        else:
            hi = mid
    mu = 0.5 * (lo + hi)
    return 1.01 + 0.1542 * (mu - 3), mu


def theta_grid(cutoff=math.pi, n_log=3000, n_lin=20000, split=2e-3):
    """Angles for quadrature of the strongly forward-peaked FF: log-spaced near 0,
    uniform beyond `split` (fine enough for Hankel transforms up to ~2000 cycles/rad)."""
    split = min(split, cutoff / 2)
    a = np.logspace(-9, math.log10(split), n_log, endpoint=False)
    b = np.linspace(split, cutoff, n_lin)
    return np.concatenate([a, b])


@lru_cache(maxsize=32)
def fraction_within(n, mu, cutoff):
    """F(cutoff): fraction of scattering within `cutoff` radians."""
    th = theta_grid(cutoff)
    f = 2 * np.pi * ff_phase(th, n, mu) * np.sin(th)
    # The integrand behaves like a power of theta near 0: add the analytic head.
    head = 0.0
    if th[0] > 0:
        slope = math.log(f[1] / f[0]) / math.log(th[1] / th[0])
        head = f[0] * th[0] / (slope + 1)
    return float(np.trapezoid(f, th) + head)


@lru_cache(maxsize=64)
def phase_lut(B, size=4096):
    """(cos_theta grid, p(theta)) for fast backscatter lookups with np.interp."""
    n, mu = ff_parameters(B)
    cos_t = np.linspace(-1.0, 1.0, size)
    th = np.arccos(np.clip(cos_t, -1, 1))
    p = ff_phase(np.maximum(th, 1e-4), n, mu)
    return cos_t, p


def iop_from_ntu(ntu: float, water: WaterConfig) -> IOP:
    """NTU -> (a, b, c, b_f, G), research/optics.md §1.2-§1.3 (method A: Kirk; B: side
    scatter consistent with the chosen phase function). Explicit b/a override."""
    B = water.backscatter_fraction
    n, mu = ff_parameters(B)
    if water.b_per_m is not None:
        b = water.b_per_m
    elif water.method == "kirk":
        b = water.k_b_per_ntu * ntu
    else:
        b = ntu * water.beta90_per_ntu / float(ff_phase(math.pi / 2, n, mu))
    a = water.a_per_m if water.a_per_m is not None else (
        water.absorption_water_per_m + water.particle_absorption_fraction * b)
    cutoff = math.radians(water.small_angle_cutoff_deg)
    F = fraction_within(n, mu, cutoff)
    b_f = b * F
    return IOP(ntu=float(ntu), a=a, b=b, c=a + b, b_f=b_f, G=a + b - b_f,
               backscatter_fraction=B, ff_n=n, ff_mu=mu, cutoff_rad=cutoff)
