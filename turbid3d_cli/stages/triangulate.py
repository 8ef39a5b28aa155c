"""`triangulate`: peaks + calibration -> candidate 3D points per camera (kind 'points').

Every candidate peak's projector column is intersected with its pixel's ray, with the
projector's lens distortion handled exactly (`core.triangulation`), gated by
processing.triangulate's depth range (z in camera 1's frame). All candidates keep their
slot (strongest first) with a status code, so later stages can tell "no peak" from
"out of the gate". Each valid candidate is then tested for indirect light
(`core.indirect`: a much stronger candidate of the same camera at the same projector
pixel explains it); `explained_by` records the explaining candidate, and the cross-check
leaves explained candidates out.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

import numpy as np

from ..config import load_rig
from ..core.indirect import column_tolerance, explained_by, row_tolerance
from ..core.triangulation import (AMBIGUOUS, NO_PEAK, OK, OUT_OF_GATE, STATUS_NAMES,
                                  camera_rays, triangulate_columns)
from ..errors import InputError
from ..io.atomic import atomic_files
from ..io.calibration import read_calibration
from ..io.hdf5 import ArtifactWriter, Kept, read_artifact
from ..io.ply import EMPTY_CLOUD_NOTE, encode_ply
from ..models import Sequence
from .common import (CALIBRATION_ATTR, CALIBRATION_GEOMETRY_ATTR, QUIET, Memo, Reporter,
                     check_camera_identity, check_image_size, check_outputs,
                     check_projector_size, check_sweep_geometry, checksum_file,
                     geometry_digest, memo_get, provenance, warn_about_calibration)
from .scan import gate_windows

CARRIED = ("amplitude", "width", "position")  # peak fields every later stage needs
CARRIED_IF_THERE = ("pedestal",)  # and those older peaks artifacts may not hold


def _check_gate(peaks_path, pattrs, tri):
    """Peaks scanned inside a depth gate (`scan --calibration`) hold nothing outside it:
    a wider gate here would silently miss points."""
    if "gate_depth_mm" not in pattrs:
        return
    lo, hi = (float(v) for v in pattrs["gate_depth_mm"])
    if tri.depth_min_mm < lo or tri.depth_max_mm > hi:
        raise InputError(f"{peaks_path}: scanned inside the depth gate {lo:g}-{hi:g} mm, but "
                         f"this rig's gate is {tri.depth_min_mm:g}-{tri.depth_max_mm:g} mm; "
                         f"rescan with this rig (or without --calibration)")


def _check_windows(peaks_path, pk, cam, cal, calibration_path, cal_sum, seq, tri, reporter):
    """Peaks scanned inside a depth gate: warn if this calibration needs frames the scan
    did not search (it was gated with another one), as points may then be missing near
    the gate's limits. The scan's windows carry a margin, so a small change passes; the
    very calibration the scan was gated with (same checksum) needs no check."""
    if f"{cam}/gate_windows" not in pk:
        return
    if pk.attrs.get(CALIBRATION_ATTR) == cal_sum:
        return  # its windows, margin 0, lie inside the scan's (`_check_gate`: gate too)
    have = pk[f"{cam}/gate_windows"]
    need = gate_windows(cal, cam, seq, tri, margin=0)
    if need.shape != have.shape:
        return  # another image size: check_image_size says so
    used = need[..., 1] > need[..., 0]
    short = used & ((need[..., 0] < have[..., 0]) | (need[..., 1] > have[..., 1]))
    if short.any():
        reporter.warn(f"{peaks_path}: {cam} was scanned inside the depth gate of another "
                      f"calibration ({pk.attrs.get('calibration')}); {int(short.sum())} of "
                      f"{int(used.sum())} tiles need frames it did not search, so points near "
                      f"the gate's limits may be missing: rescan with this calibration")


AMBIGUOUS_WARN = 0.005  # share of a camera's solved peaks above which the user is told


def _check_ambiguity(peaks_path, cam, counts, seq, tri, reporter):
    """A multi-line sweep whose spacing the depth gate's disparity range exceeds leaves
    peaks that several lines could have made; they are refused, not guessed: say so."""
    amb, ok = int(counts[AMBIGUOUS]), int(counts[OK])
    if seq.lines_per_frame == 1 or amb <= AMBIGUOUS_WARN * max(amb + ok, 1):
        return
    reporter.warn(
        f"{peaks_path}: {cam}: {100 * amb / (amb + ok):.1f} % of the peaks could be any of "
        f"several of the {seq.lines_per_frame} lines inside the depth gate "
        f"{tri.depth_min_mm:g}-{tri.depth_max_mm:g} mm, and are left out (status "
        f"'ambiguous'): the line spacing ({seq.spacing_px:g} columns) must exceed the "
        f"disparity range of the gate; widen sequences.line_sweep.spacing_px or narrow "
        f"processing.triangulate's depth gate (docs/sequences.md)")


#: warn when more than this share of a camera's peaks triangulate outside the depth gate
#: (on the demo captures it is under 0.1 %, gated scan or not) ...
OUT_OF_GATE_WARN = 0.5
#: ... and they are at least this share of its pixels (not 1 stray peak of 2)
OUT_OF_GATE_MIN_SHARE = 1e-3


def _check_out_of_gate(peaks_path, cam, counts, n_pixels, tri, reporter):
    """Most peaks outside the depth gate: the gate does not hold the scene (or the
    calibration does not fit the capture). Every pixel then ends Trusted0, as in open
    water, and the only other warning (few peaks) would blame the water: say it."""
    out, peaks = int(counts[OUT_OF_GATE]), int(counts.sum() - counts[NO_PEAK])
    if out <= OUT_OF_GATE_WARN * max(peaks, 1) or out < OUT_OF_GATE_MIN_SHARE * n_pixels:
        return
    reporter.warn(
        f"{peaks_path}: {cam}: {out} of its {peaks} peaks ({100 * out / peaks:.0f} %) "
        f"triangulate outside the depth gate {tri.depth_min_mm:g}-{tri.depth_max_mm:g} mm "
        f"and are left out: widen processing.triangulate.depth_min_mm / depth_max_mm to "
        f"hold the scene, or check that the calibration is this rig's")


def glow_px(device, glow_mrad):
    """The glow's reach (processing.triangulate.indirect_glow_mrad) in this camera's
    pixels: an angle, so a finer camera reaches as far in the scene."""
    return float(glow_mrad) * 1e-3 * float(device.K[0, 0])


def run(rig_path, peaks_path, calibration_path, output, *, ply=None,
        reporter: Reporter = QUIET, keep: Kept | None = None, memo: Memo | None = None) -> dict:
    """Write a 'points' artifact (and a PLY of all valid candidates if `ply`). `keep`:
    take the peaks from, and leave the points in, memory (`io.hdf5.Kept`); `memo`: the
    cameras' rays are made once per calibration for a batch (`common.Memo`)."""
    check_outputs([output, ply], [rig_path, peaks_path, calibration_path])
    rig = load_rig(rig_path)
    cal = read_calibration(calibration_path)
    warn_about_calibration(cal, calibration_path, reporter, rig)
    tri = rig.processing.triangulate
    cal_sum = checksum_file(calibration_path)  # the gate's and the rays' key
    if cal.projector is None:
        raise InputError(f"{calibration_path}: the calibration has no projector; "
                         f"triangulation needs the projector as an inverse camera")
    check_sweep_geometry(rig, cal, calibration_path)
    summary = {}
    with contextlib.ExitStack() as stack:
        pk = stack.enter_context(read_artifact(peaks_path, "peaks", keep))
        pattrs = pk.attrs
        serials = pattrs.get("serials") or {}
        check_camera_identity(json.loads(serials) if isinstance(serials, str) else serials,
                              peaks_path, cal, calibration_path)
        seq = Sequence.from_dict(json.loads(pattrs["sequence"]) if isinstance(
            pattrs["sequence"], str) else pattrs["sequence"])
        _check_gate(peaks_path, pattrs, tri)
        check_projector_size(seq, peaks_path, cal, calibration_path)
        tol_u = column_tolerance(seq.width_px, rig.projector.line_blur_px)
        params = {"depth_min_mm": tri.depth_min_mm, "depth_max_mm": tri.depth_max_mm,
                  "indirect_ratio": tri.indirect_ratio, "indirect_min_px": tri.indirect_min_px,
                  "indirect_tol_columns": tol_u,
                  "indirect_glow_mrad": tri.indirect_glow_mrad,
                  "calibration": os.path.abspath(calibration_path),
                  "rig": rig.name}
        prov = provenance("triangulate", params, [rig_path, peaks_path, calibration_path])
        cameras = pattrs["cameras"]
        attrs = {k: pattrs[k] for k in ("capture", "ntu", "sequence", "peaks_per_pixel",
                                        "interpolator") if k in pattrs}
        attrs.update(cameras=json.dumps(cameras), peaks=str(Path(peaks_path).resolve()),
                     calibration=str(Path(calibration_path).resolve()))
        attrs[CALIBRATION_ATTR] = cal_sum
        attrs[CALIBRATION_GEOMETRY_ATTR] = geometry_digest(cal)
        clouds = []
        # with --ply the HDF5 and the PLY are one set: renamed together, or neither
        files = stack.enter_context(atomic_files()) if ply else None
        with ArtifactWriter(output, "points", prov, attrs=attrs, shuffle=False,
                            keep=None if ply else keep, files=files) as w:
            for ci, cam in enumerate(cameras):
                if cam not in cal.devices:
                    raise InputError(f"{calibration_path}: has no camera {cam!r}")
                columns = pk[f"{cam}/column"]
                check_image_size(peaks_path, cam, "peaks", columns.shape, cal,
                                 calibration_path)
                _check_windows(peaks_path, pk, cam, cal, calibration_path, cal_sum, seq, tri,
                               reporter)
                t0 = time.perf_counter()
                origin, rays = memo_get(memo, ("rays", cal_sum, cam),
                                        lambda: camera_rays(cal, cam))
                t1 = time.perf_counter()
                out = triangulate_columns(origin, rays, columns, cal.projector,
                                          cal.T("projector", "cam1"),
                                          depth_range_mm=tri.depth_range_mm,
                                          lines_per_frame=seq.lines_per_frame,
                                          spacing_px=seq.spacing_px)
                t2 = time.perf_counter()
                carried = {key: pk[f"{cam}/{key}"] for key in CARRIED  # read once
                           + tuple(k for k in CARRIED_IF_THERE if f"{cam}/{k}" in pk)}
                amplitude = carried["amplitude"]
                tol_v = None
                if tri.indirect_ratio > 0:
                    u = (columns if seq.lines_per_frame == 1 else  # float32 throughout
                         columns + out["line"] * np.float32(seq.spacing_px))
                    u = np.where(out["status"] == OK, u, np.float32(np.nan))
                    tol_v = row_tolerance(out["projector_row"])
                    out["explained_by"] = explained_by(
                        u, out["projector_row"], amplitude, tol_u=tol_u, tol_v=tol_v,
                        min_px=tri.indirect_min_px, ratio=tri.indirect_ratio,
                        projector_size=(cal.projector.width, cal.projector.height),
                        glow_px=glow_px(cal[cam], tri.indirect_glow_mrad),
                        z=out["points"][..., 2], focal_px=float(cal[cam].K[0, 0]))
                t3 = time.perf_counter()
                _write_camera(w, cam, out, pk, carried)
                counts = np.bincount(out["status"].ravel(), minlength=len(STATUS_NAMES))
                _check_ambiguity(peaks_path, cam, counts, seq, tri, reporter)
                _check_out_of_gate(peaks_path, cam, counts,
                                   columns.shape[0] * columns.shape[1], tri, reporter)
                n_ind = int((out["explained_by"] >= 0).sum()) if "explained_by" in out else 0
                summary[cam] = {"valid": int(counts[0]),
                                "status": {STATUS_NAMES[i]: int(c) for i, c in
                                           enumerate(counts)},
                                "indirect": n_ind, "indirect_tol_rows": tol_v,
                                "rays_seconds": t1 - t0, "solve_seconds": t2 - t1,
                                "indirect_seconds": t3 - t2}
                for key in ("noise_dn", "noise_level_dn"):
                    w.set_attr(key, pk.file[cam].attrs.get(key, np.nan), group=cam)
                if tol_v is not None:
                    w.set_attr("indirect_tol_rows", tol_v, group=cam)
                reporter.info(f"{cam}: {counts[0]} valid points, {n_ind} explained as "
                              f"indirect light ({t3 - t0:.2f} s)")
                if ply:
                    ok = out["status"] == 0
                    cand = np.broadcast_to(np.arange(ok.shape[2], dtype=np.uint8), ok.shape)
                    clouds.append((out["points"][ok], amplitude[ok], cand[ok],
                                   np.full(int(ok.sum()), ci + 1, np.uint8)))
        if ply:
            xyz = np.concatenate([c[0] for c in clouds])
            amplitude = np.concatenate([c[1] for c in clouds])
            files.put(ply, encode_ply(
                xyz, scalars={"amplitude": amplitude,
                              "candidate": np.concatenate([c[2] for c in clouds]),
                              "camera": np.concatenate([c[3] for c in clouds])},
                quality=amplitude,
                comments=["turbid3d triangulate: candidate points in camera 1's frame (mm)",
                          "quality: peak amplitude (DN)"]))
            if not len(xyz):
                reporter.warn(f"{ply}: no valid candidate points; {EMPTY_CLOUD_NOTE}")
    return summary


def _write_camera(w, cam, out, pk, carried):
    g = f"{cam}/"
    w.put(g + "point", out["points"], units="mm",
          doc="candidate point in camera 1's frame, (H, W, K, 3), strongest first "
              "(NaN: invalid, see status)")
    w.put(g + "residual_px", out["residual_px"], units="projector px",
          doc="|projected column - measured column| at the solution")
    w.put(g + "projector_row", out["projector_row"], units="projector px",
          doc="projector row of the solution")
    w.put(g + "line", out["line"], units="index",
          doc="which line of the frame (lines_per_frame > 1), -1: none")
    w.put(g + "status", out["status"], units="code",
          doc="; ".join(f"{k} {v}" for k, v in STATUS_NAMES.items()))
    if "explained_by" in out:
        w.put(g + "explained_by", out["explained_by"], units="index",
              doc="indirect-light test: flat index (m * W + n) * K + k of the stronger "
                  "candidate of this camera that explains this one as glow or "
                  "interreflection (at the same projector pixel, the closest in column; "
                  "as glow within the reach, the nearest in the image); -1: none")
    for key, data in carried.items():
        ds = pk.dataset(f"{cam}/{key}")
        w.put(g + key, data, units=ds.attrs["units"], doc=ds.attrs["doc"])
