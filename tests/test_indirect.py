"""Indirect-light test (core.indirect): one projector pixel lights one surface point."""

import math

import numpy as np
import pytest

from turbid3d_cli.core.indirect import (SPLIT_BEAM_SEPARATION_SIGMA, column_tolerance,
                                        explained_by, row_tolerance)


def _grid(h=20, w=40, k=2):
    nan = np.full((h, w, k), np.nan, np.float32)
    return nan.copy(), nan.copy(), nan.copy()


def _flat(m, n, i, w=40, k=2):
    return (m * w + n) * k + i


def test_glow_at_the_projector_pixel_of_a_bright_source_is_explained():
    u, v, a = _grid()
    u[5, 10, 0], v[5, 10, 0], a[5, 10, 0] = 100.0, 50.0, 4000.0  # the bright source
    u[5, 25, 0], v[5, 25, 0], a[5, 25, 0] = 100.1, 50.2, 9.0  # glow, 15 px away
    u[6, 30, 1], v[6, 30, 1], a[6, 30, 1] = 100.0, 50.0, 9.0  # glow as a 2nd candidate
    e = explained_by(u, v, a, tol_u=0.3, tol_v=1.0, min_px=3, ratio=20)
    assert e[5, 25, 0] == _flat(5, 10, 0)
    assert e[6, 30, 1] == _flat(5, 10, 0)
    assert e[5, 10, 0] == -1  # the source itself is direct
    assert np.all(e[np.isnan(u)] == -1)


@pytest.mark.parametrize("change,why", [
    ({"u": 100.5}, "another projector column (beyond tol_u)"),
    ({"v": 51.5}, "another projector row (beyond tol_v)"),
    ({"n": 12}, "within min_px of the source: the same spot, spread by the optics"),
    ({"a": 400.0}, "not 20x weaker: a real surface beside a bright one"),
])
def test_what_is_not_explained(change, why):
    u, v, a = _grid()
    u[5, 10, 0], v[5, 10, 0], a[5, 10, 0] = 100.0, 50.0, 4000.0
    n = change.get("n", 25)
    u[5, n, 0] = change.get("u", 100.0)
    v[5, n, 0] = change.get("v", 50.0)
    a[5, n, 0] = change.get("a", 9.0)
    e = explained_by(u, v, a, tol_u=0.3, tol_v=1.0, min_px=3, ratio=20)
    assert e[5, n, 0] == -1, why


def test_candidates_at_the_projector_border_take_part():
    """A cyclic scan gives columns down to -0.5; rows may be slightly outside too."""
    u, v, a = _grid()
    u[5, 10, 0], v[5, 10, 0], a[5, 10, 0] = -0.48, -0.4, 4000.0
    u[5, 25, 0], v[5, 25, 0], a[5, 25, 0] = -0.45, -0.3, 9.0
    for size in (None, (100, 60)):
        e = explained_by(u, v, a, tol_u=0.3, tol_v=1.0, min_px=3, ratio=20,
                         projector_size=size)
        assert e[5, 25, 0] == _flat(5, 10, 0)


def test_the_closest_in_column_explains():
    u, v, a = _grid()
    u[2, 2, 0], v[2, 2, 0], a[2, 2, 0] = 100.25, 50.0, 1000.0
    u[2, 30, 0], v[2, 30, 0], a[2, 30, 0] = 100.05, 50.0, 1000.0
    u[10, 15, 0], v[10, 15, 0], a[10, 15, 0] = 100.0, 50.0, 5.0
    e = explained_by(u, v, a, tol_u=0.3, tol_v=1.0, min_px=3, ratio=20)
    assert e[10, 15, 0] == _flat(2, 30, 0)


def test_matches_a_brute_force_search():
    rng = np.random.default_rng(4)
    h, w, k = 24, 32, 2
    u = rng.uniform(0, 30, (h, w, k)).astype(np.float32)
    v = rng.uniform(0, 20, (h, w, k)).astype(np.float32)
    a = rng.lognormal(3, 2, (h, w, k)).astype(np.float32)
    u[rng.random((h, w, k)) < 0.2] = np.nan
    tol_u, tol_v, min_px, ratio = 0.4, 0.8, 3.0, 20.0
    e = explained_by(u, v, a, tol_u=tol_u, tol_v=tol_v, min_px=min_px, ratio=ratio)
    m, n, i = np.meshgrid(np.arange(h), np.arange(w), np.arange(k), indexing="ij")
    U, V, A, M, N = (x.ravel() for x in (u, v, a, m, n))
    ok = np.isfinite(U)
    n_explained = 0
    for idx in np.flatnonzero(ok):
        cand = (ok & (np.abs(U - U[idx]) <= tol_u) & (np.abs(V - V[idx]) <= tol_v)
                & ((M - M[idx]) ** 2 + (N - N[idx]) ** 2 > min_px ** 2)
                & (A >= ratio * A[idx]))
        got = e.ravel()[idx]
        if not cand.any():
            assert got == -1
        else:
            n_explained += 1
            best = np.min(np.abs(U[cand] - U[idx]))
            assert cand[got] and abs(U[got] - U[idx]) == pytest.approx(best)
    assert n_explained > 20  # the case was exercised


def test_a_split_beam_is_never_explained():
    """A line cut by an occluding edge lights two real surfaces with its two parts; their
    centroids are at least 1.6 sigma apart wherever the cut falls (checked here by
    numerical integration of a sampled beam), so a tolerance of column_tolerance() never
    takes one part for the glow of the other."""
    width, blur = 1.0, 0.5
    x = np.linspace(-8, 8, 160001)
    box = (np.abs(x) <= width / 2).astype(float)
    gauss = np.exp(-0.5 * (x / blur) ** 2)
    beam = np.convolve(box, gauss, mode="same")  # the projected line's profile
    sigma = math.sqrt(np.sum(beam * x * x) / np.sum(beam))
    assert sigma == pytest.approx(math.sqrt(width ** 2 / 12 + blur ** 2), rel=1e-3)
    gaps = []
    for cut in np.linspace(-1.5, 1.5, 61):
        left, right = x < cut, x >= cut
        c_l = np.sum((beam * x)[left]) / np.sum(beam[left])
        c_r = np.sum((beam * x)[right]) / np.sum(beam[right])
        gaps.append(c_r - c_l)
    assert min(gaps) == pytest.approx(SPLIT_BEAM_SEPARATION_SIGMA * sigma, rel=0.02)
    assert min(gaps) > 1.9 * column_tolerance(width, blur)


def test_row_tolerance_is_the_row_step_of_one_camera_pixel():
    rows = np.arange(30, dtype=np.float32)[:, None] * 0.8 + np.zeros((1, 40), np.float32)
    assert row_tolerance(rows) == pytest.approx(0.8)
    assert row_tolerance(rows * 0.1) == 0.5  # the floor
    with_jumps = rows.copy()
    with_jumps[15:] += 100.0  # a depth edge is not a row step
    assert row_tolerance(with_jumps) == pytest.approx(0.8)


def test_bad_arguments():
    u, v, a = _grid()
    with pytest.raises(ValueError):
        explained_by(u, v[..., :1], a, tol_u=0.3, tol_v=1.0)
    with pytest.raises(ValueError):
        explained_by(u, v, a, tol_u=0.0, tol_v=1.0)
