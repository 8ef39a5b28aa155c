"""Compiled per-frame kernels of the renderer (numba): one fused pass per pixel where the
numpy version needs a dozen full-image temporaries. Each mirrors a documented formula in
render.py; tests compare them against the plain numpy path."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MM = 1e-3


@njit(cache=True, inline="always")
def _undistort_x(xd, y, k1, k2, p1, p2, k3):
    """Undistorted x whose distorted x (at undistorted y) is xd (Newton)."""
    x = xd
    for _ in range(4):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        f = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        df = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
        step = f / df
        x -= step
        if abs(step) < 1e-12:
            break
    return x


@njit(cache=True)
def sheet_backscatter_kernel(Bx, By, Bz, s_end, A, column, width_px, K, dist, proj_h,
                             range_map, cos_grid, phase, b, c, G, near_mm, out):
    """Single scattering of the thin sheet of projector column `column` along each ray
    X(s) = A + s B (projector frame, mm). See render.sheet_backscatter."""
    H, W = Bx.shape
    fx, cx, fy, cy = K[0], K[1], K[2], K[3]
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    ax, ay, az = A[0], A[1], A[2]
    xd = (column - cx) / fx
    n_cos = cos_grid.shape[0]
    c0 = cos_grid[0]
    dc = cos_grid[1] - cos_grid[0]
    wp = range_map.shape[1]
    iu = int(round(column))
    for i in range(H):
        for j in range(W):
            out[i, j] = 0.0
            bx, by, bz = Bx[i, j], By[i, j], Bz[i, j]
            if bz <= 0:
                continue
            y_n = by / bz
            s = 0.0
            a = xd
            ok = True
            for _ in range(2):
                a = _undistort_x(xd, y_n, k1, k2, p1, p2, k3)
                den = bx - a * bz
                if den == 0.0:
                    ok = False
                    break
                s = (a * az - ax) / den
                z = az + s * bz
                if z <= 0:
                    ok = False
                    break
                y_new = (ay + s * by) / z
                if abs(y_new - y_n) < 1e-12:
                    break  # the ray's projector row y/z is constant (rig on one line)
                y_n = y_new
            if not ok or s <= near_mm or s >= s_end[i, j]:
                continue
            X0 = ax + s * bx
            X1 = ay + s * by
            X2 = az + s * bz
            # distorted row of the crossing point: inside the projector's field?
            xn = X0 / X2
            yn = X1 / X2
            r2 = xn * xn + yn * yn
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            ydist = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
            v = fy * ydist + cy
            if v < -0.5 or v > proj_h - 0.5:
                continue
            r = math.sqrt(X0 * X0 + X1 * X1 + X2 * X2)
            iv = int(round(v))
            iv = min(max(iv, 0), proj_h - 1)
            iuc = min(max(iu, 0), wp - 1)
            if r >= range_map[iv, iuc] - 2.0:
                continue  # that part of the sheet is behind a surface: no light there
            cos_t = -(X0 * bx + X1 * by + X2 * bz) / r
            t = (cos_t - c0) / dc
            k = int(math.floor(t))
            if k < 0:
                k = 0
            if k > n_cos - 2:
                k = n_cos - 2
            fr = min(max(t - k, 0.0), 1.0)
            ph = phase[k] * (1.0 - fr) + phase[k + 1] * fr
            zz = az + s * bz
            # pinhole |du/ds| times d x_d / d x at the crossing
            r2a = a * a + y_n * y_n
            rad_a = 1.0 + r2a * (k1 + r2a * (k2 + r2a * k3))
            dr_a = k1 + r2a * (2.0 * k2 + 3.0 * k3 * r2a)
            jac = rad_a + 2.0 * a * a * dr_a + 2.0 * p1 * y_n + 6.0 * p2 * a
            dudz = fx * abs(bx * az - ax * bz) / (zz * zz) * jac
            if dudz <= 0:
                continue
            ds_m = width_px / dudz * MM
            r_m = r * MM
            out[i, j] = b * ph * math.exp(-c * r_m - G * s * MM) / (r_m * r_m) * ds_m


@njit(cache=True, inline="always")
def _erf(x):
    return math.erf(x)


@njit(cache=True)
def line_illumination_kernel(u_s, lit, k0, w, columns, width_px, blur_px, table, half_fine,
                             fine, bal, sca, scatters):
    """Ballistic line profile and scattered line spread at every pixel's projector column
    u_s for the lines at `columns` (render.FrameRenderer._illumination_line)."""
    H, W = u_s.shape
    n = table.shape[1]
    reach = width_px / 2.0 + 5.0 * max(blur_px, 0.3)
    kk = 1.0 / (math.sqrt(2.0) * blur_px) if blur_px > 0 else 0.0
    for i in range(H):
        for j in range(W):
            b_acc = 0.0
            s_acc = 0.0
            if lit[i, j]:
                u = u_s[i, j]
                kb = k0[i, j]
                wb = w[i, j]
                for c in columns:
                    off = u - c
                    if abs(off) < reach:
                        if blur_px > 0:
                            b_acc += 0.5 * (_erf((off + width_px / 2) * kk)
                                            - _erf((off - width_px / 2) * kk))
                        elif abs(off) <= width_px / 2:
                            b_acc += 1.0
                    if scatters:
                        x = off * fine + half_fine
                        if x >= 0 and x <= n - 1:
                            i0 = int(math.floor(x))
                            if i0 > n - 2:
                                i0 = n - 2
                            f = x - i0
                            v0 = table[kb, i0] * (1 - f) + table[kb, i0 + 1] * f
                            v1 = table[kb + 1, i0] * (1 - f) + table[kb + 1, i0 + 1] * f
                            s_acc += v0 * (1 - wb) + v1 * wb
            bal[i, j] = b_acc
            sca[i, j] = s_acc


def as_f32(a):
    return np.ascontiguousarray(a, dtype=np.float32)
