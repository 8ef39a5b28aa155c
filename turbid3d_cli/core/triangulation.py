"""Camera ray x projector column -> 3D point (paper Fig. 8, step 3).

A peak gives a (sub-pixel) projector column u. Without lens distortion the column is a
plane through the projector's centre and the point is a ray-plane intersection. With
distortion (OpenCV k1 k2 p1 p2 k3) the set of points that project to column u is *not* a
plane: the distorted column depends on the point's row too. We therefore solve, for every
camera pixel's ray X(s) = C + s d (lens distortion of the camera removed), the scalar
equation

    u_projector(X(s)) = u        (the full distorted projection, `geometry.project`)

by Newton's method on s, starting from the ray's intersection with the undistorted
plane x/z = (u - cx) / fx. The derivative du/ds is analytic (chain rule through the
distortion polynomial); 3-5 steps reach 1e-6 px (the paper rig's projector, k1 = 0.39).
A row's candidates take NEWTON_STEPS steps together, in a loop without branches that
the compiler vectorises (`_newton_row`); the few that have not converged by then are
solved one at a time. Where Newton fails or stalls (a ray that
runs nearly along the column's distorted surface, as with a small baseline near the
projector's edge, sends the first step far off), `_solve_bracketed` searches the ray from
half the depth gate's near end to twice its far end for the first sign change of
u(X(s)) - u and bisects it. The residual |u(X) - u| is recorded,
and the projector row v of the solution tells whether the point lies inside the
projector's field at all (a column solution outside it is not a lit point).

Everything is vectorised over candidates in compiled loops (numba); rays are computed
once per calibration with the same Newton undistortion as `geometry.undistort_normalized`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..models import Calibration, Device
from .geometry import pixels_to_rays, project, rotate, transform

# status codes of a candidate (uint8); 0 is a valid point
OK = 0
NO_PEAK = 1
OUT_OF_GATE = 2
OUT_OF_FIELD = 3
NO_SOLUTION = 4
AMBIGUOUS = 5
STATUS_NAMES = {OK: "ok", NO_PEAK: "no peak", OUT_OF_GATE: "outside the depth gate",
                OUT_OF_FIELD: "outside the projector's field", NO_SOLUTION: "no solution",
                AMBIGUOUS: "ambiguous line (several in the depth gate)"}


# --------------------------------------------------------------------------- rays


@nb.njit(cache=True, inline="always")
def _distort(x, y, k1, k2, p1, p2, k3):
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


@nb.njit(cache=True, parallel=True)
def _rays(width, height, fx, fy, cx, cy, skew, dist, R, out):
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    for m in nb.prange(height):
        for n in range(width):
            yd = (m - cy) / fy
            xd = (n - cx - skew * yd) / fx
            x, y = xd, yd
            for _ in range(50):
                r2 = x * x + y * y
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
                fxd, fyd = _distort(x, y, k1, k2, p1, p2, k3)
                ex, ey = fxd - xd, fyd - yd
                if abs(ex) < 1e-13 and abs(ey) < 1e-13:
                    break
                j11 = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
                j12 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
                j22 = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
                det = j11 * j22 - j12 * j12
                x -= (j22 * ex - j12 * ey) / det
                y -= (-j12 * ex + j11 * ey) / det
            nrm = math.sqrt(x * x + y * y + 1.0)
            dx, dy, dz = x / nrm, y / nrm, 1.0 / nrm
            for i in range(3):
                out[m, n, i] = R[i, 0] * dx + R[i, 1] * dy + R[i, 2] * dz


def camera_rays(cal: Calibration, camera: str):
    """Origin (3,) and unit ray directions (H, W, 3) of every pixel, in camera 1's frame.

    Same model as `geometry.pixels_to_rays` (Newton undistortion), compiled and parallel.
    """
    dev: Device = cal[camera]
    K = dev.K
    out = np.empty((dev.height, dev.width, 3), np.float64)
    R = np.ascontiguousarray(dev.T_cam1_dev[:3, :3])
    _rays(dev.width, dev.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1],
          np.ascontiguousarray(dev.dist), R, out)
    return dev.T_cam1_dev[:3, 3].copy(), out


# --------------------------------------------------------------------------- solve

BRACKET_SAMPLES = 64  # points along the ray (even in 1 / s) the fallback brackets a root in


@nb.njit(cache=True, inline="always")
def _project_u(X, Y, Z, fx, skew, cx, fy, cy, k1, k2, p1, p2, k3):
    x = X / Z
    y = Y / Z
    xd, yd = _distort(x, y, k1, k2, p1, p2, k3)
    return fx * xd + skew * yd + cx, fy * yd + cy


@nb.njit(cache=True, inline="always")
def _at(s, cx_, cy_, cz_, dx, dy, dz, k1, k2, p1, p2, k3):
    """The ray's point at s (projector frame): 1 / Z, its normalised coordinates x, y,
    r^2, the radial factor and the distorted coordinates xd, yd (one division)."""
    iz = 1.0 / (cz_ + s * dz)
    x = (cx_ + s * dx) * iz
    y = (cy_ + s * dy) * iz
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return iz, x, y, r2, radial, xd, yd


@nb.njit(cache=True, inline="always")
def _slope(iz, x, y, r2, radial, dx, dy, dz, pfx, pskew, k1, k2, p1, p2, k3):
    """du/ds at a point of `_at`: d(x, y)/ds = (d_xy - (x, y) d_z) / Z, then
    d(xd, yd)/d(x, y) (chain rule)."""
    dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    dxs = (dx - x * dz) * iz
    dys = (dy - y * dz) * iz
    a11 = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
    a12 = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
    a22 = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
    return pfx * (a11 * dxs + a12 * dys) + pskew * (a12 * dxs + a22 * dys)


@nb.njit(cache=True, inline="always")
def _start(cx_, cz_, dx, dz, u, pfx, pcx):
    """Newton's start: the ray's s on the undistorted plane x = xn z of column u (skew
    ignored), and the denominator (near 0: the ray runs along the plane)."""
    xn = (u - pcx) / pfx
    den = dx - xn * dz
    return -(cx_ - xn * cz_) / den, den


@nb.njit(cache=True, inline="always", fastmath={"contract", "arcp"})
def _solve_one(cx_, cy_, cz_, dx, dy, dz, u, pfx, pskew, pcx, pfy, pcy, k1, k2, p1, p2, k3,
               iterations, tol):
    """Ray (origin c, direction d, projector frame) meets distorted column u.

    Returns (s, residual_px, v) or s = NaN when there is no solution in front of both.
    """
    s, den = _start(cx_, cz_, dx, dz, u, pfx, pcx)
    if abs(den) < 1e-12:
        return np.nan, np.nan, np.nan
    res = np.inf
    v = np.nan
    for _ in range(iterations):
        if cz_ + s * dz <= 1e-9 or s <= 0.0:
            return np.nan, np.nan, np.nan
        iz, x, y, r2, radial, xd, yd = _at(s, cx_, cy_, cz_, dx, dy, dz, k1, k2, p1, p2, k3)
        v = pfy * yd + pcy
        f = pfx * xd + pskew * yd + pcx - u
        res = abs(f)
        if res < tol:
            break
        dus = _slope(iz, x, y, r2, radial, dx, dy, dz, pfx, pskew, k1, k2, p1, p2, k3)
        if dus == 0.0:
            return np.nan, np.nan, np.nan
        s -= f / dus
    if s <= 0.0:
        return np.nan, np.nan, np.nan
    return s, res, v


NEWTON_STEPS = 5  # the vectorised pass's Newton steps (`_newton_row`)


@nb.njit(cache=True, inline="always")
def _newton_step(s, u, cx_, cy_, cz_, dx, dy, dz, pfx, pskew, pcx, k1, k2, p1, p2, k3):
    """One Newton step from s, and whether s was behind the projector (or s <= 0)."""
    iz, x, y, r2, radial, xd, yd = _at(s, cx_, cy_, cz_, dx, dy, dz, k1, k2, p1, p2, k3)
    f = pfx * xd + pskew * yd + pcx - u
    dus = _slope(iz, x, y, r2, radial, dx, dy, dz, pfx, pskew, k1, k2, p1, p2, k3)
    return s - f / dus, ~((iz > 0.0) & (iz < 1e9)) | (s <= 0.0)


@nb.njit(cache=True, fastmath={"contract", "arcp"}, error_model="numpy")
def _newton_row(dxs, dys, dzs, us, cx_, cy_, cz_, pfx, pskew, pcx, pfy, pcy, k1, k2, p1, p2,
                k3, tol, s_out, res_out, v_out):
    """`_solve_one` for a row of candidates (ray directions `dxs`, `dys`, `dzs` in the
    projector's frame, columns `us`: contiguous 1-d arrays, since LLVM vectorises a loop
    over strided ones only where the stride turns out to be 1), as a loop without
    branches that it vectorises (4 candidates an instruction): NEWTON_STEPS steps from the
    same start (written out: a loop over them would be the innermost loop, and it is the
    candidates' loop that must be vectorised), then the residual and projector row at the
    result. Where an iterate left the projector's front (Z <= 1e-9 or s <= 0:
    `_solve_one` gives up there) or the residual is not below `tol`, the residual is NaN
    and `_triangulate` solves that candidate with `_solve_one` and its fallback. Newton's
    method stays on a root it has reached, so a candidate `_solve_one` solves in fewer
    steps gets the same root, closer: `_solve_one` stops at the first iterate within
    `tol` (1e-6 px; ~0.01 mm at 5 m). `iterations` below NEWTON_STEPS bound only the
    fallback."""
    for n in range(us.shape[0]):
        dx, dy, dz, u = dxs[n], dys[n], dzs[n], us[n]
        s, den = _start(cx_, cz_, dx, dz, u, pfx, pcx)
        s, b1 = _newton_step(s, u, cx_, cy_, cz_, dx, dy, dz, pfx, pskew, pcx, k1, k2, p1, p2, k3)
        s, b2 = _newton_step(s, u, cx_, cy_, cz_, dx, dy, dz, pfx, pskew, pcx, k1, k2, p1, p2, k3)
        s, b3 = _newton_step(s, u, cx_, cy_, cz_, dx, dy, dz, pfx, pskew, pcx, k1, k2, p1, p2, k3)
        s, b4 = _newton_step(s, u, cx_, cy_, cz_, dx, dy, dz, pfx, pskew, pcx, k1, k2, p1, p2, k3)
        s, b5 = _newton_step(s, u, cx_, cy_, cz_, dx, dy, dz, pfx, pskew, pcx, k1, k2, p1, p2, k3)
        iz, x, y, r2, radial, xd, yd = _at(s, cx_, cy_, cz_, dx, dy, dz, k1, k2, p1, p2, k3)
        res = abs(pfx * xd + pskew * yd + pcx - u)
        good = ((res < tol) & (abs(den) >= 1e-12) & ~(b1 | b2 | b3 | b4 | b5)
                & (iz > 0.0) & (iz < 1e9) & (s > 0.0))
        s_out[n] = s
        res_out[n] = res if good else np.nan
        v_out[n] = pfy * yd + pcy


@nb.njit(cache=True, inline="always")
def _column_at(cx_, cy_, cz_, dx, dy, dz, s, pfx, pskew, pcx, pfy, pcy, k1, k2, p1, p2, k3):
    """(u, v) of the ray's point at s; NaN behind the projector."""
    Z = cz_ + s * dz
    if Z <= 1e-9:
        return np.nan, np.nan
    return _project_u(cx_ + s * dx, cy_ + s * dy, Z, pfx, pskew, pcx, pfy, pcy, k1, k2, p1,
                      p2, k3)


@nb.njit(cache=True)
def _solve_bracketed(cx_, cy_, cz_, dx, dy, dz, u, pfx, pskew, pcx, pfy, pcy, k1, k2, p1,
                     p2, k3, s_lo, s_hi, tol):
    """The fallback of `_solve_one`: the first root of u(s) = u along [s_lo, s_hi] (a
    sign change among BRACKET_SAMPLES points even in 1 / s, nearest first), refined by
    bisection to `tol`. Newton's method from the undistorted plane can overshoot where the
    ray runs nearly along the column's (distorted) surface: a small baseline, near the
    projector's edge. Returns (s, residual_px, v) or NaN."""
    if not (s_hi > s_lo > 0.0):
        return np.nan, np.nan, np.nan
    a = s_lo
    fa = _column_at(cx_, cy_, cz_, dx, dy, dz, a, pfx, pskew, pcx, pfy, pcy, k1, k2, p1, p2,
                    k3)[0] - u
    for i in range(1, BRACKET_SAMPLES + 1):
        b = 1.0 / (1.0 / s_lo + (1.0 / s_hi - 1.0 / s_lo) * i / BRACKET_SAMPLES)
        fb = _column_at(cx_, cy_, cz_, dx, dy, dz, b, pfx, pskew, pcx, pfy, pcy, k1, k2, p1,
                        p2, k3)[0] - u
        if fa == fa and fb == fb and (fa <= 0.0) != (fb <= 0.0):
            for _ in range(80):  # bisection: 2^-80 of the bracket
                mid = 0.5 * (a + b)
                fm = _column_at(cx_, cy_, cz_, dx, dy, dz, mid, pfx, pskew, pcx, pfy, pcy,
                                k1, k2, p1, p2, k3)[0] - u
                if (fm <= 0.0) == (fa <= 0.0):
                    a, fa = mid, fm
                else:
                    b, fb = mid, fm
                if abs(fm) < tol or b - a <= 1e-12 * b:
                    break
            s = a if abs(fa) < abs(fb) else b
            uu, v = _column_at(cx_, cy_, cz_, dx, dy, dz, s, pfx, pskew, pcx, pfy, pcy, k1,
                               k2, p1, p2, k3)
            return s, abs(uu - u), v
        a, fa = b, fb
    return np.nan, np.nan, np.nan


@nb.njit(cache=True, parallel=True, fastmath={"contract", "arcp"})
def _triangulate(origin, rays, columns, spacing, nlines, Rp, tp, pK, pdist, pw, ph,
                 zmin, zmax, iterations, tol, points, residual, row, line, status):
    h, w, k = columns.shape
    pfx, pskew, pcx = pK[0, 0], pK[0, 1], pK[0, 2]
    pfy, pcy = pK[1, 1], pK[1, 2]
    k1, k2, p1, p2, k3 = pdist[0], pdist[1], pdist[2], pdist[3], pdist[4]
    # camera centre in the projector's frame
    ocx = Rp[0, 0] * origin[0] + Rp[0, 1] * origin[1] + Rp[0, 2] * origin[2] + tp[0]
    ocy = Rp[1, 0] * origin[0] + Rp[1, 1] * origin[1] + Rp[1, 2] * origin[2] + tp[1]
    ocz = Rp[2, 0] * origin[0] + Rp[2, 1] * origin[1] + Rp[2, 2] * origin[2] + tp[2]
    for m in nb.prange(h):
        # the row's candidates are first gathered into contiguous arrays (ray direction in
        # the projector's frame, column) and solved there in vectorised passes, one per
        # line; the loop below takes each solution where it converged
        gathered = np.empty((4, w * k), np.float64)  # dx, dy, dz, u
        cnt = 0
        for n in range(w):
            for i in range(k):
                if columns[m, n, i] == columns[m, n, i]:
                    for c in range(3):
                        gathered[c, cnt] = (Rp[c, 0] * rays[m, n, 0] + Rp[c, 1] * rays[m, n, 1]
                                            + Rp[c, 2] * rays[m, n, 2])
                    gathered[3, cnt] = columns[m, n, i]
                    cnt += 1
        shifted = np.empty(cnt, np.float64)
        fast = np.empty((nlines, 3, cnt), np.float64)  # s, residual (NaN: not solved), v
        for j in range(nlines):
            for q in range(cnt):
                shifted[q] = gathered[3, q] + j * spacing
            _newton_row(gathered[0, :cnt], gathered[1, :cnt], gathered[2, :cnt], shifted, ocx,
                        ocy, ocz, pfx, pskew, pcx, pfy, pcy, k1, k2, p1, p2, k3, tol, fast[j, 0],
                        fast[j, 1], fast[j, 2])
        slot = 0  # the next candidate's place in the gathered arrays (the same order)
        for n in range(w):
            d0, d1, d2 = rays[m, n, 0], rays[m, n, 1], rays[m, n, 2]
            # the fallback searches the ray from half the gate's near end to twice its far
            # end (so that a root just outside still reads 'outside the depth gate')
            s_near, s_far = np.nan, np.nan
            if d2 > 1e-9:
                s_near = max((0.5 * zmin - origin[2]) / d2, 1e-3)
                s_far = (2.0 * zmax - origin[2]) / d2
            for i in range(k):
                u0 = columns[m, n, i]
                for c in range(3):
                    points[m, n, i, c] = np.nan
                residual[m, n, i] = np.nan
                row[m, n, i] = np.nan
                line[m, n, i] = -1
                if not (u0 == u0):
                    status[m, n, i] = NO_PEAK
                    continue
                q = slot
                slot += 1
                dx, dy, dz = gathered[0, q], gathered[1, q], gathered[2, q]
                found = 0
                best_status = NO_SOLUTION
                for j in range(nlines):
                    u = u0 + j * spacing
                    s, res, v = fast[j, 0, q], fast[j, 1, q], fast[j, 2, q]
                    if not (res == res):  # not converged in the vectorised pass
                        s, res, v = _solve_one(ocx, ocy, ocz, dx, dy, dz, u, pfx, pskew, pcx,
                                               pfy, pcy, k1, k2, p1, p2, k3, iterations, tol)
                    if not (s == s) or res > 10.0 * tol:  # Newton failed or stalled
                        s2, res2, v2 = _solve_bracketed(ocx, ocy, ocz, dx, dy, dz, u, pfx,
                                                        pskew, pcx, pfy, pcy, k1, k2, p1, p2,
                                                        k3, s_near, s_far, tol)
                        # the better of the two, and only a converged root (a sign
                        # change across a jump would bisect to the jump, not a root)
                        if s2 == s2 and res2 < 1e3 * tol and not (res2 >= res):
                            s, res, v = s2, res2, v2
                    if not (s == s) or not (res < 1e3 * tol):  # neither converged: a
                        continue  # diverged iterate is not a point (it was kept before)
                    if v < -0.5 or v > ph - 0.5:
                        if best_status == NO_SOLUTION:
                            best_status = OUT_OF_FIELD
                        continue
                    z = origin[2] + s * d2
                    if z < zmin or z > zmax:
                        if best_status != OK:
                            best_status = OUT_OF_GATE
                        continue
                    found += 1
                    best_status = OK
                    points[m, n, i, 0] = origin[0] + s * d0
                    points[m, n, i, 1] = origin[1] + s * d1
                    points[m, n, i, 2] = z
                    residual[m, n, i] = res
                    row[m, n, i] = v
                    line[m, n, i] = j
                if found > 1:  # several lines of the frame fall in the gate: refuse to guess
                    for c in range(3):
                        points[m, n, i, c] = np.nan
                    residual[m, n, i] = np.nan
                    row[m, n, i] = np.nan
                    line[m, n, i] = -1
                    status[m, n, i] = AMBIGUOUS
                else:
                    status[m, n, i] = best_status


def triangulate_columns(origin, rays, columns, projector: Device, T_projector_cam1, *,
                        depth_range_mm, lines_per_frame=1, spacing_px=0.0, iterations=8,
                        tol_px=1e-6):
    """Intersect camera rays with distorted projector columns.

    Parameters
    ----------
    origin : (3,) camera centre in camera 1's frame (mm)
    rays : (H, W, 3) unit ray directions in camera 1's frame
    columns : (H, W, K) projector column of each candidate (px, pixel-centre; NaN: none).
        With several lines per frame this is the column of the first line; line j adds
        ``j * spacing_px`` and the one line whose point lies in the depth gate is kept.
    projector : the projector Device (inverse camera)
    T_projector_cam1 : 4x4, camera 1's frame -> projector frame
    depth_range_mm : (min, max) gate on z in camera 1's frame

    Returns
    -------
    dict with points (H, W, K, 3) float32 mm in camera 1's frame (NaN where invalid),
    residual_px (H, W, K) float32, projector_row (H, W, K) float32, line (H, W, K) int8,
    status (H, W, K) uint8 (see STATUS_NAMES).
    """
    columns = np.ascontiguousarray(columns, dtype=np.float64)
    if columns.ndim != 3:
        raise ValueError(f"`columns` must be (H, W, K), got shape {columns.shape}")
    rays = np.ascontiguousarray(rays, dtype=np.float64)
    if rays.shape != columns.shape[:2] + (3,):
        raise ValueError(f"`rays` {rays.shape} does not match `columns` {columns.shape}")
    zmin, zmax = (float(v) for v in depth_range_mm)
    if not zmax > zmin:
        raise ValueError("`depth_range_mm` must be (min, max) with max > min")
    if lines_per_frame < 1:
        raise ValueError("`lines_per_frame` must be >= 1")
    h, w, k = columns.shape
    T = np.asarray(T_projector_cam1, dtype=np.float64)
    points = np.empty((h, w, k, 3), np.float32)
    residual = np.empty((h, w, k), np.float32)
    row = np.empty((h, w, k), np.float32)
    line = np.empty((h, w, k), np.int8)
    status = np.empty((h, w, k), np.uint8)
    _triangulate(np.asarray(origin, np.float64), rays, columns, float(spacing_px),
                 int(lines_per_frame), np.ascontiguousarray(T[:3, :3]),
                 np.ascontiguousarray(T[:3, 3]), projector.K, np.ascontiguousarray(projector.dist),
                 projector.width, projector.height, zmin, zmax, int(iterations), float(tol_px),
                 points, residual, row, line, status)
    return {"points": points, "residual_px": residual, "projector_row": row, "line": line,
            "status": status}


def column_baseline_mm(cal, camera) -> float:
    """The part of `camera`'s baseline that a column sweep measures depth with (mm): its
    centre's offset from the projector's centre along the projector's x axis, across
    the columns. A projector column is a plane through the projector's centre that holds
    its y axis; an offset along y (a camera above or below the projector) moves the
    camera within every such plane, where the plane and the camera's rays meet at no
    definite depth. For cameras on the projector's x axis it is the baseline itself (a
    projector toed in or rolled against the baseline, or cameras set ahead of or behind
    it, make it a first-order figure: within 1.5 % at 10 deg of toe-in)."""
    c = cal.projector.T_dev_cam1 @ np.append(cal[camera].centre_cam1, 1.0)
    return float(abs(c[0]))


#: a camera whose offset across the projector's columns is less than this share of its
#: distance from the projector sits above or below it (within ~6 deg of every column's
#: plane): depth comes from the small part of the baseline across the columns alone
COLUMN_BASELINE_MIN_SHARE = 0.1


def sweep_geometry_problem(cal, cameras=("cam1", "cam2")) -> str | None:
    """Why a column sweep cannot measure depth with this calibration's cameras, or None:
    a camera whose `column_baseline_mm` is less than COLUMN_BASELINE_MIN_SHARE of its
    distance from the projector (or zero) is above or below the projector, where its rays
    meet the columns' planes at grazing angles or not at all. Judged on the geometry
    alone: a narrow depth gate, which makes one column more depth than the gate spans,
    is no reason (sub-column peaks still resolve depth)."""
    for cam in cameras:
        if cam not in cal.devices:
            continue
        bx = column_baseline_mm(cal, cam)
        full = float(np.linalg.norm(cal[cam].centre_cam1 - cal.projector.centre_cam1))
        if bx <= 0.0 or bx < COLUMN_BASELINE_MIN_SHARE * full:
            return (f"{cam} is {full:.1f} mm from the projector but only {bx:.1f} mm across "
                    f"its columns (along the projector's x axis), and a column sweep "
                    f"measures depth with that part alone (less than "
                    f"{100 * COLUMN_BASELINE_MIN_SHARE:.0f} % of it: the camera is above or "
                    f"below the projector); place the cameras beside the projector (along "
                    f"its rows), or turn the projector 90 deg so that its columns run "
                    f"across the baseline")
    return None


def depth_sigma_mm(z_mm, *, focal_px, baseline_mm, column_sigma_px):
    """Predicted depth uncertainty of a camera-projector pair: Z^2 / (f B) x sigma_u.

    `focal_px` is the projector's focal length in columns, `baseline_mm` the distance
    between the camera's and the projector's centres, `column_sigma_px` the uncertainty
    of the measured column (projector px).
    """
    z = np.asarray(z_mm, dtype=np.float64)
    return z * z / (float(focal_px) * float(baseline_mm)) * np.asarray(column_sigma_px)


# --------------------------------------------------------------------------- sweep gate

WINDOW_DEPTHS = 9  # points sampled along each ray across the gate (evenly in 1 / distance)
WINDOW_STEP_PX = 8  # camera pixels between sampled columns inside a tile
WINDOW_MARGIN = 2  # frames of slack on each side (floor / ceil already hold a peak's frame)


def frame_windows(camera: Device, projector: Device, *, start_px, step_px, nframes,
                  depth_range_mm, tile, margin=WINDOW_MARGIN):
    """The frames of a single-line sweep in which each tile of camera pixels can see the
    line on a surface inside the depth gate: int32 (bands, chunks, 2), [lo, hi).

    A pixel's ray meets the gate (z in camera 1's frame within `depth_range_mm`) along a
    segment; the projector columns of that segment (the full distorted projection) are
    the only ones whose peak can triangulate into the gate. Per tile of `tile` = (rows,
    cols) pixels this takes the columns of rays sampled on the tile's first and last row
    and every WINDOW_STEP_PX columns and its last one, at WINDOW_DEPTHS points across the
    gate (evenly in inverse distance, from 1 mm in front of the device at least), converts
    them to frames (column = start + frame x step) and widens by `margin` frames. A tile
    none of whose rays reaches the gate in front of both devices gets (0, 0).
    """
    zmin, zmax = (float(v) for v in depth_range_mm)
    if not zmax > zmin:
        raise ValueError("`depth_range_mm` must be (min, max) with max > min")
    if not step_px:  # (negative: a sweep from right to left; the extremes are the same)
        raise ValueError(f"`step_px` must not be 0, got {step_px}")
    th, tw = (int(v) for v in tile)
    h, w = camera.height, camera.width
    nb_, nc = -(-h // th), -(-w // tw)
    rows = np.unique(np.concatenate([np.arange(0, h, th),
                                     np.minimum(np.arange(th, h + th, th), h) - 1]))
    cols = np.unique(np.concatenate([np.arange(0, w, WINDOW_STEP_PX),
                                     np.minimum(np.arange(tw, w + tw, tw), w) - 1]))
    u, v = np.meshgrid(cols.astype(np.float64), rows.astype(np.float64))
    d = rotate(camera.T_cam1_dev, pixels_to_rays(camera, u, v))  # in camera 1's frame
    o = camera.centre_cam1
    fmin = np.full(u.shape, np.inf)
    fmax = np.full(u.shape, -np.inf)
    T = projector.T_dev_cam1
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # the ray's parameter (mm along it) where it enters and leaves the gate, in front
        # of the device (a gate reaching behind its centre starts 1 mm in front of it)
        s0 = (zmin - o[2]) / d[..., 2]
        s1 = (zmax - o[2]) / d[..., 2]
        s_lo = np.maximum(np.fmin(s0, s1), 1.0)
        s_hi = np.fmax(s0, s1)
        reach = np.isfinite(s_lo) & np.isfinite(s_hi) & (s_hi > s_lo)
        for a in np.linspace(0.0, 1.0, WINDOW_DEPTHS):  # evenly in inverse distance
            s = 1.0 / ((1.0 - a) / s_lo + a / s_hi)
            X = o + s[..., None] * d
            pu, _, pz = project(projector, transform(T, X))
            f = (pu - float(start_px)) / float(step_px)
            ok = reach & (pz > 0) & np.isfinite(f)
            fmin = np.where(ok, np.minimum(fmin, f), fmin)
            fmax = np.where(ok, np.maximum(fmax, f), fmax)
    # per tile: the extremes over the sampled rays that lie in it
    rb = np.minimum(rows // th, nb_ - 1)
    cb = np.minimum(cols // tw, nc - 1)
    tmin = np.full((nb_, nc), np.inf)
    tmax = np.full((nb_, nc), -np.inf)
    np.minimum.at(tmin, (rb[:, None], cb[None, :]), fmin)
    np.maximum.at(tmax, (rb[:, None], cb[None, :]), fmax)
    out = np.zeros((nb_, nc, 2), np.int32)
    ok = tmax >= tmin
    lo = np.clip(np.floor(np.where(ok, tmin, 0)) - margin, 0, nframes)
    hi = np.clip(np.ceil(np.where(ok, tmax, 0)) + margin + 1, 0, nframes)
    out[..., 0] = np.where(ok & (hi > lo), lo, 0)
    out[..., 1] = np.where(ok & (hi > lo), hi, 0)
    return out
