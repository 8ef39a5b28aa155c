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
in columns, not all on one line of pixels (decided on their integer offsets, so that
float rounding does not: a row through the pixel fixes no plane either, whatever the
surface's tilt). Asking for the pixel to lie inside their convex hull would spare the
rim of a face, whose last pixel may see the next face a column or two behind (3 of
37,283 Trusted1 points at NTU 0.3 on the demo, none of them a positive), but it leaves 4
of the 30 caught at NTU 6 untested there, at the rods' edges. `off_surface` then demotes
a point whose residual exceeds what a true point can show (see there).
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
FIT_CHUNKS = 64  # work items of the parallel loop over queries (each with its own scratch)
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
#: neighbours count within this many of max(t, one column) of the query's depth: a point a
#: column off keeps its surface's points, another surface (a step) is left out
REACH_COLUMNS = 3.0


def surface_rule() -> dict:
    """The test's constants, as an artifact's provenance records them."""
    return {"radius_px": SURFACE_RADIUS_PX, "min_neighbours": MIN_NEIGHBOURS,
            "tukey_c": TUKEY_C, "resolve_share": RESOLVE_SHARE,
            "plausible_share": PLAUSIBLE_SHARE, "reach_columns": REACH_COLUMNS}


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
    points = np.asarray(points, np.float32)
    sigma = np.asarray(sigma, np.float32)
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
    # the surface as one camera's candidates: K = 1, each pixel's own, in its own frame
    surf = _Surface(trusted.astype(np.uint8) * TRUSTED1, np.zeros(trusted.shape, np.int8),
                    np.ascontiguousarray(points[:, :, None, :]),
                    np.ascontiguousarray(sigma[:, :, None]), np.eye(4), 1.0)
    residual = np.empty(len(qp), np.float32)
    fit_sigma = np.empty(len(qp), np.float32)
    _fit_queries(*surf.arrays(), qp, qx, reach, int(radius_px), int(min_neighbours),
                 residual, fit_sigma)
    return residual, fit_sigma


def off_surface(residual_mm, fit_sigma_mm, t_mm, column_mm):
    """(N,) bool: the points a column off their surface.

    A point is off its surface when its residual exceeds ``max(t, column - 2 fit_sigma)``:
    `t`, the threshold its cross-check match was judged with (two measurements of one
    point differ by less; a floor that leaves true points in clear water alone), and one
    projector column in depth at the point (`column_mm`, the step of the wrong depths
    this test is for, which `evaluate` counts as wrong) less two sigmas of the fit, so
    that a point a column off is caught ~98 % of the time (on the fit's noise; the
    point's own lowers it). Tested only where the fit resolves a column (fit sigma <=
    RESOLVE_SHARE x column, so the decision point is two fit sigmas or more from a true
    point's residual of 0); NaN residuals are not off."""
    r, s, t, c = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in
                                       (residual_mm, fit_sigma_mm, t_mm, column_mm)))
    out = np.empty(r.shape, np.bool_)
    _off_all(r.ravel(), s.ravel(), t.ravel(), c.ravel(), out.reshape(-1))
    return out


class _Surface:
    """One camera's Trusted1 points as the cross-check left them: its trust (H, W), chosen
    (H, W), candidates' points (H, W, K, 3) in camera 1's frame and sigmas (H, W, K), and
    the transform into its own frame (`T_cam1`); `per_z2` = f_p B (one column in depth at
    z is z^2 / per_z2)."""

    def __init__(self, trust, chosen, points, sigma, T_cam1, per_z2):
        T = np.asarray(T_cam1, np.float64)
        self.trust = np.ascontiguousarray(trust, np.uint8)
        self.chosen = np.ascontiguousarray(chosen, np.int8)
        self.points = np.ascontiguousarray(points, np.float32)
        self.sigma = np.ascontiguousarray(sigma, np.float32)
        self.R = np.ascontiguousarray(T[:3, :3])
        self.tv = np.ascontiguousarray(T[:3, 3])
        self.per_z2 = float(per_z2)
        if self.points.shape[:3] != self.sigma.shape or self.trust.shape != \
                self.points.shape[:2] or self.chosen.shape != self.trust.shape:
            raise ValueError("a camera's trust, chosen, points and sigma must agree in "
                             "(H, W[, K])")

    def arrays(self):
        return self.trust, self.chosen, self.points, self.sigma, self.R, self.tv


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
    the others are tested in the other camera's image. Compiled passes over the images;
    nothing of image size is made but the returned maps.

    Returns {camera: {"off": (H, W) bool, the Trusted1 pixels off their surface in either
    camera; "residual_mm", "partner_residual_mm": (H, W) float32, the residual of the
    pixel's chosen point in its own camera and of its partner in the other (NaN where not
    tested)}}.
    """
    names = list(cams)
    if len(names) != 2:
        raise ValueError(f"`cams` must hold two cameras, got {names}")
    surf, own = {}, {}
    for c in names:
        d = cams[c]
        surf[c] = _Surface(d["trust"], d["chosen"], d["points"], d["sigma"], d["T_cam1"],
                           focal_px * d["baseline_mm"])
        t = np.ascontiguousarray(d["t_mm"], np.float32)
        if t.shape != surf[c].sigma.shape:
            raise ValueError(f"{c}: `t_mm` must be (H, W, K) as the candidates")
        shape = surf[c].trust.shape
        own[c] = (np.empty(shape, np.float32), np.empty(shape, np.bool_), t)
        _own_pass(*surf[c].arrays(), t, surf[c].per_z2, SURFACE_RADIUS_PX, MIN_NEIGHBOURS,
                  own[c][0], own[c][1])
    out = {}
    for c, o in (names, names[::-1]):
        idx = np.ascontiguousarray(cams[c]["other_index"], np.int64)
        if idx.shape != surf[c].sigma.shape:
            raise ValueError(f"{c}: `other_index` must be (H, W, K) as the candidates")
        residual, off, t = own[c]
        p_res = np.empty(off.shape, np.float32)
        p_off = np.empty(off.shape, np.bool_)
        _partner_pass(surf[c].trust, surf[c].chosen, idx, t, *surf[o].arrays(),
                      surf[o].per_z2, own[o][0], own[o][1], SURFACE_RADIUS_PX,
                      MIN_NEIGHBOURS, p_res, p_off)
        out[c] = {"off": off | p_off, "residual_mm": residual, "partner_residual_mm": p_res}
    return out


# --------------------------------------------------------------------------- kernels

@nb.njit(cache=True, inline="always")
def _is_off(r, s, t, col):
    """`off_surface` of one point (see there)."""
    if not (s <= RESOLVE_SHARE * col):  # NaN included: not tested
        return False
    return abs(r) > max(t, col - 2.0 * s)


@nb.njit(cache=True)
def _off_all(r, s, t, col, out):
    for i in range(r.shape[0]):
        out[i] = _is_off(r[i], s[i], t[i], col[i])


@nb.njit(cache=True, inline="always")
def _in_frame(points, m, n, k, R, tv, out):
    """Candidate (m, n, k) (camera 1's frame) into a camera's frame: out = (x, y, z)."""
    X = np.float64(points[m, n, k, 0])
    Y = np.float64(points[m, n, k, 1])
    Z = np.float64(points[m, n, k, 2])
    for i in range(3):
        out[i] = R[i, 0] * X + R[i, 1] * Y + R[i, 2] * Z + tv[i]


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


@nb.njit(cache=True)
def _scratch(r):
    """Work arrays of one fit: x, y, 1/z, weight, Tukey weight per neighbour (5 rows),
    the fit (4), a neighbour's point (3); and of a test: the query's point (3) and the
    fit's result (2)."""
    return (np.empty((5, (2 * r + 1) ** 2)), np.empty(4), np.empty(3), np.empty(3),
            np.empty(2))


@nb.njit(cache=True)
def _fit_one(trust, chosen, points, sigma, R, tv, m, n, qx, qy, qz, reach, r, min_n,
             work, fit, p, out):
    """The query (pixel m, n; point qx, qy, qz in this camera's frame) against the surface
    of this camera's Trusted1 points around it: out = (residual, fit sigma), NaN where
    it cannot be tested."""
    out[0] = np.nan
    out[1] = np.nan
    if not qz > 0.0:
        return
    h, w = trust.shape
    xs, ys, vs, ws, rw = work[0], work[1], work[2], work[3], work[4]
    x0, y0 = qx / qz, qy / qz
    cnt = 0
    above = below = left = right = False
    am = an = 0  # the first neighbour's offset; `spread`: some neighbour off its line
    bm = bn = 0  # through the second (exact integer test: no float rounding decides it)
    spread = False
    for mm in range(max(0, m - r), min(h, m + r + 1)):
        for nn in range(max(0, n - r), min(w, n + r + 1)):
            if (mm == m and nn == n) or trust[mm, nn] != TRUSTED1:
                continue
            k = chosen[mm, nn]
            s = np.float64(sigma[mm, nn, k])
            _in_frame(points, mm, nn, k, R, tv, p)
            z = p[2]
            if not (z > 0.0 and abs(z - qz) <= reach and s > 0.0):
                continue
            xs[cnt] = p[0] / z - x0
            ys[cnt] = p[1] / z - y0
            vs[cnt] = 1.0 / z
            sv = s / (z * z)  # the sigma of 1/z
            ws[cnt] = 1.0 / (sv * sv)
            rw[cnt] = 1.0
            if cnt == 0:
                am, an = mm - m, nn - n
            elif cnt == 1:
                bm, bn = mm - m - am, nn - n - an
            elif not spread:
                spread = bm * (nn - n - an) != bn * (mm - m - am)
            cnt += 1
            above |= mm < m
            below |= mm > m
            left |= nn < n
            right |= nn > n
    if cnt < min_n or not spread or not ((above and below) or (left and right)):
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
    out[0] = qz - zf
    out[1] = math.sqrt(fit[3]) * zf * zf


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _fit_queries(trust, chosen, points, sigma, R, tv, qp, qx, reach, r, min_n, residual,
                 fit_sigma):
    nq = qp.shape[0]
    step = max(1, -(-nq // FIT_CHUNKS))
    for chunk in nb.prange(-(-nq // step)):  # scratch once per chunk, not per query
        work, fit, p, _, res = _scratch(r)
        for q in range(chunk * step, min(nq, (chunk + 1) * step)):
            _fit_one(trust, chosen, points, sigma, R, tv, qp[q, 0], qp[q, 1], qx[q, 0],
                     qx[q, 1], qx[q, 2], reach[q], r, min_n, work, fit, p, res)
            residual[q] = res[0]
            fit_sigma[q] = res[1]


@nb.njit(cache=True, inline="always")
def _test_point(trust, chosen, points, sigma, R, tv, per_z2, m, n, q, s, t, r, min_n,
                work, fit, p, res):
    """Test a point (q: its point in this camera's frame, s its sigma, t its match's t)
    at pixel (m, n) where a column is a plausible error for it: (residual, off)."""
    col = q[2] * q[2] / per_z2
    if not (s > PLAUSIBLE_SHARE * col):  # NaN included
        return np.float32(np.nan), False
    reach = REACH_COLUMNS * max(t, col)
    _fit_one(trust, chosen, points, sigma, R, tv, m, n, q[0], q[1], q[2], reach, r, min_n,
             work, fit, p, res)
    return np.float32(res[0]), _is_off(res[0], res[1], t, col)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _own_pass(trust, chosen, points, sigma, R, tv, t_mm, per_z2, r, min_n, residual, off):
    """Each Trusted1 pixel's chosen point against its own camera's surface."""
    h, w = trust.shape
    for m in nb.prange(h):
        work, fit, p, q, res = _scratch(r)
        for n in range(w):
            residual[m, n] = np.nan
            off[m, n] = False
            if trust[m, n] != TRUSTED1:
                continue
            k = chosen[m, n]
            _in_frame(points, m, n, k, R, tv, q)
            residual[m, n], off[m, n] = _test_point(
                trust, chosen, points, sigma, R, tv, per_z2, m, n, q,
                np.float64(sigma[m, n, k]), np.float64(t_mm[m, n, k]), r, min_n, work, fit,
                p, res)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _partner_pass(trust, chosen, other_index, t_mm, trust2, chosen2, points2, sigma2, R2,
                  tv2, per_z2, residual2, off2, r, min_n, p_residual, p_off):
    """Each Trusted1 pixel's partner (its chosen candidate's match in the other camera)
    against the other camera's surface: the partner pixel's own result where the partner
    is that pixel's Trusted1 point, else a test of the partner there."""
    h, w = trust.shape
    _, w2, k2n = sigma2.shape
    for m in nb.prange(h):
        work, fit, p, q, res = _scratch(r)
        for n in range(w):
            p_residual[m, n] = np.nan
            p_off[m, n] = False
            if trust[m, n] != TRUSTED1:
                continue
            k = chosen[m, n]
            j = other_index[m, n, k]
            if j < 0:
                continue
            k2 = j % k2n
            m2 = (j // k2n) // w2
            n2 = (j // k2n) % w2
            if trust2[m2, n2] == TRUSTED1 and chosen2[m2, n2] == k2:
                p_residual[m, n] = residual2[m2, n2]
                p_off[m, n] = off2[m2, n2]
                continue
            _in_frame(points2, m2, n2, k2, R2, tv2, q)
            p_residual[m, n], p_off[m, n] = _test_point(
                trust2, chosen2, points2, sigma2, R2, tv2, per_z2, m2, n2, q,
                np.float64(sigma2[m2, n2, k2]), np.float64(t_mm[m, n, k]), r, min_n, work,
                fit, p, res)
