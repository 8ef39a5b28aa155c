"""Evaluation: labels, rates, depth correctness, plane precision, baselines (DESIGN §4).

A *method's output* is a boolean map of the pixels for which it reports a point, plus the
points. Every pixel carries a label: positive, negative or excluded (don't care). Then

    FPR = FP / (FP + TN),   FNR = FN / (TP + FN)

and, on the reported positives, the **wrong-depth rate**: the fraction farther than a
tolerance from the true surface (a presence-only metric hides a point reported at the
wrong depth on a real surface).
"""

from __future__ import annotations

import math

import numpy as np

POSITIVE, NEGATIVE, EXCLUDED = 1, 0, 2


# --------------------------------------------------------------------------- labels


def boundary_pixels(sees_surface, depth_mm, *, jump_mm, surface_id=None):
    """Pixels on a silhouette: their 3 x 3 neighbourhood holds both a surface and open
    water, or (with the simulator's `surface_id`) two surfaces, or (without) depths more
    than `jump_mm` apart. Their truth is that of the centre ray, but their signal mixes
    both sides.

    The simulator's objects are convex (planes, boxes, spheres, cylinders), so one object
    has no depth discontinuity of its own, and its ids say exactly where one surface
    meets another. Depths alone cannot: a slope changes depth from pixel to pixel as an
    edge does, and a 45 deg seabed at 1 m (2.5 mm a pixel on a 400 px lens) was all
    'boundary' at a 5 mm jump, 22,277 pixels of a 320 x 240 image left out of the rates
    with their errors (2,286 with the ids)."""
    sees = np.asarray(sees_surface).astype(bool)
    if surface_id is not None:
        ids = np.where(sees, np.asarray(surface_id, np.int64), -1)  # -1: open water
        h, w = ids.shape
        pad = np.pad(ids, 1, mode="edge")
        out = np.zeros((h, w), bool)
        for dm in range(3):
            for dn in range(3):
                out |= pad[dm:dm + h, dn:dn + w] != ids
        return out
    z = np.where(sees, np.asarray(depth_mm, np.float64), np.nan)
    h, w = sees.shape
    ps = np.pad(sees, 1, mode="edge")
    pz = np.pad(z, 1, mode="edge")
    any_s = np.zeros((h, w), bool)
    all_s = np.ones((h, w), bool)
    zmax = np.full((h, w), -np.inf)
    zmin = np.full((h, w), np.inf)
    for dm in range(3):
        for dn in range(3):
            s_ = ps[dm:dm + h, dn:dn + w]
            z_ = pz[dm:dm + h, dn:dn + w]
            any_s |= s_
            all_s &= s_
            zmax = np.fmax(zmax, z_)
            zmin = np.fmin(zmin, z_)
    with np.errstate(invalid="ignore"):
        jump = (zmax - zmin) > jump_mm
    return (any_s & ~all_s) | jump


def labels_from_truth(sees_surface, lit, seen_by_other, *, detectable=None, boundary=None):
    """Per-pixel labels from simulator truth.

    Positive: the pixel sees a surface that the projector lights and the other camera sees
    (what clear water measures with both cameras; `detectable` can narrow it further).
    Negative: the pixel sees void (open water): any point there is false.
    Excluded: a surface that is not both lit and seen by the other camera (a projector
    shadow, which forward-scattered light can still light correctly, or a surface hidden
    from the other camera: no void, yet not verifiable), a positive-by-geometry pixel
    outside `detectable`, or a `boundary` pixel (see `boundary_pixels`).
    """
    sees = np.asarray(sees_surface).astype(bool)
    lit = np.asarray(lit).astype(bool)
    other = np.asarray(seen_by_other).astype(bool)
    lab = np.full(sees.shape, NEGATIVE, np.uint8)
    lab[sees] = EXCLUDED
    pos = sees & lit & other
    if detectable is not None:
        lab[pos & ~detectable] = EXCLUDED
        pos = pos & detectable
    lab[pos] = POSITIVE
    if boundary is not None:
        lab[np.asarray(boundary, bool)] = EXCLUDED
    return lab


def labels_from_reference(ref_trusted, ref_reported):
    """Labels from a clear-water reference processed by the same pipeline (the paper's
    protocol): positive where the reference is Trusted1, excluded where the reference
    reports a point that is not verified (e.g. hidden from the other camera), negative
    elsewhere."""
    lab = np.full(np.shape(ref_trusted), NEGATIVE, np.uint8)
    lab[np.asarray(ref_reported, bool)] = EXCLUDED
    lab[np.asarray(ref_trusted, bool)] = POSITIVE
    return lab


# --------------------------------------------------------------------------- rates


def at_particles(points, reported, particle_points, particle_pixels, *, tol_mm, radius_px):
    """(H, W) bool: reported pixels whose point lies within `tol_mm` (scalar or (N,), per
    particle) of a marine-snow particle (simulator truth: centres (N, 3) in camera 1's
    frame, image centres (N, 2) row, column) imaged at most `radius_px` from the pixel
    (Chebyshev).

    Such a point is a real return of a real particle, lit by the sheet and seen by both
    cameras alike: the cross-check verifies it by design. Truth knows only the scene's
    surfaces, so without this it would count as a false point in open water (or, in
    front of a surface, as a wrong depth)."""
    P = np.asarray(points, np.float64)
    rep = np.asarray(reported, bool)
    h, w = rep.shape
    out = np.zeros((h, w), bool)
    X = np.asarray(particle_points, np.float64).reshape(-1, 3)
    pix = np.asarray(particle_pixels, np.int64).reshape(-1, 2)
    if not len(X):
        return out
    tol = np.broadcast_to(np.asarray(tol_mm, np.float64), (len(X),))
    d = np.arange(-int(radius_px), int(radius_px) + 1)
    dy, dx = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
    rows = pix[:, :1] + dy[None, :]  # (N, window)
    cols = pix[:, 1:] + dx[None, :]
    ok = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    r, c = np.where(ok, rows, 0), np.where(ok, cols, 0)
    ok &= rep[r, c]
    with np.errstate(invalid="ignore"):
        near = ok & (np.linalg.norm(P[r, c] - X[:, None, :], axis=-1) <= tol[:, None])
    out[r[near], c[near]] = True
    return out


SCALE_MIN_POINTS = 30  # the range scale error is not given from fewer reported positives


def rates(reported, labels, *, points=None, true_points=None, tol_mm=None):
    """Confusion counts, FPR, FNR and depth correctness of one method's output.

    `reported` (H, W) bool; `labels` (H, W) from `labels_from_*`. With `points`,
    `true_points` (H, W, 3) and `tol_mm` (scalar or (H, W)), the reported positives are
    also checked for depth: wrong if |point - truth| > tol_mm. They also give the range
    scale error, the median over them of |point| / |truth| - 1 (ranges from camera 1's
    centre): a calibration whose lengths are all off by one factor (a wrong board square
    size scales every translation) moves every point by that factor about camera 1, a
    few mm at 1 m, under the tolerance and unseen by the cross-check, and shows here as
    the factor - 1 (NaN from fewer than SCALE_MIN_POINTS of them). Against points made
    with the same calibration (a clear-water reference) it cancels, so the caller should
    not report it there.
    """
    rep = np.asarray(reported, bool)
    pos = labels == POSITIVE
    neg = labels == NEGATIVE
    tp = int((rep & pos).sum())
    fn = int((~rep & pos).sum())
    fp = int((rep & neg).sum())
    tn = int((~rep & neg).sum())
    out = {"TP": tp, "FN": fn, "FP": fp, "TN": tn, "reported": int(rep.sum()),
           "excluded_reported": int((rep & (labels == EXCLUDED)).sum()),
           "FPR": fp / (fp + tn) if fp + tn else float("nan"),
           "FNR": fn / (tp + fn) if tp + fn else float("nan")}
    if points is not None and true_points is not None and tol_mm is not None:
        sel = rep & pos
        P, T = np.asarray(points, np.float64)[sel], np.asarray(true_points, np.float64)[sel]
        err = np.linalg.norm(P - T, axis=-1)
        tol = np.broadcast_to(np.asarray(tol_mm, np.float64), rep.shape)[sel]
        wrong = ~(err <= tol)  # NaN counts as wrong
        dz = np.abs(P[:, 2] - T[:, 2])
        good = ~wrong
        both = np.isfinite(P).all(axis=1) & np.isfinite(T).all(axis=1)
        r_true = np.linalg.norm(T[both], axis=1)
        scale = (np.linalg.norm(P[both], axis=1) - r_true) / np.maximum(r_true, 1e-9)
        out.update(wrong_depth=int(wrong.sum()),
                   wrong_depth_rate=float(wrong.mean()) if sel.any() else float("nan"),
                   depth_error_median_mm=float(np.median(dz[good])) if good.any()
                   else float("nan"),
                   depth_error_rms_mm=float(np.sqrt(np.mean(dz[good] ** 2))) if good.any()
                   else float("nan"),
                   range_scale_error=float(np.median(scale))
                   if scale.size >= SCALE_MIN_POINTS else float("nan"),
                   range_scale_points=int(scale.size),
                   tolerance_mm=float(np.median(tol)) if sel.any() else float("nan"))
    return out


def roc_curve(amplitude, valid, labels, thresholds):
    """Baseline ROC: for each amplitude threshold, (FPR, TPR) of 'valid & amplitude >= thr'."""
    pos = labels == POSITIVE
    neg = labels == NEGATIVE
    a = np.where(valid, amplitude, -np.inf)
    npos, nneg = max(int(pos.sum()), 1), max(int(neg.sum()), 1)
    fpr, tpr = [], []
    for t in thresholds:
        r = a >= t
        fpr.append(float((r & neg).sum()) / nneg)
        tpr.append(float((r & pos).sum()) / npos)
    return np.asarray(fpr), np.asarray(tpr)


# --------------------------------------------------------------------------- baselines


def strongest_peak(points, amplitude, *, threshold):
    """The paper's baseline: the strongest candidate (index 0) if it passed the depth gate
    (finite point) and its amplitude >= threshold. Returns (reported (H, W), points)."""
    p0 = np.asarray(points)[:, :, 0, :]
    a0 = np.asarray(amplitude)[:, :, 0]
    rep = np.isfinite(p0[..., 0]) & (a0 >= threshold)
    return rep, p0


def statistical_outlier_filter(points, reported, *, nb_neighbors=20, std_ratio=2.0,
                               window=7):
    """Statistical outlier removal (Open3D/PCL semantics) on an organised cloud.

    Each reported point's mean distance to its `nb_neighbors` nearest reported points is
    computed among the points of a `window` x `window` pixel neighbourhood (an organised
    cloud's 3D neighbours are its image neighbours); points whose mean distance exceeds
    ``mean + std_ratio * std`` over the cloud are removed. Returns the kept mask.
    """
    P = np.asarray(points, np.float32)
    rep = np.asarray(reported, bool)
    h, w = rep.shape
    r = window // 2
    pad = np.pad(np.where(rep[..., None], P, np.nan), ((r, r), (r, r), (0, 0)),
                 constant_values=np.nan)
    ys, xs = np.nonzero(rep)  # the reported points only (a fraction of a sparse image)
    own = P[ys, xs]
    dists = []
    for dm in range(-r, r + 1):
        for dn in range(-r, r + 1):
            if dm == 0 and dn == 0:
                continue
            dists.append(np.linalg.norm(pad[ys + r + dm, xs + r + dn] - own, axis=-1))
    if not dists or not len(ys):
        return np.zeros_like(rep)
    D = np.stack(dists)  # (window^2 - 1, N), NaN where no neighbour
    D = np.where(np.isnan(D), np.inf, D)
    k = min(int(nb_neighbors), D.shape[0])
    near = np.partition(D, k - 1, axis=0)[:k]
    finite = np.isfinite(near)
    cnt = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_d = np.where(cnt > 0, np.where(finite, near, 0).sum(axis=0) / cnt, np.inf)
    vals = mean_d[np.isfinite(mean_d)]
    if vals.size == 0:
        return np.zeros_like(rep)
    limit = vals.mean() + std_ratio * vals.std()
    kept = np.zeros_like(rep)
    kept[ys, xs] = mean_d <= limit
    return kept


# --------------------------------------------------------------------------- planes


def fit_plane(points):
    """Least-squares plane through (N, 3) points -> (unit normal, centroid, residuals)."""
    P = np.asarray(points, np.float64)
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    nrm = vt[-1]
    return nrm, c, (P - c) @ nrm


def planar_surfaces(true_points, surface_id, *, max_rms_mm=0.01, min_points=50):
    """Surface ids whose true points lie on a plane (RMS residual < max_rms_mm)."""
    out = []
    for sid in np.unique(surface_id[surface_id >= 0]):
        sel = (surface_id == sid) & np.isfinite(true_points[..., 0])
        if sel.sum() < min_points:
            continue
        _, _, res = fit_plane(true_points[sel])
        if np.sqrt(np.mean(res ** 2)) < max_rms_mm:
            out.append(int(sid))
    return out


SIGMA_MIN_POINTS = 30  # no calibration ratio from fewer points


def sigma_calibration(points, true_points, sigma, reported, *, tol_mm):
    """How well a method's predicted depth uncertainty (`sigma` (H, W), mm) matches its
    depth errors against truth: the robust standard deviation (1.4826 MAD) of
    (z - z_true) / sigma over the `reported` pixels with a finite sigma that are not at a
    wrong depth (|point - truth| <= `tol_mm`, scalar or (H, W): a wrong peak is no sample
    of the noise). 1: as predicted; 2: the errors are twice the prediction.

    And whether the points at a wrong depth are the tail of that noise or wrong peaks:
    over all `reported` pixels with a finite sigma, `wrong` counts those beyond the
    tolerance; `expected_wrong` is how many Gaussian depth errors of each point's own
    sigma would put there, the sum of P(|e| > tol) = erfc(tol / (sqrt(2) sigma)), and
    `expected_wrong_at_ratio` the same with every sigma times the ratio (the errors'
    measured size). A count far above both is wrong peaks; one within them, precision.

    Returns {"points": n, "ratio": float, "wrong": int, "expected_wrong": float,
    "expected_wrong_at_ratio": float} (ratio and expected_wrong_at_ratio NaN from fewer
    than SIGMA_MIN_POINTS points)."""
    P = np.asarray(points, np.float64)
    T = np.asarray(true_points, np.float64)
    s = np.asarray(sigma, np.float64)
    tol = np.broadcast_to(np.asarray(tol_mm, np.float64), s.shape)
    with np.errstate(invalid="ignore"):
        asked = np.asarray(reported, bool) & np.isfinite(s) & (s > 0) & np.isfinite(tol)
        err = np.linalg.norm(P - T, axis=-1)
        sel = asked & (err <= tol)
    wrong = int((asked & ~(err <= tol)).sum())  # (NaN: wrong, as in `rates`)
    t_over_s = tol[asked] / s[asked]
    expected = float(_erfc(t_over_s / np.sqrt(2.0)).sum())
    n = int(sel.sum())
    out = {"points": n, "ratio": float("nan"), "wrong": wrong, "expected_wrong": expected,
           "expected_wrong_at_ratio": float("nan")}
    if n < SIGMA_MIN_POINTS:
        return out
    z = (P[..., 2][sel] - T[..., 2][sel]) / s[sel]
    ratio = float(1.4826 * np.median(np.abs(z - np.median(z))))
    out.update(ratio=ratio, expected_wrong_at_ratio=float(
        _erfc(t_over_s / (np.sqrt(2.0) * max(ratio, 1e-12))).sum()))
    return out


def _erfc(x):
    """The complementary error function of an array (numpy has none): math.erfc where it
    is above 1e-20 (x < 6.5; a point whose tolerance is many sigmas adds nothing), 0
    beyond, so that a megapixel cloud of precise points costs no Python loop over it."""
    x = np.asarray(x, np.float64)
    out = np.zeros(x.shape)
    near = ~(x >= 6.5)  # (NaN: erfc gives NaN, as it should)
    out[near] = np.fromiter((math.erfc(v) for v in x[near]), np.float64, int(near.sum()))
    return out


def plane_precision(points, reported, surface_id, sid, *, true_points=None, min_points=30):
    """Precision on a planar surface: std of the reported points about their own fitted
    plane (the paper's Fig. 12 measure); with `true_points`, also the mean offset from the
    true plane (mm, + farther from camera 1). Points more than 5 robust sigmas off the
    plane are dropped first."""
    sel = np.asarray(reported, bool) & (surface_id == sid) & np.isfinite(points[..., 0])
    n = int(sel.sum())
    if n < min_points:
        return {"points": n, "precision_mm": float("nan"), "offset_mm": float("nan")}
    P = points[sel].astype(np.float64)
    nrm, c, res = fit_plane(P)
    mad = 1.4826 * np.median(np.abs(res - np.median(res)))
    keep = np.abs(res - np.median(res)) <= 5 * max(mad, 1e-6)
    nrm, c, res = fit_plane(P[keep])
    out = {"points": n, "inliers": int(keep.sum()), "precision_mm": float(res.std())}
    if true_points is not None:
        tsel = (surface_id == sid) & np.isfinite(true_points[..., 0])
        tn, tc, _ = fit_plane(true_points[tsel])
        if tn @ tc < 0:  # the normal away from camera 1: + is farther than the plane
            tn = -tn
        out["offset_mm"] = float(np.mean((P[keep] - tc) @ tn))
    return out
