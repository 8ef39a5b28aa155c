"""`scan`: a line-sweep capture -> candidate peaks per camera pixel (HDF5, kind 'peaks').

For each camera the stack is streamed in overlapping blocks (memory-mapped TIFF blocks
are views, so nothing is copied) through `core.peaks.PeakScanner`: the high-pass filter
designed from the line and the optics (`core.highpass.design_highpass`) and the K
strongest local maxima per pixel. Memory is the scanner's fixed per-pixel state plus one
block, independent of the number of frames.

Threshold: `processing.scan.threshold` in filtered DN, or ``auto`` =
``threshold_sigma x`` the noise measured on the capture itself (1.4826 x MAD of the
filtered signal on a few sampled blocks). ``auto`` follows the sensor, gain and water of
each capture without tuning; a fixed DN is the paper's choice and is offered for
comparability.

Depth gate (`calibration`, optional): a peak can become a point only if its projector
column triangulates inside processing.triangulate's depth gate. With the calibration,
each tile of pixels (`core.peaks.TILE`) keeps only peaks in the frames whose column its
rays can reach inside the gate (`core.triangulation.frame_windows`, 2 frames of slack),
and is filtered only around them: 38 % of the samples on the paper rig at 300-2000 mm
(58 % on the small demo rig), ~1.5x faster, and the K slots go to peaks that can become
points (a strong peak outside the gate no longer displaces one inside it). Inside the
gate the peaks are the full scan's (`PeakScanner`: local maxima are merged beyond the
window's ends as in the full scan), except where a long chain of merges runs into a
window. The artifact records the gate and each tile's frames (`gate_windows`);
`triangulate` refuses a wider gate than the scan's and warns where its own calibration
needs frames the scan did not search. Single-line sweeps only: a multi-line sweep is
scanned over all its frames (with a warning).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import RigConfig, load_rig
from ..core.highpass import design_highpass
from ..core.peaks import (NOISE_BANDS, NOISE_ROWS, SATURATION_REACH, TILE, WHOLE_FRAME_REACH,
                          PeakScanner, whole_frame_share,
                          block_plan, clipped_at, compilations, estimate_noise, peak_windows,
                          refine_saturated)
from ..core.triangulation import WINDOW_MARGIN, frame_windows
from ..errors import InputError
from ..io.calibration import read_calibration
from ..io.capture import read_capture
from ..io.hdf5 import ArtifactWriter, Kept
from ..io.stacks import BIT_DEPTH_HINT
from .common import (CALIBRATION_ATTR, QUIET, Memo, Reporter, bit_depth_warning,
                     check_image_size, check_projector_size, check_sweep_geometry,
                     check_camera_identity, check_stack_identity, checksum_file,
                     describe_ahead, describe_inputs, memo_get, provenance,
                     require_camera_counts, resolve_bit_depth, warn_about_calibration,
                     warn_numbering)

BLOCK_BYTES = 64 << 20  # new frames per block (decoded stacks hold one block in memory)
MAPPED_BATCH = 512  # frames per block of a memory-mapped stack (views cost nothing)
NOISE_POSITIONS = 4  # sampled positions along the sweep for the noise estimate


@dataclass(frozen=True)
class ScanOptions:
    """Overrides of the rig's processing.scan (None: the rig's value)."""

    peaks: int | None = None
    threshold: float | str | None = None
    interpolator: str | None = None
    cameras: tuple | None = None


def _check_rig_size(rig, rig_path, cam, stack, shape, reporter):
    """Warn where a camera's frames (`shape`, rows x columns) are not the size the rig
    gives it: the filter is designed from the rig's optics (and the sensor's depth), so
    another rig's would scan with the wrong line footprint and noise model without a
    word. Not an error: a camera read out in a region of interest keeps its optics."""
    dev = rig.camera(cam)  # (`camera_design` has said it if there is none)
    if tuple(shape) != (dev.height, dev.width):
        reporter.warn(f"{stack}: {cam}'s frames are {shape[1]} x {shape[0]} px but the rig "
                      f"{rig_path} gives it {dev.width} x {dev.height} "
                      f"(cameras.{cam}.resolution); unless they are a region of that camera, "
                      f"give the rig this capture was taken with (the filter follows the "
                      f"rig's optics)")


def camera_design(rig: RigConfig, camera: str, sequence):
    """The high-pass design for one camera of this rig and this line sweep."""
    try:
        cam = rig.camera(camera)
    except KeyError:
        raise InputError(f"the rig {rig.source} has no camera {camera!r}") from None
    footprint = rig.projector.fx / cam.fx  # projector columns per camera pixel
    return design_highpass(width_px=sequence.width_px, step_px=sequence.step_px,
                           blur_px=rig.projector.line_blur_px, footprint_px=footprint,
                           rows_half=0)


def _noise_blocks(reader, design, nframes, cyclic=False):
    """A few (frames, rows, cols) samples spread over the sweep and the image (a cyclic
    sweep's samples may wrap around its end, so a short one still gives full blocks)."""
    h = reader.frame_shape[0]
    length = 2 * design.half_window + 9
    if cyclic:
        starts = np.linspace(0, nframes - 1, NOISE_POSITIONS).astype(int)
    elif nframes < length:
        starts = [0]
        length = nframes
    else:
        starts = np.linspace(0, nframes - length, NOISE_POSITIONS).astype(int)
    rows = [int(h * (i + 1) / (NOISE_BANDS + 1)) for i in range(NOISE_BANDS)]
    for s in starts:
        block = _frames(reader, int(s), int(s) + length, nframes, False)
        for r in rows:
            lo = max(0, r - NOISE_ROWS // 2)
            yield np.asarray(block[:, lo:lo + NOISE_ROWS])


#: a common step s of the samples is believed only if they span this many steps: values 4
#: and 8 alone (a dark 8-bit stack) are no sign of 6-bit data in the high bits
STEP_EVIDENCE_LEVELS = 8


def clip_level(max_value, low_bits):
    """The value at which a stack's samples clip: its bit depth's largest (`max_value`),
    or where every sampled value is a multiple of 2^s (`low_bits`, the OR of the samples,
    has s trailing zeros: 12-bit data stored in the high bits of 16, as some cameras and
    exporters write it), the largest multiple of 2^s at most that (65520 for 12 bits in
    16). None where the bit depth is unknown."""
    if max_value is None:
        return None
    if not low_bits:  # not measured, or every sample 0
        return int(max_value)
    step = low_bits & -low_bits  # the lowest set bit: the samples' common step
    return int(max_value) // step * step


def _noise(reader, design, nframes, cyclic, threshold):
    """(noise, low_bits, level): the filtered signal's noise (DN), or NaN when the sweep
    is too short to measure it and the threshold is fixed (a short sweep with threshold
    auto is refused); the OR of the integer samples it was measured on (0: none; for
    `clip_level`); and their median raw level (DN, NaN where not measured): the noise
    holds the shot noise of that much light, a peak's pedestal above it adds its own."""
    if cyclic or nframes > 2 * design.half_window:
        blocks = list(_noise_blocks(reader, design, nframes, cyclic))
        low_bits, lo, hi = 0, None, None
        for b in blocks:
            if b.dtype.kind in "ui" and b.size:
                low_bits |= int(np.bitwise_or.reduce(b, axis=None))
                b_lo, b_hi = int(b.min()), int(b.max())
                lo = b_lo if lo is None else min(lo, b_lo)
                hi = b_hi if hi is None else max(hi, b_hi)
        if low_bits and hi - lo < STEP_EVIDENCE_LEVELS * (low_bits & -low_bits):
            low_bits = 0  # too few levels to tell a step (a dark, near-constant stack)
        level = float(np.median(np.concatenate([b[::2, ::4, ::4].ravel() for b in blocks])))
        return estimate_noise(blocks, design, exclude_lines=cyclic), low_bits, level
    if threshold == "auto":
        raise InputError(f"the sweep has {nframes} frames, too few to measure the noise "
                         f"(the high-pass filter spans {2 * design.half_window + 1}); give "
                         f"processing.scan.threshold in DN, or sweep more frames")
    return float("nan"), 0, float("nan")


def scan_camera(reader, design, *, nframes, peaks, threshold, threshold_sigma, interpolator,
                cyclic=False, windows=None, reporter: Reporter = QUIET, label="",
                noise=None):
    """Stream one camera's stack through the scanner. Returns (Peaks, info dict).

    `cyclic` (a multi-line sweep over exactly one spacing, `Sequence.cyclic`): the stack
    is scanned with its last frames before it and its first frames after it, peaks only
    in the real frames, so columns lit in the first or last frame are found too (their
    temporal neighbours are at the other end). Positions are then those of the real
    frames: in [-0.5, nframes - 0.5). `noise`: `_noise`'s (noise, low bits, level) of this
    stack, if it was measured already."""
    warn_numbering(reader, reporter)
    if missing := getattr(reader, "missing", ()):  # (`io.stacks.GappedReader`)
        shown = ", ".join(str(i) for i in missing[:5]) + (", ..." if len(missing) > 5 else "")
        reporter.warn(f"{reader.path}: {len(missing)} frame(s) of the sweep missing (frame "
                      f"{shown}: {reader.told_by}): each is filled in from its "
                      f"neighbours and the peaks within a frame of it (a clipped peak: "
                      f"within {SATURATION_REACH}) are dropped, so the cloud lacks the "
                      f"column(s) lit then")
    noise, low_bits, noise_level = (_noise(reader, design, nframes, cyclic, threshold)
                                    if noise is None else noise)
    level = clip_level(getattr(reader, "max_value", None), low_bits)
    thr = float(threshold_sigma) * noise if threshold == "auto" else float(threshold)
    wrap = design.half_window + 2 if cyclic else 0  # the ring + one frame (may wrap twice)
    total = nframes + 2 * wrap
    if cyclic and windows is not None:
        raise ValueError("frame windows apply to single-line sweeps, not cyclic ones")
    scanner = PeakScanner(reader.frame_shape, total, design, peaks=peaks, threshold=thr,
                          interpolator=interpolator, detect=(wrap, wrap + nframes),
                          windows=windows)
    mapped = getattr(reader, "memory_mapped", False)
    if cyclic and mapped:
        batch = max(design.span, 32)  # short blocks, so the copies at the seams stay small
    elif mapped:
        batch = MAPPED_BATCH  # views of the mapped file: long blocks, few re-read overlaps
    else:
        batch = max(design.span, _decoded_batch(reader))
    plan = block_plan(total, design, batch)
    # a decoded stack (PNG folder, compressed TIFF) cannot be read again cheaply: note the
    # pixels that reach the clipping level on the way (~1 ms a frame against the decoding)
    clip = (np.zeros(reader.frame_shape, bool) if level is not None and not mapped
            else None)
    t0, compiled = time.perf_counter(), compilations()
    for lo, hi in reporter.progress(plan, length=len(plan), label=label):
        block = _frames(reader, lo - wrap, hi - wrap, nframes, mapped)
        if clip is not None:
            np.logical_or(clip, (block >= level).any(axis=0), out=clip)
        scanner.feed(block, lo)
    seconds = time.perf_counter() - t0
    info = {"noise_dn": noise, "noise_level_dn": noise_level, "threshold_dn": thr,
            "threshold_rule": (f"auto: {threshold_sigma} x measured noise"
                               if threshold == "auto" else "fixed (rig config)"),
            "highpass": design.to_dict(), "seconds": seconds,
            "frames_per_second": nframes / seconds if seconds > 0 else float("inf"),
            "compiled": compilations() > compiled,  # the kernels, in this scan: slow once
            "state_bytes": scanner.state_bytes, "cyclic": bool(cyclic),
            "filtered_fraction": scanner.filtered_fraction, "clip_level_dn": level}
    pk = scanner.result()
    if wrap:  # back to the real frames' numbering
        pk.position[...] -= wrap
        pk.frame[pk.frame >= 0] -= wrap
    info["flat_top"] = {}
    info["saturated"] = _saturated(pk, reader, design, nframes, cyclic, level=level,
                                   clip_map=clip, gaussian_widths=interpolator == "gaussian",
                                   noise_dn=noise, flat=info["flat_top"])
    info["missing_frames"] = list(missing)
    info["dropped_at_missing"] = _drop_at_missing(pk, missing, nframes, cyclic,
                                                  info["saturated"])
    info["saturated_peaks"] = (int(info["saturated"].sum()) if info["saturated"] is not None
                               else None)
    return pk, info


SATURATION_WARN = 0.01  # warn when more than this fraction of a camera's peaks is clipped
FEW_PEAKS_WARN = 1e-3  # warn when fewer than this fraction of a camera's pixels hold a peak
REFINE_PEAKS = 1 << 18  # clipped peaks refined at a time


def _saturated(pk, reader, design, nframes, cyclic, *, level=None, clip_map=None,
               gaussian_widths=True, noise_dn=float("nan"), flat=None):
    """Clipped peaks: (K, H, W) bool, or None where the bit depth is unknown (or a decoded
    stack comes without `clip_map`, the pixels that reached the clipping level). Their
    positions are re-estimated from the unclipped shoulders (`core.peaks.refine_saturated`:
    the pulse's sigma is the median width of this camera's unclipped peaks if those are
    Gaussian sigmas, else the design's; each shoulder must stand 3 noise sigmas above the
    background; where one cannot be used, at the stack's ends or in the noise, the
    reading stays), and a second peak on the same plateau (a long plateau can hold two
    local maxima, each about a frame off) is dropped. A memory-mapped stack is read where
    needed; a decoded one is decoded once more, only if a pixel clipped, and only the
    samples around the peaks of such pixels are kept.

    `flat` (a dict, mapped stacks): set to {"dn", "peaks"} where the peaks' highest sample
    is below `level` and the top of a camera of fewer bits (2^b - 1), with how many peaks
    sit at it: a camera run at 10 bits, scanned as 12, clips there unseen."""
    declared = getattr(reader, "max_value", None)
    level = declared if level is None else level  # where the samples clip (`clip_level`)
    mapped = reader.memory_mapped
    if level is None or (clip_map is None and not mapped):
        return None
    out = np.zeros(pk.frame.shape, bool)
    if mapped:  # the peak's own sample first: most are not clipped
        cube = reader.batch(0, len(reader))  # a view of the mapped file
        sat, top = clipped_at(cube, pk.frame, level)
        if top > declared and cube.dtype.kind in "ui":  # as `StackReader` refuses a frame
            raise InputError(f"{reader.path}: a peak's pixel of {top:g}, above the capture's "
                             f"bit depth (at most {declared}); {BIT_DEPTH_HINT}")
        t = int(top)
        if flat is not None and 255 <= t < level and not (t + 1) & t:
            flat.update(dn=t, peaks=int(clipped_at(cube, pk.frame, t)[0].sum()))
    else:  # the pixel reached the level in some frame
        sat = (pk.frame >= 0) & clip_map[None]
    if not sat.any():
        return out
    kk, ys, xs = np.nonzero(sat)
    f = pk.frame[kk, ys, xs]
    # the raw samples in the stack's own type (26 bytes a 16-bit peak: ~80 MB if every
    # pixel of a 1440 x 1080 camera clips with two peaks each); NaN-marked in parts below
    window = np.zeros((f.size, 2 * SATURATION_REACH + 1), reader.dtype)
    spec = dict(reach=SATURATION_REACH, nframes=nframes, cyclic=cyclic, out=window)
    if mapped:
        peak_windows(cube, 0, f, ys, xs, **spec)
    else:  # decoded once more, one block at a time, as the scan read it
        batch = _decoded_batch(reader)
        for lo in range(0, nframes, batch):
            peak_windows(reader.batch(lo, min(nframes, lo + batch)), lo, f, ys, xs, **spec)
        sat = window[:, SATURATION_REACH] >= level  # the peak's own sample, as above
        if not sat.any():
            return out
        kk, ys, xs, f, window = kk[sat], ys[sat], xs[sat], f[sat], window[sat]
    out[kk, ys, xs] = True
    widths = pk.width[np.isfinite(pk.width) & ~out]
    sigma = (float(np.median(widths)) if gaussian_widths and widths.size > 100
             else design.sigma_frames)
    floor = 3.0 * (noise_dn if np.isfinite(noise_dn) else 1.0)
    offset = np.empty(f.size)
    plateau = np.empty((f.size, 2), np.int64)
    steps = np.arange(-SATURATION_REACH, SATURATION_REACH + 1)
    for a in range(0, f.size, REFINE_PEAKS):  # in parts: the float64 temporaries stay small
        b = a + REFINE_PEAKS
        raw = window[a:b].astype(np.float64)
        if not cyclic:  # frames before or after the sweep: no sample
            t = f[a:b, None] + steps
            raw[(t < 0) | (t >= nframes)] = np.nan
        _, offset[a:b], plateau[a:b] = refine_saturated(raw, sigma, level, min_shoulder=floor)
    use = np.isfinite(offset)
    pk.position[kk[use], ys[use], xs[use]] = (f[use] + offset[use]).astype(pk.position.dtype)
    # one plateau, one peak: the later (weaker) candidates on a plateau already taken go
    first = (f + plateau[:, 0]) % nframes if cyclic else f + plateau[:, 0]
    order = np.lexsort((kk, first, xs, ys))
    key = np.stack([ys, xs, first], axis=1)[order]
    dup = np.zeros(len(order), bool)
    dup[1:] = (key[1:] == key[:-1]).all(axis=1)
    drop = order[dup]
    if drop.size:
        _drop(pk, (kk[drop], ys[drop], xs[drop]), out)
    return out


def _drop(pk, where, flag=None):
    """Take the candidates at `where` (an index into (K, H, W)) out of `pk`, the others
    moved up in their place (`_compact`); `flag` (K, H, W) bool or None goes with them."""
    pk.position[where] = pk.amplitude[where] = pk.width[where] = np.nan
    pk.samples[where] = np.nan
    if pk.pedestal is not None:
        pk.pedestal[where] = np.nan
    pk.frame[where] = -1
    if flag is not None:
        flag[where] = False
    _compact(pk, flag)


def _drop_at_missing(pk, missing, nframes, cyclic, flag):
    """Drop the peaks whose samples include a frame the camera dropped (filled in from its
    neighbours by `io.stacks.GappedReader`: its line is not in it): the three of the fit
    (frame - 1, frame, frame + 1), and for a clipped peak (`flag`) the SATURATION_REACH
    either side its plateau's shoulders and background are taken from (a shoulder filled
    in placed such peaks 0.25-0.56 frames off, a review found). Returns how many."""
    if not missing:  # (every scan of a whole stack: no work on the (K, H, W) arrays)
        return 0
    f = pk.frame
    reach = np.ones(f.shape, np.int64)
    if flag is not None:
        reach[flag] = SATURATION_REACH
    near = np.zeros(f.shape, bool)
    for m in missing:
        d = np.abs(f - int(m))
        if cyclic:  # (the sweep's first and last frames are neighbours)
            d = np.minimum(d, nframes - d)
        near |= (f >= 0) & (d <= reach)
    if near.any():
        _drop(pk, np.nonzero(near), flag)
    return int(near.sum())


def _decoded_batch(reader):
    """Frames per block of a decoded stack: BLOCK_BYTES of them (at least one)."""
    frame_bytes = int(np.prod(reader.frame_shape)) * np.dtype(reader.dtype).itemsize
    return max(1, BLOCK_BYTES // max(frame_bytes, 1))


def _compact(pk, flag):
    """Candidates back to the front of each pixel's K after some were dropped (their order
    kept: strongest first)."""
    perm = np.argsort(pk.frame < 0, axis=0, kind="stable")  # (K, H, W)
    for a in (pk.position, pk.amplitude, pk.width, pk.frame, pk.pedestal, flag):
        if a is not None:
            a[...] = np.take_along_axis(a, perm, axis=0)
    pk.samples[...] = np.take_along_axis(pk.samples, perm[..., None], axis=0)


def _frames(reader, lo, hi, nframes, mapped):
    """Frames [lo, hi) of the stack, indices taken modulo `nframes` (a cyclic sweep); a
    view where the range does not cross the seam."""
    parts = []
    while lo < hi:
        r = lo % nframes
        run = min(hi - lo, nframes - r)
        parts.append(reader.batch(r, r + run, populate=True) if mapped
                     else reader.batch(r, r + run))
        lo += run
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def run(rig_path, capture_path, output, options: ScanOptions = ScanOptions(),
        reporter: Reporter = QUIET, *, calibration=None, keep: Kept | None = None,
        memo: Memo | None = None) -> dict:
    """Scan every camera of a line-sweep capture into one 'peaks' artifact at `output`;
    with a `calibration` path, inside the rig's depth gate only (module docstring).
    `keep`: leave the datasets for a next stage in this process (`io.hdf5.Kept`).

    Returns a summary {camera: {noise_dn, threshold_dn, peaks found, fps, ...}}.
    """
    rig = load_rig(rig_path)
    capture = read_capture(capture_path)
    seq = capture.sequence
    if seq.kind != "line_sweep":
        raise InputError(f"{capture.folder}: scan needs a line_sweep capture, this one holds "
                         f"a {seq.kind} sequence")
    if len(seq) < 3:
        raise InputError(f"{capture.folder}: the sweep has {len(seq)} frames; a peak needs "
                         f"a frame on either side, so scan needs at least 3")
    sc = rig.processing.scan
    k = options.peaks or sc.peaks
    threshold = sc.threshold if options.threshold is None else options.threshold
    interpolator = options.interpolator or sc.interpolator
    cameras = options.cameras or tuple(c for c in ("cam1", "cam2") if c in capture.stacks)
    if not cameras:
        raise InputError(f"{capture.folder}: the capture has no cam1/cam2 stacks")
    cal = None if calibration is None else read_calibration(calibration)
    if cal is not None:
        check_camera_identity(capture.serials, capture.folder / "capture.yaml", cal,
                              calibration, cameras)
    known = {} if cal is None else {c: d.serial for c, d in cal.devices.items() if d.serial}
    readers = {}
    try:  # before the stacks are hashed for provenance (seconds)
        for cam in cameras:
            readers[cam] = capture.open(cam, fill_missing=True)
            require_camera_counts(capture.stacks[cam], readers[cam].dtype)
        check_stack_identity(capture, readers, known)
    finally:
        for reader in readers.values():
            reader.close()
    capture, bits, bits_from = resolve_bit_depth(capture, rig.sensor.bit_depth, cameras,
                                                 reporter)
    params = {"peaks": k, "threshold": threshold, "threshold_sigma": sc.threshold_sigma,
              "interpolator": interpolator, "cameras": list(cameras), "rig": rig.name,
              "bit_depth": bits, "bit_depth_from": bits_from}
    stacks = [capture.stacks[c] for c in cameras]
    inputs = [rig_path, capture.folder / "capture.yaml"] + stacks
    attrs = {"capture": str(Path(capture.folder).resolve()),
             "ntu": float(capture.water.get("ntu", float("nan"))),
             "sequence": json.dumps(seq.to_dict()), "cameras": json.dumps(list(cameras)),
             "peaks_per_pixel": k, "interpolator": interpolator,
             "serials": json.dumps({c: capture.serials[c] for c in cameras
                                    if c in capture.serials})}
    ahead = list(inputs)
    hashing = describe_ahead(ahead)  # on a thread, during the gate and the noise estimate
    windows, noises = {}, {}
    try:
        if calibration is not None:
            windows = _gate_windows(rig, capture, cameras, calibration, cal, reporter, memo)
            if windows:
                gate = list(rig.processing.triangulate.depth_range_mm)
                params.update(gate_depth_mm=gate, gate_margin_frames=WINDOW_MARGIN,
                              calibration=os.path.abspath(calibration))
                attrs.update(gate_depth_mm=gate, calibration=str(Path(calibration).resolve()))
                attrs[CALIBRATION_ATTR] = checksum_file(calibration)
            inputs.append(calibration)  # (read for the cameras' serials, gate or none)
        for cam in cameras:  # (single-core work, while the stacks are hashed)
            with capture.open(cam, fill_missing=True) as reader:
                noises[cam] = _noise(reader, camera_design(rig, cam, seq), len(seq),
                                     seq.cyclic, threshold)
        described = hashing.result() + describe_inputs(inputs[len(ahead):])  # (calibration)
    except BaseException:
        hashing.stop()  # a failed scan's stacks are not hashed on beside the next capture's
        raise
    prov = provenance("scan", params, inputs, described=described)
    summary = {}
    with ArtifactWriter(output, "peaks", prov, attrs=attrs, shuffle=False, keep=keep) as w:
        for cam in cameras:
            design = camera_design(rig, cam, seq)
            with capture.open(cam, fill_missing=True) as reader:
                _check_rig_size(rig, rig_path, cam, capture.stacks[cam], reader.frame_shape,
                                reporter)
                holds = reader.container_bits
                pk, info = scan_camera(reader, design, nframes=len(seq), peaks=k,
                                       threshold=threshold,
                                       threshold_sigma=sc.threshold_sigma,
                                       interpolator=interpolator, cyclic=seq.cyclic,
                                       windows=windows.get(cam), reporter=reporter,
                                       label=f"scan {cam}", noise=noises[cam])
            _write_camera(w, cam, pk, seq, info)
            if cam in windows:
                w.put(f"{cam}/gate_windows", windows[cam], units="frame",
                      doc=f"frames [lo, hi) whose peaks are kept, per tile of {TILE[0]} x "
                          f"{TILE[1]} pixels (the depth gate; empty: lo >= hi)")
            found = np.isfinite(pk.position).sum(axis=0)
            info.update(pixels_with_peaks=int((found > 0).sum()),
                        peaks_found=int(found.sum()))
            del info["saturated"]  # written; the summary keeps the count
            top, level = (1 << bits[cam]) - 1, info["clip_level_dn"]
            if level is not None and level != top:  # powers of two: top - level = step - 1
                reporter.info(f"{cam}: every sample is a multiple of {top - level + 1} (data "
                              f"stored in the high bits): peaks clip at {level} DN")
            if bits_from[cam] == "capture.yaml" and (note := bit_depth_warning(
                    cam, bits[cam], rig.sensor.bit_depth, level, holds)):
                reporter.warn(f"{capture.folder}: {note}")
            flat = info.pop("flat_top")
            if flat.get("peaks", 0) > SATURATION_WARN * max(info["peaks_found"], 1):
                b = flat["dn"].bit_length()
                share = 100 * flat["peaks"] / info["peaks_found"]
                reporter.warn(f"{capture.folder}: {cam}: {share:.1f} % of the peaks sit flat "
                              f"at {flat['dn']} DN, the highest sample of any peak and "
                              f"{'an' if b in (8, 11, 18) else 'a'} {b}-bit camera's top, "
                              f"below the {bits[cam]}-bit depth it is scanned at: if the "
                              f"camera ran at {b} bits, give "
                              f"cameras.{cam}.bit_depth: {b} in capture.yaml, so that those "
                              f"clipped peaks are placed from their shoulders")
            if interpolator == "gaussian":  # (the other two lock to frames by design)
                _warn_whole_frames(capture, cam, pk, info, seq, reporter)
            n_sat = info["saturated_peaks"] or 0
            if n_sat > SATURATION_WARN * max(info["peaks_found"], 1):
                reporter.warn(f"{capture.folder}: {cam}: {100 * n_sat / info['peaks_found']:.1f} "
                              f"% of the peaks are clipped at the sensor's maximum; their "
                              f"positions come from the unclipped shoulders, coarser, and "
                              f"their glow reaches farther: lower the exposure or the "
                              f"projector's power")
            pixels = int(found.size)
            if info["pixels_with_peaks"] < FEW_PEAKS_WARN * pixels:
                share = 100 * info["pixels_with_peaks"] / max(pixels, 1)
                reporter.warn(f"{capture.folder}: {cam}: only {info['pixels_with_peaks']} of "
                              f"{pixels} pixels ({share:.2f} %) hold a peak above the "
                              f"threshold ({info['threshold_dn']:.1f} DN); if the scene "
                              f"fills more of the view, its light did not come back above "
                              f"the noise: the water too turbid, the scene too far or too "
                              f"dark, or the exposure too low"
                              + (f"; or the scene is outside the depth gate searched "
                                 f"({gate_text(rig)}: processing.triangulate "
                                 f"depth_min_mm, depth_max_mm)" if cam in windows else ""))
            summary[cam] = info
            reporter.info(f"{cam}: noise {info['noise_dn']:.2f} DN, threshold "
                          f"{info['threshold_dn']:.1f} DN, {info['peaks_found']} peaks, "
                          f"{info['frames_per_second']:.0f} frames/s{compiling(info)}")
    return summary


#: bright peaks (this many times the threshold) whose positions are looked at, at least
#: WHOLE_FRAME_PEAKS of them, and the share of those at a whole frame that is warned of
WHOLE_FRAME_AMPLITUDE, WHOLE_FRAME_PEAKS, WHOLE_FRAME_WARN = 5.0, 1000, 0.35


def _warn_whole_frames(capture, cam, pk, info, seq, reporter):
    """Warn where the bright peaks' sub-frame positions pile up at whole frames
    (`core.peaks.whole_frame_share`; 19-22 % on the bundled rigs, 49-76 % on rigs a
    helper made with a 1 px line swept 2 px a frame). For the Gaussian fit only: the
    parabola and the centroid pull positions towards the sample frame on any line
    (peak locking, docs/pipeline.md §1), 41 % at a line of 1.2 frames for the centroid."""
    share, n = whole_frame_share(pk.position[0], pk.frame[0], pk.amplitude[0],
                                 WHOLE_FRAME_AMPLITUDE * info["threshold_dn"])
    if n >= WHOLE_FRAME_PEAKS and share > WHOLE_FRAME_WARN:
        reporter.warn(f"{capture.folder}: {cam}: {100 * share:.0f} % of the bright peaks "
                      f"lie within {WHOLE_FRAME_REACH} frame of a whole frame (about "
                      f"{200 * WHOLE_FRAME_REACH:.0f} % where the line is placed between "
                      f"frames): a {abs(seq.width_px):g} px line swept {abs(seq.step_px):g} px "
                      f"a frame is too narrow in frames for its position to be found "
                      f"between them, so depths come in steps of about a frame and the "
                      f"cross-check may lose true points; sweep in smaller steps or project "
                      f"a wider line")


def compiling(info) -> str:
    """The note for a scan whose speed includes compiling the kernels."""
    return (", compiling the scanner's kernels (once after installation, and once for "
            "each new kind of stack: 8-bit, multi-line)" if info.get("compiled") else "")


def _gate_windows(rig, capture, cameras, calibration_path, cal, reporter, memo=None):
    """{camera: frame windows per tile} for the rig's depth gate, or {} (with a warning)
    for a sweep the gate does not apply to."""
    seq = capture.sequence
    if seq.lines_per_frame != 1:
        reporter.warn(f"{capture.folder}: {seq.lines_per_frame} lines per frame; the depth "
                      f"gate applies to single-line sweeps, so every frame is scanned")
        return {}
    warn_about_calibration(cal, calibration_path, reporter, rig)
    if cal.projector is None:
        raise InputError(f"{calibration_path}: the calibration has no projector; the depth "
                         f"gate of scan needs it (or scan without --calibration)")
    check_sweep_geometry(rig, cal, calibration_path)
    check_projector_size(seq, capture.folder / "capture.yaml", cal, calibration_path)
    tri = rig.processing.triangulate
    cal_sum = checksum_file(calibration_path)
    out = {}
    for cam in cameras:
        if cam not in cal.devices:
            raise InputError(f"{calibration_path}: has no {cam}, which {capture.folder} "
                             f"holds; use the calibration of the rig that captured it")
        with capture.open(cam, fill_missing=True) as reader:
            check_image_size(capture.folder, cam, "frames", reader.frame_shape, cal,
                             calibration_path)
        key = ("gate", cal_sum, cam, json.dumps(seq.to_dict()), tri.depth_min_mm,
               tri.depth_max_mm)
        out[cam] = memo_get(memo, key, lambda: gate_windows(cal, cam, seq, tri))
    return out


def gate_text(rig):
    """The rig's depth gate as text: "300-2000 mm"."""
    lo, hi = rig.processing.triangulate.depth_range_mm
    return f"{lo:g}-{hi:g} mm"


def gate_windows(cal, cam, seq, tri, *, margin=WINDOW_MARGIN):
    """The frames, per tile of `core.peaks.TILE` pixels, in which `cam`'s peaks of the
    single-line sweep `seq` can triangulate inside the depth gate of `tri` (the rig's
    processing.triangulate): what the gated scan keeps, and (margin 0) what
    `triangulate` needs of it."""
    return frame_windows(cal[cam], cal.projector, start_px=seq.start_px, step_px=seq.step_px,
                         nframes=len(seq), depth_range_mm=tri.depth_range_mm,
                         tile=TILE, margin=margin)


def _hwk(a):
    """(K, H, W, ...) -> (H, W, K, ...): every artifact stores candidates per pixel. A view:
    the writer copies it chunk by chunk on its threads."""
    return np.moveaxis(a, 0, 2)


def _write_camera(w: ArtifactWriter, cam, pk, seq, info):
    g = f"{cam}/"
    w.put(g + "position", _hwk(pk.position), units="frame",
          doc="sub-frame peak position along the sweep, strongest first (NaN: none)")
    w.put(g + "column", _hwk(seq.frame_to_column(pk.position).astype(np.float32)),
          units="projector px",
          doc="projector column of the (first) line at the peak position")
    w.put(g + "amplitude", _hwk(pk.amplitude), units="DN",
          doc="peak height after the high-pass filter (relative to zero)")
    w.put(g + "width", _hwk(pk.width), units="frame",
          doc="Gaussian sigma of the peak from its curvature")
    w.put(g + "frame", _hwk(pk.frame), units="frame",
          doc="frame of the sample maximum (-1: no peak)")
    w.put(g + "samples", _hwk(pk.samples), units="DN",
          doc="filtered samples at frame-1, frame, frame+1 (for re-interpolation)")
    if pk.pedestal is not None:
        w.put(g + "pedestal", _hwk(pk.pedestal), units="DN",
              doc="raw level under the peak: its raw sample at the peak frame less the "
                  "filtered one (backscatter and glow; their shot noise is in the samples)")
    w.put(g + "count", pk.count, units="1", doc="number of peaks found per pixel")
    if info.get("saturated") is not None:
        w.put(g + "saturated", _hwk(info["saturated"]).astype(np.uint8), units="bool",
              doc="the peak's raw sample is at the sensor's clipping level (its position is "
                  "from the unclipped shoulders)")
        w.set_attr("saturated_peaks", info["saturated_peaks"], group=cam)
        w.set_attr("clip_level_dn", info["clip_level_dn"], group=cam)
    for key in ("noise_dn", "noise_level_dn", "threshold_dn", "threshold_rule"):
        w.set_attr(key, info[key], group=cam)
    if info.get("missing_frames"):  # the camera dropped them; filled in, peaks at them gone
        w.set_attr("missing_frames", json.dumps(info["missing_frames"]), group=cam)
        w.set_attr("dropped_at_missing", info["dropped_at_missing"], group=cam)
    w.set_attr("highpass", info["highpass"], group=cam)
