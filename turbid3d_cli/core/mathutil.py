"""Vectorised special functions numpy lacks (scipy is not a dependency)."""

from __future__ import annotations

import numpy as np


def erf(x):
    """Error function, |error| < 1.5e-7 (Abramowitz & Stegun 7.1.26)."""
    x = np.asarray(x, dtype=np.float64)
    s = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027
                                                                          + t * 1.061405429))))
    return s * (1.0 - poly * np.exp(-a * a))


def bessel_j0(x):
    """Bessel J0, |error| < 1e-7 (Abramowitz & Stegun 9.4.1 and 9.4.3)."""
    x = np.abs(np.asarray(x, dtype=np.float64))
    out = np.empty_like(x)
    small = x <= 3.0
    y = (x[small] / 3.0) ** 2
    out[small] = (1.0 + y * (-2.2499997 + y * (1.2656208 + y * (-0.3163866 + y * (
        0.0444479 + y * (-0.0039444 + y * 0.0002100))))))
    xl = x[~small]
    z = 3.0 / xl
    f0 = (0.79788456 + z * (-0.00000077 + z * (-0.00552740 + z * (-0.00009512 + z * (
        0.00137237 + z * (-0.00072805 + z * 0.00014476))))))
    th = (xl - 0.78539816 + z * (-0.04166397 + z * (-0.00003954 + z * (0.00262573 + z * (
        -0.00054125 + z * (-0.00029333 + z * 0.00013558))))))
    out[~small] = f0 * np.cos(th) / np.sqrt(xl)
    return out


def box_blur_profile(offset, width, sigma):
    """A box of `width` convolved with a Gaussian of `sigma`, evaluated at `offset` from
    its centre. Unit height for a wide box; integrates to `width`."""
    offset = np.asarray(offset, dtype=np.float64)
    if sigma <= 0:
        return (np.abs(offset) <= width / 2).astype(np.float64)
    k = 1.0 / (np.sqrt(2.0) * sigma)
    return 0.5 * (erf((offset + width / 2) * k) - erf((offset - width / 2) * k))
