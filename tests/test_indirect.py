"""Indirect-light test (core.indirect): one projector pixel lights one surface point."""

import math

import numpy as np
import pytest

from turbid3d_cli.core.indirect import (SPLIT_BEAM_SEPARATION_SIGMA, column_tolerance,
                                        explained_by, glow_of, row_tolerance)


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


@pytest.mark.parametrize("reach", [2.5, 6.0])
def test_the_glow_search_matches_a_brute_force_search(reach):
    """`glow_of`: explained iff some candidate within the reach (0 < d <= reach camera px),
    within tol_u in column and `ratio` times stronger exists, at any projector row; the
    explainer is one of those nearest in the image. Bright sources are sparse, as in a scene
    (the search skips rows with none strong enough), and earlier marks are kept."""
    rng = np.random.default_rng(7)
    h, w, k = 30, 36, 2
    u = (np.arange(w, dtype=np.float32)[None, :, None] * 0.8
         + rng.normal(0, 0.3, (h, w, k))).astype(np.float32)
    a = rng.uniform(5, 40, (h, w, k)).astype(np.float32)
    bright = rng.random((h, w, k)) < 0.04
    a[bright] = rng.uniform(400, 2000, bright.sum())
    u[rng.random((h, w, k)) < 0.15] = np.nan
    tol_u, ratio = 0.46, 20.0
    out = np.full(u.shape, -1, np.int32)
    out[0, 0, 0] = 12345  # marked before: kept
    glow_of(u, a, tol_u=tol_u, ratio=ratio, reach_px=reach, out=out)
    assert out[0, 0, 0] == 12345
    m, n = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    M, N = (np.repeat(x.ravel(), k) for x in (m, n))
    U, A = u.ravel(), a.ravel()
    ok = np.isfinite(U)
    n_explained = 0
    for idx in np.flatnonzero(ok):
        if idx == 0:
            continue
        d2 = (M - M[idx]) ** 2 + (N - N[idx]) ** 2
        cand = (ok & (np.abs(U - U[idx]) <= tol_u) & (d2 > 0) & (d2 <= reach ** 2)
                & (A >= ratio * A[idx]))
        got = out.ravel()[idx]
        if not cand.any():
            assert got == -1, idx
        else:
            n_explained += 1
            assert cand[got] and d2[got] == d2[cand].min()
    assert n_explained > 20



@pytest.mark.parametrize("reach", [2.5, 4.0])
def test_the_glow_tail_search_matches_a_brute_force_search(reach):
    """`glow_of` with depths: within the reach as without; beyond it, out to GLOW_TAIL
    reaches, explained by a candidate of the same column ratio x (d / reach)^2 times
    stronger whose point is at the candidate's depth within d x z / f; the nearest such."""
    from turbid3d_cli.core.indirect import GLOW_TAIL

    rng = np.random.default_rng(11)
    h, w, k, f = 40, 44, 2, 500.0
    u = (np.arange(w, dtype=np.float32)[None, :, None] * 0.8
         + rng.normal(0, 0.3, (h, w, k))).astype(np.float32)
    a = rng.uniform(5, 40, (h, w, k)).astype(np.float32)
    bright = rng.random((h, w, k)) < 0.03
    a[bright] = rng.uniform(400, 20000, bright.sum())
    # depths: most near one surface (within a footprint or two), some far behind it
    z = (600.0 + rng.normal(0, 2.0, (h, w, k))).astype(np.float32)
    z[rng.random((h, w, k)) < 0.3] += 300.0
    u[rng.random((h, w, k)) < 0.15] = np.nan
    z[np.isnan(u)] = np.nan
    tol_u, ratio = 0.46, 20.0
    out = np.full(u.shape, -1, np.int32)
    glow_of(u, a, tol_u=tol_u, ratio=ratio, reach_px=reach, out=out, z=z, focal_px=f)
    m, n = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    M, N = (np.repeat(x.ravel(), k) for x in (m, n))
    U, A, Z = u.ravel(), a.ravel().astype(np.float64), z.ravel().astype(np.float64)
    ok = np.isfinite(U)
    tails = 0
    for idx in np.flatnonzero(ok):
        d2 = ((M - M[idx]) ** 2 + (N - N[idx]) ** 2).astype(np.float64)
        near = (d2 > 0) & (d2 <= reach ** 2) & (A >= ratio * A[idx])
        tail = ((d2 > reach ** 2) & (d2 <= (GLOW_TAIL * reach) ** 2)
                & (A * reach ** 2 >= ratio * A[idx] * d2)
                & (np.abs(Z - Z[idx]) <= np.sqrt(d2) * Z / f))
        cand = ok & (np.abs(U - U[idx]) <= tol_u) & (near | tail)
        got = out.ravel()[idx]
        if not cand.any():
            assert got == -1, idx
        else:
            assert cand[got] and d2[got] == d2[cand].min(), idx
            tails += bool(tail[got])
    assert tails > 20  # the tail was exercised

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


def _bright_block(u, v, a, rows=(8, 14), cols=(15, 25), amp=1800.0, footprint=0.8):
    """A bright fronto-parallel patch: its column's projector column advances one
    footprint a pixel, its row's projector row one row a pixel."""
    for m in range(*rows):
        for n in range(*cols):
            u[m, n, 0] = 100.0 + footprint * (n - cols[0])
            v[m, n, 0] = 40.0 + (m - rows[0])
            a[m, n, 0] = amp


def test_glow_above_and_beside_a_bright_object_is_explained_within_the_reach():
    """Glow peaks in the frame of the object's nearest pixel; above the object it names
    projector rows beyond the edge (so the same-pixel rule misses it) and it lies within
    min_px. `glow_px` explains it, and only within the reach."""
    u, v, a = _grid()
    _bright_block(u, v, a)
    glow = {(6, 18): (8, 18), (7, 22): (8, 22), (10, 26): (10, 24), (15, 16): (13, 16)}
    for (m, n), (ms, ns) in glow.items():  # 1-2 px outside, the frame of its source
        u[m, n, 0], v[m, n, 0], a[m, n, 0] = u[ms, ns, 0], v[ms, ns, 0] - (ms - m), 25.0
    far = (3, 18)  # 5 px above the block, beyond a reach of 3 px
    u[far + (0,)], v[far + (0,)], a[far + (0,)] = u[8, 18, 0], 35.0, 25.0
    plain = explained_by(u, v, a, tol_u=0.46, tol_v=0.8, min_px=3, ratio=20)
    assert all(plain[m, n, 0] == -1 for m, n in glow)  # what the test missed
    e = explained_by(u, v, a, tol_u=0.46, tol_v=0.8, min_px=3, ratio=20, glow_px=3)
    for (m, n), (ms, ns) in glow.items():
        src = e[m, n, 0]
        assert src >= 0, (m, n)
        sm, sn = divmod(src // 2, 40)
        assert (sm - m) ** 2 + (sn - n) ** 2 <= 9 and abs(u[sm, sn, 0] - u[m, n, 0]) <= 0.46
    assert e[far + (0,)] == -1
    assert np.all(e[8:14, 15:25, 0] == -1)  # the object itself is direct


def test_the_glow_reach_spares_a_real_surface_beside_a_bright_one():
    """A dark surface continuing a bright one sideways is in other projector columns (one
    footprint a pixel), and one only 5x darker is not glow: neither is explained."""
    u, v, a = _grid()
    _bright_block(u, v, a)
    for m in range(8, 14):  # the same surface, 28x darker (albedo 0.03 beside 0.85)
        for n in range(25, 30):
            u[m, n, 0], v[m, n, 0], a[m, n, 0] = 100.0 + 0.8 * (n - 15), 40.0 + m - 8, 64.0
    for m in range(14, 17):  # below it, 5x darker: a contrast edge along the line
        for n in range(15, 25):
            u[m, n, 0], v[m, n, 0], a[m, n, 0] = u[13, n, 0], 40.0 + m - 8, 360.0
    e = explained_by(u, v, a, tol_u=0.46, tol_v=0.8, min_px=3, ratio=20, glow_px=4)
    assert np.all(e[8:17, 15:30, 0] == -1)


def test_the_glow_tail_past_the_reach_takes_weak_glow_at_the_sources_depth_only():
    """Past the reach, glow above a very bright object (a 16-bit camera on a white panel:
    hundreds of times weaker, 7-12 px out past a 6 px reach, at the panel's depth) is
    explained when the depths are given; a dark surface on the same light plane but behind
    the object (another depth), and glow not weak enough for its distance (ratio x (d /
    reach)^2), are not."""
    u, v, a = _grid(h=40, w=40)
    z = np.full(u.shape, np.nan, np.float32)
    _bright_block(u, v, a, rows=(18, 24), amp=30000.0)
    z[18:24, 15:25, 0] = 500.0
    glow = [(10, 18), (8, 22), (30, 17)]  # 8-10 px above or below the block
    for m, n in glow:
        src = 18 if m < 18 else 23
        u[m, n, 0], v[m, n, 0], a[m, n, 0] = u[src, n, 0], 40.0 + m - 18, 60.0
        z[m, n, 0] = 501.0
    behind = (9, 20)  # same column and distance as glow, but 300 mm behind: a backdrop
    u[behind + (0,)], v[behind + (0,)], a[behind + (0,)] = u[18, 20, 0], 31.0, 60.0
    z[behind + (0,)] = 800.0
    strong = (33, 21)  # 10 px below, only 100x weaker: 20 x (10 / 4)^2 = 125x is needed
    u[strong + (0,)], v[strong + (0,)], a[strong + (0,)] = u[23, 21, 0], 55.0, 300.0
    z[strong + (0,)] = 500.0
    kw = dict(tol_u=0.46, tol_v=0.8, min_px=3, ratio=20, glow_px=4)
    without = explained_by(u, v, a, **kw)
    assert all(without[m, n, 0] == -1 for m, n in glow)  # past the reach
    e = explained_by(u, v, a, z=z, focal_px=500.0, **kw)
    for m, n in glow:
        sm, sn = divmod(int(e[m, n, 0]) // 2, 40)
        assert e[m, n, 0] >= 0 and 18 <= sm < 24 and abs(u[sm, sn, 0] - u[m, n, 0]) <= 0.46
    assert e[behind + (0,)] == -1 and e[strong + (0,)] == -1
    assert np.all(e[18:24, 15:25, 0] == -1)  # the object itself is direct
