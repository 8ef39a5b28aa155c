"""Forward-scatter kernels from the small-angle approximation (research/optics.md §3.2).

The modulation transfer function of a water path of length R, including multiple
forward scattering, is

    D(psi, R) = exp(-c R + b_f R I(psi)),   I(psi) = integral_0^1 Sigma(psi u) du,

where Sigma is the Hankel transform of the Fournier-Forand phase function truncated at
the small-angle cutoff (Sigma(0) = 1), psi in cycles/rad. The scattered part of a point
(or line) source is the inverse transform of D - exp(-c R); its total weight is
exp(-G R) - exp(-c R) with G = a + b (1 - F(cutoff)), so energy is conserved with the
attenuation used for the direct light. Lengths in metres, angles in radians.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .mathutil import bessel_j0
from .water import IOP, ff_phase, theta_grid

PSI_MAX = 5.0e3  # cycles/rad: 4x the Nyquist frequency of the paper's cameras


@lru_cache(maxsize=8)
def sigma_table(n, mu, cutoff, n_psi=300):
    """(psi, Sigma(psi)) on a grid 0..PSI_MAX (log-spaced above 1 cycle/rad)."""
    th = theta_grid(cutoff, n_log=2000, n_lin=16000)
    w = 2 * np.pi * ff_phase(th, n, mu) * th  # small-angle: sin(theta) ~ theta
    # trapezoid weights on the non-uniform grid
    dt = np.diff(th)
    tw = np.zeros_like(th)
    tw[:-1] += dt / 2
    tw[1:] += dt / 2
    w = w * tw
    norm = w.sum()
    psi = np.concatenate([[0.0], np.logspace(-2, np.log10(PSI_MAX), n_psi)])
    sig = np.empty_like(psi)
    for i0 in range(0, len(psi), 50):
        block = psi[i0:i0 + 50]
        sig[i0:i0 + 50] = bessel_j0(2 * np.pi * np.outer(block, th)) @ w / norm
    return psi, sig


@lru_cache(maxsize=8)
def i_table(n, mu, cutoff):
    """(psi, I(psi)) with I(psi) = (1/psi) * integral_0^psi Sigma(x) dx."""
    psi, sig = sigma_table(n, mu, cutoff)
    x = np.concatenate([np.linspace(0, 1.0, 200), np.logspace(0, np.log10(PSI_MAX), 4000)[1:]])
    s = np.interp(x, psi, sig)
    cum = np.concatenate([[0.0], np.cumsum(np.diff(x) * (s[1:] + s[:-1]) / 2)])
    with np.errstate(divide="ignore", invalid="ignore"):
        I = np.where(x > 0, cum / x, 1.0)
    return x, I


def scattered_mtf(iop: IOP, R_m, psi):
    """D(psi, R) - exp(-c R): the transfer function of the scattered light only."""
    x, I = i_table(iop.ff_n, iop.ff_mu, iop.cutoff_rad)
    a = np.abs(psi)
    # Beyond the table Sigma, and so I, fall as a power of psi: extend the last decade's.
    slope = np.log(I[-1] / np.interp(x[-1] / 10, x, I)) / np.log(10.0)
    Ipsi = np.where(a <= x[-1], np.interp(a, x, I),
                    I[-1] * (np.maximum(a, x[-1]) / x[-1]) ** slope)
    return np.exp(-iop.c * R_m) * np.expm1(iop.b_f * R_m * Ipsi)


def scattered_weight(iop: IOP, R_m):
    """Total weight of the scattered light: exp(-G R) - exp(-c R)."""
    return np.exp(-iop.G * R_m) - np.exp(-iop.c * R_m)


def line_spread(iop: IOP, R_m, pitch_rad, half_width, oversample=1):
    """Scattered line spread function, per unit offset, for a line infinite along the
    other axis: values at offsets k/oversample, k = -half_width*oversample..+, in units of
    the device pitch. Sums (times the step) to exp(-G R) - exp(-c R)."""
    n = int(2 ** np.ceil(np.log2(4 * half_width * oversample)))
    step = 1.0 / oversample
    psi = np.fft.fftfreq(n, d=step * pitch_rad)
    mtf = scattered_mtf(iop, R_m, psi)
    lsf = np.real(np.fft.ifft(mtf)) / step
    lsf = np.fft.fftshift(lsf)
    centre = n // 2
    k = int(half_width * oversample)
    out = np.maximum(lsf[centre - k:centre + k + 1], 0)
    total = float(scattered_weight(iop, R_m))
    s = out.sum() * step
    if s > 0:
        out *= total / s
    offsets = np.arange(-k, k + 1) * step
    return offsets, out


def psf_2d(iop: IOP, R_m, pitch_rad, size):
    """Scattered point spread function on a size x size pixel grid (centred), summing to
    exp(-G R) - exp(-c R). Pixel-sampled through the sampled MTF (band-limited)."""
    psi1 = np.fft.fftfreq(size, d=pitch_rad)
    rad = np.hypot(psi1[:, None], psi1[None, :])
    mtf = scattered_mtf(iop, R_m, rad)
    psf = np.fft.fftshift(np.real(np.fft.ifft2(mtf)))
    psf = np.maximum(psf, 0)
    total = float(scattered_weight(iop, R_m))
    s = psf.sum()
    if s > 0:
        psf *= total / s
    return psf


def range_bins(r_min_m, r_max_m, count):
    """Log-spaced range bins covering [r_min, r_max]."""
    r_min_m = max(r_min_m, 0.02)
    r_max_m = max(r_max_m, r_min_m * 1.01)
    return np.geomspace(r_min_m, r_max_m, count)


def tent_weights(bins, R_m):
    """(k0, w): R lies between bins[k0] and bins[k0+1] with weight w on k0+1 (log-linear)."""
    lb = np.log(bins)
    x = np.clip(np.log(np.maximum(R_m, 1e-6)), lb[0], lb[-1])
    k0 = np.clip(np.searchsorted(lb, x) - 1, 0, len(bins) - 2)
    w = (x - lb[k0]) / (lb[k0 + 1] - lb[k0])
    return k0.astype(np.int32), w.astype(np.float32)
