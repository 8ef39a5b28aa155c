"""Candidate peaks per pixel along the frame axis (paper Fig. 8, steps 1-2), streamed.

`PeakScanner` runs the guarded ring-mean high-pass of `core.highpass` and the peak search
in one compiled pass over the frames, holding only `design.span` frames of history and a
fixed per-pixel state, so memory does not depend on the number of frames:

1. filter: ``y = x - ring mean`` (see `core.highpass`);
2. a **local maximum** at frame p is ``y[p-1] < y[p] >= y[p+1]`` with ``y[p] > threshold``
   (amplitude is measured relative to zero after filtering, as in the paper);
3. local maxima closer than the filter's guard (the temporal extent of one line) are one
   peak: the larger is kept (non-maximum suppression, so noise on a peak's flank cannot
   fill two of the K slots);
4. the K largest are kept per pixel, each with its three samples ``y[p-1], y[p], y[p+1]``.

Sub-frame refinement happens after the pass from the stored samples
(`refine_subframe`), so interpolators can be compared on the same data:

* ``parabolic``: vertex of the parabola through the three samples;
* ``gaussian``: the same on log samples (exact for a Gaussian peak; falls back to the
  parabola where a flank sample is not positive);
* ``centroid``: centre of mass of the three samples (flanks clipped at zero).

Width is the Gaussian sigma implied by the curvature at the peak, in frames.

`scan_reference` is the same search written plainly (numpy filter of the whole cube,
then per pixel in frame order); `tests/test_scan_kernel.py` holds the compiled scanner
to it (same peaks and counts, positions within 1e-3 frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .highpass import HighPassDesign
from .prefetch import prefetch

INTERPOLATORS = ("gaussian", "parabolic", "centroid")
NOISE_BANDS = 3  # row bands sampled by `estimate_noise`
NOISE_ROWS = 16
QUANTIZATION_SIGMA = 1.0 / math.sqrt(12.0)  # DN: a uniform error of one count, at least
NOISE_SAMPLES = 1 << 20  # samples the median and the MAD are taken over (at most)
LINE_SIGMA = 8.0  # a filtered peak this many raw-difference sigmas above the median: a line
QUIET_QUANTILE = 0.1  # the share of pixels assumed unlit in a sample block, at least


# --------------------------------------------------------------------------- refinement


SATURATION_REACH = 6  # frames each side of a peak's sample read to find its plateau


def clipped_at(cube, frame, level):
    """((K, H, W) bool, the largest sample): the raw sample of each peak's frame (`frame`
    (K, H, W), -1: none; taken modulo the cube's length, for a cyclic sweep) is at or
    above `level`; the largest of those samples lets the caller refuse data above the
    level it was told. A compiled gather, row by row: numpy's fancy indexing of millions
    of peaks into a memory-mapped stack costs several times as long."""
    frame = np.ascontiguousarray(frame, np.int32)
    if frame.ndim != 3 or frame.shape[1:] != cube.shape[1:]:
        raise ValueError(f"`frame` must be (K, {cube.shape[1]}, {cube.shape[2]}), got "
                         f"{frame.shape}")
    out = np.zeros(frame.shape, np.bool_)
    top = np.zeros(frame.shape[1], np.float64)
    if cube.dtype.kind in "ui" and int(level) > np.iinfo(cube.dtype).max:
        return out, 0.0  # a level the pixel type cannot hold is never reached
    _clipped_at(cube, frame, cube.dtype.type(level), out, top)  # float stacks: as floats
    return out, float(top.max()) if top.size else 0.0


@nb.njit(cache=True, parallel=True)
def _clipped_at(cube, frame, level, out, top):
    n = cube.shape[0]
    k_n, h, w = frame.shape
    for m in nb.prange(h):
        for k in range(k_n):
            for j in range(w):
                f = frame[k, m, j]
                if f >= 0:
                    x = cube[f % n, m, j]
                    out[k, m, j] = x >= level
                    if x > top[m]:
                        top[m] = x


def peak_windows(cube, start, frame, ys, xs, *, reach, nframes, cyclic, out):
    """Fill `out` (N, 2 reach + 1) with the raw samples of frames frame[i] - reach + j at
    pixel (ys[i], xs[i]) that `cube` holds (frames [start, start + len(cube))): call it
    once with a whole mapped stack, or per block of a stack read in order. A cyclic
    sweep's frames wrap modulo `nframes`; other frames outside the sweep are left as
    they are."""
    _peak_windows(cube, int(start), np.asarray(frame, np.int64), np.asarray(ys, np.int64),
                  np.asarray(xs, np.int64), int(reach), int(nframes), bool(cyclic), out)
    return out


@nb.njit(cache=True, parallel=True)
def _peak_windows(cube, start, frame, ys, xs, reach, nframes, cyclic, out):
    stop = start + cube.shape[0]
    for i in nb.prange(frame.shape[0]):
        for j in range(2 * reach + 1):
            t = frame[i] - reach + j
            if cyclic:
                t = t % nframes
            elif t < 0 or t >= nframes:
                continue
            if start <= t < stop:
                out[i, j] = cube[t - start, ys[i], xs[i]]


def refine_saturated(raw, sigma_frames, level, *, min_shoulder=0.0):
    """Sub-frame peak positions from the unclipped shoulders of saturated peaks.

    `raw` (N, 2 R + 1): each peak's raw samples around its sample frame (the centre,
    index R = SATURATION_REACH; NaN: outside the stack); `level`: the sensor's clipping
    value (DN); `min_shoulder`: how far (DN) above the background each shoulder must stand
    to be used (a shoulder at the noise makes the log ratio meaningless). A peak whose
    centre sample is at `level` is clipped: its top is a plateau of equal samples, so
    three-point interpolation puts it mid-plateau (x.5 for two frames) and a long plateau
    can even hold two local maxima. The shoulders just outside the plateau are not
    clipped; with the pulse's known Gaussian sigma s and the local background b (the
    smaller end of the window), their values L at t_L and R at t_R give

        mu = (t_L + t_R) / 2 - s^2 ln((L - b) / (R - b)) / (t_R - t_L)

    Returns (saturated (N,) bool, offset (N,) of mu from the centre, plateau (N, 2) first
    and last clipped sample, relative to the centre). The offset is NaN where the peak is
    not clipped or a shoulder is unusable (outside the window or the stack, or too low):
    the caller keeps its own reading there.
    """
    x = np.asarray(raw, np.float64)
    n, wlen = x.shape
    r = wlen // 2
    sat = x >= level
    hit = sat[:, r]
    offset = np.full(n, np.nan)
    plateau = np.zeros((n, 2), np.int64)
    if not hit.any():
        return hit, offset, plateau
    x, sat = x[hit], sat[hit]
    # the plateau: the run of clipped samples through the centre
    left = np.argmin(sat[:, r::-1], axis=1)  # first unclipped, walking left (0: none)
    right = np.argmin(sat[:, r:], axis=1)
    left = np.where(sat[:, r::-1].all(axis=1), r + 1, left)
    right = np.where(sat[:, r:].all(axis=1), r + 1, right)
    lo, hi = -(left - 1), right - 1  # first and last clipped, relative to the centre
    t_l, t_r = lo - 1, hi + 1  # the shoulders
    ok = (t_l >= -r) & (t_r <= r)
    rows = np.arange(len(x))
    cl, cr = np.clip(t_l + r, 0, wlen - 1), np.clip(t_r + r, 0, wlen - 1)
    with np.errstate(invalid="ignore"):
        b = np.fmin(x[:, 0], x[:, -1])  # the background: the window's lower end
        a_l, a_r = x[rows, cl] - b, x[rows, cr] - b
        ok &= (a_l > min_shoulder) & (a_r > min_shoulder)  # NaN (outside the stack): False
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = 0.5 * (t_l + t_r) - sigma_frames ** 2 * np.log(a_l / a_r) / (t_r - t_l)
    mu = np.where(ok, np.clip(mu, lo - 0.5, hi + 0.5), np.nan)
    offset[hit] = mu
    plateau[hit] = np.stack([lo, hi], axis=1)
    return hit, offset, plateau


def refine_subframe(frame, y_left, y_peak, y_right, *, interpolator="gaussian"):
    """Sub-frame position, amplitude and width of peaks from their three samples.

    Parameters
    ----------
    frame : int array
        Frame index of the sample maximum (-1 where there is no peak).
    y_left, y_peak, y_right : float arrays, same shape
        Filtered samples at frame-1, frame, frame+1 (``y_peak`` is the largest).
    interpolator : {"gaussian", "parabolic", "centroid"}

    Returns
    -------
    position, amplitude, width : float32 arrays
        Sub-frame position (frames), peak height (filtered DN) and Gaussian sigma
        (frames); NaN where there is no peak.
    """
    if interpolator not in INTERPOLATORS:
        raise ValueError(f"`interpolator` must be one of {', '.join(INTERPOLATORS)}, "
                         f"got {interpolator!r}")
    frame = np.asarray(frame)
    if frame.ndim == 3 and frame.shape[0] > 1:  # one candidate slot at a time (memory)
        parts = [refine_subframe(frame[i], y_left[i], y_peak[i], y_right[i],
                                 interpolator=interpolator) for i in range(frame.shape[0])]
        return tuple(np.stack([p[j] for p in parts]) for j in range(3))
    a = np.asarray(y_left, dtype=np.float32)
    b = np.asarray(y_peak, dtype=np.float32)
    c = np.asarray(y_right, dtype=np.float32)
    have = frame >= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        den = a - 2 * b + c  # < 0 at a maximum
        delta_p = np.clip(0.5 * (a - c) / den, -1.0, 1.0)
        amp_p = b - 0.25 * (a - c) * delta_p
        width_p = np.sqrt(-b / den)
        if interpolator == "parabolic":
            delta, amp, width = delta_p, amp_p, width_p
        elif interpolator == "gaussian":
            ok = (a > 0) & (c > 0) & (b > 0)
            la = np.log(np.where(ok, a, 1.0))
            lb = np.log(np.where(ok, b, 1.0))
            lc = np.log(np.where(ok, c, 1.0))
            dl = la - 2 * lb + lc
            ok &= dl < 0
            delta_g = np.clip(0.5 * (la - lc) / dl, -1.0, 1.0)
            delta = np.where(ok, delta_g, delta_p)
            amp = np.where(ok, np.exp(lb - 0.25 * (la - lc) * delta_g), amp_p)
            width = np.where(ok, np.sqrt(-1.0 / dl), width_p)
        else:
            ap, cp = np.maximum(a, 0), np.maximum(c, 0)
            delta = (cp - ap) / (ap + b + cp)
            amp, width = b, width_p
    nan = np.float32(np.nan)
    pos = np.where(have, frame + delta, nan).astype(np.float32)
    return (pos, np.where(have, amp, nan).astype(np.float32),
            np.where(have, width, nan).astype(np.float32))


#: the position's sigma when the sample frame alone is known (uniform over +-1/2 frame):
#: the most any peak is given, as its three-sample interpolation cannot do worse
POSITION_SIGMA_MAX = 1.0 / math.sqrt(12.0)


def position_sigma_frames(position, amplitude, width, *, noise_dn, gain_dn_per_e,
                          interpolator="gaussian", pedestal_dn=0.0):
    """Predicted standard deviation (frames) of the sub-frame positions `refine_subframe`
    gave, from each peak's position, amplitude and width (broadcast together; NaN
    position: no peak, NaN out).

    Each of the three samples has the noise of the capture (`noise_dn`, filtered DN,
    measured where no line is) plus the shot noise of its own light above the
    background, ``var = noise_dn^2 + gain_dn_per_e * (y + pedestal_dn)`` (DN^2; the
    gain is the sensor's DN per electron). `pedestal_dn` (broadcast with the peaks; 0
    where unknown) is the light under the peak beyond the level `noise_dn` was measured
    at: the backscatter and forward-scatter glow the filter subtracted, whose shot noise
    it cannot subtract (in turbid water it is several times the line's own light at the
    detection limit). Linear error propagation through the interpolator at the peak's
    sub-frame phase d (its position less the nearest frame), with the samples its model
    implies, over t = -1, 0, 1:

    * gaussian: ``y_t = A exp(-(t - d)^2 / (2 w^2))``; d = (l_-1 - l_1) / (2 D) on log
      samples, D = -1 / w^2, so dd/dl_t = (1/2 - d, 2 d, -1/2 - d) / D;
    * parabolic: the parabola of vertex (d, A) and curvature -2k, with
      ``k = b / (2 w^2)``, ``b = A / (1 + d^2 / (2 w^2))``; dd/dy_t = (1/2 - d, 2 d,
      -1/2 - d) / (-2 k);
    * centroid: d = (y_1 - y_-1) / S, S the sum of the three, on the Gaussian samples
      whose flanks are the parabola's (`width` is the parabola's for this one); dd/dy_t
      = (-1 - d, -d, 1 - d) / S.

    A sigma above POSITION_SIGMA_MAX (the sample frame alone), or none (a width or an
    amplitude the model cannot use), is POSITION_SIGMA_MAX: where a model flank is far
    below the noise the linearisation breaks down and gave several frames.

    Checked by Monte Carlo against `refine_subframe` on the three samples around the
    largest of five, as `scan` takes them (tests/test_peaks.py): errors over predictions
    have a standard deviation within 15 % of 1 at widths 0.6-0.9 frames and a peak 25-400x
    the noise, in each half of the phase. Outside that (a Gaussian width under 0.5, where
    the flanks vanish; weak and wide peaks; the centroid off-centre, which is biased) the
    prediction is rougher. Without the shot noise it was 3-10x low on the demo rig's
    peaks (a 12-bit camera with a 10,500 e- well: 0.39 DN per electron, so a 100 DN peak
    has a shot noise of 6 DN against 1.2 DN of read noise).
    """
    if interpolator not in INTERPOLATORS:
        raise ValueError(f"`interpolator` must be one of {', '.join(INTERPOLATORS)}, "
                         f"got {interpolator!r}")
    pos, a, w, ped = np.broadcast_arrays(np.asarray(position, np.float32),
                                         np.asarray(amplitude, np.float32),
                                         np.asarray(width, np.float32),
                                         np.asarray(pedestal_dn, np.float32))
    shape = pos.shape
    out = np.empty(pos.size, np.float32)
    flat = [np.ascontiguousarray(v).reshape(-1) for v in (pos, a, w, ped)]
    _position_sigma(*flat, float(noise_dn) ** 2, max(float(gain_dn_per_e), 0.0),
                    INTERPOLATORS.index(interpolator), out)
    return out.reshape(shape)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _position_sigma(pos, amp, width, ped, n2, g, mode, out):
    """Elementwise `position_sigma_frames`; mode: the index in INTERPOLATORS."""
    for i in nb.prange(pos.shape[0]):
        p = np.float64(pos[i])
        if not (p == p):
            out[i] = np.nan
            continue
        a, w = np.float64(amp[i]), np.float64(width[i])
        e = np.float64(ped[i])
        if not e > 0.0:  # NaN (not measured) or below the noise's own level
            e = 0.0
        d = min(max(p - np.rint(p), -0.5), 0.5)  # the phase within the sample frame
        s2 = w * w  # the Gaussian's variance (frames^2) the samples follow
        if mode == 2:  # centroid: `width` is the parabola's, r = 1 - 1 / (2 w^2)
            r = 1.0 - 0.5 / (w * w)
            s2 = -0.5 / math.log(r) if 0.0 < r < 1.0 else np.nan
        k = a / (1.0 + d * d / (2.0 * s2)) / (2.0 * s2)  # the parabola's curvature / -2
        y = np.empty(3)
        for j in range(3):
            if mode == 1:  # parabolic
                y[j] = a - k * (j - 1.0 - d) ** 2
            else:
                y[j] = a * math.exp(-(j - 1.0 - d) ** 2 / (2.0 * s2))
        var = 0.0
        total = y[0] + y[1] + y[2]
        dc = (y[2] - y[0]) / total  # the centroid's own reading of the phase
        for j in range(3):
            if mode == 0:  # gaussian: dd/dl_t x dl_t/dy_t, D = -1 / w^2
                grad = (0.5 - d, 2.0 * d, -0.5 - d)[j] * -s2 / y[j]
            elif mode == 1:
                grad = (0.5 - d, 2.0 * d, -0.5 - d)[j] / (-2.0 * k)
            else:
                grad = (-1.0 - dc, -dc, 1.0 - dc)[j] / total
            var += grad * grad * (n2 + g * (max(y[j], 0.0) + e))
        sd = math.sqrt(var)
        if not (a > 0.0 and sd <= POSITION_SIGMA_MAX):  # NaN included
            sd = POSITION_SIGMA_MAX
        out[i] = sd


# --------------------------------------------------------------------------- checks

#: a peak's sub-frame position this close to its sample frame is "at a whole frame"; an
#: even spread of the true positions puts 2 x WHOLE_FRAME_REACH (20 %) of them there
WHOLE_FRAME_REACH = 0.1


def whole_frame_share(position, frame, amplitude, min_amplitude):
    """(share, count) of the peaks at least `min_amplitude` high (count) whose sub-frame
    position lies within WHOLE_FRAME_REACH of their sample frame (share; NaN for none).
    About 0.2 where the sweep resolves the line between frames; far more where the line
    is too narrow in frames for the three samples to place it (its flanks are lost in the
    noise, and the fit returns the sample frame): depths then come in whole-frame steps."""
    pos, fr, a = (np.asarray(x) for x in (position, frame, amplitude))
    with np.errstate(invalid="ignore"):
        bright = (fr >= 0) & (a >= min_amplitude) & np.isfinite(pos)
    n = int(bright.sum())
    if not n:
        return float("nan"), 0
    return float((np.abs(pos[bright] - fr[bright]) < WHOLE_FRAME_REACH).mean()), n


# --------------------------------------------------------------------------- noise


def estimate_noise(sample_blocks, design: HighPassDesign, *, exclude_lines=False):
    """Robust noise (DN, sigma) of the filtered signal: 1.4826 x MAD over samples.

    `sample_blocks` is an iterable of (frames, rows, cols) arrays taken from the capture;
    each is filtered (`highpass_block`, the compiled twin of
    `core.highpass.highpass_reference`) and only frames with a complete ring are used.

    With `exclude_lines`, pixels whose block holds a line are left out: their ring mean
    contains the line, which pushes the frames around it down by a fraction of its
    height. A pixel holds a line if its filtered maximum stands LINE_SIGMA x sigma_d
    above its median, sigma_d the noise of the raw frame-to-frame differences of the
    quietest pixels (which the line's shadow in the ring does not reach; coarse for
    integer data, enough to find lines). `scan` asks for it on cyclic (multi-line)
    sweeps, which cover one spacing and so are short: most pixels are lit in every block
    and the plain MAD comes out 2-3x too high. On long sweeps few are,
    the plain MAD is 5-9 % high (demo rig), and that margin is kept: with the exact
    figure the 6-sigma threshold admits the faint halo just outside bright edges, which
    both cameras see alike (cross-check FPR at NTU 0.3 on the demo: 0.006 -> 0.04 %).

    For integer data the result is at least QUANTIZATION_SIGMA (1 / sqrt(12) DN, the
    rounding error of one count): an 8-bit camera's dark pixels hold one value in every
    frame, so their MAD, and the median over the image, is 0.
    """
    h = design.half_window
    r = design.rows_half
    raw_blocks = [np.asarray(b) for b in sample_blocks]
    raw_blocks = [b for b in raw_blocks if b.shape[0] > 2 * h]
    if not raw_blocks:
        raise ValueError("no block long enough to measure the noise")
    # integer data cannot be known to better than its step: where the noise is below it
    # (an 8-bit camera's dark frames are one constant value) the MAD is 0, and a
    # threshold from it would take every change of one count for a peak
    floor = QUANTIZATION_SIGMA if raw_blocks[0].dtype.kind in "ui" else 0.0
    return max(floor, _noise_of(raw_blocks, design, h, r, exclude_lines))


def _noise_of(raw_blocks, design, h, r, exclude_lines):
    def filtered(block):
        y = highpass_block(block, design).astype(np.float32)  # float32: a faster median
        return y[:, r:-r] if r and y.shape[1] > 2 * r else y

    ys = [filtered(b) for b in raw_blocks]
    plain = _mad_sigma(np.concatenate([y[h:-h].ravel() for y in ys]))
    if not exclude_lines:
        return plain
    # sigma_d: the frame-to-frame noise of the quietest pixels (a low quantile over pixels
    # of each pixel's median |difference|), so that lit pixels, however many, cannot raise it
    per_pixel = np.concatenate([np.median(np.abs(np.diff(b.astype(np.float32), axis=0)),
                                          axis=0).ravel() for b in raw_blocks])
    sigma_d = max(float(np.quantile(per_pixel, QUIET_QUANTILE)) / 0.6745 / math.sqrt(2.0),
                  0.5)
    quiet, total = [], 0
    for y in ys:
        core = y[h:-h]
        lit = (y.max(axis=0) - np.median(core, axis=0)) > LINE_SIGMA * sigma_d
        quiet.append(core[:, ~lit].ravel())
        total += core.size
    v = np.concatenate(quiet)
    if v.size < QUIET_QUANTILE * total:  # lines nearly everywhere: too high, but safe
        return plain
    return _mad_sigma(v)


def _mad_sigma(v):
    if v.size > NOISE_SAMPLES:  # a fixed stride: the MAD of 2^20 samples is good to 0.1 %
        v = v[::v.size // NOISE_SAMPLES]
    med = np.median(v)
    return max(1.4826 * float(np.median(np.abs(v - med))), 1e-6)


def highpass_block(cube, design: HighPassDesign):
    """`core.highpass.highpass_reference` compiled (float64, same truncation at the
    borders), for the small sample blocks of the noise estimate."""
    x = np.ascontiguousarray(cube)
    if x.ndim != 3:
        raise ValueError(f"`cube` must be (frames, rows, cols), got shape {x.shape}")
    if x.dtype.kind not in "ui" or x.dtype.itemsize > 2:
        x = x.astype(np.float64)
    return _highpass_block(x, design.guard, design.half_window, design.rows_half,
                           design.cols_guard, design.cols_half)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _highpass_block(x, guard, half, rows_half, cols_guard, cols_half):
    n, h, w = x.shape
    u = np.empty((n, h, w), np.float64)
    for m in nb.prange(h):
        ct = np.zeros((n + 1, w), np.float64)  # prefix sums over frames of the row sums
        m0 = max(0, m - rows_half)
        m1 = min(h - 1, m + rows_half)
        nr = m1 - m0 + 1
        for p in range(n):
            for j in range(w):
                ct[p + 1, j] = ct[p, j]
            for mm in range(m0, m1 + 1):
                for j in range(w):
                    ct[p + 1, j] += x[p, mm, j]
        for p in range(n):
            a = max(0, p - half)
            b = min(n, p + half + 1)
            ai = max(0, p - guard)
            bi = min(n, p + guard + 1)
            inv = 1.0 / (((b - a) - (bi - ai)) * nr)
            for j in range(w):
                ring = (ct[b, j] - ct[a, j]) - (ct[bi, j] - ct[ai, j])
                u[p, m, j] = x[p, m, j] - ring * inv
    if cols_half == 0:
        return u
    y = np.empty((n, h, w), np.float64)
    for p in nb.prange(n):
        cp = np.zeros(w + 1, np.float64)
        for m in range(h):
            for j in range(w):
                cp[j + 1] = cp[j] + max(u[p, m, j], 0.0)
            for j in range(w):
                a = max(0, j - cols_half)
                b = min(w, j + cols_half + 1)
                ai = max(0, j - cols_guard)
                bi = min(w, j + cols_guard + 1)
                cnt = (b - a) - (bi - ai)
                ring = (cp[b] - cp[a]) - (cp[bi] - cp[ai])
                y[p, m, j] = u[p, m, j] - ring / cnt
    return y


# --------------------------------------------------------------------------- kernel


#: values kept per candidate while streaming: its three filtered samples and its pedestal
SLOTS = 4
BAND = 8  # image rows per work item: the band's ring of frames and state stay in L2
CHUNK = 32  # columns per lazily evaluated row-ring chunk
PREFETCH_FRAMES = 2  # the ring's entering frame is fetched this many frames ahead


@nb.njit(cache=True, inline="always")
def _parabolic_height(a, b, c):
    den = a - 2.0 * b + c
    if den < 0.0:
        d = 0.5 * (a - c) / den
        if d > 1.0:
            d = 1.0
        elif d < -1.0:
            d = -1.0
        return b - 0.25 * (a - c) * d
    return b


@nb.njit(cache=True, inline="always")
def _insert(top_f, top_s, m, n, f, a, b, c, e):
    """Insert a committed peak (samples a, b, c; pedestal e) into the pixel's
    amplitude-ordered top-K."""
    k_n = top_f.shape[0]
    amp = _parabolic_height(a, b, c)
    j = k_n
    while j > 0:
        if top_f[j - 1, m, n] < 0:
            j -= 1
            continue
        other = _parabolic_height(top_s[j - 1, m, n, 0], top_s[j - 1, m, n, 1],
                                  top_s[j - 1, m, n, 2])
        if other >= amp:
            break
        j -= 1
    if j >= k_n:
        return
    for i in range(k_n - 1, j, -1):
        top_f[i, m, n] = top_f[i - 1, m, n]
        for t in range(SLOTS):
            top_s[i, m, n, t] = top_s[i - 1, m, n, t]
    top_f[j, m, n] = f
    top_s[j, m, n, 0] = a
    top_s[j, m, n, 1] = b
    top_s[j, m, n, 2] = c
    top_s[j, m, n, 3] = e


@nb.njit(cache=True, inline="always")
def _candidate(m, n, f, guard, a, b, c, e, pend_f, pend_s, top_f, top_s, keep_lo, keep_hi):
    """A local maximum y[f-1] = a < y[f] = b >= y[f+1] = c above the threshold, on a
    pedestal e (the raw level less b); a merged peak is kept only if its frame lies in
    [keep_lo, keep_hi)."""
    pf = pend_f[m, n]
    if pf >= 0 and f - pf <= guard:
        if _parabolic_height(a, b, c) > _parabolic_height(
                pend_s[m, n, 0], pend_s[m, n, 1], pend_s[m, n, 2]):
            pend_f[m, n] = f
            pend_s[m, n, 0] = a
            pend_s[m, n, 1] = b
            pend_s[m, n, 2] = c
            pend_s[m, n, 3] = e
    else:
        if pf >= keep_lo and pf < keep_hi:
            _insert(top_f, top_s, m, n, pf, pend_s[m, n, 0], pend_s[m, n, 1],
                    pend_s[m, n, 2], pend_s[m, n, 3])
        pend_f[m, n] = f
        pend_s[m, n, 0] = a
        pend_s[m, n, 1] = b
        pend_s[m, n, 2] = c
        pend_s[m, n, 3] = e


@nb.njit(cache=True, inline="always")
def _y_at(uring, sl, m, n, w, g, half):
    """The row ring's output at column n of row m in slot sl: u there less the mean of the
    positive u at the columns g < |n' - n| <= half inside the row (as
    `core.highpass.highpass_reference`), for one pixel: the local-maximum pass asks for it
    only where u is above the threshold, a few columns of the line a row and frame."""
    u = uring[sl, m, n]
    if half == 0:
        return u
    acc = np.float32(0)
    cnt = 0
    for k in range(g + 1, half + 1):
        if n - k >= 0:
            acc += max(uring[sl, m, n - k], np.float32(0))
            cnt += 1
        if n + k < w:
            acc += max(uring[sl, m, n + k], np.float32(0))
            cnt += 1
    return u - (acc / np.float32(cnt) if cnt > 0 else np.float32(0))


@nb.njit(cache=True, inline="always")
def _u_chunk(buf, ix, m, n0, n1, acc_all, inv, threshold, uring, sl):
    """u = x - ring mean for columns [n0, n1) of row m from the ring sums; returns whether
    any exceeds the threshold."""
    k = np.int32(0)
    for n in range(n0, n1):
        v = np.float32(buf[ix, m, n]) - np.float32(acc_all[m, n]) * inv
        uring[sl, m, n] = v
        k = np.int32(k | np.int32(v > threshold))
    return k


@nb.njit(cache=True)
def _ring_before(buf, buf_start, p, nframes, guard, half, rows_half, r0, r1, n0, n1,
                 acc_all):
    """acc_all[r0:r1, n0:n1] = the temporal ring sum of frame p - 1 (frames q with
    guard < |q - (p - 1)| <= half inside the sweep, rows within rows_half), so that the
    update at frame p completes the ring of p (frame -1 for p = 0: frames [guard, half))."""
    h = acc_all.shape[0]
    c = p - 1
    for m in range(r0, r1):
        for n in range(n0, n1):
            acc_all[m, n] = 0
        for q in range(max(0, c - half), min(nframes, c + half + 1)):
            if abs(q - c) <= guard:
                continue
            for mm in range(max(0, m - rows_half), min(h - 1, m + rows_half) + 1):
                for n in range(n0, n1):
                    acc_all[m, n] += np.int32(buf[q - buf_start, mm, n])


@nb.njit(cache=True, parallel=True, fastmath=True)
def _scan_block(buf, buf_start, p_begin, p_end, nframes, guard, half, rows_half, cols_guard,
                cols_half, threshold, twin, swin, dwin, acc_all, uring, umax, urng, pend_f,
                pend_s, top_f, top_s):
    """Filter frames [p_begin, p_end) and collect their peaks (one pass over the data).

    `buf` holds frames [buf_start, buf_start + len(buf)), which must include every frame
    the ring of those outputs touches. Per pixel the state is the running temporal ring
    sum `acc_all` (int32, exact), the temporally filtered frames u of the last three
    frames (`uring[p % 3]`) and, per chunk of CHUNK columns, whether u exceeds the
    threshold anywhere in it (`umax`).

    Work is per tile (BAND rows x CHUNK columns): a tile is filtered only in its frames
    `twin[band, chunk]` = [lo, hi), its local maxima are merged only in `swin` (which
    `PeakScanner` keeps inside `twin`, one frame in from each end, and inside the twin
    windows of the chunks the row ring reaches) and the merged peaks kept only in `dwin`
    (inside `swin`, `merge_reach(guard)` frames in). At p = lo the tile's ring sum of
    frame lo - 1 is summed afresh (`_ring_before`); from there every frame updates it by
    the frames entering and leaving the ring.

    The row ring can only lower a value (it subtracts a mean of positive parts), so a
    pixel can only hold a peak above the threshold at frame p where u[p] is above it. The
    row-ring output y is therefore evaluated lazily, per pixel (`_y_at`), at p - 1, p and
    p + 1 only where u[p] exceeds the threshold, found through the chunks of CHUNK columns
    whose u does (`umax`) between each row's first and last such (`urng`); every other
    sample costs only the temporal update. (The search is ~30 % of an ungated scan of a
    line sweep; y for whole chunks, through a cache of three frames' stamps, cost ~5 %
    more, measured in session 21.)
    Bands of BAND rows run in parallel; within a band the frames run in order and each
    frame's BAND rows one after the other, so every read of the capture is a contiguous
    run of BAND rows (hardware prefetch) and the band's ring of frames and state stay in
    L2: only the frame entering the ring comes from memory, and its lines are asked for
    PREFETCH_FRAMES frames ahead (`core.prefetch`: with the moving windows of a depth
    gate the hardware prefetchers do not follow the short runs a frame's read is cut in).
    """
    h, w = acc_all.shape
    nch = umax.shape[2]
    nbuf = buf.shape[0]
    nbands = (h + BAND - 1) // BAND
    for band in nb.prange(nbands):
        r0 = band * BAND
        r1 = min(h, r0 + BAND)
        # the span of chunks this frame filters and searches, found once for the band's
        # rows: a frame with none is skipped, and the rows skip the chunks outside it with
        # a test of the chunk index (loops over range(a_lo, a_hi) were not vectorised:
        # LLVM could no longer tell that the column index is not negative)
        for p in range(p_begin, p_end):  # frame-major: B rows of a frame are contiguous
            a_lo, a_hi = nch, 0
            for c in range(nch):
                if twin[band, c, 0] <= p and p < twin[band, c, 1]:
                    a_lo = min(a_lo, c)
                    a_hi = c + 1
            s_lo, s_hi = nch, 0
            if p >= 2:
                for c in range(nch):
                    if swin[band, c, 0] <= p - 1 and p - 1 < swin[band, c, 1]:
                        s_lo = min(s_lo, c)
                        s_hi = c + 1
            if a_hi <= a_lo and s_hi <= s_lo:
                continue
            ia = p + half - buf_start  # enters the outer window
            ib = p - half - 1 - buf_start  # leaves it
            ic = p + guard - buf_start  # enters the guard (leaves the ring)
            id_ = p - guard - 1 - buf_start  # leaves the guard (enters the ring)
            has_a = p + half < nframes
            has_b = p - half - 1 >= 0
            has_c = p + guard < nframes
            has_d = p - guard - 1 >= 0
            interior = rows_half == 0 and has_a and has_b and has_c and has_d
            cnt = ((min(nframes - 1, p + half) - max(0, p - half))
                   - (min(nframes - 1, p + guard) - max(0, p - guard)))
            ix = p - buf_start
            sl = p % 3
            for c in range(a_lo, a_hi):  # a tile's first frame: its ring sum at p - 1 afresh
                if twin[band, c, 0] == p and twin[band, c, 1] > p:
                    _ring_before(buf, buf_start, p, nframes, guard, half, rows_half, r0, r1,
                                 c * CHUNK, min(w, c * CHUNK + CHUNK), acc_all)
            for m in range(r0, r1):
                m0 = max(0, m - rows_half)
                m1 = min(h - 1, m + rows_half)
                inv = np.float32(1.0 / (cnt * (m1 - m0 + 1))) if cnt > 0 else np.float32(0)
                # plain indexing throughout: an array view costs two atomic refcounts; the
                # ring sum and the chunk's flag are cast back to int32 (numba widens int32
                # arithmetic, `|` included, to int64, which halves the vector lanes: with
                # the flag in int64 the loop ran 4 lanes wide, xmm, ~7 % slower)
                c_lo, c_hi = nch, 0  # the row's chunks with a u above the threshold
                if interior:
                    for c in range(nch):
                        if c < a_lo or c >= a_hi or p < twin[band, c, 0] or p >= twin[band, c, 1]:
                            continue
                        n0 = c * CHUNK
                        k = np.int32(0)
                        if ia + PREFETCH_FRAMES < nbuf:  # the chunk's row, a line or two
                            prefetch(buf, ia + PREFETCH_FRAMES, m, n0)
                            prefetch(buf, ia + PREFETCH_FRAMES, m, min(w, n0 + CHUNK) - 1)
                        if n0 + CHUNK <= w:  # fixed trip count: vectorised with the flag
                            for j in range(CHUNK):
                                n = n0 + j
                                s = np.int32(acc_all[m, n] + (
                                    (np.int32(buf[ia, m, n]) - np.int32(buf[ib, m, n]))
                                    - (np.int32(buf[ic, m, n]) - np.int32(buf[id_, m, n]))))
                                acc_all[m, n] = s
                                v = np.float32(buf[ix, m, n]) - np.float32(s) * inv
                                uring[sl, m, n] = v
                                k = np.int32(k | np.int32(v > threshold))
                        else:
                            for n in range(n0, w):
                                s = np.int32(acc_all[m, n] + (
                                    (np.int32(buf[ia, m, n]) - np.int32(buf[ib, m, n]))
                                    - (np.int32(buf[ic, m, n]) - np.int32(buf[id_, m, n]))))
                                acc_all[m, n] = s
                                v = np.float32(buf[ix, m, n]) - np.float32(s) * inv
                                uring[sl, m, n] = v
                                k = np.int32(k | np.int32(v > threshold))
                        umax[sl, m, c] = k
                        if k != 0:
                            c_lo = min(c_lo, c)
                            c_hi = c + 1
                    urng[sl, m, 0] = c_lo
                    urng[sl, m, 1] = c_hi
                    continue
                for c in range(nch):  # the sweep's ends, rows averaged along the line
                    if c < a_lo or c >= a_hi or p < twin[band, c, 0] or p >= twin[band, c, 1]:
                        continue
                    n0 = c * CHUNK
                    n1 = min(w, n0 + CHUNK)
                    for mm in range(m0, m1 + 1):
                        for n in range(n0, n1):
                            d = np.int32(0)
                            if has_a:
                                d += np.int32(buf[ia, mm, n])
                            if has_b:
                                d -= np.int32(buf[ib, mm, n])
                            if has_c:
                                d -= np.int32(buf[ic, mm, n])
                            if has_d:
                                d += np.int32(buf[id_, mm, n])
                            acc_all[m, n] += d
                    k = _u_chunk(buf, ix, m, n0, n1, acc_all, inv, threshold, uring, sl)
                    umax[sl, m, c] = k
                    if k != 0:
                        c_lo = min(c_lo, c)
                        c_hi = c + 1
                urng[sl, m, 0] = c_lo
                urng[sl, m, 1] = c_hi
            if s_hi <= s_lo:  # (p < 2 included)
                continue
            # local maxima at frame q = p - 1: y[q-1] < y[q] >= y[q+1], y[q] > thr (a
            # second pass over the band's rows: the temporal pass above stays a tight loop)
            q = p - 1
            t2 = (q - 1) % 3
            t1 = q % 3
            t0 = p % 3
            for m in range(r0, r1):
                # only the chunks from the row's first to its last with a u above the
                # threshold at q (the temporal pass kept them): a test of every chunk, a
                # row and frame, cost 15-25 % of the scan where nothing was there (the
                # 0 tells LLVM that the column index is not negative: vectorised loops)
                c_lo = max(0, s_lo, urng[t1, m, 0])
                c_hi = min(s_hi, urng[t1, m, 1])
                for c in range(c_lo, c_hi):
                    if q < swin[band, c, 0] or q >= swin[band, c, 1]:
                        continue  # outside the frames this tile's peaks are merged in
                    if umax[t1, m, c] == 0:
                        continue
                    n0 = c * CHUNK
                    for n in range(n0, min(w, n0 + CHUNK)):
                        if not uring[t1, m, n] > threshold:
                            continue  # (y <= u: no peak above the threshold here)
                        b = _y_at(uring, t1, m, n, w, cols_guard, cols_half)
                        if not b > threshold:
                            continue
                        a = _y_at(uring, t2, m, n, w, cols_guard, cols_half)
                        if not b > a:
                            continue
                        cc = _y_at(uring, t0, m, n, w, cols_guard, cols_half)
                        if b >= cc:
                            e = np.float32(buf[ix - 1, m, n]) - b  # the pedestal at q
                            _candidate(m, n, q, guard, a, b, cc, e, pend_f, pend_s, top_f,
                                       top_s, dwin[band, c, 0], dwin[band, c, 1])


@nb.njit(cache=True, parallel=True)
def _commit_pending(pend_f, pend_s, top_f, top_s, dwin):
    h, w = pend_f.shape
    for m in nb.prange(h):
        for n in range(w):
            f = pend_f[m, n]
            if f >= dwin[m // BAND, n // CHUNK, 0] and f < dwin[m // BAND, n // CHUNK, 1]:
                _insert(top_f, top_s, m, n, pend_f[m, n], pend_s[m, n, 0], pend_s[m, n, 1],
                        pend_s[m, n, 2], pend_s[m, n, 3])
                pend_f[m, n] = -1


# --------------------------------------------------------------------------- scanner


@dataclass(frozen=True)
class Peaks:
    """Up to K candidate peaks per pixel, strongest first (NaN where absent).

    position (K, H, W) float32 frames; amplitude (K, H, W) float32 filtered DN;
    width (K, H, W) float32 frames (Gaussian sigma); frame (K, H, W) int32 sample frame
    (-1 where absent); samples (K, H, W, 3) float32 filtered samples around it;
    pedestal (K, H, W) float32 the raw level under the peak (its sample at the peak frame
    less the filtered one, raw DN: the backscatter and glow the filter took away, whose
    shot noise the samples carry; None where not measured).
    `PeakScanner` lays position, amplitude and width out (H, W, K) in memory (their
    `np.moveaxis(a, 0, 2)` is contiguous): the per-pixel order every artifact stores.
    """

    position: np.ndarray
    amplitude: np.ndarray
    width: np.ndarray
    frame: np.ndarray
    samples: np.ndarray
    pedestal: np.ndarray | None = None

    @property
    def count(self) -> np.ndarray:
        return (self.frame >= 0).sum(axis=0).astype(np.uint8)


def _carve(specs):
    """Arrays of the given (shape, dtype) as views of one allocation (64-byte aligned)."""
    sizes = [int(np.prod(shape)) * np.dtype(dt).itemsize for shape, dt in specs]
    offs = np.cumsum([0] + [(z + 63) // 64 * 64 for z in sizes])
    raw = np.empty(int(offs[-1]) + 64, np.uint8)
    base = (-raw.ctypes.data) % 64
    return tuple(raw[base + int(o):base + int(o) + z].view(dt).reshape(shape)
                 for o, z, (shape, dt) in zip(offs, sizes, specs))


TILE = (BAND, CHUNK)  # image rows x columns of the scanner's unit of work


def tile_shape(shape):
    """(bands, chunks): the number of TILE tiles over an image of `shape` (H, W)."""
    h, w = (int(v) for v in shape)
    return (h + BAND - 1) // BAND, (w + CHUNK - 1) // CHUNK


def pixel_windows(windows, shape):
    """(lo, hi), each (H, W): per-tile frame windows (bands, chunks, 2) spread over the
    pixels of an image of `shape`."""
    h, w = (int(v) for v in shape)
    win = np.asarray(windows)
    spread = [np.repeat(np.repeat(win[..., i], BAND, 0), CHUNK, 1)[:h, :w] for i in (0, 1)]
    return spread[0], spread[1]


def merge_reach(guard):
    """(before, after): frames beyond a window's ends in which local maxima are still
    merged (maxima within `guard` frames of the pending one merge into it). After the
    window, `guard` frames are exact: a peak pending inside it can only absorb maxima
    that near. Before it, merging reaches in as in the full scan unless a chain of
    merges runs longer than 3 x guard + 1 frames (maxima every guard frames or closer on
    a broad hump); then a peak can differ at the window's first frames."""
    return 3 * int(guard) + 1, int(guard)


def _merge_windows(dwin, guard, lo, hi):
    """The frames each tile's local maxima are merged in: its window widened by
    `merge_reach(guard)`, inside [lo, hi) (the scanner's `detect`)."""
    before, after = merge_reach(guard)
    swin = np.empty_like(dwin)
    swin[..., 0] = np.maximum(dwin[..., 0] - before, lo)
    swin[..., 1] = np.minimum(dwin[..., 1] + after, hi)
    swin[dwin[..., 1] <= dwin[..., 0]] = 0
    return swin


def _filter_windows(dwin, reach, nframes):
    """The frames each tile must be filtered in: its detection window one frame wider on
    each side (a peak needs y at q - 1 and q + 1), hulled over the chunks within `reach`
    of it in its band (the row ring reads their u). Empty windows: (0, 0)."""
    empty = dwin[..., 1] <= dwin[..., 0]
    lo = np.where(empty, np.iinfo(np.int32).max, dwin[..., 0] - 1).astype(np.int64)
    hi = np.where(empty, -1, dwin[..., 1] + 1).astype(np.int64)
    tlo, thi = lo.copy(), hi.copy()
    for s in range(1, reach + 1):
        tlo[:, s:] = np.minimum(tlo[:, s:], lo[:, :-s])
        tlo[:, :-s] = np.minimum(tlo[:, :-s], lo[:, s:])
        thi[:, s:] = np.maximum(thi[:, s:], hi[:, :-s])
        thi[:, :-s] = np.maximum(thi[:, :-s], hi[:, s:])
    twin = np.stack([np.clip(tlo, 0, nframes), np.clip(thi, 0, nframes)], -1).astype(np.int32)
    twin[twin[..., 1] <= twin[..., 0]] = 0
    return twin


def compilations() -> int:
    """How many times the scanner's kernels were compiled in this process (numba's cache
    misses): a scan that compiled them is slow once, the first after installation."""
    kernels = (_scan_block, _commit_pending, _refine_and_order, _highpass_block)
    return sum(sum(k.stats.cache_misses.values()) for k in kernels)


class PeakScanner:
    """Streaming high-pass + top-K peak search for one camera.

    Feed frames in order with `feed(block, start)`: `block` holds frames
    [start, start + len(block)). Consecutive blocks overlap: each must begin at or before
    `next_start`, the first frame the filter still needs (`design.span` - 1 frames before
    the frames not yet fed). Overlapping views of a memory-mapped stack cost nothing.
    Then call `result()`. `detect` = (lo, hi) limits the peaks to frames [lo, hi); the
    frames outside only feed the filter (a cyclic sweep is scanned with copies of its
    other end before and after it).

    `windows` (optional, int (bands, chunks, 2) over the tiles of `tile_shape`) limits
    each tile of TILE pixels further to the frames [lo, hi) its peaks may be at (empty:
    lo >= hi), e.g. those whose projector column can triangulate inside the depth gate
    (`core.triangulation.frame_windows`). Local maxima are merged (the guard's
    non-maximum suppression) in the window widened by `merge_reach(guard)` frames, and
    the merged peaks kept inside it; the tile is filtered there, one frame wider on each
    side and widened to cover its neighbours' as far as the row ring reaches. Every
    filtered value is what the full scan computes, and so is every kept peak unless a
    chain of merges runs into the window from further back than `merge_reach`.

    >>> import numpy as np
    >>> from turbid3d_cli.core.highpass import HighPassDesign
    >>> t = np.arange(60)
    >>> trace = 100 + 400 * np.exp(-0.5 * ((t - 30.3) / 0.7) ** 2)
    >>> cube = np.broadcast_to(trace[:, None, None], (60, 4, 5)).astype(np.uint16)
    >>> s = PeakScanner((4, 5), 60, HighPassDesign(2, 10), peaks=2, threshold=50.0)
    >>> s.feed(cube, 0)
    >>> round(float(s.result().position[0, 1, 1]), 1)
    30.3
    """

    def __init__(self, shape, nframes, design: HighPassDesign, *, peaks=2, threshold,
                 interpolator="gaussian", detect=None, windows=None):
        if not 1 <= int(peaks) <= 4:
            raise ValueError(f"`peaks` must be 1..4, got {peaks}")
        if not threshold > 0:
            raise ValueError(f"`threshold` must be positive, got {threshold}")
        if interpolator not in INTERPOLATORS:
            raise ValueError(f"`interpolator` must be one of {', '.join(INTERPOLATORS)}")
        if int(nframes) < 3:
            raise ValueError(f"`nframes` must be at least 3, got {nframes}")
        h, w = (int(v) for v in shape)
        self.shape = (h, w)
        self.nframes = int(nframes)
        self.design = design
        self.threshold = float(threshold)
        self.interpolator = interpolator
        lo, hi = (0, self.nframes) if detect is None else (int(detect[0]), int(detect[1]))
        if not 0 <= lo < hi <= self.nframes:
            raise ValueError(f"`detect` must be a frame range inside [0, {self.nframes}), "
                             f"got {detect}")
        self.detect = (lo, hi)
        k = int(peaks)
        nbands, nch = tile_shape((h, w))
        dwin = np.empty((nbands, nch, 2), np.int32)
        if windows is None:
            dwin[..., 0], dwin[..., 1] = lo, hi
        else:
            win = np.asarray(windows)
            if win.shape != dwin.shape:
                raise ValueError(f"`windows` must be {dwin.shape} (tiles of {TILE} pixels), "
                                 f"got {win.shape}")
            dwin[..., 0] = np.clip(win[..., 0], lo, hi)
            dwin[..., 1] = np.clip(win[..., 1], lo, hi)
            dwin[dwin[..., 1] <= dwin[..., 0]] = 0
        self._dwin = dwin
        self._swin = _merge_windows(dwin, design.guard, lo, hi)
        self._twin = (_filter_windows(self._swin, -(-design.cols_half // CHUNK),
                                      self.nframes)
                      if windows is not None else np.array([0, self.nframes], np.int32)
                      * np.ones((nbands, nch, 1), np.int32))
        #: the share of the (pixel, frame) samples the filter computes
        self.filtered_fraction = float((self._twin[..., 1] - self._twin[..., 0]).sum()
                                       / (nbands * nch * self.nframes))
        # one allocation for the filter's state and one for the peaks' (large blocks are
        # mapped and unmapped whole: freeing them returns the memory to the system)
        self._filt = _carve([((h, w), np.int32),  # running temporal ring sum
                             ((3, h, w), np.float32),  # u of the last three frames
                             ((3, h, nch), np.int32),  # any u > threshold, per chunk
                             ((3, h, 2), np.int32)])  # per row: [first, last + 1) such chunk
        self._filt[3][...] = 0  # (no chunk: an empty range)
        self._pend = _carve([((h, w), np.int32), ((h, w, SLOTS), np.float32)])
        self._pend[0][...] = -1
        self._top = _carve([((k, h, w), np.int32), ((k, h, w, SLOTS), np.float32)])
        self._top[0][...] = -1
        self._next = 0  # next output frame
        self._fed = 0  # frames received
        self._result = None
        self._state_bytes = int(sum(a.nbytes for a in self._filt + self._pend + self._top))

    @property
    def state_bytes(self) -> int:
        """Bytes of per-pixel state while streaming (independent of the frame count)."""
        return self._state_bytes

    @property
    def next_start(self) -> int:
        """The earliest frame the next block must contain."""
        return max(0, self._next - self.design.half_window - 1)

    @property
    def done(self) -> bool:
        return self._fed == self.nframes

    def feed(self, block, start):
        block = np.asarray(block)
        if block.ndim != 3 or block.shape[1:] != self.shape:
            raise ValueError(f"`block` must be (frames, {self.shape[0]}, {self.shape[1]}), "
                             f"got {block.shape}")
        if not (block.dtype == np.uint16 or block.dtype == np.uint8):
            block = block.astype(np.uint16)
        if not (block.flags.c_contiguous or block[0].flags.c_contiguous):
            block = np.ascontiguousarray(block)
        stop = start + block.shape[0]
        if start > self.next_start or start > self._fed:
            raise ValueError(f"block starts at frame {start}, but the filter still needs "
                             f"frame {min(self.next_start, self._fed)}")
        if stop > self.nframes:
            raise ValueError(f"more frames than the {self.nframes} announced")
        if stop <= self._fed:
            return
        d = self.design
        last = stop == self.nframes
        p_end = self.nframes if last else stop - d.half_window
        if p_end <= self._next:  # not enough new frames yet: the caller must send more
            raise ValueError(f"block [{start}, {stop}) is too short to advance the filter "
                             f"(needs frames up to {self._next + d.half_window})")
        _scan_block(block, start, self._next, p_end, self.nframes, d.guard, d.half_window,
                    d.rows_half, d.cols_guard, d.cols_half, np.float32(self.threshold),
                    self._twin, self._swin, self._dwin, *self._filt, *self._pend,
                    *self._top)
        self._next = p_end
        self._fed = stop
        if last:
            _commit_pending(*self._pend, *self._top, self._dwin)
            self._filt = self._pend = ()  # the filter's state is no longer needed

    def result(self) -> Peaks:
        if self._fed != self.nframes:
            raise ValueError(f"got {self._fed} of {self.nframes} frames")
        if self._result is not None:
            return self._result
        frame, samples = self._top  # refined and re-ordered in place (no copies)
        k_n, h, w = frame.shape  # laid out (H, W, K) in memory, as every artifact stores
        pos, amp, wid = (np.moveaxis(a, 2, 0) for a in _carve([((h, w, k_n), np.float32)] * 3))
        # refine, then re-order by the refined amplitude (the stream ordered by the
        # parabola's height); samples are NaN where there is no peak
        _refine_and_order(frame, samples, INTERPOLATORS.index(self.interpolator), pos, amp,
                          wid)
        self._top = ()
        self._result = Peaks(position=pos, amplitude=amp, width=wid, frame=frame,
                             samples=samples[..., :3], pedestal=samples[..., 3])
        return self._result


@nb.njit(cache=True, inline="always", error_model="numpy")
def _clip1(d):
    if d > 1.0:
        return np.float32(1.0)
    if d < -1.0:
        return np.float32(-1.0)
    return d


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _refine_and_order(frame, samples, mode, pos, amp, wid):
    """`refine_subframe` per candidate (float32, same formulas), then a stable sort of
    each pixel's candidates by decreasing refined amplitude (absent ones last)."""
    k_n, h, w = frame.shape
    nan = np.float32(np.nan)
    for m in nb.prange(h):
        for n in range(w):
            for k in range(k_n):
                f = frame[k, m, n]
                if f < 0:
                    pos[k, m, n] = nan
                    amp[k, m, n] = nan
                    wid[k, m, n] = nan
                    samples[k, m, n, 0] = nan
                    samples[k, m, n, 1] = nan
                    samples[k, m, n, 2] = nan
                    samples[k, m, n, 3] = nan
                    continue
                a = samples[k, m, n, 0]
                b = samples[k, m, n, 1]
                c = samples[k, m, n, 2]
                den = a - np.float32(2) * b + c
                dp = _clip1(np.float32(0.5) * (a - c) / den)
                ap = b - np.float32(0.25) * (a - c) * dp
                wp = np.sqrt(-b / den)
                if mode == 1:
                    d, am, wd = dp, ap, wp
                elif mode == 0:
                    d, am, wd = dp, ap, wp
                    if a > 0 and c > 0 and b > 0:
                        la = np.log(a)
                        lb = np.log(b)
                        lc = np.log(c)
                        dl = la - np.float32(2) * lb + lc
                        if dl < 0:
                            d = _clip1(np.float32(0.5) * (la - lc) / dl)
                            am = np.exp(lb - np.float32(0.25) * (la - lc) * d)
                            wd = np.sqrt(np.float32(-1) / dl)
                else:
                    a0 = max(a, np.float32(0))
                    c0 = max(c, np.float32(0))
                    d = (c0 - a0) / (a0 + b + c0)
                    am, wd = b, wp
                pos[k, m, n] = np.float32(np.float64(f) + np.float64(d))
                amp[k, m, n] = am
                wid[k, m, n] = wd
            # stable insertion sort by decreasing amplitude, NaN (absent) last
            for i in range(1, k_n):
                j = i
                while j > 0:
                    ai = amp[j, m, n]
                    aj = amp[j - 1, m, n]
                    ki = -np.inf if np.isnan(ai) else ai
                    kj = -np.inf if np.isnan(aj) else aj
                    if not ki > kj:
                        break
                    t = pos[j, m, n]
                    pos[j, m, n] = pos[j - 1, m, n]
                    pos[j - 1, m, n] = t
                    t = amp[j, m, n]
                    amp[j, m, n] = amp[j - 1, m, n]
                    amp[j - 1, m, n] = t
                    t = wid[j, m, n]
                    wid[j, m, n] = wid[j - 1, m, n]
                    wid[j - 1, m, n] = t
                    tf = frame[j, m, n]
                    frame[j, m, n] = frame[j - 1, m, n]
                    frame[j - 1, m, n] = tf
                    for t3 in range(SLOTS):
                        ts = samples[j, m, n, t3]
                        samples[j, m, n, t3] = samples[j - 1, m, n, t3]
                        samples[j - 1, m, n, t3] = ts
                    j -= 1


def scan_reference(cube, design: HighPassDesign, *, peaks=2, threshold,
                   interpolator="gaussian", windows=None) -> Peaks:
    """The straightforward version of `PeakScanner` (tests and documentation).

    The whole cube is filtered in memory by `core.highpass.highpass_reference` (float64),
    then, per pixel and in frame order: local maxima ``y[q-1] < y[q] >= y[q+1]`` above
    the threshold (and, with `windows` as in `PeakScanner`, within `merge_reach` of its
    tile's window; merged peaks are kept inside the window); maxima within
    `design.guard` frames of the pending one are merged into the one with the larger
    parabolic height; the K largest (by that height, earlier
    first on ties) are kept, refined by `refine_subframe` and ordered by the refined
    amplitude. Memory grows with the cube: use it on small cubes only.
    """
    from .highpass import highpass_reference

    y = highpass_reference(cube, design)
    n, h, w = y.shape
    k_n = int(peaks)

    def height(a, b, c):
        den = a - 2 * b + c
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.clip(0.5 * (a - c) / den, -1.0, 1.0)
        return np.where(den < 0, b - 0.25 * (a - c) * d, b)

    lo, hi = np.zeros((h, w), int), np.full((h, w), n)  # where merged peaks are kept
    slo, shi = lo, hi  # where local maxima are merged
    if windows is not None:
        lo, hi = pixel_windows(windows, (h, w))
        before, after = merge_reach(design.guard)
        slo, shi = np.maximum(lo - before, 0), np.minimum(hi + after, n)
    pend_f = np.full((h, w), -1)
    pend_s = np.zeros((h, w, SLOTS))  # a, b, c and the pedestal (raw less b)
    out = []  # committed peaks: (pixel, frame, a, b, c, pedestal), chronological per pixel
    x = np.asarray(cube)

    def commit(mask):
        idx = np.flatnonzero(mask & (pend_f >= lo) & (pend_f < hi))
        out.append((idx, pend_f.ravel()[idx], pend_s.reshape(-1, SLOTS)[idx].copy()))

    for q in range(1, n - 1):
        a, b, c = y[q - 1], y[q], y[q + 1]
        cand = (b > threshold) & (b > a) & (b >= c) & (q >= slo) & (q < shi)
        merge = cand & (pend_f >= 0) & (q - pend_f <= design.guard)
        better = merge & (height(a, b, c) > height(*np.moveaxis(pend_s[..., :3], -1, 0)))
        fresh = cand & ~merge
        commit(fresh & (pend_f >= 0))
        take = better | fresh
        pend_f[take] = q
        pend_s[take] = np.stack([a, b, c, x[q] - b], axis=-1)[take]
    commit(pend_f >= 0)
    pix = np.concatenate([o[0] for o in out])
    frm = np.concatenate([o[1] for o in out])
    smp = np.concatenate([o[2] for o in out])
    order = np.arange(len(pix))
    hgt = height(smp[:, 0], smp[:, 1], smp[:, 2])
    srt = np.lexsort((order, -hgt, pix))  # per pixel: height descending, then time
    pix, frm, smp = pix[srt], frm[srt], smp[srt]
    first = np.searchsorted(pix, pix)  # index of the pixel's first peak
    rank = np.arange(len(pix)) - first
    keep = rank < k_n
    frame = np.full((k_n, h * w), -1, np.int32)
    samples = np.zeros((k_n, h * w, SLOTS), np.float32)
    frame[rank[keep], pix[keep]] = frm[keep]
    samples[rank[keep], pix[keep]] = smp[keep]
    frame = frame.reshape(k_n, h, w)
    samples = samples.reshape(k_n, h, w, SLOTS)
    pos, amp, wid = refine_subframe(frame, samples[..., 0], samples[..., 1],
                                    samples[..., 2], interpolator=interpolator)
    key = np.where(np.isnan(amp), -np.inf, amp)
    o = np.argsort(-key, axis=0, kind="stable")
    pos, amp, wid, frame = (np.take_along_axis(v, o, axis=0) for v in (pos, amp, wid, frame))
    samples = np.take_along_axis(samples, o[..., None], axis=0)
    samples[frame < 0] = np.nan
    return Peaks(position=pos, amplitude=amp, width=wid, frame=frame,
                 samples=samples[..., :3], pedestal=samples[..., 3])


def block_plan(nframes, design: HighPassDesign, batch):
    """[(lo, hi)] frame ranges to feed a PeakScanner: each advances by about `batch`
    frames and overlaps the previous by the filter's history (design.span - 1 frames)."""
    batch = max(int(batch), 1)
    h = design.half_window
    plan = []
    nxt = 0  # next output frame
    while True:
        lo = max(0, nxt - h - 1)
        hi = min(nframes, nxt + batch + h)
        if nframes - hi <= h:  # too little left for another block: finish here
            hi = nframes
        plan.append((lo, hi))
        if hi == nframes:
            return plan
        nxt = hi - h


def scan_cube(cube, design: HighPassDesign, *, peaks=2, threshold, interpolator="gaussian",
              batch=64, windows=None):
    """Scan an in-memory (frames, H, W) cube, fed as overlapping views (no copies)."""
    cube = np.asarray(cube)
    s = PeakScanner(cube.shape[1:], cube.shape[0], design, peaks=peaks, threshold=threshold,
                    interpolator=interpolator, windows=windows)
    for lo, hi in block_plan(cube.shape[0], design, batch):
        s.feed(cube[lo:hi], lo)
    return s.result()


def column_ratio(f_projector_px, f_camera_px):
    """Projector columns one camera pixel covers at equal range (for the filter design)."""
    return float(f_projector_px) / float(f_camera_px) if f_camera_px > 0 else math.nan
