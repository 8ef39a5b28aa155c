"""Optics against the independently computed tables of research/optics.md (§1.2, §2.1,
§3.3): IOPs per NTU, the Fournier-Forand phase function, the line spread function of the
projector leg and the camera point spread function."""

from __future__ import annotations

import math

import numpy as np
import pytest

from turbid3d_cli.config import parse_scene
from turbid3d_cli.core import kernels as K
from turbid3d_cli.core.water import (ff_backscatter_fraction, ff_parameters, ff_phase,
                                     fraction_within, iop_from_ntu, theta_grid)

WATER = parse_scene({}).water


@pytest.mark.parametrize("ntu,b,a,c,G", [(0.3, 0.30, 0.054, 0.35, 0.10),
                                         (1.6, 1.60, 0.093, 1.69, 0.35),
                                         (3.3, 3.30, 0.144, 3.44, 0.67),
                                         (8.0, 8.00, 0.285, 8.29, 1.57)])
def test_iop_table(ntu, b, a, c, G):
    iop = iop_from_ntu(ntu, WATER)
    assert iop.b == pytest.approx(b, abs=0.005)
    assert iop.a == pytest.approx(a, abs=0.0005)
    assert iop.c == pytest.approx(c, abs=0.005)
    assert iop.G == pytest.approx(G, abs=0.006)


def test_fournier_forand_petzold():
    n, mu = ff_parameters(0.0183)
    assert n == pytest.approx(1.100, abs=1e-3) and mu == pytest.approx(3.5835, abs=1e-3)
    assert ff_backscatter_fraction(n, mu) == pytest.approx(0.0183, rel=1e-6)
    th = theta_grid()
    assert np.trapezoid(2 * np.pi * ff_phase(th, n, mu) * np.sin(th), th) == pytest.approx(
        1.0, abs=1e-4)
    assert float(ff_phase(math.pi / 2, n, mu)) == pytest.approx(0.0042, abs=0.0001)
    assert float(ff_phase(math.pi, n, mu)) == pytest.approx(0.0029, abs=0.0001)
    assert fraction_within(n, mu, math.radians(1)) == pytest.approx(0.26, abs=0.01)
    assert fraction_within(n, mu, math.radians(20)) == pytest.approx(0.84, abs=0.005)


def test_side_scatter_method_keeps_beta90():
    from dataclasses import replace

    w = replace(WATER, method="side_scatter", backscatter_fraction=0.03)
    iop = iop_from_ntu(2.0, w)
    n, mu = ff_parameters(0.03)
    beta90 = iop.b * float(ff_phase(math.pi / 2, n, mu))
    assert beta90 == pytest.approx(2.0 * 0.0042, rel=1e-6)
    assert iop.b == pytest.approx(0.64 * 2.0, rel=0.03)  # research/optics.md §1.3


@pytest.mark.parametrize("ntu,R,row", [
    (0.3, 0.7, (0.021, 0.008, 0.004, 0.002, 0.001, 0.000)),
    (1.6, 0.7, (0.12, 0.051, 0.027, 0.013, 0.006, 0.002)),
    (1.6, 1.5, (0.30, 0.14, 0.086, 0.048, 0.025, 0.008)),
    (6.0, 0.7, (0.70, 0.40, 0.29, 0.19, 0.12, 0.050)),
    (8.0, 0.7, (1.28, 0.86, 0.68, 0.53, 0.37, 0.18)),
])
def test_line_spread_function_table(ntu, R, row):
    iop = iop_from_ntu(ntu, WATER)
    off, lsf = K.line_spread(iop, R, 0.685e-3, 600)
    c0 = len(off) // 2
    got = [lsf[c0 + k] / math.exp(-iop.c * R) for k in (0, 1, 3, 10, 30, 100)]
    np.testing.assert_allclose(got, row, rtol=0.06, atol=0.001)
    # energy: everything scattered inside the cone, exp(-G R) - exp(-c R)
    assert lsf.sum() == pytest.approx(math.exp(-iop.G * R) - math.exp(-iop.c * R), rel=0.02)


def test_point_spread_function_fractions():
    iop = iop_from_ntu(1.6, WATER)
    psf = K.psf_2d(iop, 0.7, 0.324e-3, 2048)  # 8 mm lens, 3.45 um pixels
    yy, xx = np.indices(psf.shape) - 1024
    r = np.hypot(xx, yy)
    frac = [psf[r <= k].sum() / psf.sum() for k in (3, 10, 30, 100, 300)]
    np.testing.assert_allclose(frac, (0.09, 0.17, 0.30, 0.53, 0.81), atol=0.015)
    assert psf.sum() == pytest.approx(K.scattered_weight(iop, 0.7), rel=1e-6)
