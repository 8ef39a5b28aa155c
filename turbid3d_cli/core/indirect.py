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
from llvmlite import ir
from numba.extending import intrinsic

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
    v0 = v[..., 0] if v.ndim == 3 else v
    if v0.ndim == 2 and v0.dtype in (np.float32, np.float64):
        step = np.empty(max(v0.shape[0] - 1, 0) * v0.shape[1], np.float32)
        step = step[:_row_steps(v0, step)]
    else:
        step = np.abs(np.diff(v0.astype(np.float32), axis=0))
        step = step[np.isfinite(step) & (step < 10.0)]  # a depth jump is not a row step
    return max(floor, float(_median(step))) if step.size else floor


def _median(a):
    """np.median of a 1-d array without NaN, with one partition instead of its three."""
    half = a.size // 2
    part = np.partition(a, half)
    middle = part[half:half + 1] if a.size % 2 else np.array([part[:half].max(), part[half]])
    return np.mean(middle, axis=0)


@nb.njit(cache=True)
def _row_steps(v0, step):
    """Into `step`, the finite projector-row steps |v0[m + 1] - v0[m]| (in float32) under 10
    (a depth jump is not a row step), in row order; returns their number."""
    h, w = v0.shape
    count = 0
    for m in range(h - 1):
        for n in range(w):
            s = abs(np.float32(v0[m + 1, n]) - np.float32(v0[m, n]))
            if s < 10.0:  # neither NaN nor inf
                step[count] = s
                count += 1
    return count


@intrinsic
def _bits(typingctx, x):
    """The bits of a float32, as an int64: for x >= 0 they order as the values do."""
    def codegen(context, builder, signature, args):
        return builder.zext(builder.bitcast(args[0], ir.IntType(32)), ir.IntType(64))
    return nb.types.int64(nb.types.float32), codegen


#: no candidate, in the searches' (|u_A - u_B| bits, position) keys
_NONE = np.iinfo(np.int64).max


@nb.njit(cache=True)
def _at_least(x):
    """The smallest float32 >= the float64 `x`: a float32 y >= x exactly when y >= it."""
    y = np.float32(x)
    return np.nextafter(y, np.float32(np.inf)) if y < x else y


def _at_most(x):
    """The largest float32 <= `x`: a float32 y <= x exactly when y <= it."""
    y = np.float32(x)
    return np.nextafter(y, np.float32(-np.inf)) if float(y) > x else y


@nb.njit(cache=True)
def _cell(uu, vv, u0, v0, cw, ch, nu, nv):
    """The grid cell of (uu, vv), -1 for NaN or outside the grid."""
    if not (uu == uu and vv == vv):
        return -1
    iu = int(math.floor((uu - u0) / cw))
    iv = int(math.floor((vv - v0) / ch))
    if iu < 0 or iu >= nu or iv < 0 or iv >= nv:
        return -1
    return iv * nu + iu


@nb.njit(cache=True)
def _column(uu, u0, cw, nu):
    """The column cell of a finite `uu`, -1 for a non-finite one or outside the grid."""
    if not math.isfinite(uu):
        return -1
    iu = int(math.floor((uu - u0) / cw))
    return iu if 0 <= iu < nu else -1


@nb.njit(cache=True, parallel=True)
def _count(u, v, amp, u0, v0, cw, ch, nu, nv, cell, fill, start):
    """First half of a stable counting sort of the candidates into (row, column) cells of
    the projector grid, in parallel over as many bands of camera rows as `fill` has rows:
    each candidate's `cell`, the CSR `start` over cells and in `fill` each band's first
    slot per cell, its entries of a cell following those of the band above (so the order
    is the serial one). Returns the largest amplitude (at least 0)."""
    h, w, k = u.shape
    nband, ncell = fill.shape
    band_max = np.zeros(nband, np.float32)
    for b in nb.prange(nband):
        fill[b] = 0
        for m in range(b * h // nband, (b + 1) * h // nband):
            for n in range(w):
                for i in range(k):
                    c = _cell(u[m, n, i], v[m, n, i], u0, v0, cw, ch, nu, nv)
                    cell[m, n, i] = c
                    if c >= 0:
                        fill[b, c] += 1
                        if amp[m, n, i] > band_max[b]:
                            band_max[b] = amp[m, n, i]
    # the prefix sum over cells, in parallel over blocks of cells
    nblock = 64
    block = np.zeros(nblock + 1, np.int64)
    for bl in nb.prange(nblock):
        total = 0
        for c in range(bl * ncell // nblock, (bl + 1) * ncell // nblock):
            for b in range(nband):
                total += fill[b, c]
        block[bl + 1] = total
    for bl in range(nblock):
        block[bl + 1] += block[bl]
    for bl in nb.prange(nblock):
        total = block[bl]
        for c in range(bl * ncell // nblock, (bl + 1) * ncell // nblock):
            start[c] = total
            for b in range(nband):
                count = fill[b, c]
                fill[b, c] = total
                total += count
    start[ncell] = block[nblock]
    return band_max.max()


@nb.njit(cache=True, parallel=True)
def _pack(cell, fill, pm, pn, pj):
    """Second half: the candidates' flat indices (m * w + n) * k + i in cell order (a
    search reads a row of cells as one run, and the candidates' fields through them), with
    their camera row and column (no division in the search)."""
    h, w, k = cell.shape
    nband = fill.shape[0]
    for b in nb.prange(nband):
        for m in range(b * h // nband, (b + 1) * h // nband):
            for n in range(w):
                for i in range(k):
                    c = cell[m, n, i]
                    if c < 0:
                        continue
                    q = fill[b, c]
                    fill[b, c] = q + 1
                    pm[q], pn[q], pj[q] = m, n, (m * w + n) * k + i


@nb.njit(cache=True, parallel=True)
def _search(u, v, amp, strongest, cell, start, pm, pn, pj, nu, du, dv, tol_u, tol_v, min2,
            ratio, out):
    """For every candidate: among the candidates in the cells around its own (du columns,
    dv rows of the grid) the one closest in u that is `ratio` times stronger, within tol_u
    and tol_v (float32, `_at_most`) of it, and more than sqrt(min2) (an integer) camera px
    away; of equals, the first in cell order. That is the least key (bits of |u_A - u_B|,
    position): a minimum without branches, where a branch per test would be mispredicted
    half the time."""
    h, w, k = u.shape
    nv = (start.shape[0] - 1) // nu
    uf, vf, af = u.reshape(-1), v.reshape(-1), amp.reshape(-1)
    for m in nb.prange(h):
        for n in range(w):
            for i in range(k):
                need = ratio * amp[m, n, i]
                if not need <= strongest:  # none is strong enough (or NaN)
                    continue
                c = cell[m, n, i]
                if c < 0:
                    continue
                need = _at_least(need)
                uu = u[m, n, i]
                vv = v[m, n, i]
                lo, hi = max(0, c % nu - du), min(nu, c % nu + du + 1)
                best = _NONE
                for jv in range(max(0, c // nu - dv), min(nv, c // nu + dv + 1)):
                    for q in range(np.uint64(start[jv * nu + lo]), np.uint64(start[jv * nu + hi])):
                        j = np.uint64(pj[q])
                        d_u = abs(uf[j] - uu)
                        ok = ((af[j] >= need) & (d_u <= tol_u) & (abs(vf[j] - vv) <= tol_v)
                              & ((pm[q] - m) ** 2 + (pn[q] - n) ** 2 > min2))
                        best = min(best, (_bits(d_u) << 32) | np.int64(q) if ok else _NONE)
                if best != _NONE:
                    out[m, n, i] = pj[best & 0xFFFFFFFF]


@nb.njit(cache=True, parallel=True)
def _row_count(u, amp, u0, cw, nu, top):
    """`_count` for cells of (camera row, projector column): each camera row's first slot
    (and the total), since a camera row's candidates fill one row of cells. And in `top`
    each pixel's largest amplitude as np.nan_to_num(np.fmax over k) has it: NaN is no
    peak, 0 for none, +-inf clipped to the largest float32."""
    h, w, k = u.shape
    big = np.finfo(np.float32).max
    offset = np.zeros(h + 1, np.int64)
    for m in nb.prange(h):
        count = 0
        for n in range(w):
            t = np.float32(np.nan)
            for i in range(k):
                if _column(u[m, n, i], u0, cw, nu) >= 0:
                    count += 1
                a = amp[m, n, i]
                if not t >= a and a == a:
                    t = a
            top[m, n] = 0.0 if t != t else min(max(t, -big), big)
        offset[m + 1] = count
    for m in range(h):
        offset[m + 1] += offset[m]
    return offset


@nb.njit(cache=True, parallel=True)
def _row_pack(u, amp, u0, cw, nu, offset, start, perm, cmax):
    """`_pack` for those cells, each camera row sorted on its own (in parallel): the CSR
    `start`, in `perm` each candidate's place n * k + i in its row (the search reads its
    fields through it, within rows it has in cache), and each cell's largest amplitude
    `cmax` (-inf if none: the search skips a row whose cells hold no candidate strong
    enough)."""
    h, w, k = u.shape
    amp2 = amp.reshape(h, w * k)
    start[h * nu] = offset[h]
    for m in nb.prange(h):
        for c in range(nu):
            cmax[m * nu + c] = -np.inf
        cell = np.empty(w * k, np.int32)
        fill = np.zeros(nu, np.int32)
        for n in range(w):
            for i in range(k):
                c = _column(u[m, n, i], u0, cw, nu)
                cell[n * k + i] = c
                if c >= 0:
                    fill[c] += 1
        q = offset[m]
        for c in range(nu):
            start[m * nu + c] = q
            count = fill[c]
            fill[c] = q
            q += count
        for p in range(w * k):
            c = cell[p]
            if c >= 0:
                perm[fill[c]] = p
                fill[c] += 1
                a = amp2[m, p]
                if a > cmax[m * nu + c]:
                    cmax[m * nu + c] = a


@nb.njit(cache=True, parallel=True)
def _glow_search(u, amp, z, near, offset, start, perm, cmax, column, u0, cw, nu, du, reach,
                 tol_u, max2, ratio, r2, inv_f, out):
    """`_search` in the (camera row, projector column) cells of `_row_pack`, for the
    candidates still unexplained with a `ratio` times stronger one within the square of
    the search (`near`, as a float32 product): the nearest in the image (0 < d^2 <= max2,
    an integer, camera px) within tol_u in u; of equals, the first in cell order. Beyond
    the reach (d^2 > r2, camera px^2) it is the tail's (`glow_of`): ratio x d^2 / r2 times
    stronger, and its point's z within d x z / f of the candidate's (`inv_f`: 1 / f). Rows
    are visited outwards from the candidate's own, so the search ends at the first row
    farther than the nearest found. `column`: the camera column of a place in a row."""
    h, w, k = u.shape
    ratio32 = np.float32(ratio)
    u2, amp2 = u.reshape(h, w * k), amp.reshape(h, w * k)
    z2 = z.reshape(z.shape[0], z.shape[1] * z.shape[2])  # (read in the tail only)
    for m in nb.prange(h):
        for n in range(w):
            for i in range(k):
                if not (near[m, n] >= ratio32 * amp[m, n, i] and out[m, n, i] < 0):
                    continue
                uu = u[m, n, i]
                c = _column(uu, u0, cw, nu)
                if c < 0:
                    continue
                need = _at_least(ratio * amp[m, n, i])
                need64 = ratio * np.float64(amp[m, n, i])
                lo, hi = max(0, c - du), min(nu, c + du + 1)
                best = _NONE
                for t in range(reach + 1):
                    dm2 = t * t
                    if dm2 > max2 or dm2 > (best >> 32):  # no nearer one in farther rows
                        break
                    for jv in (m - t, m + t):
                        if jv < 0 or jv >= h or (t == 0 and jv != m - t):
                            continue
                        strong = cmax[jv * nu + lo]
                        for cc in range(jv * nu + lo + 1, jv * nu + hi):
                            strong = max(strong, cmax[cc])
                        if not strong >= need:  # no candidate in this row's cells is
                            continue            # strong enough
                        u_row, amp_row = u2[jv], amp2[jv]
                        for q in range(np.uint64(start[jv * nu + lo]),
                                       np.uint64(start[jv * nu + hi])):
                            p = np.uint64(perm[q])
                            dd = dm2 + (column[p] - n) ** 2
                            ok = ((amp_row[p] >= need) & (abs(u_row[p] - uu) <= tol_u)
                                  & (dd > 0) & (dd <= max2))
                            if ok and dd > r2:  # the tail
                                za, zb = np.float64(z[m, n, i]), np.float64(z2[jv, p])
                                ok = ((np.float64(amp_row[p]) * r2 >= need64 * dd)
                                      & (abs(zb - za) <= math.sqrt(dd) * zb * inv_f))
                            best = min(best, (np.int64(dd) << 32) | np.int64(q) if ok
                                       else _NONE)
                if best != _NONE:
                    q = best & 0xFFFFFFFF
                    row = np.searchsorted(offset, q, side="right") - 1
                    out[m, n, i] = row * w * k + perm[q]


def _span(a):
    """(min, max + 1) of the finite values, the low end at most 0; (0, 1) if none."""
    lo = np.fmin.reduce(a, axis=None) if a.size else np.nan  # fmin, fmax: NaN is no peak
    hi = np.fmax.reduce(a, axis=None) if a.size else np.nan
    if not (np.isfinite(lo) and np.isfinite(hi)):  # none, or an infinity to leave out
        finite = a[np.isfinite(a)]
        if not finite.size:
            return 0.0, 1.0
        lo, hi = finite.min(), finite.max()
    return min(float(lo), 0.0), float(hi) + 1.0


def _floor(x):
    """floor(x) for a camera-px distance^2 bound x >= 0, capped far above any pixel's (and
    for an infinite one): an integer d^2 is > x or <= x exactly when it is so for this."""
    return min(math.floor(x), 2 ** 62) if math.isfinite(x) else 2 ** 62


def explained_by(u, v, amplitude, *, tol_u, tol_v, min_px=3.0, ratio=20.0,
                 projector_size=None, glow_px=0, z=None, focal_px=None):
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
    z, focal_px : the candidates' depths (mm) and the camera's focal length (px): the
        glow's tail is searched too, beyond the reach (`glow_of`); None: not

    Returns (H, W, K) int32 flat index ``(m * W + n) * K + k`` of the explaining
    candidate, -1 where none: of the same projector pixel, the one closest in u; as glow,
    the nearest in the image (the likeliest source of a glow that falls off with distance;
    it also lets the search stop at the first image row farther than it).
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
    span_u = lo_u, hi_u = _span(u)
    lo_v, hi_v = _span(v)
    if projector_size is not None:  # no wider than the projector (and a little margin)
        wp, hp = float(projector_size[0]), float(projector_size[1])
        lo_u, lo_v = max(lo_u, -2.0), max(lo_v, -2.0)
        hi_u, hi_v = min(max(hi_u, wp), wp + 2.0), min(max(hi_v, hp), hp + 2.0)
    cw, ch = max(tol_u, 0.5), max(tol_v, 1.0)
    u0, v0 = lo_u - cw, lo_v - ch
    nu, nv = int((hi_u - u0) / cw) + 2, int((hi_v - v0) / ch) + 2
    # the large arrays are numpy's: it reuses memory and asks for huge pages, which
    # saves most of the page faults on first touch that an allocation inside numba costs
    nband = max(1, min(nb.get_num_threads(), 4, u.shape[0]))  # a count per cell each
    cell = np.empty(u.shape, np.int32)
    fill = np.empty((nband, nv * nu), np.int32)
    start = np.empty(nv * nu + 1, np.int32)
    strongest = _count(u, v, amp, u0, v0, cw, ch, nu, nv, cell, fill, start)
    px = np.int16 if max(u.shape[:2]) < 2 ** 15 else np.int32
    packed = [np.empty(start[-1], t) for t in (px, px, np.int32)]
    _pack(cell, fill, *packed)
    del fill
    out = np.full(u.shape, -1, np.int32)
    _search(u, v, amp, strongest, cell, start, *packed, nu, int(math.ceil(tol_u / cw)),
            int(math.ceil(tol_v / ch)), _at_most(tol_u), _at_most(tol_v),
            _floor(float(min_px) ** 2), float(ratio), out)
    del cell, start, packed
    if glow_px > 0:
        _glow(u, amp, span_u, tol_u, ratio, glow_px, out, z=z, focal_px=focal_px)
    return out


def glow_of(u, amplitude, *, tol_u, ratio, reach_px, out, z=None, focal_px=None):
    """Mark in `out` (as `explained_by` does, where it is still -1) every candidate that a
    `ratio` times stronger candidate at most `reach_px` camera px away, in the same
    projector column (|u_A - u_B| <= tol_u), explains as glow: the glow around a bright
    object peaks in the frame of its nearest lit part, and above or below the object it
    names the projector rows beyond its edge, which lit nothing there (so the
    same-projector-pixel rule of `explained_by` does not apply). Its point extends the
    object along that light plane, and the mirrored camera's glow does the same, so the
    cross-check cannot reject it. A real surface beside a bright one is in another column
    one footprint per pixel away; what this also takes is the dark side (>= `ratio`
    contrast) of an edge along the line, within the reach.

    With the candidates' depths `z` (mm, (H, W, K); NaN: none; z in camera 1's frame, as
    triangulate's points are, for either camera: near enough its own) and the camera's
    `focal_px`, the glow's tail is searched too, out to GLOW_TAIL reaches: a candidate d
    px away (d > the reach) is glow of one ratio x (d / reach)^2 times stronger in the
    same column whose point lies at its depth, within its lateral offset d x z / f. A
    bright source's glow stays above the threshold farther out (a 16-bit camera on a
    white panel at 0.5 m: 350-500x weaker glow 7-12 px away, past a 6 px reach, 177 of
    a capture's 195 false Trusted1 points); a scatter tail falls off more slowly than
    the inverse square of the angle (a line's as theta^-(m - 1) for a phase function
    falling as theta^-m, m ~ 1.5-2 at small angles), so the growing ratio keeps a darker
    real surface from being taken as glow, and the depth keeps the dark surface behind a
    bright object (another depth on the same light plane: the backdrop beside a rod)
    out of the tail. Glow above or below its source lies on the light plane at the
    source's depth."""
    u = np.ascontiguousarray(u, np.float32)
    return _glow(u, np.ascontiguousarray(amplitude, np.float32), _span(u), tol_u, ratio,
                 reach_px, out, z=z, focal_px=focal_px)


#: how far the glow's tail is searched, in reaches (`glow_of`): at its end a source must
#: be 16 x the reach's ratio (320 x for 20) stronger than the candidate
GLOW_TAIL = 4.0


def _glow(u, amp, span_u, tol_u, ratio, reach_px, out, *, z=None, focal_px=None):
    """`glow_of` for float32 `u`, `amp` and the `_span` of `u`."""
    h, w, k = u.shape
    if not u.size:
        return out
    # (a reach under a pixel takes no neighbour, and its tail none either)
    tail = (z is not None and focal_px is not None and focal_px > 0 and reach_px >= 1.0)
    r2 = float(reach_px) ** 2  # beyond it, the tail
    if tail:
        z = np.ascontiguousarray(z, np.float32)
        if z.shape != u.shape:
            raise ValueError("`z` must have the shape of `u`")
        search_px, inv_f = GLOW_TAIL * float(reach_px), 1.0 / float(focal_px)
    else:  # (z is read in the tail only: d^2 <= r2 everywhere searched)
        z, search_px, inv_f = np.full((1, 1, 1), np.nan, np.float32), float(reach_px), 0.0
    reach = int(math.ceil(search_px))
    # only a candidate with a `ratio` times stronger one within a square of the reach (a
    # cheap dilation of each pixel's strongest) is searched; candidates are sorted into
    # (camera row, projector column) cells, and its search reads the cells of its column
    # within the reach's rows
    cw = max(tol_u, 0.5)
    u0 = span_u[0] - cw
    nu = int((span_u[1] - u0) / cw) + 2
    top = np.empty((h, w), np.float32)
    offset = _row_count(u, amp, u0, cw, nu, top)
    near = cv2.dilate(top, np.ones((2 * reach + 1,) * 2, np.uint8))
    start = np.empty(h * nu + 1, np.int32)
    place = np.int16 if w * k < 2 ** 15 else np.int32
    perm = np.empty(offset[-1], place)
    cmax = np.empty(h * nu, np.float32)
    _row_pack(u, amp, u0, cw, nu, offset, start, perm, cmax)
    _glow_search(u, amp, z, near, offset, start, perm, cmax,
                 np.arange(w * k, dtype=place) // k, u0, cw, nu, int(math.ceil(tol_u / cw)),
                 reach, _at_most(tol_u), _floor(search_px ** 2), float(ratio), r2, inv_f,
                 out)
    return out
