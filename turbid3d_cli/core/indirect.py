"""Indirect-light test: one projector pixel lights one surface point.

A candidate peak of a camera pixel, triangulated, names the projector pixel (u, v) whose
light made it: u the projector column of the peak, v the projector row of the solution.
Direct light from one projector pixel reaches exactly one surface point (the first one
its ray hits), which the camera sees at one place, spread over a few pixels by the
optics. So if two candidates of the same camera, far apart in the image, name the same
projector pixel, at most one of them is direct; the others are light that reached the
pixel some other way: the camera-side glow (forward scatter and lens flare) around a
bright line or a specular highlight, or an interreflection. This is the structured-light
form of the epipolar constraint that primal-dual and epipolar imaging exploit.

Such glow is the one kind of scatter the two-camera cross-check cannot reject by itself:
both cameras see glow in the same frame around the same bright source, and because the
cameras are mirrored about the projector, glow a few pixels to one side of the source in
camera 1 and to the other side in camera 2 triangulates to the same point of the light
plane in open water (a Trusted1 false point). The test removes it before the cross-check.

Rule: candidate A is *explained* by candidate B of the same camera when

    |u_A - u_B| <= tol_u   (projector columns)
    |v_A - v_B| <= tol_v   (projector rows)
    |pixel_A - pixel_B| > min_px   (camera px: farther than the optics spread one point)
    amplitude_B >= ratio * amplitude_A

and, with a glow reach R (`glow_of`; processing.triangulate.indirect_glow_mrad, an angle,
times the camera's focal length), also when

    |u_A - u_B| <= tol_u,   0 < |pixel_A - pixel_B| <= R,   amplitude_B >= ratio * amplitude_A

at any projector row: the glow just above or below a bright object names the rows past
its edge, not the edge's pixel, and lies within min_px of it.

The defaults follow from the optics (see `column_tolerance`, `row_tolerance`):

- tol_u: a line cut by an occluding edge (a projector-shadow boundary) lights two real
  surfaces with the two parts of one beam, whose centroids differ by at least 1.6 sigma
  for a Gaussian beam of sigma columns (the difference of the truncated means is
  smallest at the median cut, 2 * 0.798 sigma). Glow reproduces its source's timing, so
  Delta u ~ 0. tol_u = 0.8 sigma splits the two.
- tol_v: the projector-row step of one camera row (measured from the data), so the
  camera pixel nearest to the source's epipolar line is always within reach.
- ratio: glow and interreflection carry a small fraction of the light they come from
  (glow tails << 1 %, a matte bounce ~ albedo x form factor); 20 (5 %) keeps a dark real
  surface beside a bright one from being explained away by chance.

Explained candidates keep their point and amplitude; `core.crosscheck` leaves them out
of the matching (as if absent): they are neither verified nor contradicting.
"""

from __future__ import annotations

import math

import cv2
import numba as nb
import numpy as np

#: minimum separation of a split Gaussian beam's two centroids, in beam sigmas
SPLIT_BEAM_SEPARATION_SIGMA = 2.0 * math.sqrt(2.0 / math.pi)


def column_tolerance(width_px, blur_px):
    """tol_u (projector columns) for a line `width_px` wide blurred by `blur_px` sigma:
    half the smallest centroid separation of a split beam."""
    sigma = math.sqrt(width_px ** 2 / 12.0 + blur_px ** 2)
    return 0.5 * SPLIT_BEAM_SEPARATION_SIGMA * sigma


def row_tolerance(projector_row, *, floor=0.5):
    """tol_v (projector rows): the median projector-row step between vertically adjacent
    camera pixels' strongest candidates (at least `floor`)."""
    v = np.asarray(projector_row)
    v0 = (v[..., 0] if v.ndim == 3 else v).astype(np.float32)
    step = np.abs(np.diff(v0, axis=0))
    step = step[np.isfinite(step) & (step < 10.0)]  # a depth jump is not a row step
    return max(floor, float(np.median(step))) if step.size else floor


@nb.njit(cache=True)
def _buckets(u, v, u0, v0, cw, ch, nu, nv):
    """Counting sort of the candidates into (row, column) cells of the projector grid:
    CSR `start` over cells, the candidates' fields packed in cell order (the search reads
    them contiguously) and each cell's largest amplitude (the search skips a neighbourhood
    that cannot hold a 'ratio' times stronger candidate without reading its entries)."""
    h, w, k = u.shape
    ncell = nv * nu
    cell = np.full(h * w * k, -1, np.int32)
    count = np.zeros(ncell + 1, np.int64)
    for m in range(h):
        for n in range(w):
            for i in range(k):
                uu = u[m, n, i]
                vv = v[m, n, i]
                if not (uu == uu and vv == vv):
                    continue
                iu = int(math.floor((uu - u0) / cw))
                iv = int(math.floor((vv - v0) / ch))
                if iu < 0 or iu >= nu or iv < 0 or iv >= nv:
                    continue
                c = iv * nu + iu
                cell[(m * w + n) * k + i] = c
                count[c + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    return cell, count


@nb.njit(cache=True)
def _pack(u, v, amp, cell, start):
    h, w, k = u.shape
    total = start[-1]
    fill = start[:-1].copy()
    pu = np.empty(total, np.float32)
    pv = np.empty(total, np.float32)
    pa = np.empty(total, np.float32)
    pj = np.empty(total, np.int32)  # flat index (m * w + n) * k + i: m, n follow from it
    cmax = np.zeros(start.shape[0] - 1, np.float32)
    for m in range(h):
        for n in range(w):
            for i in range(k):
                j = (m * w + n) * k + i
                c = cell[j]
                if c < 0:
                    continue
                q = fill[c]
                fill[c] += 1
                pu[q], pv[q], pa[q], pj[q] = u[m, n, i], v[m, n, i], amp[m, n, i], j
                if amp[m, n, i] > cmax[c]:
                    cmax[c] = amp[m, n, i]
    return pu, pv, pa, pj, cmax


@nb.njit(cache=True, parallel=True)
def _search(u, v, amp, todo, cell, start, pu, pv, pa, pj, cmax, nu, du, dv, tol_u, tol_v,
            min2, max2, ratio, out):
    """For every candidate in `todo`: among the candidates in the cells around its own
    (du columns, dv rows of the grid) the one closest in u that is `ratio` times
    stronger, within tol_u and tol_v of it, and min2 < d^2 <= max2 camera px away."""
    h, w, k = u.shape
    nv = (start.shape[0] - 1) // nu
    for m in nb.prange(h):
        for n in range(w):
            for i in range(k):
                if not todo[m, n, i]:
                    continue
                c = cell[(m * w + n) * k + i]
                if c < 0:
                    continue
                uu = u[m, n, i]
                vv = v[m, n, i]
                need = ratio * amp[m, n, i]
                iv0 = c // nu
                iu0 = c % nu
                best = np.inf
                for jv in range(max(0, iv0 - dv), min(nv, iv0 + dv + 1)):
                    for ju in range(max(0, iu0 - du), min(nu, iu0 + du + 1)):
                        cc = jv * nu + ju
                        if cmax[cc] < need:
                            continue
                        for q in range(start[cc], start[cc + 1]):
                            d_u = abs(pu[q] - uu)
                            if not (pa[q] >= need and d_u <= tol_u and d_u < best
                                    and abs(pv[q] - vv) <= tol_v):
                                continue
                            mq = pj[q] // (w * k)
                            nq = (pj[q] // k) % w
                            dd = (mq - m) ** 2 + (nq - n) ** 2
                            if min2 < dd <= max2:
                                best = d_u
                                out[m, n, i] = pj[q]


def _span(a):
    """(min, max + 1) of the finite values, the low end at most 0; (0, 1) if none."""
    finite = a[np.isfinite(a)]
    if not finite.size:
        return 0.0, 1.0
    return min(float(finite.min()), 0.0), float(finite.max()) + 1.0


def explained_by(u, v, amplitude, *, tol_u, tol_v, min_px=3.0, ratio=20.0,
                 projector_size=None, glow_px=0):
    """For every candidate, the candidate of the same camera that explains it as
    indirect light (see the module doc), or -1.

    Parameters
    ----------
    u, v : (H, W, K) projector column and row of each candidate (NaN: no candidate)
    amplitude : (H, W, K) peak amplitude
    tol_u, tol_v : projector-pixel tolerances (columns, rows)
    min_px : camera pixels closer than this never explain each other
    ratio : the explaining candidate is at least this many times stronger
    projector_size : (width, height) of the projector, to size the bucket grid (default:
        from the data)
    glow_px : the glow's reach (camera px): a candidate with a `ratio` times stronger one
        of the same projector column (within tol_u) at most this far in the image, at any
        projector row and however near, is glow too (`glow_of`); 0: off

    Returns (H, W, K) int32 flat index ``(m * W + n) * K + k`` of the explaining
    candidate (the one closest in u), -1 where none.
    """
    u = np.ascontiguousarray(u, np.float32)
    v = np.ascontiguousarray(v, np.float32)
    amp = np.ascontiguousarray(amplitude, np.float32)
    if u.ndim != 3 or u.shape != v.shape or u.shape != amp.shape:
        raise ValueError("`u`, `v` and `amplitude` must be (H, W, K) arrays of one shape")
    if u.size >= 2 ** 31:  # flat candidate indices are int32
        raise ValueError(f"{u.size} candidates: more than an int32 index can address")
    if not (tol_u > 0 and tol_v > 0 and ratio >= 1 and min_px >= 0):
        raise ValueError("tolerances must be positive, ratio >= 1, min_px >= 0")
    # the grid spans every candidate (a cyclic scan's columns go down to -0.5, a
    # projector row may be a little outside), with a cell of margin on each side; cells
    # are at least half a column by one row, so its memory (~20 B a cell) stays that of
    # the projector's pixels, whatever the tolerances
    lo_u, hi_u = _span(u)
    lo_v, hi_v = _span(v)
    if projector_size is not None:  # no wider than the projector (and a little margin)
        wp, hp = float(projector_size[0]), float(projector_size[1])
        lo_u, lo_v = max(lo_u, -2.0), max(lo_v, -2.0)
        hi_u, hi_v = min(max(hi_u, wp), wp + 2.0), min(max(hi_v, hp), hp + 2.0)
    cw, ch = max(tol_u, 0.5), max(tol_v, 1.0)
    u0, v0 = lo_u - cw, lo_v - ch
    nu, nv = int((hi_u - u0) / cw) + 2, int((hi_v - v0) / ch) + 2
    cell, start = _buckets(u, v, u0, v0, cw, ch, nu, nv)
    packed = _pack(u, v, amp, cell, start)
    out = np.full(u.shape, -1, np.int32)
    _search(u, v, amp, np.ones(u.shape, np.bool_), cell, start, *packed, nu,
            int(math.ceil(tol_u / cw)), int(math.ceil(tol_v / ch)), float(tol_u),
            float(tol_v), float(min_px) ** 2, np.inf, float(ratio), out)
    if glow_px > 0:
        glow_of(u, amp, tol_u=tol_u, ratio=ratio, reach_px=glow_px, out=out)
    return out


def glow_of(u, amplitude, *, tol_u, ratio, reach_px, out):
    """Mark in `out` (as `explained_by` does, where it is still -1) every candidate that a
    `ratio` times stronger candidate at most `reach_px` camera px away, in the same
    projector column (|u_A - u_B| <= tol_u), explains as glow: the glow around a bright
    object peaks in the frame of its nearest lit part, and above or below the object it
    names the projector rows beyond its edge, which lit nothing there (so the
    same-projector-pixel rule of `explained_by` does not apply). Its point extends the
    object along that light plane, and the mirrored camera's glow does the same, so the
    cross-check cannot reject it. A real surface beside a bright one is in another column
    one footprint per pixel away; what this also takes is the dark side (>= `ratio`
    contrast) of an edge along the line, within the reach."""
    reach = int(math.ceil(reach_px))
    amp = np.ascontiguousarray(amplitude, np.float32)
    u = np.ascontiguousarray(u, np.float32)
    h, w, k = u.shape
    # only a candidate with a `ratio` times stronger one within a square of the reach (a
    # cheap dilation of each pixel's strongest) is searched
    top = amp[..., 0]
    for i in range(1, k):
        top = np.fmax(top, amp[..., i])  # fmax: NaN is no peak
    near = cv2.dilate(np.nan_to_num(top, nan=0.0), np.ones((2 * reach + 1,) * 2, np.uint8))
    with np.errstate(invalid="ignore"):
        search = (near[..., None] >= ratio * amp) & (out < 0)  # NaN amplitude: False
    # candidates sorted into (camera row, projector column) cells: a candidate's search
    # reads the cells of its column within the reach's rows, and skips a cell whose
    # strongest candidate is not `ratio` times stronger
    rows = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None, None], u.shape)
    rows = np.where(np.isfinite(u), rows, np.float32(np.nan))
    lo_u, hi_u = _span(u)
    cw = max(tol_u, 0.5)
    u0 = lo_u - cw
    nu = int((hi_u - u0) / cw) + 2
    cell, start = _buckets(u, rows, u0, -0.5, cw, 1.0, nu, h + 1)
    packed = _pack(u, rows, amp, cell, start)
    _search(u, rows, amp, search, cell, start, *packed, nu, int(math.ceil(tol_u / cw)),
            reach, float(tol_u), float(reach), 0.0, float(reach_px) ** 2, float(ratio), out)
    return out

