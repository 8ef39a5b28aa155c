"""The surface check (core.surface) against analytic planes: the residual of a point on the
plane is 0 and one moved along its ray by d is d; the fit resists wrong neighbours; it is
tested only where it has support; the demotion rule; both cameras' tests together."""

import numpy as np
import pytest

from turbid3d_cli.core.crosscheck import TRUSTED0, TRUSTED1, UNTRUSTED3
from turbid3d_cli.core.surface import (PLAUSIBLE_SHARE, RESOLVE_SHARE, off_surface,
                                       surface_residuals, surface_test)

F, CX, CY = 500.0, 15.5, 12.5  # a small pinhole camera (no distortion: the fit needs none)
H, W = 25, 32


def rays(h=H, w=W):
    m, n = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.stack([(n - CX) / F, (m - CY) / F, np.ones_like(m)], -1)


def plane_points(normal, d, h=H, w=W):
    """Each pixel's point on the plane normal . X = d (its ray scaled to meet it)."""
    r = rays(h, w)
    return r * (d / (r @ np.asarray(normal, np.float64)))[..., None]


def along_ray(point, mm):
    """The point moved `mm` in depth along its own ray (z by mm)."""
    return point * (point[2] + mm) / point[2]


TILTED = (np.sin(np.radians(40)), 0.0, np.cos(np.radians(40)))  # 40 deg about y
EXACT = 1e-4  # mm: float32 points at ~1 m


def fit(points, trusted, sigma, pixel, query, reach=50.0, **kw):
    r, s = surface_residuals(trusted, points, sigma, np.array([pixel]), np.array([query]),
                             reach, **kw)
    return float(r[0]), float(s[0])


def test_a_point_on_a_tilted_plane_has_no_residual_and_one_moved_has_its_move():
    pts = plane_points(TILTED, 800.0)
    trusted = np.ones((H, W), bool)
    sigma = np.full((H, W), 2.0)
    q = (12, 16)
    r, s = fit(pts, trusted, sigma, q, pts[q])
    # 1/z is exactly linear on a plane: exact but for the surface's float32 storage
    assert abs(r) < EXACT and 0 < s < 2.0  # ~48 neighbours: well under one point's sigma
    r, _ = fit(pts, trusted, sigma, q, along_ray(pts[q], 9.0))
    assert r == pytest.approx(9.0, abs=EXACT)


def test_the_fit_resists_wrong_neighbours():
    rng = np.random.default_rng(3)
    pts = plane_points(TILTED, 800.0)
    sigma = np.full((H, W), 2.0)
    q = (12, 16)
    wrong = pts.copy()
    win = [(m, n) for m in range(9, 16) for n in range(13, 20) if (m, n) != q]
    for m, n in [win[i] for i in rng.choice(len(win), 10, replace=False)]:  # ~20 % of them
        wrong[m, n] = along_ray(pts[m, n], 12.0)  # all one way: the worst case for a mean
    trusted = np.ones((H, W), bool)
    robust, _ = fit(wrong, trusted, sigma, q, pts[q])
    # a plain weighted mean would sit 10 / 48 x 12 mm = 2.5 mm off the plane
    assert abs(robust) < 0.3


@pytest.mark.parametrize("keep,tested", [
    ("left half", True),         # above and below it (to its left): both sides in rows
    ("top half", True),          # left and right of it (above it): both sides in columns
    ("top-left quadrant", False),  # neither
    ("own row", False),          # left and right, but on one line (through it): no plane
    ("own column", False),       # the same, above and below
    ("row above", False),        # left and right, on one line beside it
    ("three", False),            # too few
])
@pytest.mark.parametrize("plane", [TILTED, (0.0, 0.0, 1.0), (0.0, 0.5, 0.866)])
def test_tested_only_where_the_fit_has_support(keep, tested, plane):
    # the same on a frontal plane and tilted about either axis: a line of pixels is
    # told by the pixels' layout, not by the float rounding of their coordinates
    pts = plane_points(plane, 800.0)
    sigma = np.full((H, W), 2.0)
    q = (12, 16)
    m, n = np.mgrid[0:H, 0:W]
    trusted = {"left half": n < q[1], "top half": m < q[0],
               "top-left quadrant": (m < q[0]) & (n < q[1]), "own row": m == q[0],
               "own column": n == q[1], "row above": m == q[0] - 1,
               "three": np.isin(m * W + n, [11 * W + 15, 13 * W + 17, 11 * W + 17])}[keep]
    r, s = fit(pts, trusted, sigma, q, pts[q])
    assert np.isfinite(r) == tested and np.isfinite(s) == tested
    if tested:
        assert abs(r) < EXACT


def test_a_surface_beyond_the_reach_is_not_a_neighbour():
    # a step: the right half of the window 200 mm behind; the query at the near face's edge
    near, far = plane_points((0, 0, 1), 800.0), plane_points((0.3, 0, 1), 1000.0)
    m, n = np.mgrid[0:H, 0:W]
    pts = np.where((n > 16)[..., None], far, near)
    sigma = np.full((H, W), 2.0)
    trusted = np.ones((H, W), bool)
    q = (12, 16)
    r, _ = fit(pts, trusted, sigma, q, pts[q], reach=30.0)
    assert abs(r) < EXACT  # the far face left out: the near one alone
    r_all, _ = fit(pts, trusted, sigma, q, pts[q], reach=1e4)
    assert np.isnan(r_all)  # taken in, no plane fits the two faces: not tested


def test_off_surface_rule():
    col, t = 10.0, 4.0
    r = np.array([10.0, -10.0, 7.0, 9.0, 10.0, 10.0, np.nan, 3.0])
    s = np.array([0.5, 0.5, 0.5, 0.5, RESOLVE_SHARE * col + 0.01, 1.0, 0.5, 0.5])
    tt = np.array([t, t, t, t, t, t, t, 2.0])
    # one column, either way: off; 7 and 9 mm under col - 2 s = 9 mm: on (9 is not > 9);
    # a fit that cannot resolve a column: untested; NaN: untested; under t: on
    want = [True, True, False, False, False, True, False, False]
    np.testing.assert_array_equal(off_surface(r, s, tt, col), want)
    # t is a floor: a residual over a column but under t stays
    assert not off_surface(np.array([12.0]), np.array([0.5]), np.array([15.0]), col)[0]


# ------------------------------------------------------------------ both cameras together

def _cams(move1=None, move2=None, partner_elsewhere=None, sigma_mm=2.0):
    """Two cameras sharing camera 1's frame (identity transforms: the test needs no
    projection), each seeing the plane z = 800 at every pixel, all Trusted1 with their
    candidate 0, each matched to the other camera's same pixel. `move1/2`: {pixel: mm}
    moves of chosen points along their rays; `partner_elsewhere`: (pixel of camera 1, the
    camera-2 pixel and moved mm of a second candidate, k = 1, that it is matched to)."""
    pts = plane_points((0, 0, 1), 800.0)
    cams = {}
    for name, move in (("cam1", move1 or {}), ("cam2", move2 or {})):
        p = np.full((H, W, 2, 3), np.nan)
        p[:, :, 0] = pts
        for px, mm in move.items():
            p[px][0] = along_ray(pts[px], mm)
        idx = np.full((H, W, 2), -1, np.int32)
        idx[:, :, 0] = (np.arange(H * W) * 2).reshape(H, W)  # the same pixel, candidate 0
        cams[name] = {"trust": np.full((H, W), TRUSTED1, np.uint8),
                      "chosen": np.zeros((H, W), np.int8), "points": p,
                      "sigma": np.full((H, W, 2), sigma_mm), "t_mm": np.full((H, W, 2), 3.0),
                      "other_index": idx, "T_cam1": np.eye(4), "baseline_mm": 100.0}
    if partner_elsewhere:
        px1, px2, mm = partner_elsewhere
        c2 = cams["cam2"]
        c2["points"][px2][1] = along_ray(pts[px2], mm)
        c2["sigma"][px2][1] = sigma_mm
        cams["cam1"]["other_index"][px1][0] = (px2[0] * W + px2[1]) * 2 + 1
    return cams


FOCAL = 1000.0  # projector columns: one column at 800 mm is 800^2 / (1000 x 100) = 6.4 mm
COLUMN = 800.0 ** 2 / (FOCAL * 100.0)


def test_a_pair_a_column_off_together_is_demoted_in_both_cameras():
    # the coincidence the check is for: both cameras' points a column behind, agreeing
    q = (12, 16)
    out = surface_test(_cams({q: COLUMN}, {q: COLUMN}), focal_px=FOCAL)
    for cam in ("cam1", "cam2"):
        off = out[cam]["off"]
        assert off[q] and off.sum() == 1
        assert out[cam]["residual_mm"][q] == pytest.approx(COLUMN, abs=1e-3)
        assert out[cam]["partner_residual_mm"][q] == pytest.approx(COLUMN, abs=1e-3)
        r = np.delete(out[cam]["residual_mm"].ravel(), q[0] * W + q[1])
        # the others stay on: q pulls its neighbours' fits by a little (Tukey weight > 0)
        assert np.nanmax(np.abs(r)) < 0.1 * COLUMN


def test_a_point_whose_partner_is_off_is_demoted_through_it():
    q = (12, 16)
    # camera 1's point is right; its match is camera 2's second candidate at the pixel
    # beside, a column off (not that pixel's Trusted1 point: tested in camera 2's image)
    out = surface_test(_cams(partner_elsewhere=(q, (12, 17), COLUMN)), focal_px=FOCAL)
    assert out["cam1"]["off"][q] and out["cam1"]["off"].sum() == 1
    assert abs(out["cam1"]["residual_mm"][q]) < 1e-3
    assert out["cam1"]["partner_residual_mm"][q] == pytest.approx(COLUMN, abs=1e-3)
    assert not out["cam2"]["off"].any()  # camera 2's own points are all on the plane


def test_a_bright_point_is_not_asked_and_a_point_off_alone_is_not_its_partners_fault():
    q = (12, 16)
    sharp = PLAUSIBLE_SHARE * COLUMN * 0.9  # a column would be a > 6-sigma error
    out = surface_test(_cams({q: COLUMN}, sigma_mm=sharp), focal_px=FOCAL)
    assert not out["cam1"]["off"].any() and np.isnan(out["cam1"]["residual_mm"][q])
    # camera 1's point alone a column off: it is demoted; camera 2's (on the plane) is not
    out = surface_test(_cams({q: COLUMN}), focal_px=FOCAL)
    assert out["cam1"]["off"][q] and out["cam2"]["off"][q]  # its partner is camera 1's point
    assert abs(out["cam2"]["residual_mm"][q]) < 1e-3


def test_only_trusted1_points_are_tested_and_are_the_surface():
    q = (12, 16)
    cams = _cams({q: COLUMN}, {q: COLUMN})
    for cam in cams.values():  # no Trusted1 around q: nothing to fit, nothing demoted
        cam["trust"][8:17, 12:21] = TRUSTED0
        cam["trust"][q] = TRUSTED1
    out = surface_test(cams, focal_px=FOCAL)
    assert not out["cam1"]["off"][q] and np.isnan(out["cam1"]["residual_mm"][q])
    cams["cam1"]["trust"][q] = UNTRUSTED3  # not Trusted1: not tested at all
    out = surface_test(cams, focal_px=FOCAL)
    assert not out["cam1"]["off"].any()


def test_cameras_of_other_sizes_candidates_and_frames():
    """Camera 2 of another size and K, placed 150 mm to the right (its frame is not
    camera 1's), with its own baseline: each camera 1 pixel is demoted exactly where the
    construction put its partner off camera 2's surface (a second or third candidate a
    column off, or camera 2's own point that is), and camera 2 exactly where its own
    point is off."""
    h1, w1, h2, w2 = 17, 23, 13, 29

    def plane(h, w, z):  # each pixel's point on the plane z (own frame), its own centre
        m, n = np.mgrid[0:h, 0:w].astype(np.float64)
        r = np.stack([(n - (w - 1) / 2) / F, (m - (h - 1) / 2) / F, np.ones_like(m)], -1)
        return r * z

    T21 = np.eye(4)
    T21[0, 3] = -150.0  # camera 1's frame -> camera 2's: its centre at x = +150 mm
    base1, base2 = 100.0, 120.0
    col2 = 800.0 ** 2 / (FOCAL * base2)
    p1 = np.full((h1, w1, 2, 3), np.nan)
    p1[:, :, 0] = plane(h1, w1, 800.0)
    own2 = plane(h2, w2, 800.0)  # camera 2's frame
    p2 = np.full((h2, w2, 3, 3), np.nan)
    p2[:, :, 0] = own2 - T21[:3, 3]  # stored in camera 1's frame
    q2 = (6, 14)  # camera 2's own point there a column behind
    p2[q2][0] = along_ray(own2[q2], col2) - T21[:3, 3]
    rest = {(5, 6): ((6, 10, 1), col2), (10, 15): ((4, 20, 2), col2),
            (8, 8): ((7, 7, 2), 0.0)}  # camera 1 pixel: (its partner, how far off)
    idx1 = np.full((h1, w1, 2), -1, np.int64)
    m1, n1 = np.mgrid[0:h1, 0:w1]
    idx1[:, :, 0] = ((m1 % h2) * w2 + (n1 % w2)) * 3  # camera 2's pixel, candidate 0
    want1 = np.zeros((h1, w1), bool)
    want1[((m1 % h2) == q2[0]) & ((n1 % w2) == q2[1])] = True  # matched to q2's own point
    for px1, ((m2, n2, k2), off) in rest.items():
        p2[m2, n2, k2] = along_ray(own2[m2, n2], off) - T21[:3, 3]
        idx1[px1][0] = (m2 * w2 + n2) * 3 + k2
        want1[px1] = off > 0
    idx2 = np.full((h2, w2, 3), -1, np.int64)
    m2g, n2g = np.mgrid[0:h2, 0:w2]
    idx2[:, :, 0] = ((m2g % h1) * w1 + (n2g % w1)) * 2
    sigma = 2.0  # mm: a third of a column, at the detection limit
    cams = {"cam1": {"trust": np.full((h1, w1), TRUSTED1, np.uint8),
                     "chosen": np.zeros((h1, w1), np.int8), "points": p1,
                     "sigma": np.where(np.isnan(p1[..., 0]), np.nan, sigma),
                     "t_mm": np.full((h1, w1, 2), 3.0), "other_index": idx1,
                     "T_cam1": np.eye(4), "baseline_mm": base1},
            "cam2": {"trust": np.full((h2, w2), TRUSTED1, np.uint8),
                     "chosen": np.zeros((h2, w2), np.int8), "points": p2,
                     "sigma": np.where(np.isnan(p2[..., 0]), np.nan, sigma),
                     "t_mm": np.full((h2, w2, 3), 3.0), "other_index": idx2,
                     "T_cam1": T21, "baseline_mm": base2}}
    out = surface_test(cams, focal_px=FOCAL)
    np.testing.assert_array_equal(out["cam1"]["off"], want1)
    want2 = np.zeros((h2, w2), bool)
    want2[q2] = True
    np.testing.assert_array_equal(out["cam2"]["off"], want2)
    assert out["cam2"]["residual_mm"][q2] == pytest.approx(col2, abs=1e-3)
    for px1, ((m2, n2, k2), off) in rest.items():  # tested in camera 2's image
        assert out["cam1"]["partner_residual_mm"][px1] == pytest.approx(off, abs=0.05)
        assert abs(out["cam1"]["residual_mm"][px1]) < 0.1  # camera 1's own point is right
