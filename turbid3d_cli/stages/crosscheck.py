"""`crosscheck`: candidate points of both cameras -> trust class per pixel (kind 'crosscheck').

Runs `core.crosscheck` from camera 1's side (the reference) and from camera 2's side, then
the surface check (`core.surface`: a Trusted1 point a projector column off the robust
local surface of its camera's other Trusted1 points, or whose match is in the other
camera, becomes Untrusted3; `surface_check` in the rig, `--no-surface-check`), and
reports whether the two directions agree. Writes, next to the HDF5 output:

    <stem>_trusted.ply   camera 1's Trusted1 points (green), chosen candidate (fused with
                         camera 2's measurement with --fuse)
    <stem>_classes.ply   every camera-1 candidate, coloured by its pixel's trust class
                         (paper Fig. 11), with scalars trust, candidate, match, amplitude
    <stem>_classes.png   class maps of camera 1 | camera 2

Threshold t: processing.crosscheck.t_mode ``fixed`` uses t_mm, in mm or ``auto``: the t
the calibration implies for noise-free peaks at the rig's working distance Z_w
(`core.crosscheck.auto_threshold_mm`: ``t_sigma x sqrt(s1^2 + s2^2)`` with each camera's
column floor only); ``scaled`` (the bundled rigs') gives each pair the t of its mean
depth z, ``t(z) = t_sigma x sqrt((column floor as depth at z)^2 + (footprint at z)^2)``
(`core.crosscheck.scaled_threshold_law`): the cameras' disagreement on a true point grows
with depth, as z^2 for a column error and as z for the footprint of the matched pixel,
so one t in mm is loose near the rig and tight far from it. The law depends on the
optics and baselines only, not on where the cameras are aimed (until session 13 it was
``t_mm x z / Z_w``, which tied t to the toe-in); a t_mm in mm scales it to hold at Z_w.
``depth`` uses
``t = t_sigma x sqrt(s1^2 + s2^2)`` with each candidate's predicted depth uncertainty
``s = Z^2 / (f_p B) x sigma_u``: Z its depth in its camera, f_p the projector's focal
length (columns), B the camera-projector baseline, and sigma_u its column uncertainty,
``sqrt((step_px x sigma_d)^2 + FLOOR^2)``: sigma_d the position noise of its peak
(`core.peaks.position_sigma_frames`: the capture's noise, the shot noise of the
pedestal under the peak and the peak's own), plus a floor for interpolation bias and
calibration. The sigmas are computed for t(Z), --fuse and the surface check (so on every
run with the rig's default)
and kept as `sigma_mm` (per candidate; the trusted PLY's `sigma_mm` per point, the fused
point's with --fuse, whose `fused_sigma_mm` the HDF5 keeps too).
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import load_rig
from ..core.crosscheck import (FOOTPRINT_SIGMA_PX, MATCH_NAMES, OFF_SURFACE, TRUST_COLOURS,
                               TRUST_NAMES, TRUSTED1, auto_threshold_mm, chosen_values,
                               class_colours, convergence_depth_mm, crosscheck_camera,
                               direction_agreement, fuse_points, law_threshold_mm,
                               scaled_threshold_law, trust_from_matches,
                               working_distance_mm)
from ..core.figures import class_map_image
from ..core.peaks import position_sigma_frames
from ..core.surface import surface_rule, surface_test
from ..core.triangulation import column_baseline_mm, depth_sigma_mm
from ..errors import InputError
from ..io.calibration import read_calibration
from ..io.hdf5 import ArtifactWriter, Kept, read_artifact
from ..io.atomic import atomic_files
from ..io.images import encode_png
from ..io.ply import EMPTY_CLOUD_NOTE, encode_ply
from ..models import Sequence
from .common import (CALIBRATION_ATTR, CALIBRATION_GEOMETRY_ATTR, QUIET, Reporter,
                     check_image_size, check_outputs, check_sweep_geometry, checksum_file,
                     geometry_digest, provenance, warn_about_calibration)

COLUMN_SIGMA_FLOOR_PX = 0.05  # projector px: interpolation bias + calibration floor


@dataclass(frozen=True)
class CrosscheckOptions:
    """Overrides of the rig's processing.crosscheck (None: the rig's value)."""

    t_mode: str | None = None
    t_mm: float | None = None
    t_sigma: float | None = None
    radius_px: int | None = None
    fuse: bool = False
    surface_check: bool | None = None


def candidate_sigma_mm(points, position, amplitude, width, *, cal, camera, noise_dn,
                       gain_dn_per_e, interpolator, step_px, pedestal=None,
                       noise_level_dn=float("nan")):
    """Predicted depth uncertainty (mm) of every candidate of one camera (H, W, K): the
    position noise of its peak (`core.peaks.position_sigma_frames`: the capture's noise,
    the shot noise of the pedestal it stands on above the level the noise was measured
    at, `noise_level_dn`, and the peak's own shot noise) in projector columns, with
    COLUMN_SIGMA_FLOOR_PX in quadrature, through the depth step of one column. Without a
    measured `pedestal` or level (older artifacts) the pedestal term is left out."""
    dev = cal[camera]
    proj = cal.projector
    T = dev.T_dev_cam1
    points = np.asarray(points, np.float32)
    out = np.full(points.shape[:-1], np.nan, np.float32)
    valid = np.isfinite(points[..., 2])  # only where there is a point: most slots are empty
    z = points[valid] @ T[2, :3].astype(np.float32) + np.float32(T[2, 3])
    baseline = column_baseline_mm(cal, camera)
    extra = 0.0
    if pedestal is not None and np.isfinite(noise_level_dn):
        extra = np.asarray(pedestal, np.float32)[valid] - np.float32(noise_level_dn)
    frames = position_sigma_frames(np.asarray(position)[valid], np.asarray(amplitude)[valid],
                                   np.asarray(width)[valid], noise_dn=noise_dn,
                                   gain_dn_per_e=gain_dn_per_e, interpolator=interpolator,
                                   pedestal_dn=extra)
    sigma_u = np.sqrt((step_px * np.nan_to_num(frames, nan=0.0)) ** 2
                      + COLUMN_SIGMA_FLOOR_PX ** 2)
    out[valid] = depth_sigma_mm(z, focal_px=proj.K[0, 0], baseline_mm=baseline,
                                column_sigma_px=sigma_u)
    return out


def run(rig_path, points_path, calibration_path, output,
        options: CrosscheckOptions = CrosscheckOptions(), reporter: Reporter = QUIET,
        keep: Kept | None = None) -> dict:
    """Write a 'crosscheck' artifact and, beside it, the PLYs and the class map
    (`output_files`). `keep`: take the points from memory (`io.hdf5.Kept`)."""
    check_outputs(output_files(output).values(), [rig_path, points_path, calibration_path])
    rig = load_rig(rig_path)
    cal = read_calibration(calibration_path)
    warn_about_calibration(cal, calibration_path, reporter, rig)
    check_sweep_geometry(rig, cal, calibration_path)
    params = parameters(rig, cal, calibration_path, options)
    t_mode, t_sigma, t_rule = params["t_mode"], params["t_sigma"], params["t_rule"]
    t_mm = float("nan") if params["t_mm"] is None else params["t_mm"]
    radius = params["neighbourhood_px"]
    prov = provenance("crosscheck", params, [rig_path, points_path, calibration_path])
    with read_artifact(points_path, "points", keep) as pts:
        pattrs = pts.attrs
        cams = pattrs["cameras"]
        if not {"cam1", "cam2"} <= set(cams):
            raise InputError(f"{points_path}: the cross-check needs cam1 and cam2, it holds "
                             f"{', '.join(cams)}")
        seq = Sequence.from_dict(pattrs["sequence"])
        # points made before the interpolator was recorded: the rig's
        interpolator = pattrs.get("interpolator", rig.processing.scan.interpolator)
        data = {}
        for cam in ("cam1", "cam2"):
            if cam not in cal.devices:
                raise InputError(f"{calibration_path}: has no camera {cam!r}")
            data[cam] = {k: pts[f"{cam}/{k}"] for k in ("point", "position", "amplitude",
                                                         "width")}
            check_image_size(points_path, cam, "points", data[cam]["point"].shape, cal,
                             calibration_path)
            # older artifacts have no indirect-light test: nothing is explained
            data[cam]["indirect"] = (pts[f"{cam}/explained_by"] >= 0
                                     if f"{cam}/explained_by" in pts.file else None)
            data[cam]["noise_dn"] = float(pts.file[cam].attrs.get("noise_dn", np.nan))
            # older artifacts have no pedestals: sigma from the capture's noise alone
            data[cam]["noise_level_dn"] = float(pts.file[cam].attrs.get("noise_level_dn",
                                                                        np.nan))
            needs_sigma = t_mode == "depth" or options.fuse or params["surface_check"]
            data[cam]["pedestal"] = (pts[f"{cam}/pedestal"] if needs_sigma
                                     and f"{cam}/pedestal" in pts.file else None)
        if _made_with_another(pattrs, cal, calibration_path):
            reporter.warn(f"{points_path}: was triangulated with another calibration "
                          f"({pattrs.get('calibration')}) than {calibration_path}: the "
                          f"cross-check then compares points made with one with cameras "
                          f"placed by the other, and true points may fail it; triangulate "
                          f"again with this calibration")
    surface_check = params["surface_check"]
    if (surface_check and not all(np.isfinite(data[c]["noise_dn"]) for c in data)
            and not (t_mode == "depth" or options.fuse)):  # (those refuse it, below)
        surface_check = False  # (no sigmas to judge the points by)
        reporter.warn(f"{points_path}: no measured noise (scanned with a fixed threshold on "
                      f"a sweep too short to measure it): the surface check, which needs "
                      f"each point's predicted sigma, is left out (the trust table alone)")
    if t_mode == "depth" or options.fuse or surface_check:  # t(Z), weights, the surface
        for cam in data:
            d = data[cam]
            if not np.isfinite(d["noise_dn"]):
                raise InputError(f"{points_path}: {cam} has no measured noise (scanned with "
                                 f"a fixed threshold on a sweep too short to measure it), "
                                 f"which t(Z) and --fuse need; use t_mode fixed, no --fuse")
            d["sigma"] = candidate_sigma_mm(
                d["point"], d["position"], d["amplitude"], d["width"], cal=cal, camera=cam,
                noise_dn=d["noise_dn"], gain_dn_per_e=rig.sensor.gain_dn_per_e,
                interpolator=interpolator, step_px=seq.step_px, pedestal=d["pedestal"],
                noise_level_dn=d["noise_level_dn"])
    res = {}
    for cam, other in (("cam1", "cam2"), ("cam2", "cam1")):
        law = params["t_law"][other] if params["t_law"] else None
        kw = ({"t_law": law} if law else {"t_mm": t_mm} if t_mode != "depth" else
              {"sigma": data[cam]["sigma"], "other_sigma": data[other]["sigma"],
               "t_sigma": t_sigma})
        res[cam] = crosscheck_camera(data[cam]["point"], data[other]["point"], cal[other],
                                     cal.T(other, "cam1"), radius_px=radius,
                                     indirect=data[cam]["indirect"],
                                     other_indirect=data[other]["indirect"], **kw)
    off_surface = _surface_check(res, data, cal) if surface_check else None
    for cam, other in (("cam1", "cam2"), ("cam2", "cam1")):
        if options.fuse:
            res[cam]["fused_point"], res[cam]["fused_sigma"] = fuse_points(
                res[cam]["chosen_point"], data[other]["point"], res[cam]["pixel"],
                res[cam]["chosen"], t_mm, sigma=data[cam]["sigma"],
                other_sigma=data[other]["sigma"],
                t_sigma=t_sigma if t_mode == "depth" else None,
                trusted=res[cam]["trust"] == TRUSTED1, other_indirect=data[other]["indirect"],
                t_law=params["t_law"][other] if params["t_law"] else None, with_sigma=True,
                radius_px=radius, origin=cal[cam].centre_cam1)
    agreement = {}
    for cam, other in (("cam1", "cam2"), ("cam2", "cam1")):
        r = res[cam]
        pix = chosen_values(r["pixel"], r["chosen"])
        agreement[f"{cam}_trusted1_seen_by_{other}_as"] = direction_agreement(
            r["trust"], pix, res[other]["trust"])
    counts = {cam: {TRUST_NAMES[i]: int(c) for i, c in
                    enumerate(np.bincount(res[cam]["trust"].ravel(),
                                          minlength=len(TRUST_NAMES)))} for cam in res}
    attrs = {k: pattrs[k] for k in ("capture", "ntu", "sequence", "peaks", "calibration")
             if k in pattrs}
    attrs.update(points=str(Path(points_path).resolve()), trust_names=json.dumps(TRUST_NAMES),
                 trust_colours_rgb=json.dumps(TRUST_COLOURS.tolist()), t_mode=t_mode,
                 t_mm=t_mm, t_rule=t_rule, t_sigma=t_sigma, neighbourhood_px=radius,
                 t_ref_mm=float("nan") if params["t_ref_mm"] is None else params["t_ref_mm"],
                 agreement=json.dumps(agreement), class_counts=json.dumps(counts),
                 cameras=json.dumps(["cam1", "cam2"]), surface_check=surface_check,
                 off_surface=json.dumps(off_surface))
    files = output_files(output)
    # the PLYs and the class map (numpy and encoding, one core) are made on a thread while
    # the HDF5 is deflated and written; all four are renamed into place only once every
    # one is complete (a full disk half-way leaves an earlier run's set as it was)
    with ThreadPoolExecutor(1, thread_name_prefix="turbid3d-ply") as side, \
            atomic_files() as outputs:
        beside = side.submit(_encode_beside, files, res, data)
        with ArtifactWriter(output, "crosscheck", prov, attrs=attrs, shuffle=False,
                            files=outputs) as w:
            for cam in ("cam1", "cam2"):
                _write_camera(w, cam, res[cam], data[cam])
        for path, contents in beside.result().items():
            outputs.put(path, contents)
    if counts["cam1"]["Trusted1"] == 0:
        reporter.warn(f"{files['trusted_ply']}: no Trusted1 points; {EMPTY_CLOUD_NOTE}")
    if not np.isfinite(data["cam1"]["point"][..., 0]).any():
        reporter.warn(f"{files['classes_ply']}: no valid candidates; {EMPTY_CLOUD_NOTE}")
    return {"counts": counts, "agreement": agreement, "t_mode": t_mode, "t_mm": t_mm,
            "t_rule": t_rule, "off_surface": off_surface,
            "files": [str(f) for f in files.values()]}


def _surface_check(res, data, cal) -> dict:
    """`core.surface.surface_test` on both cameras' results: a Trusted1 point off its
    surface (or whose partner is off the other camera's) gets the match class
    Off-surface, and its pixel becomes Untrusted3. Keeps the residual maps in `res` and
    returns {camera: points demoted}."""
    cams = {cam: {"trust": r["trust"], "chosen": r["chosen"], "points": data[cam]["point"],
                  "sigma": data[cam]["sigma"], "t_mm": r["t_mm"],
                  "other_index": r["other_index"], "T_cam1": cal[cam].T_dev_cam1,
                  "baseline_mm": column_baseline_mm(cal, cam)}
            for cam, r in res.items()}
    tested = surface_test(cams, focal_px=float(cal.projector.K[0, 0]))
    demoted = {}
    for cam, r in res.items():
        t = tested[cam]
        m, n = np.nonzero(t["off"])
        r["match"][m, n, r["chosen"][m, n]] = OFF_SURFACE
        r["trust"] = trust_from_matches(r["match"])
        r["surface_residual"] = t["residual_mm"]
        r["partner_surface_residual"] = t["partner_residual_mm"]
        demoted[cam] = int(m.size)
    return demoted


def _made_with_another(pattrs, cal, calibration_path) -> bool:
    """The points were triangulated with a calibration whose geometry is not `cal`'s
    (points of older versions, which recorded only the file's checksum: another file)."""
    geometry = pattrs.get(CALIBRATION_GEOMETRY_ATTR)
    if geometry is not None:
        return geometry != geometry_digest(cal)
    made_with = pattrs.get(CALIBRATION_ATTR)
    return made_with is not None and made_with != checksum_file(calibration_path)


def parameters(rig, cal, calibration_path, options: CrosscheckOptions) -> dict:
    """The cross-check's settings for this rig, calibration and options, resolved (t_mm
    auto worked out), as its artifact's provenance records them."""
    cc = rig.processing.crosscheck
    t_mode = options.t_mode or cc.t_mode
    t_sigma = options.t_sigma or cc.t_sigma
    t_ref, laws = None, None
    if t_mode == "scaled":
        t_mm, t_rule, t_ref, laws = _scaled(rig, cal, calibration_path, options.t_mm, t_sigma)
        if laws is None:  # a t in mm with no working distance to hold it at: as it is
            t_mode = "fixed"
    elif t_mode == "fixed":
        t_mm, t_rule = threshold_mm(rig, cal, calibration_path, t_mm=options.t_mm,
                                    t_sigma=t_sigma)
    else:  # t(Z) per pair: no single t
        if options.t_mm is not None:  # (a given t would be dropped in silence)
            raise InputError(f"--t-mm {options.t_mm:g}: t_mode depth takes no t in mm (each "
                             f"pair's t(Z) is t_sigma = {t_sigma:g} x its predicted depth "
                             f"uncertainty); leave --t-mm out, or give --t-mode fixed or "
                             f"scaled with it")
        t_mm, t_rule = None, "unused (t_mode depth: t(Z) per candidate pair)"
    radius = cc.neighbourhood_px if options.radius_px is None else options.radius_px
    return {"t_mode": t_mode, "t_mm": t_mm, "t_rule": t_rule, "t_ref_mm": t_ref,
            "t_law": laws, "t_sigma": t_sigma,
            "neighbourhood_px": radius, "fuse": options.fuse,
            "surface_check": (cc.surface_check if options.surface_check is None
                              else options.surface_check),
            "surface_rule": surface_rule(),
            "column_sigma_floor_px": COLUMN_SIGMA_FLOOR_PX,
            "calibration": os.path.abspath(calibration_path), "rig": rig.name}


def scaled_laws(rig, cal, *, t_sigma=None):
    """({camera matched into: (a, b)} of `core.crosscheck.scaled_threshold_law`, the depth
    an auto t is reported at, where that is, the reason there is no working distance or
    None) for the rig's t_sigma (unless given). The law depends on the optics and the
    baselines only; it is reported at the working distance Z_w, or at the middle of the
    depth gate for cameras that do not converge. ValueError (saying why) if no law."""
    cc, tri = rig.processing.crosscheck, rig.processing.triangulate
    t_sigma = cc.t_sigma if t_sigma is None else t_sigma
    laws = {cam: scaled_threshold_law(cal, cam, t_sigma=t_sigma,
                                      column_sigma_px=COLUMN_SIGMA_FLOOR_PX)
            for cam in ("cam1", "cam2")}
    gate = tri.depth_range_mm
    try:
        return laws, working_distance_mm(cal, gate), "the working distance", None
    except ValueError as exc:
        return laws, 0.5 * (gate[0] + gate[1]), "the middle of the depth gate", str(exc)


def scaled_auto_threshold(rig, cal, *, t_sigma=None) -> float:
    """The rig's auto t (mm) in t_mode scaled: its law for matching camera 1's candidates
    into camera 2 at the depth `scaled_laws` reports it at. ValueError saying why not."""
    laws, z, _, _ = scaled_laws(rig, cal, t_sigma=t_sigma)
    return float(law_threshold_mm(laws["cam2"], z))


def _scaled(rig, cal, calibration_path, t_mm, t_sigma):
    """(t at the working distance, its rule, that distance, `scaled_laws`' laws) for
    t_mode scaled: `auto` takes the laws as they are, a t in mm scales them to hold at the
    working distance Z_w (and with no Z_w stays fixed: laws None)."""
    cc = rig.processing.crosscheck
    t_mm = cc.t_mm if t_mm is None else t_mm
    try:
        laws, z, where, no_z_w = scaled_laws(rig, cal, t_sigma=t_sigma)
    except ValueError as exc:
        if t_mm == "auto":
            raise InputError(f"{calibration_path}: the rig's processing.crosscheck.t_mm is "
                             f"auto, but {exc}; give t_mm in mm in {rig.source} (or "
                             f"--t-mm)") from None
        return float(t_mm), f"given in mm (rig config or --t-mm); not scaled: {exc}", \
            None, None
    if t_mm != "auto" and no_z_w is not None:
        return (float(t_mm), f"given in mm (rig config or --t-mm); not scaled (t_mode "
                             f"fixed): {no_z_w} to scale it from", None, None)
    at = float(law_threshold_mm(laws["cam2"], z))  # camera 1's candidates, into camera 2
    shape = (f"t(z) = {t_sigma:g} x sqrt((the column floor ({COLUMN_SIGMA_FLOOR_PX} px) of "
             f"both cameras as depth at z)^2 + (the footprint of a pixel of the other camera "
             f"({FOOTPRINT_SIGMA_PX:.2f} px) at z)^2), z the pair's mean depth")
    if t_mm == "auto":
        return at, f"auto, scaled: {shape}; {at:.1f} mm at {where} {z:.0f} mm", z, laws
    k = float(t_mm) / at
    laws = {cam: (k * a, k * b) for cam, (a, b) in laws.items()}
    return (float(t_mm), f"given in mm (rig config or --t-mm) at the working distance "
                         f"{z:.0f} mm, scaled with depth as {shape}", z, laws)


def output_files(output) -> dict:
    """What `run` writes for the artifact path `output`: the HDF5 and, beside it,
    <stem>_trusted.ply, <stem>_classes.ply, <stem>_classes.png."""
    out = Path(output)
    stem = out.with_suffix("")
    return {"h5": out, "trusted_ply": Path(f"{stem}_trusted.ply"),
            "classes_ply": Path(f"{stem}_classes.ply"),
            "classes_png": Path(f"{stem}_classes.png")}


def threshold_mm(rig, cal, calibration_path, *, t_mm=None, t_sigma=None):
    """(t in mm, how it was chosen) for t_mode fixed and scaled (where it is the t at the
    working distance): `t_mm`, else the rig's t_mm; a
    number as it is, ``auto`` derived from the calibration
    (`core.crosscheck.auto_threshold_mm`). InputError, in one line, if auto cannot be."""
    cc = rig.processing.crosscheck
    t_mm = cc.t_mm if t_mm is None else t_mm
    if t_mm != "auto":
        return float(t_mm), "given in mm (rig config or --t-mm)"
    t_sigma = cc.t_sigma if t_sigma is None else t_sigma
    try:
        t = auto_threshold(rig, cal, t_sigma=t_sigma)
    except ValueError as exc:
        raise InputError(f"{calibration_path}: the rig's processing.crosscheck.t_mm is auto, "
                         f"but {exc}; give t_mm in mm in {rig.source} (or --t-mm)") from None
    return t, (f"auto: {t_sigma} x the column floor ({COLUMN_SIGMA_FLOOR_PX} px) of both "
               f"cameras at the working distance {convergence_depth_mm(cal):.0f} mm")


def auto_threshold(rig, cal, *, t_sigma=None):
    """The rig's `auto` t (mm) for this calibration (`core.crosscheck.auto_threshold_mm`
    with the rig's t_sigma, unless given, and depth gate); ValueError saying why not."""
    cc, tri = rig.processing.crosscheck, rig.processing.triangulate
    return auto_threshold_mm(cal, t_sigma=cc.t_sigma if t_sigma is None else t_sigma,
                             column_sigma_px=COLUMN_SIGMA_FLOOR_PX,
                             depth_range_mm=tri.depth_range_mm)


def _write_camera(w, cam, r, d):
    g = f"{cam}/"
    w.put(g + "trust", r["trust"], units="class",
          doc="trust class per pixel: " + ", ".join(f"{i} {n}" for i, n in
                                                     enumerate(TRUST_NAMES)))
    w.put(g + "match", r["match"], units="class",
          doc="per candidate: " + ", ".join(f"{i} {n}" for i, n in enumerate(MATCH_NAMES)))
    w.put(g + "distance", r["distance"], units="mm",
          doc="distance to the closest candidate of the other camera (NaN: None)")
    w.put(g + "t_mm", r["t_mm"], units="mm", doc="Close/Far threshold used per candidate")
    w.put(g + "other_pixel", r["pixel"], units="px",
          doc="(row, col) of the candidate's projection in the other camera (-1: outside)")
    w.put(g + "chosen", r["chosen"], units="index",
          doc="chosen candidate (minimises the distance; strongest if none matched; -1)")
    w.put(g + "chosen_point", r["chosen_point"], units="mm",
          doc="the chosen candidate's point in camera 1's frame")
    w.put(g + "chosen_distance", r["chosen_distance"], units="mm",
          doc="the chosen candidate's distance to the other camera")
    if "fused_point" in r:
        w.put(g + "fused_point", r["fused_point"], units="mm",
              doc="Trusted1: the chosen point fused with the other camera's candidate at "
                  "the pixel it projects to (if Close), weighted by the inverse of their "
                  "predicted depth variances; other pixels: the chosen point")
        w.put(g + "fused_sigma_mm", r["fused_sigma"], units="mm",
              doc="predicted depth uncertainty of fused_point (s1 s2 / sqrt(s1^2 + s2^2) "
                  "where fused, the chosen candidate's own where not)")
    if "surface_residual" in r:
        w.put(g + "surface_residual_mm", r["surface_residual"], units="mm",
              doc="Trusted1 (before the surface check): depth of the chosen point less "
                  "that of the robust local surface of this camera's Trusted1 neighbours "
                  "(core.surface; NaN: not tested)")
        w.put(g + "partner_surface_residual_mm", r["partner_surface_residual"], units="mm",
              doc="the same for the other camera's candidate it matched, in the other "
                  "camera's image (NaN: not tested)")
    w.put(g + "point", d["point"], units="mm", doc="all candidates (camera 1's frame)")
    w.put(g + "amplitude", d["amplitude"], units="DN", doc="candidate peak amplitude")
    if "sigma" in d:
        w.put(g + "sigma_mm", d["sigma"], units="mm", doc="predicted depth uncertainty")
    w.set_attr("noise_dn", d["noise_dn"], group=cam)


def _encode_beside(files, res, data) -> dict:
    """{path: the file's contents} of the PLYs and the class map (`output_files`)."""
    out = _encode_plys(files, res["cam1"], data["cam1"])
    out[files["classes_png"]] = encode_png(class_map_image(res["cam1"]["trust"],
                                                           res["cam2"]["trust"]))
    return out


def _encode_plys(files, r, d) -> dict:
    """{path: contents} of the trusted cloud and of every candidate by class."""
    trusted = r["trust"] == TRUSTED1
    fused = "fused_point" in r  # --fuse: the trusted cloud is the fused one
    xyz = (r["fused_point"] if fused else r["chosen_point"])[trusted]
    amp = chosen_values(d["amplitude"], r["chosen"])[trusted]
    scalars = {"amplitude": amp.astype(np.float32), "distance": r["chosen_distance"][trusted]}
    if fused:  # each point's predicted depth uncertainty, where it is known
        scalars["sigma_mm"] = r["fused_sigma"][trusted]
    elif "sigma" in d:
        scalars["sigma_mm"] = chosen_values(d["sigma"], r["chosen"])[trusted]
    out = {files["trusted_ply"]: encode_ply(
        xyz, rgb=np.broadcast_to(TRUST_COLOURS[TRUSTED1], xyz.shape).astype(np.uint8),
        scalars=scalars, quality=scalars["distance"],
        comments=["turbid3d crosscheck: camera 1 Trusted1 points"
                  + (", fused with camera 2's" if fused else "") + ", camera 1 frame (mm)",
                  "quality: distance (mm) to camera 2's point"])}
    valid = np.isfinite(d["point"][..., 0])
    trust = np.broadcast_to(r["trust"][..., None], valid.shape)[valid]
    cand = np.broadcast_to(np.arange(valid.shape[2], dtype=np.uint8), valid.shape)
    out[files["classes_ply"]] = encode_ply(
        d["point"][valid], rgb=class_colours(trust), quality=trust,
        scalars={"trust": trust.astype(np.uint8), "candidate": cand[valid],
                 "match": r["match"][valid], "amplitude": d["amplitude"][valid]},
        comments=["turbid3d crosscheck: all camera 1 candidates by trust class: "
                  + ", ".join(f"{i} {n}" for i, n in enumerate(TRUST_NAMES)),
                  "quality: trust class"])
    return out
