"""Gray code decoding: camera pixel -> projector column and row (DESIGN §2).

The sequence is OpenCV GrayCodePattern's (models.Sequence 'graycode'): column bits MSB
first, each as (pattern, inverse), then row bits likewise, then all-white, all-black.

Every bit is decided by comparing the pattern frame P with its inverse I (bit = P > I),
which cancels the pixel's albedo and, for high-frequency bits, most of the global light.
What makes a pixel trustworthy is judged per pixel, against that pixel's own white (W)
and black (B) frames, not against one global constant:

- ``shadow``        W - B at or below `shadow_dn`: the projector does not reach the pixel;
- ``low_contrast``  a bit's |P - I| below max(`contrast_dn`, `contrast_rel` (W - B)):
                    the bit is decided by noise (dark or far surfaces, strong scatter);
- ``inconsistent``  a bit's lit frame is not above the midpoint (W + B) / 2, or its
                    unlit frame not below it: light that is not the projector's direct
                    light (pattern-dependent backscatter, interreflection) decided it;

A pixel that straddles a stripe edge sees both columns and has one weak bit: that bit
is exactly the one in which the two adjacent columns' Gray codes differ, so either
reading is within one projector pixel. Such a pixel stays valid (one weak bit per axis,
and only if flipping it moves the value by exactly one); any other weak bit, or two,
makes the pixel invalid.
- ``out_of_range``  the code decodes to a column or row outside the projector (possible
                    when the projector size is not a power of two);
- ``outlier``       (optional) the value disagrees with its valid 3x3 neighbours.

`robust=True` adds the direct/global classification of Nayar et al. and Moreno &
Taubin: direct (Ld) and global (Lg) light per pixel are estimated from the
highest-frequency pattern pairs, and a bit whose direct light does not dominate is only
accepted when its two frames fall clearly on either side of Ld and Lg.

Decoding streams one (pattern, inverse) pair at a time, so memory is a few full frames
whatever the bit count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models import Sequence

VALID = 0
SHADOW = 1
LOW_CONTRAST = 2
INCONSISTENT = 3
OUT_OF_RANGE = 4
OUTLIER = 5
REASONS = {VALID: "valid", SHADOW: "shadow", LOW_CONTRAST: "low_contrast",
           INCONSISTENT: "inconsistent", OUT_OF_RANGE: "out_of_range", OUTLIER: "outlier"}


@dataclass(frozen=True)
class DecodeParams:
    """Thresholds, in DN of the camera's own bit depth unless marked relative.

    shadow_dn:     W - B must exceed this for the pixel to count as lit.
    contrast_dn:   every bit's |P - I| must reach this ...
    contrast_rel:  ... and this fraction of the pixel's own W - B.
    consistency:   require the lit frame above and the unlit frame below (W + B) / 2.
    robust:        add the direct/global bit classification (Moreno & Taubin).
    robust_b:      the projector's black level as a fraction of white (Moreno's b).
    robust_m:      direct light below this (DN) leaves every bit uncertain (Moreno's m).
    robust_bits:   how many of the finest bits of each axis estimate direct/global light.
    outlier_px:    if > 0, flag a value more than this from the median of its valid 3x3
                   neighbours (in projector px); 0 turns the check off.
    edge_tolerant: keep pixels with one weak bit at that bit's stripe edge (error <= 1
                   projector px); False is OpenCV's rule (any weak bit invalidates).
    """

    shadow_dn: float = 4.0
    contrast_dn: float = 3.0
    contrast_rel: float = 0.15
    consistency: bool = True
    robust: bool = False
    robust_b: float = 0.3
    robust_m: float = 5.0
    robust_bits: int = 3
    outlier_px: float = 0.0
    edge_tolerant: bool = True

    @classmethod
    def for_bit_depth(cls, bit_depth: int, **overrides) -> "DecodeParams":
        """Defaults given at 8 bit (shadow 4, contrast 3 DN) scaled to `bit_depth` as the
        same fraction of full scale. OpenCV's thresholds (shadow 40, contrast 5) reject
        the black squares of a board, which carry half the pixels around every corner;
        the per-pixel relative and consistency tests make lower absolute floors safe."""
        scale = float(1 << max(0, bit_depth - 8)) if bit_depth >= 8 else 1.0
        base = dict(shadow_dn=4.0 * scale, contrast_dn=3.0 * scale, robust_m=5.0 * scale)
        base.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**base)


@dataclass
class DecodedMaps:
    """Per-camera-pixel decode result; all arrays (H, W).

    col, row: projector column / row (int32, -1 where invalid or not coded);
    valid:    bool; reason: uint8 code (REASONS); contrast: min over bits of |P - I| (DN);
    contrast_ratio: that minimum over (W - B); dynamic: W - B (DN);
    white, black: the all-white and all-black frames (as read).
    """

    col: np.ndarray
    row: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    contrast: np.ndarray
    contrast_ratio: np.ndarray
    dynamic: np.ndarray
    white: np.ndarray
    black: np.ndarray

    def reason_counts(self) -> dict:
        counts = np.bincount(self.reason.ravel(), minlength=len(REASONS))
        return {REASONS[k]: int(counts[k]) for k in REASONS}


def frame_roles(seq: Sequence):
    """[(axis, bit, pattern index, inverse index)], white index, black index."""
    if seq.kind != "graycode":
        raise ValueError(f"expected a graycode sequence, got {seq.kind!r}")
    pairs = []
    for axis, nbits, base in (("col", seq.column_bits, 0),
                              ("row", seq.row_bits, 2 * seq.column_bits)):
        for k in range(nbits):
            pairs.append((axis, k, base + 2 * k, base + 2 * k + 1))
    n = len(seq)
    return pairs, n - 2, n - 1


def decode_graycode(get_frame, seq: Sequence, params: DecodeParams = DecodeParams(), *,
                    progress=None) -> DecodedMaps:
    """Decode one camera's Gray code frames.

    Parameters
    ----------
    get_frame : callable(int) -> (H, W) array
        Frame `i` of the camera's stack in sequence order (any integer or float dtype).
    seq : Sequence
        The graycode sequence that was projected.
    params : DecodeParams
    progress : callable(iterable, length) -> iterable, optional
        Wraps the loop over bit pairs (a progress bar).
    """
    pairs, iw, ib = frame_roles(seq)
    white_raw = np.asarray(get_frame(iw))
    black_raw = np.asarray(get_frame(ib))
    if white_raw.ndim != 2 or white_raw.shape != black_raw.shape:
        raise ValueError(f"expected grey frames of one size, got {white_raw.shape} and "
                         f"{black_raw.shape}")
    W = white_raw.astype(np.float32)
    B = black_raw.astype(np.float32)
    dyn = W - B
    mid = 0.5 * (W + B)
    thr = np.maximum(np.float32(params.contrast_dn), np.float32(params.contrast_rel) * dyn)
    shape = W.shape
    codes = {"col": np.zeros(shape, np.int32), "row": np.zeros(shape, np.int32)}
    n_weak = {"col": np.zeros(shape, np.uint8), "row": np.zeros(shape, np.uint8)}
    weak_bit = {"col": np.zeros(shape, np.int8), "row": np.zeros(shape, np.int8)}
    min_contrast = np.full(shape, np.inf, np.float32)
    low = np.zeros(shape, bool)
    inconsistent = np.zeros(shape, bool)

    ld = lg = None
    if params.robust:
        ld, lg = _direct_global(get_frame, seq, pairs, params)

    loop = pairs if progress is None else progress(pairs, len(pairs))
    for axis, k, ip, ii in loop:
        P = np.asarray(get_frame(ip)).astype(np.float32)
        I = np.asarray(get_frame(ii)).astype(np.float32)
        bit = P > I
        diff = np.abs(P - I)
        np.minimum(min_contrast, diff, out=min_contrast)
        low_b = diff < thr
        weak = low_b.copy()
        if params.consistency:
            on = np.where(bit, P, I)
            off = np.where(bit, I, P)
            inc_b = (on <= mid) | (off >= mid)
            weak |= inc_b
            inconsistent |= inc_b & ~low_b
        if ld is not None:
            unc = ~_robust_certain(P, I, bit, ld, lg, params)
            weak |= unc
            inconsistent |= unc & ~low_b
        low |= low_b
        n_weak[axis] += weak
        weak_bit[axis][weak] = k
        c = codes[axis]
        c <<= 1
        c |= bit
    values = {}
    bad_bits = np.zeros(shape, bool)
    for axis, nbits in (("col", seq.column_bits), ("row", seq.row_bits)):
        if not nbits:
            values[axis] = np.zeros(shape, np.int32)
            continue
        v = _gray_to_binary(codes[axis])
        # One weak bit is harmless when the pixel straddles that bit's stripe edge: then
        # both readings are adjacent columns (the Gray code property), an error of <= 1.
        single = (n_weak[axis] == 1) & params.edge_tolerant
        flipped = codes[axis] ^ (np.int32(1) << (nbits - 1 - weak_bit[axis].astype(np.int32)))
        edge = single & (np.abs(_gray_to_binary(flipped) - v) == 1)
        bad_bits |= (n_weak[axis] >= 2) | ((n_weak[axis] == 1) & ~edge)
        values[axis] = v
    col, row = values["col"], values["row"]

    reason = np.zeros(shape, np.uint8)
    out_of_range = (col >= seq.projector_width) | (row >= seq.projector_height)
    # Later assignments win, so the most basic cause is assigned last.
    reason[out_of_range] = OUT_OF_RANGE
    reason[bad_bits & inconsistent] = INCONSISTENT
    reason[bad_bits & low] = LOW_CONTRAST
    reason[dyn <= params.shadow_dn] = SHADOW
    valid = reason == VALID
    if params.outlier_px > 0:
        bad = np.zeros(shape, bool)
        if seq.column_bits:
            bad |= _outliers(col, valid, params.outlier_px)
        if seq.row_bits:
            bad |= _outliers(row, valid, params.outlier_px)
        reason[bad] = OUTLIER
        valid &= ~bad
    if not pairs:
        min_contrast[:] = 0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(dyn > 0, min_contrast / np.maximum(dyn, 1e-6), 0).astype(np.float32)
    col = np.where(valid & (seq.column_bits > 0), col, -1).astype(np.int32)
    row = np.where(valid & (seq.row_bits > 0), row, -1).astype(np.int32)
    return DecodedMaps(col=col, row=row, valid=valid, reason=reason,
                       contrast=np.where(np.isfinite(min_contrast), min_contrast, 0)
                       .astype(np.float32), contrast_ratio=ratio, dynamic=dyn,
                       white=white_raw, black=black_raw)


def _gray_to_binary(g):
    g = g.copy()
    shift = 1
    while shift < 32:
        g ^= g >> shift
        shift <<= 1
    return g


def _direct_global(get_frame, seq, pairs, params):
    """Per-pixel direct (Ld) and global (Lg) light from the finest bits (Nayar et al.):
    Ld = (Lmax - Lmin) / (1 - b), Lg = 2 (Lmin - b Lmax) / (1 - b^2)."""
    lmax = lmin = None
    for axis, nbits in (("col", seq.column_bits), ("row", seq.row_bits)):
        fine = [p for p in pairs if p[0] == axis and p[1] >= nbits - params.robust_bits]
        for _, _, ip, ii in fine:
            for idx in (ip, ii):
                f = np.asarray(get_frame(idx)).astype(np.float32)
                lmax = f.copy() if lmax is None else np.maximum(lmax, f)
                lmin = f.copy() if lmin is None else np.minimum(lmin, f)
    b = float(params.robust_b)
    ld = (lmax - lmin) / (1 - b)
    lg = 2 * (lmin - b * lmax) / (1 - b * b)
    return ld, np.maximum(lg, 0)


def _robust_certain(P, I, bit, ld, lg, params):
    """Moreno & Taubin's rule: where direct light dominates, P > I decides; otherwise the
    bit is only certain when the frames fall clearly on either side of Ld and Lg."""
    strong = ld > lg
    clear = np.where(bit, (P >= lg) & (I <= ld), (P <= ld) & (I >= lg))
    return (ld >= params.robust_m) & (strong | clear)


def _outliers(values, valid, max_dev):
    """Valid pixels whose value is more than `max_dev` from the median of their valid
    3x3 neighbours (at least 3 of them)."""
    h, w = values.shape
    pad_v = np.pad(values.astype(np.float32), 1)
    pad_ok = np.pad(valid, 1)
    stack, oks = [], []
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if dy == 1 and dx == 1:
                continue
            stack.append(pad_v[dy:dy + h, dx:dx + w])
            oks.append(pad_ok[dy:dy + h, dx:dx + w])
    s = np.stack(stack)
    ok = np.stack(oks)
    s = np.where(ok, s, np.nan)
    n = ok.sum(axis=0)
    enough = valid & (n >= 3)
    med = np.zeros((h, w), np.float32)
    if np.any(enough):
        med[enough] = np.nanmedian(s[:, enough], axis=0)
    return enough & (np.abs(values - med) > max_dev)


def colour_map(values, valid, vmax) -> np.ndarray:
    """A BGR preview of a column/row map: a perceptual colour ramp, black where invalid."""
    import cv2

    v = np.clip(np.asarray(values, np.float32) / max(float(vmax), 1.0), 0, 1)
    img = cv2.applyColorMap((v * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~valid] = 0
    return img


REASON_COLOURS_BGR = {VALID: (90, 200, 90), SHADOW: (40, 40, 40), LOW_CONTRAST: (0, 160, 255),
                      INCONSISTENT: (200, 60, 200), OUT_OF_RANGE: (255, 120, 0),
                      OUTLIER: (0, 0, 230)}


def reason_image(reason) -> np.ndarray:
    """A BGR image of the validity/reason map (legend in REASON_COLOURS_BGR)."""
    out = np.zeros(reason.shape + (3,), np.uint8)
    for code, colour in REASON_COLOURS_BGR.items():
        out[reason == code] = colour
    return out
