"""Evaluation metrics on hand-built maps with known answers."""

import numpy as np
import pytest

from turbid3d_cli.core.metrics import (EXCLUDED, NEGATIVE, POSITIVE, fit_plane,
                                       labels_from_reference, labels_from_truth,
                                       plane_precision, planar_surfaces, rates, roc_curve,
                                       sigma_calibration, statistical_outlier_filter,
                                       strongest_peak)


def test_labels_from_truth():
    sees = np.array([1, 1, 1, 0, 1])
    lit = np.array([1, 1, 0, 0, 1])
    other = np.array([1, 0, 1, 0, 1])
    det = np.array([True, True, True, True, False])
    np.testing.assert_array_equal(labels_from_truth(sees, lit, other),
                                  [POSITIVE, EXCLUDED, EXCLUDED, NEGATIVE, POSITIVE])
    np.testing.assert_array_equal(labels_from_truth(sees, lit, other, detectable=det),
                                  [POSITIVE, EXCLUDED, EXCLUDED, NEGATIVE, EXCLUDED])
    np.testing.assert_array_equal(labels_from_reference([1, 0, 0], [1, 1, 0]),
                                  [POSITIVE, EXCLUDED, NEGATIVE])


def test_measured_labels_keep_only_the_positives_the_baseline_gets_right():
    """'measured': a positive stays one where the baseline reports a point within the
    tolerance (inclusive); reported too far, not reported, or NaN: excluded; negatives
    and excluded pixels as they were."""
    from turbid3d_cli.stages.evaluate import _measured_labels

    lab = np.array([[POSITIVE, POSITIVE, POSITIVE, POSITIVE, POSITIVE, NEGATIVE, EXCLUDED]])
    rep = np.array([[1, 1, 1, 0, 1, 1, 1]], bool)
    truth = np.zeros((1, 7, 3))
    pts = np.zeros((1, 7, 3))
    pts[0, 1, 2] = 5.0  # exactly at the tolerance: right
    pts[0, 2, 2] = 5.5  # beyond it
    pts[0, 4] = np.nan  # reported, but no point
    pts[0, 5, 2] = 40.0  # a false point on open water stays a negative
    got = _measured_labels(lab, rep, pts, truth, np.full((1, 7), 5.0))
    np.testing.assert_array_equal(got, [[POSITIVE, POSITIVE, EXCLUDED, EXCLUDED, EXCLUDED,
                                         NEGATIVE, EXCLUDED]])
    assert lab[0, 2] == POSITIVE  # the truth labels are not changed in place


def test_rates_counts_and_wrong_depth():
    lab = np.array([[POSITIVE, POSITIVE, POSITIVE, NEGATIVE, NEGATIVE, NEGATIVE, EXCLUDED]])
    rep = np.array([[1, 1, 0, 1, 0, 0, 1]], bool)
    truth = np.zeros((1, 7, 3))
    pts = np.zeros((1, 7, 3))
    pts[0, 1, 2] = 12.0  # reported on a positive but 12 mm off
    r = rates(rep, lab, points=pts, true_points=truth, tol_mm=5.0)
    assert (r["TP"], r["FN"], r["FP"], r["TN"]) == (2, 1, 1, 2)
    assert r["FPR"] == pytest.approx(1 / 3) and r["FNR"] == pytest.approx(1 / 3)
    assert r["wrong_depth"] == 1 and r["wrong_depth_rate"] == pytest.approx(0.5)
    assert r["excluded_reported"] == 1
    tol = np.full((1, 7), 20.0)
    assert rates(rep, lab, points=pts, true_points=truth, tol_mm=tol)["wrong_depth"] == 0


def test_range_scale_error_is_the_common_factor_and_ignores_a_few_outliers():
    rng = np.random.default_rng(2)
    truth = rng.uniform([-300, -200, 600], [300, 200, 1500], (1, 200, 3))
    pts = truth * 1.015  # every length 1.5 % long: 9-23 mm, under a 30 mm tolerance
    pts[0, :10] += (0, 0, 400)  # a few wrong peaks do not move the median
    lab = np.full((1, 200), POSITIVE)
    r = rates(np.ones((1, 200), bool), lab, points=pts, true_points=truth, tol_mm=30.0)
    assert r["wrong_depth"] == 10
    assert r["range_scale_error"] == pytest.approx(0.015, abs=1e-3)
    assert rates(np.ones((1, 200), bool), lab, points=truth, true_points=truth,
                 tol_mm=30.0)["range_scale_error"] == 0.0
    few = np.zeros((1, 200), bool)
    few[0, 150:179] = True  # 29 points: too few to speak for a calibration
    r = rates(few, lab, points=pts, true_points=truth, tol_mm=30.0)
    assert r["range_scale_points"] == 29 and np.isnan(r["range_scale_error"])

def test_roc_is_monotone_and_spans_the_baseline():
    rng = np.random.default_rng(0)
    lab = np.where(rng.random((50, 50)) < 0.3, POSITIVE, NEGATIVE).astype(np.uint8)
    amp = np.where(lab == POSITIVE, rng.normal(50, 10, lab.shape), rng.normal(20, 10,
                                                                                lab.shape))
    fpr, tpr = roc_curve(amp, np.ones_like(lab, bool), lab, np.linspace(-50, 150, 30))
    assert fpr[0] == 1.0 and tpr[0] == 1.0 and fpr[-1] == 0.0 and tpr[-1] == 0.0
    assert np.all(np.diff(fpr) <= 0) and np.all(np.diff(tpr) <= 0)


def test_strongest_peak_baseline():
    pts = np.full((1, 2, 2, 3), np.nan)
    amp = np.array([[[30.0, 10.0], [50.0, 40.0]]])
    pts[0, 0, 0] = (0, 0, 800)
    pts[0, 1, 1] = (0, 0, 900)  # candidate 0 of pixel 1 failed the depth gate
    rep, p0 = strongest_peak(pts, amp, threshold=20.0)
    np.testing.assert_array_equal(rep, [[True, False]])
    assert strongest_peak(pts, amp, threshold=35.0)[0].sum() == 0


def test_statistical_outlier_filter_removes_isolated_points():
    h, w = 40, 40
    v, u = np.mgrid[0:h, 0:w].astype(float)
    pts = np.stack([u * 2.0, v * 2.0, np.full((h, w), 1000.0)], axis=-1)
    rep = np.ones((h, w), bool)
    pts[20, 20, 2] = 1100.0  # a spike
    pts[5, 30, 2] = 880.0
    kept = statistical_outlier_filter(pts, rep)
    assert not kept[20, 20] and not kept[5, 30]
    assert kept.sum() >= rep.sum() - 2 - 2 * 48  # only the spikes and a few neighbours


def test_plane_precision_and_planar_surfaces():
    rng = np.random.default_rng(1)
    h, w = 30, 30
    v, u = np.mgrid[0:h, 0:w].astype(float)
    z = 900 + 0.2 * u - 0.1 * v
    truth = np.stack([u, v, z], axis=-1)
    sid = np.zeros((h, w), int)
    sid[:, 15:] = 1
    truth[:, 15:, 2] += 5 * np.sin(u[:, 15:])  # surface 1 is not a plane
    assert planar_surfaces(truth, sid, min_points=20) == [0]
    meas = truth.copy()
    meas[..., 2] += rng.normal(0, 0.2, (h, w)) + 0.5
    r = plane_precision(meas, np.ones((h, w), bool), sid, 0, true_points=truth)
    nrm = fit_plane(truth[sid == 0])[0]
    assert r["precision_mm"] == pytest.approx(0.2 * abs(nrm[2]), rel=0.2)
    assert abs(r["offset_mm"]) == pytest.approx(0.5 * abs(nrm[2]), rel=0.1)


def test_points_at_marine_snow_particles():
    """A reported point is a particle's if a particle imaged within the radius (Chebyshev)
    lies within the tolerance (per particle) of it."""
    from turbid3d_cli.core.metrics import at_particles

    h, w = 20, 30
    P = np.full((h, w, 3), np.nan)
    rep = np.zeros((h, w), bool)
    particles = np.array([[0.0, 0.0, 500.0], [10.0, 0.0, 800.0]])
    pixels = np.array([[5, 5], [15, 25]])
    for (y, x), X, on in [((5, 6), [0.0, 0.0, 505.0], True),  # 5 mm, 1 px off: its point
                          ((5, 8), [0.0, 0.0, 520.0], True),  # 20 mm: beyond tol 10 ...
                          ((9, 5), [0.0, 0.0, 500.0], True),  # 4 px off: outside radius 3
                          ((2, 2), [0.0, 0.0, 500.0], False),  # not reported
                          ((15, 27), [10.0, 0.0, 815.0], True)]:  # tol 20 for particle 2
        P[y, x], rep[y, x] = X, on
    got = at_particles(P, rep, particles, pixels, tol_mm=np.array([10.0, 20.0]), radius_px=3)
    assert set(zip(*np.nonzero(got))) == {(5, 6), (15, 27)}
    # a scalar tolerance for all, and no particles at all
    got = at_particles(P, rep, particles, pixels, tol_mm=25.0, radius_px=3)
    assert set(zip(*np.nonzero(got))) == {(5, 6), (5, 8), (15, 27)}
    assert not at_particles(P, rep, np.zeros((0, 3)), np.zeros((0, 2)), tol_mm=10.0,
                            radius_px=3).any()


def test_statistical_outlier_filter_matches_a_plain_loop():
    """Against a point-by-point reading of the rule on a sparse cloud with outliers."""
    rng = np.random.default_rng(4)
    h, w = 24, 30
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    pts = np.stack([u * 2, v * 2, 1000 + rng.normal(0, 1, (h, w))], -1).astype(np.float32)
    rep = rng.random((h, w)) < 0.6
    spikes = rng.random((h, w)) < 0.03
    pts[spikes, 2] += rng.uniform(50, 200, spikes.sum())
    pts[~rep] = np.nan
    k, ratio, r = 20, 2.0, 3
    mean_d = {}
    for m, n in zip(*np.nonzero(rep)):
        d = sorted(float(np.linalg.norm(pts[mm, nn].astype(np.float64) - pts[m, n]))
                   for mm in range(max(0, m - r), min(h, m + r + 1))
                   for nn in range(max(0, n - r), min(w, n + r + 1))
                   if (mm, nn) != (m, n) and rep[mm, nn])[:k]
        if d:
            mean_d[m, n] = sum(d) / len(d)
    vals = np.array(list(mean_d.values()))
    limit = vals.mean() + ratio * vals.std()
    want = np.zeros((h, w), bool)
    for (m, n), d in mean_d.items():
        want[m, n] = d <= limit
    got = statistical_outlier_filter(pts, rep, nb_neighbors=k, std_ratio=ratio, window=7)
    assert (got != want).sum() <= 1  # float32 against float64 at the limit, at most
    assert not got[spikes & rep].any() or got[spikes & rep].mean() < 0.2
    assert not got[~rep].any()


def test_sigma_calibration_is_the_scatter_of_errors_over_their_predicted_sigma():
    """Depth errors drawn with each pixel's own sigma (0.5-3 mm) give a ratio of 1; drawn
    at twice it, 2; points at a wrong depth (beyond the tolerance), NaN sigmas and pixels
    not reported take no part; too few points give NaN."""
    rng = np.random.default_rng(5)
    h, w = 60, 80
    true = np.zeros((h, w, 3))
    true[..., 2] = 1000.0
    sigma = rng.uniform(0.5, 3.0, (h, w))
    rep = np.ones((h, w), bool)
    for scale in (1.0, 2.0):
        pts = true.copy()
        pts[..., 2] += scale * sigma * rng.normal(size=(h, w))
        pts[:5, :, 2] += 500.0  # wrong peaks: left out, or the ratio would explode
        sig = sigma.copy()
        sig[5:8] = np.nan
        rep[8:10] = False
        out = sigma_calibration(pts, true, sig, rep, tol_mm=50.0)
        assert out["points"] == (h - 10) * w
        assert out["ratio"] == pytest.approx(scale, rel=0.06)
    few = sigma_calibration(pts, true, sigma, np.zeros((h, w), bool), tol_mm=50.0)
    assert few["points"] == 0 and np.isnan(few["ratio"])
    assert few["wrong"] == 0 and few["expected_wrong"] == 0.0


def test_sigma_calibration_tells_the_noise_tail_from_wrong_peaks():
    """200,000 points with Gaussian depth errors of sigma 1 mm against a 3 mm tolerance:
    the expected count beyond it is 200,000 x erfc(3 / sqrt 2) = 540 (the two-sided 3-sigma
    tail, 0.27 %), and that many are there (Poisson: within 4 sqrt(540)). Errors drawn at
    twice the predicted sigma against 6 mm give a ratio of 2, and the count expected at
    that ratio (the 540 again) is what is observed, not the ~0 of the prediction (6
    sigmas); 300 wrong peaks added on top stand out above the tail."""
    import math
    rng = np.random.default_rng(11)
    n = 200_000
    true = np.zeros((1, n, 3))
    true[..., 2] = 1000.0
    sigma = np.ones((1, n))
    rep = np.ones((1, n), bool)
    tail = n * math.erfc(3.0 / math.sqrt(2.0))
    pts = true.copy()
    pts[..., 2] += rng.normal(size=(1, n))
    out = sigma_calibration(pts, true, sigma, rep, tol_mm=3.0)
    assert out["expected_wrong"] == pytest.approx(tail, rel=1e-9)
    assert abs(out["wrong"] - tail) < 4 * math.sqrt(tail)
    assert out["expected_wrong_at_ratio"] == pytest.approx(tail, rel=0.1)  # ratio ~1
    wide = true.copy()  # against 6 mm, so that the ratio's sample is hardly truncated
    wide[..., 2] += 2.0 * rng.normal(size=(1, n))
    out2 = sigma_calibration(wide, true, sigma, rep, tol_mm=6.0)
    assert out2["ratio"] == pytest.approx(2.0, rel=0.02)
    assert out2["expected_wrong"] == pytest.approx(n * math.erfc(6.0 / math.sqrt(2.0)))
    assert out2["expected_wrong"] < 0.01  # the prediction: none beyond 6 sigma
    assert out2["expected_wrong_at_ratio"] == pytest.approx(tail, rel=0.1)
    assert abs(out2["wrong"] - tail) < 4 * math.sqrt(tail)
    pts[0, :300, 2] += 40.0  # wrong peaks: far above the tail of either
    out3 = sigma_calibration(pts, true, sigma, rep, tol_mm=3.0)
    assert out3["wrong"] > out3["expected_wrong_at_ratio"] + 250
    # a per-pixel tolerance and NaN sigmas: each pixel's own term, the NaN ones left out
    tol = np.full((1, n), 3.0)
    tol[0, n // 2:] = 2.0
    sig = sigma.copy()
    sig[0, :1000] = np.nan
    out4 = sigma_calibration(pts, true, sig, rep, tol_mm=tol)
    want = ((n // 2 - 1000) * math.erfc(3.0 / math.sqrt(2.0))
            + (n - n // 2) * math.erfc(2.0 / math.sqrt(2.0)))
    assert out4["expected_wrong"] == pytest.approx(want, rel=1e-9)


def test_a_slope_is_no_boundary_where_surface_ids_say_where_surfaces_meet():
    """A seabed sloping 3 mm a pixel (45 deg at 1 m on a 330 px lens) with a box in front
    of it and open water above: with the ids, the boundary is the 3 x 3 band around the
    box and the seabed's top edge only; by depth alone (a 5 mm jump) the whole slope is."""
    from turbid3d_cli.core.metrics import boundary_pixels

    h, w = 40, 50
    m = np.arange(h)[:, None] + np.zeros((1, w))
    depth = 900.0 + 3.0 * m
    sees = m >= 5  # open water above row 5
    ids = np.zeros((h, w), np.int32)
    ids[20:30, 20:30] = 1  # the box, 300 mm nearer
    depth[20:30, 20:30] = 700.0
    by_id = boundary_pixels(sees, depth, jump_mm=5.0, surface_id=ids)
    expect = np.zeros((h, w), bool)
    expect[4:6, :] = True  # open water / seabed
    expect[19:31, 19:31] = True
    expect[21:29, 21:29] = False  # inside the box
    assert np.array_equal(by_id, expect)
    by_depth = boundary_pixels(sees, depth, jump_mm=5.0)
    assert by_depth[6:39][ids[6:39] == 0].all()  # every pixel of the slope
