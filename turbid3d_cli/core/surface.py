"""Does a verified point lie on the surface its neighbours give? (the cross-check's last step)

At the detection limit (the demo at NTU 6) a peak's position has a spread of ~0.3-0.4
projector columns, and the cross-check searches camera 2's pixel and its neighbours: of
the ~18 candidates there, one whose own error lies the same way is often within t of a
camera-1 point that is a whole column (~15 mm) off. Both cameras then agree on a wrong
depth. Nothing in the pair tells it (its distance is as small as a true pair's), but the
point's own surface does: its neighbours in its camera's image, most of them right,
place the surface a column away.

For one query (a pixel of a camera and a point in that camera's frame) the test takes
that camera's verified (Trusted1) points in the (2r+1)^2 window around the pixel, not
the pixel itself, that lie within `reach_mm` of the query's depth (farther ones belong to
another surface), and fits them with

    1 / z = a + b x + c y,    x = X / Z - x_q,  y = Y / Z - y_q

which is exact for a plane in space (the camera's normalised image coordinates, the
query at the origin). Each neighbour is weighted by the variance its predicted depth
sigma gives 1/z, and reweighted with Tukey's biweight (c = 4.685 of those sigmas, 95 %
efficiency for Gaussian noise) so that wrong neighbours do not pull the fit. The residual
is ``z_q - 1 / a`` and the fit's own sigma at the query comes from the covariance of a.

A query is tested only where the fit has support on both sides: at least MIN_NEIGHBOURS
neighbours (three parameters and one more), some on both sides of the pixel in rows or
in columns, not all on one line. (Asking for the pixel to lie inside their convex hull
spares the rim of a face, whose last pixel may see the next face a column or two behind:
3 of 37,283 Trusted1 points at NTU 0.3 on the demo, none of them a positive; but it
leaves 4 of the 30 caught at NTU 6 untested there, at the rods' edges.) `off_surface` then demotes a point whose residual exceeds what a
true point can show (see there).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .crosscheck import TRUSTED1

#: the window's half size (px): 7 x 7, as a statistical outlier filter's neighbourhood
SURFACE_RADIUS_PX = 3
#: neighbours a fit needs: its three parameters and one to spare
MIN_NEIGHBOURS = 4
#: Tukey's biweight constant (in sigmas): 95 % efficiency on Gaussian noise
TUKEY_C = 4.685
TUKEY_STEPS = 6  # reweighting passes at most (the weights settle in 3-4)
TUKEY_SETTLED = 0.01  # no weight changed more than this in a pass: settled
FIT_CHUNKS = 64  # work items of the parallel loop (each with its own scratch)
DEGENERATE = 1e-9  # det of the normal equations under this share of their diagonal's: collinear
#: a fit is tested where its sigma at the query is at most this share of one column: the
#: decision point (one column less two fit sigmas) then stays two fit sigmas from 0
RESOLVE_SHARE = 0.25
#: a point whose own predicted sigma is under this share of one column cannot be a column
#: off (a 6-sigma error, 4.6 sigmas if the prediction is 1.3x low as measured at the
#: detection limit): it is not tested, which leaves bright surfaces alone and is fast (the
#: paper rig at NTU 1.6: 9-11 % of its Trusted1 points are asked; 1/8 gave the same result on
#: the demo and asked 17-18 %)
PLAUSIBLE_SHARE = 1 / 6


def surface_residuals(trusted, points, sigma, query_pixels, query_points, reach_mm, *,
                      radius_px=SURFACE_RADIUS_PX, min_neighbours=MIN_NEIGHBOURS):
    """Residuals of queries against the robust local surface of a camera's points.

    Parameters
    ----------
    trusted : (H, W) bool, the pixels whose points are the surface (Trusted1)
    points : (H, W, 3) the points of those pixels in this camera's frame (mm)
    sigma : (H, W) their predicted depth sigma (mm)
    query_pixels : (N, 2) int (row, col) in this camera's image
    query_points : (N, 3) the queries' points in this camera's frame
    reach_mm : scalar or (N,) only neighbours within this depth of the query count

    Returns
    -------
    residual_mm, fit_sigma_mm : (N,) float32, ``z - z_fit`` and the fit's sigma at the
        query; NaN where the query was not tested (too few neighbours, not surrounded,
        collinear, a point without depth)
    """
    trusted = np.ascontiguousarray(trusted, np.bool_)
    points = np.ascontiguousarray(points, np.float32)  # (float64 inside)
    sigma = np.ascontiguousarray(sigma, np.float32)
    qp = np.ascontiguousarray(query_pixels, np.int64).reshape(-1, 2)
    qx = np.ascontiguousarray(query_points, np.float64).reshape(-1, 3)
    if points.shape != trusted.shape + (3,) or sigma.shape != trusted.shape:
        raise ValueError("`points` must be (H, W, 3) and `sigma` (H, W), as `trusted`")
    if len(qp) != len(qx):
        raise ValueError("`query_pixels` and `query_points` must have one row per query")
    reach = np.ascontiguousarray(np.broadcast_to(np.asarray(reach_mm, np.float64),
                                                 (len(qp),)))
    if radius_px < 1 or min_neighbours < 3:
        raise ValueError("`radius_px` must be >= 1 and `min_neighbours` >= 3")
    residual = np.empty(len(qp), np.float32)
    fit_sigma = np.empty(len(qp), np.float32)
    _fit(trusted, points, sigma, qp, qx, reach, int(radius_px), int(min_neighbours),
         residual, fit_sigma)
    return residual, fit_sigma


def off_surface(residual_mm, fit_sigma_mm, t_mm, column_mm):
    """(N,) bool: the points a column off their surface.

    A point is off its surface when its residual exceeds ``max(t, column - 2 fit_sigma)``:
    `t`, the threshold its cross-check match was judged with (two measurements of one
    point differ by less; a floor that leaves true points in clear water alone), and one
    projector column in depth at the point (`column_mm`, the step of the wrong depths
    this test is for, which `evaluate` counts as wrong) less two sigmas of the fit, so
    that a point a column off is caught ~98 % of the time. Tested only where the fit
    resolves a column (fit sigma <= RESOLVE_SHARE x column, so the decision point is two
    fit sigmas or more from a true point's residual of 0); NaN residuals are not off."""
    r = np.abs(np.asarray(residual_mm, np.float64))
    s = np.asarray(fit_sigma_mm, np.float64)
    col = np.asarray(column_mm, np.float64)
    with np.errstate(invalid="ignore"):
        resolved = s <= RESOLVE_SHARE * col
        return resolved & (r > np.maximum(np.asarray(t_mm, np.float64), col - 2.0 * s))


@nb.njit(cache=True, inline="always")
def _solve(xs, ys, vs, ws, rw, cnt, out):
    """Weighted least squares of v = a + b x + c y (weights ws * rw, Cramer's rule on the
    symmetric normal equations): out = (a, b, c, var a). False where the design is
    degenerate (the neighbours on one line) or has no weight."""
    s00 = s01 = s02 = s11 = s12 = s22 = b0 = b1 = b2 = 0.0
    for i in range(cnt):
        w = ws[i] * rw[i]
        x, y, v = xs[i], ys[i], vs[i]
        s00 += w
        s01 += w * x
        s02 += w * y
        s11 += w * x * x
        s12 += w * x * y
        s22 += w * y * y
        b0 += w * v
        b1 += w * x * v
        b2 += w * y * v
    c00 = s11 * s22 - s12 * s12  # cofactors (the inverse times det)
    c01 = s02 * s12 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    c11 = s00 * s22 - s02 * s02
    c12 = s01 * s02 - s00 * s12
    c22 = s00 * s11 - s01 * s01
    det = s00 * c00 + s01 * c01 + s02 * c02
    if not (s00 > 0.0 and det > DEGENERATE * s00 * s11 * s22):
        return False
    out[0] = (c00 * b0 + c01 * b1 + c02 * b2) / det
    out[1] = (c01 * b0 + c11 * b1 + c12 * b2) / det
    out[2] = (c02 * b0 + c12 * b1 + c22 * b2) / det
    out[3] = c00 / det
    return True


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _fit(trusted, points, sigma, qp, qx, reach, r, min_n, residual, fit_sigma):
    h, w = trusted.shape
    nmax = (2 * r + 1) ** 2
    nq = qp.shape[0]
    step = max(1, -(-nq // FIT_CHUNKS))
    for chunk in nb.prange(-(-nq // step)):  # scratch once per chunk, not per query
        xs = np.empty(nmax)
        ys = np.empty(nmax)
        vs = np.empty(nmax)
        ws = np.empty(nmax)
        rw = np.empty(nmax)
        fit = np.empty(4)
        for q in range(chunk * step, min(nq, (chunk + 1) * step)):
            _fit_one(trusted, points, sigma, qp, qx, reach, r, min_n, residual, fit_sigma,
                     q, h, w, xs, ys, vs, ws, rw, fit)


@nb.njit(cache=True, inline="always")
def _fit_one(trusted, points, sigma, qp, qx, reach, r, min_n, residual, fit_sigma, q, h, w,
             xs, ys, vs, ws, rw, fit):
    """Query q (its residual and fit sigma stay NaN where it cannot be tested)."""
    residual[q] = np.nan
    fit_sigma[q] = np.nan
    m, n = qp[q, 0], qp[q, 1]
    z0 = qx[q, 2]
    if not z0 > 0.0:
        return
    x0, y0 = qx[q, 0] / z0, qx[q, 1] / z0
    cnt = 0
    above = below = left = right = False
    for mm in range(max(0, m - r), min(h, m + r + 1)):
        for nn in range(max(0, n - r), min(w, n + r + 1)):
            if (mm == m and nn == n) or not trusted[mm, nn]:
                continue
            z = np.float64(points[mm, nn, 2])
            s = np.float64(sigma[mm, nn])
            if not (z > 0.0 and abs(z - z0) <= reach[q] and s > 0.0):
                continue
            xs[cnt] = np.float64(points[mm, nn, 0]) / z - x0
            ys[cnt] = np.float64(points[mm, nn, 1]) / z - y0
            vs[cnt] = 1.0 / z
            sv = s / (z * z)  # the sigma of 1/z
            ws[cnt] = 1.0 / (sv * sv)
            rw[cnt] = 1.0
            cnt += 1
            above |= mm < m
            below |= mm > m
            left |= nn < n
            right |= nn > n
    if cnt < min_n or not ((above and below) or (left and right)):
        return
    for _ in range(TUKEY_STEPS):
        if not _solve(xs, ys, vs, ws, rw, cnt, fit):
            return
        kept = 0
        change = 0.0
        for i in range(cnt):
            u = (vs[i] - (fit[0] + fit[1] * xs[i] + fit[2] * ys[i])) * math.sqrt(ws[i]) / TUKEY_C
            new = (1.0 - u * u) ** 2 if abs(u) < 1.0 else 0.0
            change = max(change, abs(new - rw[i]))
            rw[i] = new
            kept += new > 0.0
        if kept < min_n:
            return
        if change < TUKEY_SETTLED:
            break
    if not _solve(xs, ys, vs, ws, rw, cnt, fit) or not fit[0] > 0.0:
        return
    zf = 1.0 / fit[0]
    residual[q] = z0 - zf
    fit_sigma[q] = math.sqrt(fit[3]) * zf * zf


def surface_test(cams: dict, *, focal_px) -> dict:
    """The surface test of both cameras' Trusted1 points, each in its own camera and, for
    its partner (the other camera's candidate its Close match was), in the other's.

    `cams` holds, for each of the two cameras (by name), the cross-check's per-pixel
    results and its candidates: ``trust`` (H, W), ``chosen`` (H, W), ``points`` (H, W, K,
    3) in camera 1's frame, ``sigma`` (H, W, K) predicted depth sigma (mm), ``t_mm`` (H, W,
    K) the threshold each candidate's match was judged with, ``other_index`` (H, W, K)
    the flat index (m2 * W2 + n2) * K2 + k2 of its match in the other camera, and the
    camera's ``T_cam1`` (4 x 4, camera 1's frame -> its own) and ``baseline_mm`` (its
    `core.triangulation.column_baseline_mm`); `focal_px` is the projector's focal length
    in columns. One column in depth at z is then ``z^2 / (focal_px * baseline_mm)``.

    Every test uses the Trusted1 points as the cross-check left them (the order of the
    cameras does not matter), each judged with its own match's t. A point is tested only
    where one column is a plausible error for it (its sigma above PLAUSIBLE_SHARE of a
    column); neighbours count within three times max(t, one column) of its depth. A
    partner that is its own pixel's Trusted1 point (most are) has that pixel's result;
    the others are tested in the other camera's image.

    Returns {camera: {"off": (H, W) bool, the Trusted1 pixels off their surface in either
    camera; "residual_mm", "partner_residual_mm": (H, W) float32, the residual of the
    pixel's chosen point in its own camera and of its partner in the other (NaN where not
    tested)}}.
    """
    names = list(cams)
    if len(names) != 2:
        raise ValueError(f"`cams` must hold two cameras, got {names}")
    own = {}
    for c in names:  # each camera's surface and its own points' test (flat indices)
        d = cams[c]
        h, w, k = np.shape(d["points"])[:3]
        trusted = np.asarray(d["trust"]) == TRUSTED1
        px = np.flatnonzero(trusted)
        cand = px * k + np.asarray(d["chosen"]).reshape(-1)[px]
        q_pts = _to_frame(np.asarray(d["points"]).reshape(-1, 3)[cand], d["T_cam1"])
        q_sig = np.asarray(d["sigma"]).reshape(-1)[cand]
        surface = {"trusted": trusted,
                   "points": _on_map((h * w, 3), px, q_pts.astype(np.float32), np.nan),
                   "sigma": _on_map(h * w, px, q_sig, np.nan),
                   "per_z2": focal_px * d["baseline_mm"]}
        surface["points"] = surface["points"].reshape(h, w, 3)
        surface["sigma"] = surface["sigma"].reshape(h, w)
        t = np.asarray(d["t_mm"]).reshape(-1)[cand].astype(np.float64)
        pixels = np.stack([px // w, px % w], 1)
        residual, off = _test(surface, pixels, q_pts, q_sig, t)
        own[c] = dict(surface, px=px, t=t, cand=_on_map(h * w, px, cand, -1),
                      index=np.asarray(d["other_index"]).reshape(-1)[cand].astype(np.int64),
                      residual=_on_map(h * w, px, residual, np.nan),
                      off=_on_map(h * w, px, off, False))
    out = {}
    for c, o in (names, names[::-1]):
        mine, theirs = own[c], own[o]
        px, idx = mine["px"], mine["index"]
        k2 = np.shape(cams[o]["points"])[2]
        w2 = np.shape(cams[o]["points"])[1]
        p2 = np.maximum(idx, 0) // k2  # the partner's pixel (flat)
        own_point = (idx >= 0) & (theirs["cand"][p2] == idx)  # its pixel's Trusted1 point
        p_res = np.where(own_point, theirs["residual"][p2], np.nan).astype(np.float32)
        p_off = own_point & theirs["off"][p2]
        rest = np.flatnonzero((idx >= 0) & ~own_point)  # a partner not its pixel's point
        if rest.size:
            pts = _to_frame(np.asarray(cams[o]["points"]).reshape(-1, 3)[idx[rest]],
                            cams[o]["T_cam1"])
            sig = np.asarray(cams[o]["sigma"]).reshape(-1)[idx[rest]]
            pixels = np.stack([p2[rest] // w2, p2[rest] % w2], 1)
            p_res[rest], p_off[rest] = _test(theirs, pixels, pts, sig, mine["t"][rest])
        shape = mine["trusted"].shape
        out[c] = {"off": (mine["off"] | _on_map(mine["off"].size, px, p_off, False))
                  .reshape(shape),
                  "residual_mm": mine["residual"].reshape(shape),
                  "partner_residual_mm": _on_map(mine["off"].size, px, p_res,
                                                 np.nan).reshape(shape)}
    return out


def _on_map(shape, index, values, fill):
    """An array of `shape` holding `values` at `index` (flat, along axis 0), else fill."""
    out = np.full(shape, fill, np.asarray(values).dtype)
    out[index] = values
    return out


def _to_frame(points, T):
    """(N, 3) points into a frame (T 4 x 4), float64; elementwise, not BLAS (whose first
    call in a process starts its threads: 60 ms)."""
    T = np.asarray(T, np.float64)
    p = np.asarray(points, np.float64)
    return (p[:, 0:1] * T[:3, 0] + p[:, 1:2] * T[:3, 1] + p[:, 2:3] * T[:3, 2]) + T[:3, 3]


def _test(surface, pixels, points, sigma, t):
    """(residuals float32, off bool) of queries against one camera's surface, tested
    where plausible."""
    z = np.asarray(points, np.float64)[:, 2]
    column = z * z / surface["per_z2"]
    residual = np.full(len(z), np.nan, np.float32)
    fit_sigma = np.full(len(z), np.nan, np.float32)
    with np.errstate(invalid="ignore"):
        ask = np.flatnonzero(np.asarray(sigma) > PLAUSIBLE_SHARE * column)
    if ask.size:
        residual[ask], fit_sigma[ask] = surface_residuals(
            surface["trusted"], surface["points"], surface["sigma"], pixels[ask],
            points[ask], 3.0 * np.maximum(t[ask], column[ask]))
    return residual, off_surface(residual, fit_sigma, t, column)
