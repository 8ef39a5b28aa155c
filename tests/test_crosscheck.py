"""Cross-check: trust table cells, Close/Far/None, projection into camera 2, choice."""

import itertools

import numpy as np
import pytest

from turbid3d_cli.core.crosscheck import (ABSENT, CLOSE, FAR, INDIRECT, NONE, OFF_SURFACE,
                                          TRUSTED0,
                                          TRUSTED1, UNTRUSTED1, UNTRUSTED2, UNTRUSTED3,
                                          auto_threshold_mm, choose, chosen_values,
                                          convergence_depth_mm,
                                          crosscheck_camera, fuse_points, law_threshold_mm,
                                          match_candidates, scaled_threshold_law,
                                          trust_from_matches)
from turbid3d_cli.core.geometry import project, transform
from turbid3d_cli.core.triangulation import triangulate_columns
from turbid3d_cli.models import Calibration, Device, make_transform, rotation_xyz_deg

A, C, F, N = ABSENT, CLOSE, FAR, NONE

# DESIGN.md §1, rows = candidate 1, columns = candidate 2 (absent, Close, Far, None)
DESIGN_TABLE = {
    (A, A): TRUSTED0,
    (C, A): TRUSTED1, (C, C): UNTRUSTED2, (C, F): TRUSTED1, (C, N): TRUSTED1,
    (F, A): UNTRUSTED3, (F, C): TRUSTED1, (F, F): UNTRUSTED3, (F, N): UNTRUSTED3,
    (N, A): UNTRUSTED1, (N, C): TRUSTED1, (N, F): UNTRUSTED3, (N, N): UNTRUSTED1,
}


@pytest.mark.parametrize("cells,expected", sorted(DESIGN_TABLE.items()))
def test_every_cell_of_the_design_table(cells, expected):
    assert trust_from_matches(np.array([cells], np.uint8))[0] == expected


@pytest.mark.parametrize("cells", [c for c in DESIGN_TABLE if F in c])
def test_an_off_surface_candidate_counts_as_far(cells):
    # the surface check turns a Trusted1 pixel's Close into Off-surface: its cell is then
    # the one with Far in its place (Close + Off-surface is Trusted1, alone Untrusted3)
    off = tuple(OFF_SURFACE if c == F else c for c in cells)
    assert trust_from_matches(np.array([off], np.uint8))[0] == DESIGN_TABLE[cells]


def _rule_k(classes):
    """The documented generalisation, stated independently of the implementation."""
    present = [c for c in classes if c != A]
    if not present:
        return TRUSTED0
    closes = present.count(C)
    if closes == 1:
        return TRUSTED1
    if closes > 1:
        return UNTRUSTED2
    return UNTRUSTED3 if F in present else UNTRUSTED1


@pytest.mark.parametrize("k", [1, 3, 4])
def test_generalised_rule_for_every_ordering(k):
    # candidates are ordered by amplitude: present ones first, absent ones last
    cases = []
    for n_present in range(k + 1):
        for combo in itertools.product((C, F, N), repeat=n_present):
            cases.append(list(combo) + [A] * (k - n_present))
    got = trust_from_matches(np.array(cases, np.uint8))
    want = np.array([_rule_k(c) for c in cases])
    np.testing.assert_array_equal(got, want)
    assert len(cases) == sum(3 ** n for n in range(k + 1))


# --------------------------------------------------------------------------- geometry


def _rig():
    """Two 64 x 48 cameras 150 mm apart, toed in to meet at 1 m, with mild distortion."""
    K = np.array([[400.0, 0, 31.5], [0, 400.0, 23.5], [0, 0, 1]])
    dist = np.array([0.05, -0.01, 0.0, 0.0, 0.0])
    cam1 = Device("cam1", 64, 48, K, dist, np.eye(4))
    toe = -np.degrees(np.arctan2(150, 1000))
    T = make_transform(rotation_xyz_deg(0, toe, 0), [150.0, 0, 0])  # cam2 in cam1's frame
    cam2 = Device("cam2", 64, 48, K, dist, T)
    return Calibration({"cam1": cam1, "cam2": cam2})


def _empty(h=48, w=64, k=2):
    return np.full((h, w, k, 3), np.nan, np.float32)


def _setup(point, other_offsets, *, t=5.0, radius=1, pixel_shift=(0, 0)):
    cal = _rig()
    T21 = cal.T("cam2", "cam1")
    p1 = _empty()
    p1[10, 20, 0] = point
    p2 = _empty()
    u, v, z = project(cal["cam2"], transform(T21, point))
    m2, n2 = int(round(float(v))) + pixel_shift[0], int(round(float(u))) + pixel_shift[1]
    for j, off in enumerate(other_offsets):
        p2[m2, n2, j] = np.asarray(point) + np.asarray(off)
    res = match_candidates(p1, p2, cal["cam2"], T21, t_mm=t, radius_px=radius)
    return res, (m2 - pixel_shift[0], n2 - pixel_shift[1]), (u, v)


def _with_projector(cal, fx=300.0):
    K = np.array([[fx, 0, 127.5], [0, fx, 99.5], [0, 0, 1]])
    proj = Device("projector", 256, 200, K, np.zeros(5), make_transform(np.eye(3), [75.0, 0, 0]),
                  kind="projector")
    return Calibration({**cal.devices, "projector": proj})


def test_working_distance_is_where_the_camera_axes_meet():
    # camera 2 is toed in by atan(150 / 1000): its axis meets camera 1's at z = 1000 mm
    assert convergence_depth_mm(_rig()) == pytest.approx(1000.0, abs=1e-6)
    # axes that meet 0.4 mm apart (one camera tilted a little) still give their midpoint
    cal = _rig()
    T = make_transform(rotation_xyz_deg(0.02, -np.degrees(np.arctan2(150, 1000)), 0),
                       [150.0, 0, 0])
    cal2 = Calibration({"cam1": cal["cam1"], "cam2": Device("cam2", 64, 48, cal["cam2"].K,
                                                            cal["cam2"].dist, T)})
    assert convergence_depth_mm(cal2) == pytest.approx(1000.0, abs=0.5)
    parallel = Calibration({"cam1": cal["cam1"], "cam2": Device(
        "cam2", 64, 48, cal["cam2"].K, cal["cam2"].dist, make_transform(np.eye(3), [150, 0, 0]))})
    assert convergence_depth_mm(parallel) is None
    diverging = Calibration({"cam1": cal["cam1"], "cam2": Device(
        "cam2", 64, 48, cal["cam2"].K, cal["cam2"].dist,
        make_transform(rotation_xyz_deg(0, 5.0, 0), [150, 0, 0]))})
    assert convergence_depth_mm(diverging) is None


def test_auto_threshold_is_the_column_floor_at_the_working_distance():
    """Both cameras 75 mm from the projector (fx 300 columns), aimed at 1 m: each one's
    depth step per column is 1000^2 / (300 x 75) = 44.4 mm; t = 6 x sqrt(2) x 0.05 x that."""
    cal = _with_projector(_rig())
    gate = (300.0, 2000.0)
    t = auto_threshold_mm(cal, t_sigma=6.0, column_sigma_px=0.05, depth_range_mm=gate)
    assert t == pytest.approx(6.0 * np.sqrt(2.0) * 0.05 * 1e6 / (300.0 * 75.0), rel=1e-9)
    parallel = Calibration({**cal.devices, "cam2": Device(
        "cam2", 64, 48, cal["cam2"].K, cal["cam2"].dist, make_transform(np.eye(3), [150, 0, 0]))})
    with pytest.raises(ValueError, match="do not meet"):
        auto_threshold_mm(parallel, t_sigma=6.0, column_sigma_px=0.05, depth_range_mm=gate)
    # aimed beyond what the rig measures (t would be huge): refused, not used
    with pytest.raises(ValueError, match=r"meet at 1000 mm, outside the depth gate"):
        auto_threshold_mm(cal, t_sigma=6.0, column_sigma_px=0.05,
                          depth_range_mm=(300.0, 800.0))
    with pytest.raises(ValueError, match="no projector"):
        auto_threshold_mm(_rig(), t_sigma=6.0, column_sigma_px=0.05, depth_range_mm=gate)


def test_skew_axes_that_pass_far_apart_do_not_meet():
    """Camera 2 toed in but also tilted 5 degrees: its axis passes camera 1's 76 mm
    apart at 0.74 m, more than 5 % of the depth."""
    cal = _rig()
    T = make_transform(rotation_xyz_deg(-5.0, -np.degrees(np.arctan2(150, 1000)), 0),
                       [150.0, 0, 0])
    skew = Calibration({"cam1": cal["cam1"], "cam2": Device("cam2", 64, 48, cal["cam2"].K,
                                                            cal["cam2"].dist, T)})
    assert convergence_depth_mm(skew) is None


def test_projection_into_camera_2_matches_the_camera_model():
    X = np.array([12.0, -7.0, 1000.0], np.float32)
    res, (m2, n2), (u, v) = _setup(X, [(0, 0, 0)])
    assert tuple(res["pixel"][10, 20, 0]) == (m2, n2)
    assert abs(n2 - float(u)) <= 0.5 and abs(m2 - float(v)) <= 0.5


def test_close_far_none_and_the_closest_wins():
    X = np.array([12.0, -7.0, 1000.0], np.float32)
    res, _, _ = _setup(X, [(0, 0, 3.0)])
    assert res["match"][10, 20, 0] == CLOSE
    assert res["distance"][10, 20, 0] == pytest.approx(3.0, abs=1e-3)
    res, _, _ = _setup(X, [(0, 0, 5.0)])  # |d| = t is Far (strict <)
    assert res["match"][10, 20, 0] == FAR
    res, _, _ = _setup(X, [(0, 0, 40.0), (1.0, 0, 0)])
    assert res["match"][10, 20, 0] == CLOSE
    assert res["distance"][10, 20, 0] == pytest.approx(1.0, abs=1e-3)
    res, _, _ = _setup(X, [])
    assert res["match"][10, 20, 0] == NONE and np.isnan(res["distance"][10, 20, 0])
    assert res["match"][0, 0, 0] == ABSENT


def test_neighbourhood_radius():
    X = np.array([12.0, -7.0, 1000.0], np.float32)
    res, _, _ = _setup(X, [(0, 0, 1.0)], pixel_shift=(1, 1), radius=1)
    assert res["match"][10, 20, 0] == CLOSE
    res, _, _ = _setup(X, [(0, 0, 1.0)], pixel_shift=(1, 1), radius=0)
    assert res["match"][10, 20, 0] == NONE
    res, _, _ = _setup(X, [(0, 0, 1.0)], pixel_shift=(2, 0), radius=1)
    assert res["match"][10, 20, 0] == NONE


def test_outside_the_other_image_or_behind_it_is_none():
    cal = _rig()
    T21 = cal.T("cam2", "cam1")
    p1 = _empty()
    p1[5, 5, 0] = (-300.0, 0.0, 1000.0)  # far left: outside camera 2
    p1[5, 6, 0] = (150.0, 0.0, -500.0)  # behind camera 2
    p2 = np.zeros((48, 64, 2, 3), np.float32)  # a candidate everywhere
    res = match_candidates(p1, p2, cal["cam2"], T21, t_mm=5.0)
    assert res["match"][5, 5, 0] == NONE and tuple(res["pixel"][5, 5, 0]) == (-1, -1)
    assert res["match"][5, 6, 0] == NONE


def test_depth_dependent_threshold_uses_both_sigmas():
    cal = _rig()
    T21 = cal.T("cam2", "cam1")
    X = np.array([0.0, 0.0, 1000.0], np.float32)
    p1 = _empty()
    p1[10, 20, 0] = X
    u, v, _ = project(cal["cam2"], transform(T21, X))
    p2 = _empty()
    p2[int(round(float(v))), int(round(float(u))), 0] = X + (0, 0, 4.0)
    s1 = np.full(p1.shape[:3], 0.3, np.float32)
    s2 = np.full(p2.shape[:3], 0.4, np.float32)
    # t = 6 * sqrt(0.09 + 0.16) = 3.0 < 4 -> Far; t_sigma 10 -> t = 5 -> Close
    r = match_candidates(p1, p2, cal["cam2"], T21, sigma=s1, other_sigma=s2, t_sigma=6.0)
    assert r["match"][10, 20, 0] == FAR and r["t_mm"][10, 20, 0] == pytest.approx(3.0)
    r = match_candidates(p1, p2, cal["cam2"], T21, sigma=s1, other_sigma=s2, t_sigma=10.0)
    assert r["match"][10, 20, 0] == CLOSE


def test_scaled_threshold_law_is_the_column_floor_and_the_footprint_at_each_depth():
    """(a, b) by hand for _rig with its projector (f_p 300 px at x = 75 mm: baselines 75 mm
    each; cameras f 400 px): a = t_sigma x 0.05 x sqrt(2) / (300 x 75), b = t_sigma /
    sqrt(6) / 400, so t(z) = sqrt((a z^2)^2 + (b z)^2). Where the cameras are aimed does
    not enter (the same cameras toed in to meet at 0.5 m give the same law)."""
    cal = _with_projector(_rig())
    a, b = scaled_threshold_law(cal, "cam2", t_sigma=6.0, column_sigma_px=0.05)
    assert a == pytest.approx(6.0 * 0.05 * np.sqrt(2.0) / (300.0 * 75.0), rel=1e-12)
    assert b == pytest.approx(6.0 / np.sqrt(6.0) / 400.0, rel=1e-12)
    z = np.array([500.0, 1000.0, 2000.0])
    np.testing.assert_allclose(law_threshold_mm((a, b), z),
                               np.sqrt((a * z ** 2) ** 2 + (b * z) ** 2), rtol=1e-12)
    toe = -np.degrees(np.arctan2(150, 500))
    aimed = Calibration({"cam1": cal["cam1"], "projector": cal.projector,
                         "cam2": Device("cam2", 64, 48, cal["cam2"].K, cal["cam2"].dist,
                                        make_transform(rotation_xyz_deg(0, toe, 0),
                                                       [150.0, 0, 0]))})
    assert convergence_depth_mm(aimed) == pytest.approx(500.0, abs=1e-6)
    assert scaled_threshold_law(aimed, "cam2", t_sigma=6.0, column_sigma_px=0.05) == \
        pytest.approx((a, b), rel=1e-12)
    with pytest.raises(ValueError, match="no projector"):
        scaled_threshold_law(_rig(), "cam2", t_sigma=6.0, column_sigma_px=0.05)


def test_scaled_threshold_grows_with_the_pairs_depth_by_its_law():
    """A pair at mean depth z has t = sqrt((a z^2)^2 + (b z)^2): with a = 5e-6 / mm and
    b = 0 (t 5 mm at 1 m), 4 mm apart is Far at 500 mm (t 1.25) and Close at 1000 (t 5) and
    1600 mm (t 12.8), where a fixed 5 mm would call it Close, Close and Close; with the
    footprint term alone (b = 0.005) t is 2.5 mm at 500 mm."""
    cal = _rig()
    T21 = cal.T("cam2", "cam1")
    for z, close in ((500.0, False), (1000.0, True), (1600.0, True)):
        X = np.array([150.0 - 0.15 * z, 0.0, z], np.float32)  # on camera 2's axis
        p1 = _empty()
        p1[10, 20, 0] = X
        u, v, _ = project(cal["cam2"], transform(T21, X))
        p2 = _empty()
        p2[int(round(float(v))), int(round(float(u))), 0] = X + (0, 0, 4.0)
        r = match_candidates(p1, p2, cal["cam2"], T21, t_law=(5e-6, 0.0))
        assert r["t_mm"][10, 20, 0] == pytest.approx(5e-6 * (z + 2.0) ** 2, rel=1e-5)
        assert (r["match"][10, 20, 0] == CLOSE) == close, z
        fixed = match_candidates(p1, p2, cal["cam2"], T21, t_mm=5.0)
        assert fixed["match"][10, 20, 0] == CLOSE
        both = match_candidates(p1, p2, cal["cam2"], T21, t_law=(5e-6, 0.005))
        assert both["t_mm"][10, 20, 0] == pytest.approx(
            np.hypot(5e-6 * (z + 2.0) ** 2, 0.005 * (z + 2.0)), rel=1e-5)
    r = match_candidates(p1, p2, cal["cam2"], T21, t_law=(0.0, 0.005))
    assert r["t_mm"][10, 20, 0] == pytest.approx(0.005 * (1600.0 + 2.0), rel=1e-5)
    for bad in ((0.0, 0.0), (-1e-6, 0.001)):
        with pytest.raises(ValueError, match="t_law"):
            match_candidates(p1, p2, cal["cam2"], T21, t_law=bad)
    with pytest.raises(ValueError, match="one of"):
        match_candidates(p1, p2, cal["cam2"], T21, t_mm=5.0, t_law=(1e-6, 0.0))


def _plane_candidates(cal, *, noise_mm=0.0, rng=None):
    """Each camera's candidate 0: its ray's intersection with the plane z = 1000 (camera
    1's frame), moved along the ray by Gaussian noise of `noise_mm`."""
    from turbid3d_cli.core.geometry import pixels_to_rays, rotate

    pts = {}
    for cam in ("cam1", "cam2"):
        dev = cal[cam]
        u, v = np.meshgrid(np.arange(64.0), np.arange(48.0))
        d = rotate(dev.T_cam1_dev, pixels_to_rays(dev, u, v))
        o = dev.centre_cam1
        s = (1000.0 - o[2]) / d[..., 2]
        if noise_mm:
            s = s + rng.normal(0, noise_mm, u.shape)
        p = _empty()
        p[..., 0, :] = o + s[..., None] * d
        pts[cam] = p
    return pts


def test_true_surface_is_trusted_and_a_scatter_point_is_not():
    """A plane seen by both cameras (one true candidate each), plus in camera 1 a second
    candidate 60 mm in front (scatter): every pixel is Trusted1 and the true one chosen.
    Pixels are 2.5 mm apart on the plane, so t = 4 mm covers the rounding to a pixel."""
    cal = _rig()
    pts = _plane_candidates(cal)
    pts["cam1"][..., 1, :] = pts["cam1"][..., 0, :] * (940.0 / 1000.0)
    r = crosscheck_camera(pts["cam1"], pts["cam2"], cal["cam2"], cal.T("cam2", "cam1"),
                          t_mm=4.0, radius_px=1)
    seen = r["match"][..., 0] != NONE  # pixels whose plane point camera 2 sees
    assert seen.mean() > 0.5
    assert np.all(r["trust"][seen] == TRUSTED1)
    assert np.all(r["chosen"][seen] == 0)
    np.testing.assert_allclose(r["chosen_point"][seen], pts["cam1"][..., 0, :][seen])


def test_choose_and_fuse():
    pts = np.array([[[[0, 0, 10.0], [0, 0, 20.0]]]], np.float32)
    match = np.array([[[FAR, CLOSE]]], np.uint8)
    dist = np.array([[[7.0, 1.0]]], np.float32)
    idx, p, d = choose(pts, match, dist, np.full_like(dist, 5.0))
    assert idx[0, 0] == 1 and p[0, 0, 2] == 20.0 and d[0, 0] == 1.0
    idx, p, d = choose(pts, np.array([[[NONE, NONE]]], np.uint8),
                       np.full((1, 1, 2), np.nan, np.float32), np.full((1, 1, 2), 5.0))
    assert idx[0, 0] == 0 and np.isnan(d[0, 0])  # nothing matched: the strongest
    idx, _, _ = choose(np.full_like(pts, np.nan), np.zeros((1, 1, 2), np.uint8),
                       np.full((1, 1, 2), np.nan, np.float32), np.full((1, 1, 2), 5.0))
    assert idx[0, 0] == -1
    other = np.array([[[[0, 0, 22.0], [0, 0, 40.0]]]], np.float32)
    pixel = np.zeros((1, 1, 2, 2), np.int16)  # both candidates project to pixel (0, 0)
    one = np.array([[1]], np.int8)
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 5.0)
    assert fused[0, 0, 2] == pytest.approx(21.0)  # the closest there, equal weights
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 5.0,
                        sigma=np.array([[[1.0, 1.0]]]), other_sigma=np.array([[[2.0, 1.0]]]))
    assert fused[0, 0, 2] == pytest.approx(20.0 + 2.0 * 1 / (1 + 4))  # inverse variances
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 1.0)
    assert fused[0, 0, 2] == pytest.approx(20.0)  # nothing within t there: camera 1 alone
    # scaled: t(z) = 0.1 z, 2.1 mm for this pair (mean depth 21): fused; 0.04 z: not
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 1.0,
                        t_law=(0.0, 0.1))
    assert fused[0, 0, 2] == pytest.approx(21.0)
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 5.0,
                        t_law=(0.0, 0.04))
    assert fused[0, 0, 2] == pytest.approx(20.0)
    glow = np.array([[[True, False]]])
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 30.0,
                        other_indirect=glow)
    assert fused[0, 0, 2] == pytest.approx(30.0)  # the indirect candidate is no partner
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 5.0,
                        trusted=np.array([[False]]))
    assert fused[0, 0, 2] == pytest.approx(20.0)  # not Trusted1: not fused
    # t(Z), the partner 1 mm away: t_sigma 2 gives t = 2.83 (fused), t_sigma 0.5 0.71 (not)
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 0.0,
                        sigma=np.ones((1, 1, 2)), other_sigma=np.ones((1, 1, 2)), t_sigma=2.0)
    assert fused[0, 0, 2] == pytest.approx(21.0)
    fused = fuse_points(np.array([[[0, 0, 20.0]]], np.float32), other, pixel, one, 0.0,
                        sigma=np.ones((1, 1, 2)), other_sigma=np.ones((1, 1, 2)), t_sigma=0.5)
    assert fused[0, 0, 2] == pytest.approx(20.0)
    # the fused point's predicted sigma: s1 s2 / sqrt(s1^2 + s2^2) = 2 / sqrt(5) where
    # fused, camera 1's own where not, NaN without a chosen point
    pts1 = np.array([[[0, 0, 20.0]], [[0, 0, 20.0]], [[0, 0, 20.0]]], np.float32)
    chosen3 = np.array([[1], [1], [-1]], np.int8)
    pix3 = np.zeros((3, 1, 2, 2), np.int16)
    s1 = np.full((3, 1, 2), 1.0)
    fused, sig = fuse_points(pts1, other, pix3, chosen3, 5.0, sigma=s1,
                             other_sigma=np.array([[[2.0, 1.0]]]), with_sigma=True,
                             trusted=np.array([[True], [False], [True]]))
    assert sig.shape == (3, 1) and sig[0, 0] == pytest.approx(2 / np.sqrt(5))
    assert sig[1, 0] == pytest.approx(1.0) and np.isnan(sig[2, 0])
    assert fused[0, 0, 2] == pytest.approx(20.4) and fused[1, 0, 2] == pytest.approx(20.0)
    with pytest.raises(ValueError, match="with_sigma"):
        fuse_points(pts1, other, pix3, chosen3, 5.0, with_sigma=True)
    # an unknown (inf / NaN) variance weighs nothing: the other camera's point and sigma
    for s_a, s_b, z, s_f in ((1.0, np.inf, 20.0, 1.0), (np.inf, 2.0, 22.0, 2.0),
                             (1.0, np.nan, 20.0, 1.0), (np.nan, np.nan, 21.0, np.nan),
                             (np.inf, np.inf, 21.0, np.nan), (0.0, 0.0, 21.0, 0.0)):
        fused, sig = fuse_points(pts1[:1], other, pix3[:1], chosen3[:1], 5.0,
                                 sigma=np.full((1, 1, 2), s_a),
                                 other_sigma=np.array([[[s_b, 1.0]]]), with_sigma=True)
        assert fused[0, 0, 2] == pytest.approx(z)
        np.testing.assert_allclose(sig[0, 0], s_f)
    # t(Z) cannot test a pair whose variance is unknown: camera 1's point stays
    fused, sig = fuse_points(pts1[:1], other, pix3[:1], chosen3[:1], 0.0,
                             sigma=np.full((1, 1, 2), np.inf), other_sigma=np.ones((1, 1, 2)),
                             t_sigma=3.0, with_sigma=True)
    assert fused[0, 0, 2] == pytest.approx(20.0) and sig[0, 0] == np.inf


def test_fusion_averages_independent_noise():
    """A plane seen by both cameras with independent depth noise (sigma 1 mm along each
    ray): the fused points scatter sqrt(2) less about the plane than camera 1's."""
    cal = _rig()
    pts = _plane_candidates(cal, noise_mm=1.0, rng=np.random.default_rng(3))
    r = crosscheck_camera(pts["cam1"], pts["cam2"], cal["cam2"], cal.T("cam2", "cam1"),
                          t_mm=5.0, radius_px=1)
    fused = fuse_points(r["chosen_point"], pts["cam2"], r["pixel"], r["chosen"], 5.0)
    ok = (r["trust"] == TRUSTED1) & np.isfinite(fused[..., 2])
    assert ok.sum() > 1000
    s1 = np.std(r["chosen_point"][ok][:, 2])
    sf = np.std(fused[ok][:, 2])
    assert s1 == pytest.approx(1.0, rel=0.1)
    assert sf == pytest.approx(s1 / np.sqrt(2), rel=0.1)


# --------------------------------------------------------------------------- indirect


def test_indirect_candidates_take_no_part():
    """A candidate explained as indirect light is Indirect, counts as absent in the trust
    table, and is never the other camera's partner."""
    X = np.array([12.0, -7.0, 1000.0], np.float32)
    cal = _rig()
    T21 = cal.T("cam2", "cam1")
    p1 = _empty()
    p1[10, 20, 0] = X  # would be Close
    p1[10, 21, 0] = X + (0, 0, 1.0)  # would be Close, but its partner is indirect
    p1[10, 21, 1] = X + (0, 0, 80.0)  # Far
    u, v, _ = project(cal["cam2"], transform(T21, X))
    p2 = _empty()
    m2, n2 = int(round(float(v))), int(round(float(u)))
    p2[m2, n2, 0] = X
    ind1 = np.zeros(p1.shape[:3], bool)
    ind1[10, 20, 0] = True
    r = crosscheck_camera(p1, p2, cal["cam2"], T21, t_mm=5.0, radius_px=1, indirect=ind1)
    assert r["match"][10, 20, 0] == INDIRECT
    assert r["trust"][10, 20] == TRUSTED0 and r["chosen"][10, 20] == -1
    assert r["match"][10, 21, 0] == CLOSE and r["trust"][10, 21] == TRUSTED1
    ind2 = np.zeros(p2.shape[:3], bool)
    ind2[m2, n2, 0] = True
    r = crosscheck_camera(p1, p2, cal["cam2"], T21, t_mm=5.0, radius_px=1,
                          other_indirect=ind2)
    assert r["match"][10, 20, 0] == NONE and r["match"][10, 21, 0] == NONE
    assert r["match"][10, 21, 1] == NONE and r["trust"][10, 21] == UNTRUSTED1
    assert trust_from_matches(np.array([[INDIRECT, CLOSE]], np.uint8))[0] == TRUSTED1
    assert trust_from_matches(np.array([[INDIRECT, INDIRECT]], np.uint8))[0] == TRUSTED0


@pytest.mark.parametrize("e", [1.0, -0.5])
def test_mirrored_column_errors_agree_and_common_ones_do_not(e):
    """The cross-check's blind spot, from the geometry alone (cameras mirrored about the
    projector, a plane at 1 m). Camera 1's column off by e puts its point P1 on the plane
    of column c + e; the camera-2 ray through P1 sees the plane at column c2, and camera 2's
    point with an error e2 on that ray agrees with P1 only for e2 = -e. The same error in
    both cameras (e2 = +e) puts them about twice as far apart as P1 is from the surface."""
    cal = _with_projector(_rig())
    proj, T_p1 = cal.projector, cal.T("projector", "cam1")
    o1 = cal["cam1"].centre_cam1
    d1 = np.array([0.01, 0.005, 1.0])
    surface = o1 + d1 * (1000.0 - o1[2]) / d1[2]  # camera 1's ray meets the plane z = 1000
    c = project(proj, transform(T_p1, surface))[0]

    def on_column(origin, direction, column):
        rays = (direction / np.linalg.norm(direction))[None, None]
        out = triangulate_columns(origin, rays, np.array([[[column]]]), proj, T_p1,
                                  depth_range_mm=(100, 5000))
        assert out["status"][0, 0, 0] == 0
        return out["points"][0, 0, 0].astype(np.float64)

    p1 = on_column(o1, d1, c + e)
    o2 = cal["cam2"].centre_cam1
    s2 = o2 + (p1 - o2) * (1000.0 - o2[2]) / (p1 - o2)[2]  # what camera 2 sees through P1
    c2 = project(proj, transform(T_p1, s2))[0]
    off = np.linalg.norm(p1 - surface)
    assert off > 10.0  # a real depth error (mm)
    gap = {e2: np.linalg.norm(on_column(o2, p1 - o2, c2 + e2) - p1) for e2 in (-e, 0.0, e)}
    assert gap[-e] < 0.05 * off
    assert 0.8 * off < gap[0.0] < 1.25 * off
    assert gap[e] > 1.6 * off
    # and so the classes: with t half the depth error, mirrored -> Close, common -> Far
    for e2, cls in ((-e, CLOSE), (e, FAR)):
        p2 = on_column(o2, p1 - o2, c2 + e2)
        u, v, _ = project(cal["cam2"], transform(cal.T("cam2", "cam1"), p1))
        a, b = _empty(), _empty()
        a[10, 20, 0] = p1
        b[int(round(float(v))), int(round(float(u))), 0] = p2
        res = match_candidates(a, b, cal["cam2"], cal.T("cam2", "cam1"), t_mm=off / 2,
                               radius_px=0)
        assert res["match"][10, 20, 0] == cls


def test_chosen_values_picks_each_pixels_chosen_candidate():
    amp = np.array([[[1.0, 2.0], [3.0, 4.0]]])  # (1, 2, K=2)
    pix = np.array([[[[10, 11], [12, 13]], [[20, 21], [22, 23]]]])  # (1, 2, 2, 2)
    chosen = np.array([[1, -1]], np.int8)  # the second pixel has none: candidate 0's
    np.testing.assert_array_equal(chosen_values(amp, chosen), [[2.0, 3.0]])
    np.testing.assert_array_equal(chosen_values(pix, chosen), [[[12, 13], [20, 21]]])
    rng = np.random.default_rng(3)  # K = 4, every choice, against plain indexing
    vals = rng.normal(size=(5, 6, 4, 3)).astype(np.float32)
    pick = rng.integers(-1, 4, size=(5, 6)).astype(np.int8)
    expected = np.array([[vals[m, n, max(pick[m, n], 0)] for n in range(6)] for m in range(5)])
    np.testing.assert_array_equal(chosen_values(vals, pick), expected)
    np.testing.assert_array_equal(chosen_values(vals[..., 0], pick), expected[..., 0])


def test_fuse_falls_back_on_the_window_around_the_projected_pixel():
    """Where the projected pixel holds no Close candidate, the partner is the mean of every
    Close candidate of the pixels within the radius (inverse-variance weighted, at their
    harmonic-mean variance); the fused point's sigma is camera 1's own (no gain claimed);
    the projected pixel's own partner still comes first."""
    p1 = np.array([[[0, 0, 100.0]]], np.float32)
    one = np.array([[0]], np.int8)
    pixel = np.full((1, 1, 1, 2), 1, np.int16)  # projects to (1, 1) of a 3 x 3 camera
    other = np.full((3, 3, 2, 3), np.nan, np.float32)
    other[0, 1, 0] = (0, 0, 102.0)  # Close, sigma 1
    other[2, 2, 1] = (0, 0, 104.0)  # Close, sigma 2
    other[1, 0, 0] = (0, 0, 130.0)  # Far: not a partner
    s2 = np.full((3, 3, 2), 1.0)
    s2[2, 2, 1] = 2.0
    s1 = np.full((1, 1, 1), 1.0)
    # radius 0 (the former rule): nothing at (1, 1), camera 1 alone
    f = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2)
    assert f[0, 0, 2] == pytest.approx(100.0)
    # the partners' weighted mean: (102 / 1 + 104 / 4) / (1 + 1 / 4) = 102.4, variance
    # 2 / (1 + 1 / 4) = 1.6; fused with camera 1 (variance 1): (100 x 1.6 + 102.4) / 2.6,
    # its sigma camera 1's 1 (a direct partner of that variance would give 0.78)
    f, sig = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2, radius_px=1,
                         with_sigma=True)
    assert f[0, 0, 2] == pytest.approx((100.0 * 1.6 + 102.4) / 2.6, rel=1e-6)
    assert sig[0, 0] == pytest.approx(1.0)
    # without sigmas: the plain mean of the partners (103), then equal weights
    f = fuse_points(p1, other, pixel, one, 5.0, radius_px=1)
    assert f[0, 0, 2] == pytest.approx(101.5)
    # a partner of unknown variance weighs nothing (the other one alone); none known:
    # camera 1 alone
    s2u = s2.copy()
    s2u[2, 2, 1] = np.inf
    f = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2u, radius_px=1)
    assert f[0, 0, 2] == pytest.approx(101.0)
    s2u[0, 1, 0] = np.nan
    f = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2u, radius_px=1)
    assert f[0, 0, 2] == pytest.approx(100.0)
    # an indirect candidate is no partner; outside the radius none is either
    f = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2, radius_px=1,
                    other_indirect=np.zeros((3, 3, 2), bool) | (np.arange(2) == 0))
    assert f[0, 0, 2] == pytest.approx((100.0 * 4 + 104.0) / 5)  # (2, 2) alone, sigma 2
    far = np.full((5, 5, 2, 3), np.nan, np.float32)
    far[0, 0, 0] = (0, 0, 101.0)  # two pixels from (2, 2)
    f = fuse_points(p1, far, np.full((1, 1, 1, 2), 2, np.int16), one, 5.0, radius_px=1)
    assert f[0, 0, 2] == pytest.approx(100.0)
    # a Close candidate at the projected pixel is the partner, the window is not asked
    other[1, 1, 0] = (0, 0, 101.0)
    f = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2, radius_px=1)
    assert f[0, 0, 2] == pytest.approx(100.5)
    # with t(Z) the pair's own t: t_sigma 1 gives sqrt(1 + 1) = 1.41 < 2 mm for (0, 1)
    # and sqrt(1 + 4) = 2.24 < 4 mm for (2, 2): none Close, camera 1 alone
    other[1, 1, 0] = np.nan
    f = fuse_points(p1, other, pixel, one, 0.0, sigma=s1, other_sigma=s2, radius_px=1,
                    t_sigma=1.0)
    assert f[0, 0, 2] == pytest.approx(100.0)
    f = fuse_points(p1, other, pixel, one, 0.0, sigma=s1, other_sigma=s2, radius_px=1,
                    t_sigma=1.5)  # 2.12 > 2: (0, 1) is Close, 3.35 < 4: (2, 2) is not
    assert f[0, 0, 2] == pytest.approx(101.0)


def _fuse_one(z=100.0, xy=(0.0, 0.0)):
    return (np.array([[[xy[0], xy[1], z]]], np.float32), np.array([[0]], np.int8),
            np.full((1, 1, 1), 1.0))


def test_fuse_direct_partner_weights_in_float32_as_before():
    """The direct partner's weight b / (a + b) is float32 arithmetic, as in 0.3.0: no
    float64 promotion through the fallback's variance (bit-identical points)."""
    rng = np.random.default_rng(3)
    n = 4000
    p1 = np.zeros((1, n, 3), np.float32)
    p1[..., 0] = rng.normal(0, 1, n)
    p1[..., 2] = 1000 + rng.normal(0, 1, n)
    other = np.full((1, n, 1, 3), np.nan, np.float32)
    other[0, :, 0] = p1[0] + rng.normal(0, 1, (n, 3)).astype(np.float32)
    pixel = np.zeros((1, n, 1, 2), np.int16)
    pixel[0, :, 0, 1] = np.arange(n)
    s1 = rng.uniform(0.3, 3, (1, n, 1)).astype(np.float32)
    s2 = rng.uniform(0.3, 3, (1, n, 1)).astype(np.float32)
    f, s = fuse_points(p1, other, pixel, np.zeros((1, n), np.int8), 50.0, sigma=s1,
                       other_sigma=s2, radius_px=1, with_sigma=True)
    a, b = s1[0, :, 0] ** 2, s2[0, :, 0] ** 2  # float32
    wgt = np.float64(b / (a + b))  # float32 division, as the 0.3.0 kernel
    want = (wgt[:, None] * p1[0] + (1 - wgt[:, None]) * other[0, :, 0]).astype(np.float32)
    np.testing.assert_array_equal(f[0], want)
    np.testing.assert_array_equal(s[0], np.sqrt(a * b / (a + b)))


def test_fuse_window_is_clipped_at_the_border():
    """A projected pixel in the corner: the window is clipped, it does not wrap around."""
    p1, one, s1 = _fuse_one()
    other = np.full((3, 3, 1, 3), np.nan, np.float32)
    other[2, 2, 0] = (0, 0, 101.0)  # Close, but two pixels away (or at -1, -1 if wrapped)
    other[0, 2, 0] = (0, 0, 101.0)  # (0, -1) if wrapped
    other[2, 0, 0] = (0, 0, 101.0)  # (-1, 0) if wrapped
    f = fuse_points(p1, other, np.zeros((1, 1, 1, 2), np.int16), one, 5.0, radius_px=1)
    assert f[0, 0, 2] == 100.0
    other[1, 1, 0] = (0, 0, 102.0)  # a diagonal neighbour inside: the partner
    f = fuse_points(p1, other, np.zeros((1, 1, 1, 2), np.int16), one, 5.0, radius_px=1)
    assert f[0, 0, 2] == pytest.approx(101.0)
    # the far corner, with a radius that overhangs both ends
    other[2, 2, 0] = np.nan
    f = fuse_points(p1, other, np.full((1, 1, 1, 2), 2, np.int16), one, 5.0, radius_px=3)
    assert f[0, 0, 2] == pytest.approx((100 + (101 + 101 + 102) / 3) / 2)


def test_fuse_window_all_three_coordinates_and_weights():
    p1, one, s1 = _fuse_one(xy=(1.0, -2.0))
    other = np.full((3, 3, 2, 3), np.nan, np.float32)
    other[0, 1, 0] = (2.0, -1.0, 102.0)
    other[2, 2, 1] = (0.0, -4.0, 104.0)
    s2 = np.ones((3, 3, 2))
    s2[2, 2, 1] = 2.0
    f, s = fuse_points(p1, other, np.ones((1, 1, 1, 2), np.int16), one, 10.0, sigma=s1,
                       other_sigma=s2, radius_px=1, with_sigma=True)
    q = (np.array([2.0, -1, 102]) + np.array([0.0, -4, 104]) / 4) / 1.25
    x1 = np.array([1.0, -2, 100])
    u = x1 / np.linalg.norm(x1)  # camera 1's ray (its centre the origin)
    q_ray = (q @ u) * u  # the partners' mean taken onto it
    np.testing.assert_allclose(f[0, 0], (x1 * 1.6 + q_ray) / 2.6, rtol=1e-6)
    assert np.linalg.norm(np.cross(f[0, 0], u)) < 1e-4  # on the ray
    # another camera's points (camera 2's, in camera 1's frame) stay on its own ray: from
    # its centre, `origin`
    c = np.array([60.0, 0.0, 0.0])
    f = fuse_points(p1, other, np.ones((1, 1, 1, 2), np.int16), one, 10.0, sigma=s1,
                    other_sigma=s2, radius_px=1, origin=c)
    u2 = (x1 - c) / np.linalg.norm(x1 - c)
    np.testing.assert_allclose(f[0, 0], (x1 * 1.6 + c + ((q - c) @ u2) * u2) / 2.6,
                               rtol=1e-6)
    assert np.linalg.norm(np.cross(f[0, 0] - c, u2)) < 1e-3


def test_fuse_window_t_of_each_pair():
    """t(Z) uses each window candidate's own variance; the scaled law each pair's depth."""
    p1, one, s1 = _fuse_one()
    pixel = np.ones((1, 1, 1, 2), np.int16)
    other = np.full((3, 3, 2, 3), np.nan, np.float32)
    other[0, 1, 0] = (0, 0, 102.0)  # sigma 1: t(Z) 2 sqrt 2 = 2.83 > 2, Close
    other[2, 2, 1] = (0, 0, 104.0)  # sigma 2: t(Z) 2 sqrt 5 = 4.47 > 4, Close (not 2.83)
    s2 = np.ones((3, 3, 2))
    s2[2, 2, 1] = 2.0
    f = fuse_points(p1, other, pixel, one, 0.0, sigma=s1, other_sigma=s2, radius_px=1,
                    t_sigma=2.0)
    assert f[0, 0, 2] == pytest.approx((100.0 * 1.6 + 102.4) / 2.6, rel=1e-6)
    # scaled law t = b z at the pair's mean depth: (2, 2) at 102 mm: 4.03 > 4, Close;
    # at camera 1's depth (100 mm) it would be 3.95 < 4
    other[0, 1, 0] = np.nan
    f = fuse_points(p1, other, pixel, one, 0.0, t_law=(0.0, 0.0395), radius_px=1)
    assert f[0, 0, 2] == pytest.approx(102.0)
    f = fuse_points(p1, other, pixel, one, 0.0, t_law=(0.0, 0.0390), radius_px=1)
    assert f[0, 0, 2] == pytest.approx(100.0)  # 3.98 < 4


def test_fuse_window_skips_nan_and_zero_variances():
    p1, one, s1 = _fuse_one()
    pixel = np.ones((1, 1, 1, 2), np.int16)
    other = np.full((3, 3, 2, 3), np.nan, np.float32)
    other[0, 1, 0] = (0, 0, 102.0)
    other[2, 2, 1] = (0, 0, 104.0)
    for bad in (np.nan, np.inf, 0.0):
        s2 = np.ones((3, 3, 2))
        s2[2, 2, 1] = bad
        f, s = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2,
                           radius_px=1, with_sigma=True)
        assert f[0, 0, 2] == pytest.approx(101.0), bad  # (0, 1) alone
        assert s[0, 0] == pytest.approx(1.0), bad  # camera 1's own: no gain claimed
    # a tiny but positive variance: finite, the partner's own value
    s2 = np.ones((3, 3, 2))
    s2[0, 1, 0] = 1e-19
    s2[2, 2, 1] = np.nan
    f = fuse_points(p1, other, pixel, one, 5.0, sigma=s1, other_sigma=s2, radius_px=1)
    assert np.isfinite(f).all() and f[0, 0, 2] == pytest.approx(102.0)


def test_fuse_lone_window_partner_is_taken_at_its_value():
    p1, one, _ = _fuse_one(z=1000.0)
    s1 = np.full((1, 1, 1), np.inf)  # camera 1's variance unknown: the partner's point
    other = np.full((3, 3, 1, 3), np.nan, np.float32)
    rng = np.random.default_rng(0)
    for _ in range(200):
        z = np.float32(1000 + rng.normal(0, 2))
        other[0, 1, 0] = (0, 0, z)
        s2 = np.ones((3, 3, 1))
        s2[0, 1, 0] = rng.uniform(0.2, 5)
        f = fuse_points(p1, other, np.ones((1, 1, 1, 2), np.int16), one, 50.0, sigma=s1,
                        other_sigma=s2, radius_px=1)
        assert f[0, 0, 2] == z


def test_fuse_window_when_the_pixels_closest_candidate_is_not_close():
    """t(Z): the nearest candidate at the projected pixel fails its t while a farther one
    there would pass; the partner rule looks at the nearest only, so the window is asked,
    and the projected pixel's own candidates are not among its members."""
    p1, one, s1 = _fuse_one()
    pixel = np.ones((1, 1, 1, 2), np.int16)
    other = np.full((3, 3, 2, 3), np.nan, np.float32)
    s2 = np.ones((3, 3, 2))
    other[1, 1, 0] = (0, 0, 101.5)  # nearest; sigma 0.1: t = 1.005 < 1.5
    s2[1, 1, 0] = 0.1
    other[1, 1, 1] = (0, 0, 102.0)  # sigma 3: t = 3.16 > 2 (Close, but not the nearest)
    s2[1, 1, 1] = 3.0
    for r in (0, 1):
        f = fuse_points(p1, other, pixel, one, 0.0, sigma=s1, other_sigma=s2, t_sigma=1.0,
                        radius_px=r)
        assert f[0, 0, 2] == 100.0
    other[0, 1, 0] = (0, 0, 100.5)  # a Close window candidate: the partner alone
    f = fuse_points(p1, other, pixel, one, 0.0, sigma=s1, other_sigma=s2, t_sigma=1.0,
                    radius_px=1)
    assert f[0, 0, 2] == pytest.approx(100.25)
