"""Cross-check of candidate points between the two cameras (paper Fig. 8, steps 4-5).

For every candidate Z1 of the checked camera (points in camera 1's frame):

1. transform it into the other camera's frame (calibrated T_other_cam1) and project it
   with the other camera's full model (distortion included) to pixel (m2, n2), rounded
   to the nearest pixel centre: constant time, no k-d tree;
2. among the other camera's candidates at (m2, n2) and its neighbours within
   `radius_px` (a (2r+1)^2 window: tolerance to calibration error and to the rounding),
   take the closest Z2 (3D distance in mm);
3. classify: **Close** ``|Z2 - Z1| < t``, **Far** ``>= t``, **None** no candidate in the
   window, the projection falls outside the other image, or behind the camera.

Candidates that `core.indirect` explained as indirect light (glow or an interreflection
of a brighter candidate of the same camera at the same projector pixel) take no part:
they get the match class **Indirect**, count as absent in the trust table and are never
the partner of the other camera's candidates. A pixel whose only candidates are indirect
is Trusted0: it reports nothing, exactly as if the glow had stayed below the threshold.

`t` is fixed (the paper); or scaled with z, the pair's mean depth, as
``t(z) = sqrt((a z^2)^2 + (b z)^2)`` (`scaled_threshold_law`: the projector-column floor of
both cameras, which grows as z^2, and the footprint of the pixel matched in the other
camera, as z); or per candidate pair, ``t = t_sigma * sqrt(s1^2 + s2^2)`` from each
candidate's predicted depth uncertainty (`core.triangulation.depth_sigma_mm`). The closest
Z2 is the one with the smallest ``|Z2 - Z1| / t``.

Trust classes (DESIGN §1 table, generalised to K <= 4 candidates)
-----------------------------------------------------------------
With the candidates' match classes counted per pixel:

    no candidate                      -> Trusted0   (no data: a safe state)
    exactly one Close                 -> Trusted1   (the others, Far or None, are scatter
                                                     that the other camera did not confirm)
    two or more Close                 -> Untrusted2 (no safe choice)
    no Close, at least one Far        -> Untrusted3 (the cameras disagree)
    no Close, no Far (only None)      -> Untrusted1 (cannot be verified)

For K = 2 this reproduces every cell of the DESIGN table (e.g. Close+Far -> Trusted1,
Far+None -> Untrusted3, None+None -> Untrusted1); the tests enumerate all of them and all
3^K orderings for K = 3, 4. "Nothing contradicts it" means: no second Close candidate.

The chosen point of a pixel is the candidate that minimises the (normalised) distance; if
no candidate found a match (all None) it is the strongest one. Nothing is deleted:
filtering is a view of the classes.

**Off-surface** (`core.surface`, after both directions): a Close candidate of a Trusted1
pixel that lies a projector column or more off the surface of its camera's Trusted1
neighbours, or whose partner in the other camera does, in the other camera's image. It
counts as Far: the measurements disagree (here with their own surfaces), so the pixel is
Untrusted3 unless another candidate is Close.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..models import Device
from .triangulation import column_baseline_mm

# match classes of one candidate (uint8)
ABSENT, CLOSE, FAR, NONE, INDIRECT, OFF_SURFACE = 0, 1, 2, 3, 4, 5
MATCH_NAMES = ("absent", "Close", "Far", "None", "Indirect", "Off-surface")

# trust classes of a pixel (uint8)
TRUSTED0, TRUSTED1, UNTRUSTED1, UNTRUSTED2, UNTRUSTED3 = 0, 1, 2, 3, 4
TRUST_NAMES = ("Trusted0", "Trusted1", "Untrusted1", "Untrusted2", "Untrusted3")
#: paper Fig. 11 colours (RGB), by class index: Trusted0 blue, Trusted1 green, Untrusted1
#: brown, Untrusted2 dark red, Untrusted3 beige
TRUST_COLOURS = np.array([(40, 90, 220), (0, 170, 0), (140, 85, 30), (130, 0, 0),
                          (230, 210, 165)], np.uint8)


@nb.njit(cache=True, inline="always")
def _trust_of(match, m, n):
    k = match.shape[2]
    n_present = 0
    n_close = 0
    n_far = 0
    for i in range(k):
        c = match[m, n, i]
        if c != ABSENT and c != INDIRECT:
            n_present += 1
        if c == CLOSE:
            n_close += 1
        elif c == FAR or c == OFF_SURFACE:
            n_far += 1
    if n_present == 0:
        return TRUSTED0
    if n_close == 1:
        return TRUSTED1
    if n_close >= 2:
        return UNTRUSTED2
    if n_far >= 1:
        return UNTRUSTED3
    return UNTRUSTED1


@nb.njit(cache=True, parallel=True)
def _trust(match, out):
    h, w, _ = match.shape
    for m in nb.prange(h):
        for n in range(w):
            out[m, n] = _trust_of(match, m, n)


def trust_from_matches(match):
    """Combine per-candidate match classes (..., K) uint8 into trust classes (...) uint8.

    >>> trust_from_matches(np.array([[CLOSE, FAR], [FAR, NONE], [NONE, ABSENT]]))
    array([1, 4, 2], dtype=uint8)
    """
    match = np.asarray(match, dtype=np.uint8)
    shape = match.shape[:-1]
    m3 = np.ascontiguousarray(match.reshape((1, -1, match.shape[-1])))
    out = np.empty(m3.shape[:2], np.uint8)
    _trust(m3, out)
    return out.reshape(shape)


@nb.njit(cache=True, parallel=True)
def _choose(points, match, distance, tpair, idx, pt, dd):
    h, w, k, _ = points.shape
    for m in nb.prange(h):
        for n in range(w):
            best = np.inf
            bi = -1
            first = -1
            for i in range(k):
                if match[m, n, i] == ABSENT or match[m, n, i] == INDIRECT:
                    continue
                if first < 0:
                    first = i
                d = distance[m, n, i]
                if d == d:
                    score = d / tpair[m, n, i]
                    if score < best:
                        best = score
                        bi = i
            if bi < 0:
                bi = first
            idx[m, n] = bi
            if bi < 0:
                for c in range(3):
                    pt[m, n, c] = np.nan
                dd[m, n] = np.nan
            else:
                for c in range(3):
                    pt[m, n, c] = points[m, n, bi, c]
                dd[m, n] = distance[m, n, bi]


@nb.njit(cache=True, parallel=True, fastmath={"contract", "arcp"})
def _match(p1, sig1, p2, sig2, skip1, skip2, R, tv, K2, dist2, w2, h2, radius, t_fixed,
           t_sigma, use_sigma, law_a, law_b, distance, tpair, match, pix, k2_of):
    h1, w1, k1n, _ = p1.shape
    k2n = p2.shape[2]
    fx, skew, cx, fy, cy = K2[0, 0], K2[0, 1], K2[0, 2], K2[1, 1], K2[1, 2]
    d_k1, d_k2, d_p1, d_p2, d_k3 = dist2[0], dist2[1], dist2[2], dist2[3], dist2[4]
    for m in nb.prange(h1):
        for n in range(w1):
            for i in range(k1n):
                X, Y, Z = p1[m, n, i, 0], p1[m, n, i, 1], p1[m, n, i, 2]
                distance[m, n, i] = np.nan
                tpair[m, n, i] = np.nan
                pix[m, n, i, 0] = -1
                pix[m, n, i, 1] = -1
                k2_of[m, n, i] = -1
                if not (X == X):
                    match[m, n, i] = ABSENT
                    continue
                if skip1[m, n, i]:
                    match[m, n, i] = INDIRECT
                    continue
                match[m, n, i] = NONE
                x2 = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + tv[0]
                y2 = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + tv[1]
                z2 = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + tv[2]
                if z2 <= 1e-9:
                    continue
                xn, yn = x2 / z2, y2 / z2
                r2 = xn * xn + yn * yn
                radial = 1.0 + r2 * (d_k1 + r2 * (d_k2 + r2 * d_k3))
                xd = xn * radial + 2.0 * d_p1 * xn * yn + d_p2 * (r2 + 2.0 * xn * xn)
                yd = yn * radial + d_p1 * (r2 + 2.0 * yn * yn) + 2.0 * d_p2 * xn * yn
                u = fx * xd + skew * yd + cx
                v = fy * yd + cy
                if not (u > -0.5 and u < w2 - 0.5 and v > -0.5 and v < h2 - 0.5):
                    continue
                n2 = int(math.floor(u + 0.5))
                m2 = int(math.floor(v + 0.5))
                pix[m, n, i, 0] = m2
                pix[m, n, i, 1] = n2
                best = np.inf
                best_d = np.nan
                best_t = np.nan
                best_k = -1
                for mm in range(max(0, m2 - radius), min(h2, m2 + radius + 1)):
                    for nn in range(max(0, n2 - radius), min(w2, n2 + radius + 1)):
                        for j in range(k2n):
                            qx = p2[mm, nn, j, 0]
                            if not (qx == qx) or skip2[mm, nn, j]:
                                continue
                            dx = qx - X
                            dy = p2[mm, nn, j, 1] - Y
                            dz = p2[mm, nn, j, 2] - Z
                            d2 = dx * dx + dy * dy + dz * dz
                            if use_sigma:
                                s1 = sig1[m, n, i]
                                s2 = sig2[mm, nn, j]
                                t2 = t_sigma * t_sigma * (s1 * s1 + s2 * s2)
                            elif law_a > 0.0 or law_b > 0.0:  # t(z) of the pair's depth
                                t2 = _law_t2(0.5 * (Z + p2[mm, nn, j, 2]), law_a, law_b)
                            else:
                                t2 = t_fixed * t_fixed
                            score = d2 / t2  # (d / t)^2: no square root in the loop
                            if score < best:
                                best = score
                                best_d = d2
                                best_t = t2
                                best_k = (mm * w2 + nn) * k2n + j
                if best_k >= 0:
                    distance[m, n, i] = math.sqrt(best_d)
                    tpair[m, n, i] = math.sqrt(best_t)
                    k2_of[m, n, i] = best_k
                    match[m, n, i] = CLOSE if best < 1.0 else FAR


def match_candidates(points, other_points, other: Device, T_other_cam1, *, t_mm=None,
                     sigma=None, other_sigma=None, t_sigma=None, radius_px=1,
                     indirect=None, other_indirect=None, t_law=None):
    """Close / Far / None for every candidate of one camera against the other camera.

    Parameters
    ----------
    points : (H1, W1, K1, 3) candidates of the checked camera, camera 1's frame (NaN: none)
    other_points : (H2, W2, K2, 3) the other camera's candidates, camera 1's frame
    other : the other camera's Device (intrinsics, distortion, size)
    T_other_cam1 : 4x4, camera 1's frame -> the other camera's frame
    t_mm : fixed threshold (mm); or give `sigma`, `other_sigma` (per candidate, mm) and
        `t_sigma` for ``t = t_sigma * sqrt(sigma1^2 + sigma2^2)``
    t_law : (a, b) of `scaled_threshold_law`, instead of `t_mm`: a pair's t is
        ``sqrt((a z^2)^2 + (b z)^2)``, z the mean of the two candidates' z in camera 1's
        frame (t_mode scaled)
    radius_px : search the projected pixel and its neighbours within this radius
    indirect, other_indirect : optional (H, W, K) bool, candidates explained as indirect
        light (`core.indirect`) in this camera and in the other; they take no part

    Returns
    -------
    dict: match (H1, W1, K1) uint8 (ABSENT/CLOSE/FAR/NONE/INDIRECT), distance (H1, W1, K1)
    float32 mm to the closest other candidate (NaN for None), t_mm (H1, W1, K1) float32 the
    threshold used, pixel (H1, W1, K1, 2) int16 (row, col) in the other image (-1 outside),
    other_index (H1, W1, K1) int32 flat index (m2 * W2 + n2) * K2 + k2 of the closest.
    """
    p1 = np.ascontiguousarray(points, dtype=np.float32)
    p2 = np.ascontiguousarray(other_points, dtype=np.float32)
    if p1.ndim != 4 or p1.shape[-1] != 3 or p2.ndim != 4 or p2.shape[-1] != 3:
        raise ValueError("`points` and `other_points` must be (H, W, K, 3)")
    if p2.shape[:2] != (other.height, other.width):
        raise ValueError(f"`other_points` is {p2.shape[:2]}, but camera {other.name!r} is "
                         f"{(other.height, other.width)}")
    if radius_px < 0:
        raise ValueError("`radius_px` must be >= 0")
    law_a, law_b = (0.0, 0.0) if t_law is None else (float(t_law[0]), float(t_law[1]))
    if t_law is not None:
        if t_mm is not None or t_sigma is not None:
            raise ValueError("give one of `t_mm`, `t_law` or `t_sigma`")
        if not (law_a >= 0.0 and law_b >= 0.0 and law_a + law_b > 0.0):
            raise ValueError(f"`t_law` must be two non-negative numbers, not both 0, got "
                             f"{t_law}")
    use_sigma = t_mm is None and t_law is None
    if use_sigma:
        if sigma is None or other_sigma is None or t_sigma is None:
            raise ValueError("give `t_mm`, or `sigma`, `other_sigma` and `t_sigma`")
        s1 = np.ascontiguousarray(sigma, dtype=np.float32)
        s2 = np.ascontiguousarray(other_sigma, dtype=np.float32)
        if s1.shape != p1.shape[:3] or s2.shape != p2.shape[:3]:
            raise ValueError("`sigma` arrays must match the candidates' (H, W, K)")
        tf, ts = 1.0, float(t_sigma)
    else:
        if t_law is None and not t_mm > 0:
            raise ValueError(f"`t_mm` must be positive, got {t_mm}")
        s1 = np.zeros((1, 1, 1), np.float32)
        s2 = s1
        tf, ts = (1.0 if t_law is not None else float(t_mm)), 0.0
    skip1 = _mask(indirect, p1.shape[:3], "indirect")
    skip2 = _mask(other_indirect, p2.shape[:3], "other_indirect")
    T = np.asarray(T_other_cam1, dtype=np.float64)
    h1, w1, k1 = p1.shape[:3]
    distance = np.empty((h1, w1, k1), np.float32)
    tpair = np.empty((h1, w1, k1), np.float32)
    match = np.empty((h1, w1, k1), np.uint8)
    pix = np.empty((h1, w1, k1, 2), np.int16)
    k2_of = np.empty((h1, w1, k1), np.int32)
    _match(p1, s1, p2, s2, skip1, skip2, np.ascontiguousarray(T[:3, :3]),
           np.ascontiguousarray(T[:3, 3]),
           other.K, np.ascontiguousarray(other.dist), other.width, other.height,
           int(radius_px), tf, ts, use_sigma, law_a, law_b, distance, tpair, match, pix, k2_of)
    return {"match": match, "distance": distance, "t_mm": tpair, "pixel": pix,
            "other_index": k2_of}


#: the two cameras' axes "meet" if they pass closer than this fraction of the depth
AXES_GAP_FRACTION = 0.05
#: the projection into the other camera is rounded to the nearest pixel centre: an offset
#: uniform within +-0.5 px in each axis, 1/sqrt(6) px in all (the footprint of `t(z)`)
FOOTPRINT_SIGMA_PX = 1.0 / math.sqrt(6.0)


@nb.njit(cache=True, inline="always")
def _law_t2(z, a, b):
    """t(z)^2 of the scaled law: (a z^2)^2 + (b z)^2."""
    u = a * z * z
    v = b * z
    return u * u + v * v


def scaled_threshold_law(cal, other, *, t_sigma, column_sigma_px):
    """(a, b) of the scaled Close/Far threshold ``t(z) = sqrt((a z^2)^2 + (b z)^2)`` (mm, z
    the pair's mean depth in mm) for matching into camera `other`: `t_sigma` times the
    two disagreements a true point has at depth z,

    * each camera's projector-column floor (`column_sigma_px`: interpolation bias,
      calibration) as depth, ``z^2 / (f_p B_i) x column_sigma_px``, B_i the
      camera-projector baseline across the columns (`column_baseline_mm`) and f_p the
      projector's focal length (columns), both
      cameras together: ``a = t_sigma x column_sigma_px x sqrt(sum 1 / (f_p B_i)^2)``;
    * the footprint of the nearest pixel centre of `other` (FOOTPRINT_SIGMA_PX) at depth
      z: ``b = t_sigma x FOOTPRINT_SIGMA_PX / f_other`` (f_other its focal length, px).

    Nothing here depends on where the cameras are aimed, only on the optics and the
    baselines. ValueError (saying why) when there is no projector or no baseline.
    """
    f_o = math.sqrt(float(cal[other].K[0, 0]) * float(cal[other].K[1, 1]))
    return (float(t_sigma) * float(column_sigma_px) * _column_depth_per_z2(cal),
            float(t_sigma) * FOOTPRINT_SIGMA_PX / f_o)


def _column_depth_per_z2(cal):
    """sqrt(sum over both cameras of (1 / (f_p B_i))^2), B_i across the projector's
    columns (`column_baseline_mm`): one column of both cameras as depth, over z^2.
    ValueError (saying why) without a projector or a baseline across its columns."""
    proj = cal.projector
    if proj is None:
        raise ValueError("the calibration has no projector")
    f_p = float(proj.K[0, 0])
    inv = 0.0
    for cam in ("cam1", "cam2"):
        base = column_baseline_mm(cal, cam)  # across the columns: what measures depth
        if not base > 0.0:
            raise ValueError(f"{cam} has no baseline across the projector's columns")
        inv += (1.0 / (f_p * base)) ** 2
    return math.sqrt(inv)


def law_threshold_mm(law, z):
    """t(z) in mm of a scaled law's (a, b) at depth `z` (mm; scalar or array)."""
    z = np.asarray(z, np.float64)
    return np.hypot(float(law[0]) * z * z, float(law[1]) * z)


def convergence_depth_mm(cal) -> float | None:
    """Depth (z in camera 1's frame) where camera 1's and camera 2's optical axes pass
    closest: the distance a toed-in rig is aimed at. None if the axes do not converge in
    front of both cameras (parallel within 0.1 degree, crossing behind, or passing more
    than AXES_GAP_FRACTION of that depth apart)."""
    c1, c2 = cal["cam1"].centre_cam1, cal["cam2"].centre_cam1
    a1 = cal["cam1"].T_cam1_dev[:3, 2]  # each camera's z axis in camera 1's frame
    a2 = cal["cam2"].T_cam1_dev[:3, 2]
    cross = np.cross(a1, a2)
    if np.linalg.norm(cross) < math.radians(0.1):
        return None
    # closest points c1 + s a1 and c2 + r a2 (unit axes): solve the 2 x 2 normal equations
    d = c2 - c1
    b = float(a1 @ a2)
    den = 1.0 - b * b
    s = (float(d @ a1) - b * float(d @ a2)) / den
    r = (b * float(d @ a1) - float(d @ a2)) / den
    if s <= 0.0 or r <= 0.0:
        return None
    p1, p2 = c1 + s * a1, c2 + r * a2
    z = float(0.5 * (p1 + p2)[2])
    if not z > 0.0 or np.linalg.norm(p1 - p2) > AXES_GAP_FRACTION * z:
        return None
    return z


def working_distance_mm(cal, depth_range_mm) -> float:
    """Z_w: where the cameras' optical axes meet (`convergence_depth_mm`), which must lie
    in `depth_range_mm`, the depths the rig measures. ValueError (saying why) if not."""
    z = convergence_depth_mm(cal)
    if z is None:
        raise ValueError("the cameras' optical axes do not meet in front of the rig, so "
                         "there is no working distance")
    lo, hi = depth_range_mm
    if not lo <= z <= hi:
        raise ValueError(f"the cameras' optical axes meet at {z:.0f} mm, outside the depth "
                         f"gate [{lo:g}, {hi:g}] mm, so that is no working distance")
    return z


def auto_threshold_mm(cal, *, t_sigma, column_sigma_px, depth_range_mm):
    """The fixed Close/Far threshold t (mm) this rig's calibration implies.

    t is what ``t(Z)`` (``t_sigma x sqrt(s1^2 + s2^2)``) gives a pair of noise-free peaks
    at the rig's working distance Z_w: each camera's depth uncertainty is then only its
    column floor, ``s_i = Z_w^2 / (f_p B_i) x column_sigma_px``, with f_p the projector's
    focal length (columns) and B_i the camera-projector baseline across the columns
    (`column_baseline_mm`). Z_w is where the two
    cameras' optical axes converge (`convergence_depth_mm`); it must lie in
    `depth_range_mm`, the depths the rig measures. Unlike t(Z), t does not grow for weak
    peaks, whose large predicted noise would let weak glow pass.

    Raises ValueError (saying why) when there is no projector or no such Z_w.
    """
    if cal.projector is None:
        raise ValueError("the calibration has no projector")
    z = working_distance_mm(cal, depth_range_mm)
    return float(t_sigma) * z * z * float(column_sigma_px) * _column_depth_per_z2(cal)


def _mask(mask, shape, name):
    if mask is None:
        return np.zeros(shape, np.bool_)
    mask = np.ascontiguousarray(mask, dtype=np.bool_)
    if mask.shape != tuple(shape):
        raise ValueError(f"`{name}` is {mask.shape}, the candidates are {tuple(shape)}")
    return mask


def choose(points, match, distance, t_mm):
    """Per pixel: index of the chosen candidate, its point and its distance.

    The chosen candidate minimises distance / t among those with a match; where none
    matched it is the strongest present one (the first present, Indirect ones skipped);
    -1 with no candidate.
    """
    points = np.ascontiguousarray(points, dtype=np.float32)
    h, w = points.shape[:2]
    idx = np.empty((h, w), np.int8)
    pt = np.empty((h, w, 3), np.float32)
    dd = np.empty((h, w), np.float32)
    _choose(points, np.ascontiguousarray(match, dtype=np.uint8),
            np.ascontiguousarray(distance, dtype=np.float32),
            np.ascontiguousarray(np.broadcast_to(t_mm, distance.shape), dtype=np.float32),
            idx, pt, dd)
    return idx, pt, dd


def chosen_values(per_candidate, chosen):
    """(H, W, ...) the chosen candidate's entry of a per-candidate (H, W, K, ...) array
    (`chosen` (H, W) from `choose`; candidate 0's where there is none, -1)."""
    a = np.asarray(per_candidate)
    chosen = np.asarray(chosen)
    out = a[:, :, 0].copy()
    for k in range(1, a.shape[2]):  # masked copies: 21 ms against a gather's 29 (1440 x 1080)
        pick = (chosen == k).reshape(chosen.shape + (1,) * (a.ndim - 3))
        np.copyto(out, a[:, :, k], where=pick)
    return out


def crosscheck_camera(points, other_points, other: Device, T_other_cam1, **kw):
    """Match, trust class and choice for one camera; see `match_candidates` for `kw`."""
    res = match_candidates(points, other_points, other, T_other_cam1, **kw)
    res["trust"] = trust_from_matches(res["match"])
    res["chosen"], res["chosen_point"], res["chosen_distance"] = choose(
        np.asarray(points, np.float32), res["match"], res["distance"], res["t_mm"])
    return res


def fuse_points(chosen_point, other_points, pixel, chosen, t_mm, *, sigma=None,
                other_sigma=None, t_sigma=None, trusted=None, other_indirect=None,
                t_law=None, with_sigma=False, radius_px=0, origin=None):
    """Trusted1 points fused with the other camera's measurement of the same spot.

    The partner is the other camera's candidate *at the pixel the chosen point projects
    to* (`pixel` (H, W, K, 2) from `match_candidates`) that is closest to it, if it is
    Close: within `t_mm` (a scalar; or, with `t_law`, the scaled law's t of the pair's
    depth, as in `match_candidates`), or with `t_sigma` within
    ``t_sigma * sqrt(s1^2 + s2^2)`` of that pair (t(Z)). Not the closest in the whole
    search window: picking the nearest of nine pixels would pick the one whose error best
    matches this one's, and the average would gain little (on the paper rig's grey plane
    at NTU 1.6: 0.32 mm instead of 0.26 mm). That partner lies on the surface within half
    a pixel's footprint of the chosen point.
    Where the closest candidate at that pixel is not Close (or there is none), and
    `radius_px` > 0, the partner is the mean of *every* Close candidate of the other
    pixels within `radius_px` of it (with `sigma`: by inverse variance, over those of a
    positive, finite variance, at their harmonic-mean variance N / sum(1 / s2^2)), a
    measurement of the surface within `radius_px` + 1/2 pixels' footprint along a row or
    column (1.5 sqrt 2 on the diagonal), taken onto the ray of this camera's pixel (from
    `origin`, the camera's centre in the points' frame; default (0, 0, 0), camera 1's):
    the fused point stays on the pixel's ray, but its depth is partly that of the surface
    beside the pixel (on a steep or curved surface, members on one side bias it by the
    slope times their offset). Its sigma is this camera's own: the Close
    test kept those partners for agreeing with this point, so their errors are not
    independent of its and no gain is claimed. Where the other camera's peaks are sparse
    (at the detection limit) most Trusted1 points have none at the very pixel (58 % at
    the demo's NTU 6). Else the point stays camera 1's alone.
    Candidates in `other_indirect` (H2, W2, K2) are never partners; only pixels in
    `trusted` (H, W; default all) are fused, the others keep their chosen point.

    Without `sigma` the mean of the two; with `sigma` (H, W, K) and `other_sigma`
    (H2, W2, K2), each candidate's predicted depth uncertainty, the inverse-variance
    weighted mean (the minimum-variance combination of two independent measurements).
    Returns (H, W, 3) float32 (NaN where there is no chosen point); with `with_sigma`
    (which needs `sigma`) also (H, W) float32, the predicted depth uncertainty of each
    returned point: ``s1 s2 / sqrt(s1^2 + s2^2)`` where fused with the partner at the
    projected pixel, the chosen candidate's own s1 where not (or fused with a window's),
    NaN where there is no chosen point. A partner's infinite or NaN
    sigma gives it no weight (the point and sigma are the other's), both: the plain mean
    with a NaN sigma.
    """
    p1 = np.ascontiguousarray(chosen_point, np.float32)
    p2 = np.ascontiguousarray(other_points, np.float32)
    pix = np.ascontiguousarray(pixel, np.int16)
    weighted = sigma is not None
    if t_sigma is not None and not weighted:
        raise ValueError("`t_sigma` needs `sigma` and `other_sigma`")
    if with_sigma and not weighted:
        raise ValueError("`with_sigma` needs `sigma` and `other_sigma`")
    s1 = np.ascontiguousarray(sigma if weighted else np.ones(pix.shape[:3]), np.float32)
    s2 = np.ascontiguousarray(other_sigma if weighted else np.ones(p2.shape[:3]), np.float32)
    h, w = p1.shape[:2]
    fuse = np.ascontiguousarray(np.ones((h, w), bool) if trusted is None else trusted, bool)
    skip = _mask(other_indirect, p2.shape[:3], "other_indirect")
    out = np.empty(p1.shape, np.float32)
    out_sigma = np.empty((h, w), np.float32)
    law = (0.0, 0.0) if t_law is None or t_sigma is not None else t_law
    centre = (0.0, 0.0, 0.0) if origin is None else tuple(float(v) for v in origin)
    _fuse(p1, p2, pix, np.ascontiguousarray(chosen, np.int8),
          float(t_mm) if t_sigma is None and t_law is None else 0.0,
          0.0 if t_sigma is None else float(t_sigma), float(law[0]), float(law[1]),
          s1, s2, weighted, fuse, skip, int(radius_px), *centre, out, out_sigma)
    return (out, out_sigma) if with_sigma else out


@nb.njit(cache=True, inline="always")
def _distance(p2, m, n, j, x, y, z):
    """Distance (mm) of the other camera's candidate j at pixel (m, n) from (x, y, z)."""
    dx = p2[m, n, j, 0] - x
    dy = p2[m, n, j, 1] - y
    dz = p2[m, n, j, 2] - z
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@nb.njit(cache=True, inline="always")
def _pair_t(t_fixed, t_sigma, law_a, law_b, a, b, z, z2):
    """The Close threshold of one pair (as `_match`): t(Z) from the variances a, b, the
    scaled law's t at the pair's mean depth, or the fixed t; NaN: no test possible."""
    if t_sigma != 0.0:
        if not a + b < np.inf:  # t(Z) of an unknown variance: no test, no fusion
            return np.nan
        return t_sigma * math.sqrt(a + b)
    if law_a > 0.0 or law_b > 0.0:
        return math.sqrt(_law_t2(0.5 * (z + z2), law_a, law_b))
    return t_fixed


@nb.njit(cache=True, parallel=True)
def _fuse(p1, p2, pix, chosen, t_fixed, t_sigma, law_a, law_b, s1, s2, weighted, fuse, skip,
          radius, ox, oy, oz, out, out_sigma):
    h, w = chosen.shape
    h2, w2, k2n = p2.shape[0], p2.shape[1], p2.shape[2]
    for m in nb.prange(h):
        for n in range(w):
            c = chosen[m, n]
            if c < 0:
                for i in range(3):
                    out[m, n, i] = np.nan
                out_sigma[m, n] = np.nan
                continue
            x, y, z = p1[m, n, 0], p1[m, n, 1], p1[m, n, 2]
            out[m, n, 0], out[m, n, 1], out[m, n, 2] = x, y, z
            out_sigma[m, n] = s1[m, n, c]
            m2, n2 = pix[m, n, c, 0], pix[m, n, c, 1]
            if not fuse[m, n] or m2 < 0 or n2 < 0:
                continue
            a = s1[m, n, c] * s1[m, n, c]
            # the partner: the closest candidate at the projected pixel, if it is Close
            best = np.inf
            bj = -1
            for j in range(k2n):
                if skip[m2, n2, j]:
                    continue
                d = _distance(p2, m2, n2, j, x, y, z)
                if d < best:  # NaN never is
                    best = d
                    bj = j
            qx = qy = qz = np.nan
            b = np.float32(np.nan)  # (float32, as the variances: the weights as in 0.3.0)
            window = False
            if bj >= 0:
                b = s2[m2, n2, bj] * s2[m2, n2, bj]
                if best < _pair_t(t_fixed, t_sigma, law_a, law_b, a, b, z, p2[m2, n2, bj, 2]):
                    qx, qy, qz = p2[m2, n2, bj, 0], p2[m2, n2, bj, 1], p2[m2, n2, bj, 2]
            if not qz == qz and radius > 0:
                # not there: every Close candidate of the other pixels around it, averaged
                # (by inverse variance), not the closest of them (which would be the one
                # whose error best matches camera 1's)
                sx = sy = sz = 0.0
                sw = 0.0
                nw = 0
                for mm in range(max(0, m2 - radius), min(h2, m2 + radius + 1)):
                    for nn in range(max(0, n2 - radius), min(w2, n2 + radius + 1)):
                        if mm == m2 and nn == n2:
                            continue
                        for j in range(k2n):
                            if skip[mm, nn, j]:
                                continue
                            bb = s2[mm, nn, j] * s2[mm, nn, j]
                            if not (_distance(p2, mm, nn, j, x, y, z)
                                    < _pair_t(t_fixed, t_sigma, law_a, law_b, a, bb, z,
                                              p2[mm, nn, j, 2])):
                                continue  # (NaN: no point, or no test)
                            if weighted:  # only partners of a positive, finite variance
                                if not 0.0 < bb < np.inf:
                                    continue
                                wj = 1.0 / np.float64(bb)  # (float64: no overflow)
                                sx += p2[mm, nn, j, 0] * wj
                                sy += p2[mm, nn, j, 1] * wj
                                sz += p2[mm, nn, j, 2] * wj
                                sw += wj
                                nw += 1
                            else:
                                sx += p2[mm, nn, j, 0]
                                sy += p2[mm, nn, j, 1]
                                sz += p2[mm, nn, j, 2]
                                sw += 1.0
                if sw > 0.0:  # the weighted mean, at the partners' harmonic-mean variance,
                    # taken onto this camera's ray (its members see the surface up to a
                    # pixel or two beside it: the depth is theirs, the place is this pixel's)
                    ux, uy, uz = x - ox, y - oy, z - oz
                    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
                    if norm > 0.0:
                        along = ((sx / sw - ox) * ux + (sy / sw - oy) * uy
                                 + (sz / sw - oz) * uz) / (norm * norm)
                        qx, qy, qz = ox + along * ux, oy + along * uy, oz + along * uz
                        b = np.float32(nw / sw) if weighted else np.float32(np.nan)
                        window = True
            if not qz == qz:
                continue
            wgt = 0.5
            if weighted:  # inverse-variance weights; an unknown variance weighs nothing
                known_a, known_b = a < np.inf, b < np.inf  # (NaN is not)
                if known_a and known_b and a + b > 0:
                    wgt = b / (a + b)  # camera 1's weight: the other's variance share
                    # a window's partners were kept for agreeing with this point (Close):
                    # their errors are not independent of its, so no gain is claimed
                    out_sigma[m, n] = math.sqrt(a) if window else math.sqrt(a * b / (a + b))
                elif known_a and known_b:
                    out_sigma[m, n] = 0.0
                elif known_a or known_b:
                    wgt = 1.0 if known_a else 0.0
                    out_sigma[m, n] = math.sqrt(a if known_a else b)
                else:
                    out_sigma[m, n] = np.nan
            out[m, n, 0] = wgt * x + (1.0 - wgt) * qx
            out[m, n, 1] = wgt * y + (1.0 - wgt) * qy
            out[m, n, 2] = wgt * z + (1.0 - wgt) * qz


def direction_agreement(trust, chosen_pixel, other_trust):
    """Do the two directions agree? For each Trusted1 pixel of one camera, the class of
    the other camera's pixel its chosen point projects to (`chosen_pixel` (H, W, 2) row,
    col; -1 outside). Returns counts {class name: n}."""
    trust1 = trust
    trust2 = other_trust
    m2 = chosen_pixel[..., 0]
    n2 = chosen_pixel[..., 1]
    ok = (trust1 == TRUSTED1) & (m2 >= 0)
    cls = trust2[m2[ok], n2[ok]]
    return {TRUST_NAMES[c]: int((cls == c).sum()) for c in range(len(TRUST_NAMES))}


def class_colours(trust):
    """RGB (..., 3) uint8 image of trust classes, paper Fig. 11 colours."""
    return TRUST_COLOURS[np.asarray(trust)]
