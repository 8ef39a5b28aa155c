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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .highpass import HighPassDesign

INTERPOLATORS = ("gaussian", "parabolic", "centroid")
NOISE_BANDS = 3  # row bands sampled by `estimate_noise`
NOISE_ROWS = 16


# --------------------------------------------------------------------------- refinement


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


# --------------------------------------------------------------------------- noise


def estimate_noise(sample_blocks, design: HighPassDesign):
    """Robust noise (DN, sigma) of the filtered signal: 1.4826 x MAD over samples.

    `sample_blocks` is an iterable of (frames, rows, cols) arrays taken from the capture;
    each is filtered with the reference filter and only frames with a complete ring are
    used. Peaks are sparse in (pixel, frame), so the median is that of the noise.
    """
    from .highpass import highpass_reference

    vals = []
    h = design.half_window
    for block in sample_blocks:
        if block.shape[0] <= 2 * h:
            continue
        y = highpass_reference(block, design)[h:-h]
        if design.rows_half:
            y = y[:, design.rows_half:-design.rows_half] if y.shape[1] > 2 * design.rows_half \
                else y
        vals.append(y.ravel())
    if not vals:
        raise ValueError("no block long enough to measure the noise")
    v = np.concatenate(vals)
    med = np.median(v)
    sigma = 1.4826 * float(np.median(np.abs(v - med)))
    return max(sigma, 1e-6)


# --------------------------------------------------------------------------- kernel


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
def _insert(top_f, top_a, top_b, top_c, m, n, f, a, b, c):
    """Insert a committed peak into the pixel's amplitude-ordered top-K."""
    k_n = top_f.shape[0]
    amp = _parabolic_height(a, b, c)
    j = k_n
    while j > 0:
        if top_f[j - 1, m, n] < 0:
            j -= 1
            continue
        other = _parabolic_height(top_a[j - 1, m, n], top_b[j - 1, m, n], top_c[j - 1, m, n])
        if other >= amp:
            break
        j -= 1
    if j >= k_n:
        return
    for i in range(k_n - 1, j, -1):
        top_f[i, m, n] = top_f[i - 1, m, n]
        top_a[i, m, n] = top_a[i - 1, m, n]
        top_b[i, m, n] = top_b[i - 1, m, n]
        top_c[i, m, n] = top_c[i - 1, m, n]
    top_f[j, m, n] = f
    top_a[j, m, n] = a
    top_b[j, m, n] = b
    top_c[j, m, n] = c


BAND = 16  # image rows per work item: 16 rows x ~22 frames of history stay in L2
CHUNK = 128  # columns per vectorised local-maximum test (a hit rescans only its chunk)


@nb.njit(cache=True, inline="always")
def _peaks_in_chunk(m, f, n0, n1, guard, threshold, y2, y1, yc, pend_f, pend_a, pend_b,
                    pend_c, top_f, top_a, top_b, top_c):
    """Scalar pass over columns [n0, n1) of row m, which hold a local maximum at frame f."""
    for n in range(n0, n1):
        b = y1[m, n]
        if b > threshold and b > y2[m, n] and b >= yc[m, n]:
            a = y2[m, n]
            c = yc[m, n]
            pf = pend_f[m, n]
            if pf >= 0 and f - pf <= guard:
                if _parabolic_height(a, b, c) > _parabolic_height(
                        pend_a[m, n], pend_b[m, n], pend_c[m, n]):
                    pend_f[m, n] = f
                    pend_a[m, n] = a
                    pend_b[m, n] = b
                    pend_c[m, n] = c
            else:
                if pf >= 0:
                    _insert(top_f, top_a, top_b, top_c, m, n, pf, pend_a[m, n],
                            pend_b[m, n], pend_c[m, n])
                pend_f[m, n] = f
                pend_a[m, n] = a
                pend_b[m, n] = b
                pend_c[m, n] = c


@nb.njit(cache=True, inline="always")
def _add_tap(buf, i, sign, m0, m1, w, acc):
    """acc[j] += sign * frame row sum; one loop per row (vectorised)."""
    for mm in range(m0, m1 + 1):
        r = buf[i, mm]
        for n in range(w):
            acc[n] += sign * np.float32(r[n])


@nb.njit(cache=True, inline="always")
def _spatial_ring(u, pre, w, g, half, out):
    """out[n] = u[n] - mean(max(u[n'], 0) : g < |n' - n| <= half, inside the row).

    On entry pre[0..w) holds max(u, 0); it is used as scratch.

    The ring is two runs of (half - g) samples. For the designed 8-sample runs their sums
    come from three vectorised doubling passes (s2, s4, s8); other lengths use prefix
    sums. Edge pixels, whose ring is cut by the image border, are done one by one.
    """
    run = half - g
    lo = half
    hi = w - half - 1
    if run == 8 and hi >= lo:
        # pre[n] <- sum of the 8 samples starting at n (n + 7 < w)
        for n in range(w - 1):
            pre[n] = pre[n] + pre[n + 1]
        for n in range(w - 3):
            pre[n] = pre[n] + pre[n + 2]
        for n in range(w - 7):
            pre[n] = pre[n] + pre[n + 4]
        inv = np.float32(1.0 / 16.0)
        for n in range(lo, hi + 1):
            out[n] = u[n] - (pre[n - half] + pre[n + g + 1]) * inv
    else:
        _prefix(pre, w)
        if hi >= lo:
            inv = np.float32(1.0 / (2 * run))
            for n in range(lo, hi + 1):
                ring = (pre[n + half + 1] - pre[n + g + 1]) + (pre[n - g] - pre[n - half])
                out[n] = u[n] - np.float32(ring) * inv
        else:
            lo = w
            hi = w - 1
    for n in range(0, min(lo, w)):
        _spatial_edge(u, w, g, half, out, n)
    for n in range(max(hi + 1, lo), w):
        _spatial_edge(u, w, g, half, out, n)


@nb.njit(cache=True, inline="always")
def _prefix(pre, w):
    """In place: pre[0..w) values -> pre[0..w] exclusive prefix sums (pre[0] = 0)."""
    acc = np.float32(0)
    for n in range(w):
        v = pre[n]
        pre[n] = acc
        acc += v
    pre[w] = acc


@nb.njit(cache=True, inline="always")
def _spatial_edge(u, w, g, half, out, n):
    """The row ring of a pixel near the border: sum what exists."""
    acc = np.float32(0)
    cnt = 0
    for k in range(max(0, n - half), min(w, n + half + 1)):
        if abs(k - n) > g:
            acc += max(u[k], np.float32(0))
            cnt += 1
    out[n] = u[n] - (acc / np.float32(cnt) if cnt > 0 else np.float32(0))


@nb.njit(cache=True, parallel=True, fastmath=True)
def _scan_block(buf, buf_start, p_begin, p_end, nframes, guard, half, rows_half, cols_guard,
                cols_half, threshold, ring, yring, pend_f, pend_a, pend_b, pend_c, top_f,
                top_a, top_b, top_c):
    """Filter frames [p_begin, p_end) and collect their peaks.

    `buf` holds frames [buf_start, buf_start + len(buf)), which must include every frame
    the ring of those outputs touches. `ring` is the running ring sum (outer window minus
    guard) per pixel, summed over rows m-rows_half..m+rows_half; `yring[p % 3]` holds the
    filtered frame p. The temporally filtered row of the current frame is then
    high-passed along the row (`_spatial_ring`). Bands of BAND rows run in parallel;
    within a band each row runs through all frames, so its state stays in L1.
    """
    h, w = ring.shape
    nbands = (h + BAND - 1) // BAND
    for band in nb.prange(nbands):
        r0 = band * BAND
        r1 = min(h, r0 + BAND)
        ub = np.zeros(w, np.float32)  # the temporally filtered row
        pre = np.zeros(w + 1, np.float32)  # scratch for the row ring
        for m in range(r0, r1):
            m0 = max(0, m - rows_half)
            m1 = min(h - 1, m + rows_half)
            acc = ring[m]
            for p in range(p_begin, p_end):
                ia = p + half - buf_start  # enters the outer window
                ib = p - half - 1 - buf_start  # leaves it
                ic = p + guard - buf_start  # enters the guard (leaves the ring)
                id_ = p - guard - 1 - buf_start  # leaves the guard (enters the ring)
                has_a = p + half < nframes
                has_b = p - half - 1 >= 0
                has_c = p + guard < nframes
                has_d = p - guard - 1 >= 0
                cnt = ((min(nframes - 1, p + half) - max(0, p - half))
                       - (min(nframes - 1, p + guard) - max(0, p - guard)))
                ix = p - buf_start
                yc = yring[p % 3]
                y1 = yring[(p + 2) % 3]
                y2 = yring[(p + 1) % 3]
                if has_a and has_b and has_c and has_d:
                    for mm in range(m0, m1 + 1):
                        ra = buf[ia, mm]
                        rb = buf[ib, mm]
                        rc = buf[ic, mm]
                        rd = buf[id_, mm]
                        for n in range(w):
                            acc[n] += ((np.float32(ra[n]) - np.float32(rb[n]))
                                       - (np.float32(rc[n]) - np.float32(rd[n])))
                else:
                    if has_a:
                        _add_tap(buf, ia, np.float32(1), m0, m1, w, acc)
                    if has_b:
                        _add_tap(buf, ib, np.float32(-1), m0, m1, w, acc)
                    if has_c:
                        _add_tap(buf, ic, np.float32(-1), m0, m1, w, acc)
                    if has_d:
                        _add_tap(buf, id_, np.float32(1), m0, m1, w, acc)
                inv = np.float32(1.0 / (cnt * (m1 - m0 + 1))) if cnt > 0 else np.float32(0)
                xr = buf[ix, m]
                ycm = yc[m]
                for n in range(w):
                    v = np.float32(xr[n]) - acc[n] * inv
                    ub[n] = v
                    pre[n] = max(v, np.float32(0))
                if cols_half > 0:
                    _spatial_ring(ub, pre, w, cols_guard, cols_half, ycm)
                else:
                    for n in range(w):
                        ycm[n] = ub[n]
                if p < 2:
                    continue
                y1m = y1[m]
                y2m = y2[m]
                for n0 in range(0, w, CHUNK):
                    n1 = min(w, n0 + CHUNK)
                    k = 0
                    for n in range(n0, n1):
                        b = y1m[n]
                        k += (b > threshold) & (b > y2m[n]) & (b >= ycm[n])
                    if k > 0:
                        _peaks_in_chunk(m, p - 1, n0, n1, guard, threshold, y2, y1, yc,
                                        pend_f, pend_a, pend_b, pend_c, top_f, top_a, top_b,
                                        top_c)


@nb.njit(cache=True)
def _init_ring(buf, nframes, guard, half, rows_half, ring):
    """Ring sum before frame 0: frames [guard, half) so that p = 0 completes it."""
    h, w = ring.shape
    ring[:, :] = 0
    for m in range(h):
        m0 = max(0, m - rows_half)
        m1 = min(h - 1, m + rows_half)
        for q in range(guard, min(half, nframes)):
            _add_tap(buf, q, np.float32(1), m0, m1, w, ring[m])


@nb.njit(cache=True, parallel=True)
def _commit_pending(pend_f, pend_a, pend_b, pend_c, top_f, top_a, top_b, top_c):
    h, w = pend_f.shape
    for m in nb.prange(h):
        for n in range(w):
            if pend_f[m, n] >= 0:
                _insert(top_f, top_a, top_b, top_c, m, n, pend_f[m, n], pend_a[m, n],
                        pend_b[m, n], pend_c[m, n])
                pend_f[m, n] = -1


# --------------------------------------------------------------------------- scanner


@dataclass(frozen=True)
class Peaks:
    """Up to K candidate peaks per pixel, strongest first (NaN where absent).

    position (K, H, W) float32 frames; amplitude (K, H, W) float32 filtered DN;
    width (K, H, W) float32 frames (Gaussian sigma); frame (K, H, W) int32 sample frame
    (-1 where absent); samples (K, H, W, 3) float32 filtered samples around it.
    """

    position: np.ndarray
    amplitude: np.ndarray
    width: np.ndarray
    frame: np.ndarray
    samples: np.ndarray

    @property
    def count(self) -> np.ndarray:
        return (self.frame >= 0).sum(axis=0).astype(np.uint8)


class PeakScanner:
    """Streaming high-pass + top-K peak search for one camera.

    Feed frames in order with `feed(block, start)`: `block` holds frames
    [start, start + len(block)). Consecutive blocks overlap: each must begin at or before
    `next_start`, the first frame the filter still needs (`design.span` - 1 frames before
    the frames not yet fed). Overlapping views of a memory-mapped stack cost nothing.
    Then call `result()`.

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
                 interpolator="gaussian"):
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
        k = int(peaks)
        self._ring = np.zeros((h, w), np.float32)
        self._yring = np.zeros((3, h, w), np.float32)
        self._pend = (np.full((h, w), -1, np.int32), np.zeros((h, w), np.float32),
                      np.zeros((h, w), np.float32), np.zeros((h, w), np.float32))
        self._top = (np.full((k, h, w), -1, np.int32), np.zeros((k, h, w), np.float32),
                     np.zeros((k, h, w), np.float32), np.zeros((k, h, w), np.float32))
        self._next = 0  # next output frame
        self._fed = 0  # frames received

    @property
    def state_bytes(self) -> int:
        """Bytes of per-pixel state while streaming (independent of the frame count)."""
        if self._ring is None:
            return self._state_bytes
        arrays = (self._ring, self._yring) + self._pend + self._top
        return int(sum(a.nbytes for a in arrays))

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
        if self._next == 0:
            _init_ring(block, self.nframes, d.guard, d.half_window, d.rows_half, self._ring)
        _scan_block(block, start, self._next, p_end, self.nframes, d.guard, d.half_window,
                    d.rows_half, d.cols_guard, d.cols_half, np.float32(self.threshold),
                    self._ring, self._yring,
                    *self._pend, *self._top)
        self._next = p_end
        self._fed = stop
        if last:
            _commit_pending(*self._pend, *self._top)
            self._state_bytes = self.state_bytes
            self._ring = self._yring = None  # the filter's state is no longer needed
            self._pend = ()

    def result(self) -> Peaks:
        if self._fed != self.nframes:
            raise ValueError(f"got {self._fed} of {self.nframes} frames")
        f, a, b, c = self._top
        pos, amp, wid = refine_subframe(f, a, b, c, interpolator=self.interpolator)
        samples = np.stack([a, b, c], axis=-1)
        frame = f.copy()
        if frame.shape[0] > 1:
            # re-order by the refined amplitude (the stream ordered by the parabola's height)
            key = np.where(np.isnan(amp), -np.inf, amp)
            order = np.argsort(-key, axis=0, kind="stable").astype(np.int8)
            pos, amp, wid, frame = (np.take_along_axis(v, order, axis=0)
                                    for v in (pos, amp, wid, frame))
            samples = np.take_along_axis(samples, order[..., None], axis=0)
        samples[frame < 0] = np.nan
        return Peaks(position=pos, amplitude=amp, width=wid, frame=frame, samples=samples)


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
              batch=64):
    """Scan an in-memory (frames, H, W) cube, fed as overlapping views (no copies)."""
    cube = np.asarray(cube)
    s = PeakScanner(cube.shape[1:], cube.shape[0], design, peaks=peaks, threshold=threshold,
                    interpolator=interpolator)
    for lo, hi in block_plan(cube.shape[0], design, batch):
        s.feed(cube[lo:hi], lo)
    return s.result()


def column_ratio(f_projector_px, f_camera_px):
    """Projector columns one camera pixel covers at equal range (for the filter design)."""
    return float(f_projector_px) / float(f_camera_px) if f_camera_px > 0 else math.nan
