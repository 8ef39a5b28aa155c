"""`evaluate`: cross-check outputs -> FPR/FNR tables, metrics (JSON/CSV) and figures.

Inputs are 'crosscheck' artifacts, grouped by a **label** per input: the user's (`labels`:
a number is a turbidity in NTU, anything else is free text such as "dive3-0412"), else the
artifact's recorded NTU (simulated captures), else the file's stem. Several inputs share a
label only as t modes of one capture (evaluated side by side). Label sets come from

* **truth**: the simulator's ground truth of the capture (found through the capture
  folder recorded in the artifacts). Positive = the pixel sees a surface that the
  projector lights and the other camera sees; negative = the pixel sees open water;
  excluded = a surface in the projector's shadow (forward scatter lights it, and a point
  there can be right), hidden from the other camera or beyond the rig's depth gate, or a
  silhouette pixel (its 3 x 3 neighbourhood mixes surface and water, or depths more than
  t apart: its signal is mixed, its truth is the centre ray's)
  (`core.metrics.labels_from_truth`). Points
  reported on excluded surfaces are still checked for depth ("excluded_wrong_depth" in
  the JSON). The simulator has no radiometric "measurable" flag; the clear-water run
  checks that every such pixel is indeed measured in clear water (baseline FNR ~0);
* **reference**: a clear-water capture processed by the same pipeline (the paper's
  protocol): positive = Trusted1 there, excluded = reported but not verified there, and
  its silhouette pixels as above;
* **detectable** (with truth and a reference): truth positives whose ballistic signal is
  still above this capture's threshold: the reference's amplitude times the extra
  Beer-Lambert loss exp(-(c - c_ref)(r_camera + r_projector)). Pixels that no method
  could measure at this turbidity are excluded, so its FNR is the method's own.
* **measured** (with truth): truth positives the baseline reports at the right depth
  (`_measured_labels`): its FNR is what a method loses of the baseline's correct points,
  where forward-scattered light still gives right peaks the detectable model ignores.

A reported positive is at the **wrong depth** when it is farther from the true point than
the rig's t or one projector column's depth step at that depth, whichever is larger.

Methods (camera 1, the reference camera): the paper's **baseline** (strongest peak,
amplitude >= the scan threshold, depth gate), the baseline swept over its amplitude
threshold (**ROC**), the baseline after a **statistical outlier filter** (Open3D's
defaults: 20 neighbours, 2 sigma), the **cross-check** (Trusted1 only), and the
cross-check followed by the same outlier filter. **Other methods** (`other_methods`: a name, a
label and a depth map each) are judged beside them by the same labels and yardsticks:
a method's result is its depth map in camera 1's image, z in mm in camera 1's frame
(not the range along the ray), no point where it is not a positive finite number, or its
point cloud (a PLY of x y z in mm in camera 1's frame), made such a depth map: each point
at the pixel its projection is nearest to, the nearest point where several fall in one;
each pixel's point is its ray (the calibration's camera 1, distortion removed) at that z.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np

from ..config import load_rig
from ..core import figures
from ..core.geometry import depth_map_from_points, device_rays, project, transform
from ..core.crosscheck import OFF_SURFACE, TRUSTED1, chosen_values
from ..core.metrics import (EXCLUDED, POSITIVE, at_particles, boundary_pixels,
                            labels_from_reference, labels_from_truth,
                            plane_precision, planar_surfaces, rates, roc_curve,
                            sigma_calibration, statistical_outlier_filter,
                            strongest_peak)
from ..core.snow import PATCH as SNOW_RADIUS_PX
from ..core.triangulation import column_baseline_mm, sweep_geometry_problem
from ..errors import InputError, Turbid3dError
from ..io.atomic import atomic_files
from ..io.calibration import read_calibration
from ..io.capture import read_capture
from ..io.hdf5 import ArtifactWriter, read_artifact
from ..io.images import encode_png, read_depth_map
from ..io.ply import read_ply
from . import crosscheck
from .common import QUIET, Reporter, check_outputs, provenance

#: the files evaluate writes into its output folder (and figures/)
OUTPUT_FILES = ("evaluation.h5", "metrics.json", "metrics.csv", "table.txt")

ROC_POINTS = 40
#: a label that is a plain decimal number is a turbidity in NTU
_NUMBER = re.compile(r"(\d+(\.\d*)?|\.\d+)", re.ASCII)


#: the method name of a cross-check by its t_mode: the rigs' default (scaled) is plain
#: "cross-check"; the FPR gain and the figures take the first of these present
METHOD_OF_T_MODE = {"scaled": "cross-check", "fixed": "cross-check fixed t",
                    "depth": "cross-check t(Z)"}


#: the name suffix of a cross-check's trust table alone (the paper's rule): its Trusted1
#: and the pixels the surface check demoted
TABLE_ONLY = " table only"


def _main_cross_check(methods):
    """The name of the cross-check the FPR gain and the figures use, or None."""
    return next((n for n in METHOD_OF_T_MODE.values() if n in methods), None)


def _load(path):
    with read_artifact(path, "crosscheck") as a:
        at = a.attrs
        d = {"path": str(path), "attrs": at, "ntu": float(at.get("ntu", math.nan)),
             "t_mode": at.get("t_mode", "fixed")}
        for cam in ("cam1", "cam2"):
            d[cam] = {k: a[f"{cam}/{k}"] for k in ("trust", "chosen_point", "point",
                                                    "amplitude")}
            if f"{cam}/fused_point" in a:  # crosscheck --fuse
                d[cam]["fused_point"] = a[f"{cam}/fused_point"]
            if f"{cam}/sigma_mm" in a:  # the chosen candidate's sigma (not in artifacts
                # of --no-surface-check without --fuse or t(Z), nor of versions < 0.3)
                d[cam]["sigma"] = chosen_values(a[f"{cam}/sigma_mm"], a[f"{cam}/chosen"])
            if f"{cam}/fused_sigma_mm" in a:
                d[cam]["fused_sigma"] = a[f"{cam}/fused_sigma_mm"]
            if at.get("surface_check"):  # the pixels it demoted (Trusted1 by the table)
                d[cam]["off_surface"] = chosen_values(a[f"{cam}/match"],
                                                      a[f"{cam}/chosen"]) == OFF_SURFACE
    d["threshold_dn"], d["noise_dn"] = _scan_levels(at)
    return d


def _note_reference_among_inputs(runs, ref, reporter):
    """Say where the reference is an input too (a shell glob over a night's outputs takes
    it): against the truth its rates are its own, against the reference it is compared
    with itself, so that table's row of it is zeros by construction."""
    key = Path(ref["path"]).resolve()
    if any(Path(r["path"]).resolve() == key for r in runs):
        reporter.info(f"{ref['path']}: is the reference and an input: its row against the "
                      f"reference compares it with itself (zeros); its rows against the "
                      f"truth are its own")


def _check_same_scene(runs, ref):
    """InputError where the simulator recorded another scene or rig for an input than for
    the reference (capture.yaml's `extra`): the clear-water protocol compares a capture
    with one of the same scene and view. Real captures record no scene: nothing to check."""
    ref_cap, _ = _capture_of(ref)
    ref_extra = ref_cap.extra if ref_cap is not None else {}
    for r in runs:
        cap, _ = _capture_of(r)
        extra = cap.extra if cap is not None else {}
        for key in ("scene", "rig"):
            a, b = extra.get(key), ref_extra.get(key)
            if a and b and a != b:
                raise InputError(f"{r['path']}: a capture of {key} {a!r}, but the reference "
                                 f"{ref['path']} is of {key} {b!r}; a clear-water reference "
                                 f"must be a capture of the same scene, rig and view")


def _check_rig_fits(rig, rig_path, runs, reporter):
    """Warn, once per input, where camera 1's image is not the size the rig gives it:
    evaluate takes its yardsticks from the rig (t, the depth gate, the sensor's gain), so
    another rig's would judge the input silently by other rules."""
    try:
        dev = rig.camera("cam1")
    except (KeyError, ValueError):
        return
    for r in runs:
        h, w = r["cam1"]["trust"].shape
        if (h, w) != (dev.height, dev.width):
            reporter.warn(f"{r['path']}: camera 1's image is {w} x {h} px, but the rig "
                          f"{rig_path} gives it {dev.width} x {dev.height} "
                          f"(cameras.cam1.resolution); evaluate judges wrong depths and "
                          f"the depth gate by the rig's settings: give the rig the capture "
                          f"was processed with")


def _scan_levels(attrs):
    """Camera 1's scan threshold and measured noise (DN), from the peaks artifact the chain
    started from (NaN where unknown)."""
    p = attrs.get("peaks")
    if p and Path(p).is_file():
        with read_artifact(p, "peaks") as pk:
            a = pk.file["cam1"].attrs
            return float(a.get("threshold_dn", math.nan)), float(a.get("noise_dn", math.nan))
    return math.nan, math.nan


def _capture_of(d):
    """(capture or None, why not): the capture the artifact was scanned from, as
    recorded; `why` names a capture that was recorded but cannot be read (moved)."""
    if "capture_read" not in d:
        cap = d["attrs"].get("capture")
        capture, why = None, None
        if cap:
            try:
                capture = read_capture(cap)
            except Exception as exc:  # the capture moved, or changed: no truth, no error
                why = (f"its capture folder {cap} is not there (moved?)"
                       if not Path(cap).is_dir() else
                       f"its capture {cap} cannot be read ({' '.join(str(exc).split())})")
        d["capture_read"] = (capture, why)
    return d["capture_read"]


def _truth(d, reporter=QUIET):
    """(truth or None, water): the simulator's ground truth through the capture folder.
    Where the capture or its truth file was recorded but is gone, `reporter` says so:
    the truth tables are then left out."""
    capture, why = _capture_of(d)
    if capture is None:
        if why:
            reporter.warn(f"{d['path']}: {why}; tables against a simulator's truth, if "
                          f"it had one, are left out (keep the capture folder, with its "
                          f"truth.h5, where it was scanned)")
        return None, {}
    if capture.truth is None:  # a real capture: no truth to look for
        return None, capture.water
    if not Path(capture.truth).is_file():
        reporter.warn(f"{d['path']}: the capture's ground truth {capture.truth} is not there; "
                      f"its tables against the simulator's truth are left out")
        return None, capture.water
    with read_artifact(capture.truth, "ground_truth") as t:
        truth = {k: t[f"cam1/{k}"] for k in ("point_cam1", "sees_surface", "lit",
                                              "seen_by_other", "surface_id", "range_mm")}
        if "cam1/swept" in t.file:  # a point the sweep cannot localise is not a positive:
            truth["lit"] = t["cam1/swept"]  # excluded, like one in the projector's shadow
        if "cam1/snow_point_cam1" in t.file:  # marine snow: the particles camera 1 sees
            truth["snow"] = (t["cam1/snow_point_cam1"], t["cam1/snow_pixel"])
        truth["object_names"] = t.attrs.get("object_names", [])
    truth["file"] = str(capture.truth)  # (an input of the evaluation's provenance)
    return truth, capture.water


def _in_gate(truth, rig):
    """The truth's lit surface points that the rig's depth gate lets through (z in camera
    1's frame): a surface beyond the gate is outside what the rig was set to measure, so
    no method can report it, and it is excluded like one in the projector's shadow (else
    every method, the baseline too, read 27.7 % FNR with a gate that cut the backdrop)."""
    tri = rig.processing.triangulate
    with np.errstate(invalid="ignore"):
        z = np.asarray(truth["point_cam1"])[..., 2]
        return np.asarray(truth["lit"], bool) & (z >= tri.depth_min_mm) & (
            z <= tri.depth_max_mm)


#: a pixel is detectable if its predicted amplitude is this many sigmas of its noise above
#: the threshold: one whose expected peak is at the threshold is missed half the time by
#: noise alone, whatever the method
DETECTABLE_MARGIN_SIGMA = 2.0


def _detectable(truth, ref, water, ref_water, threshold, cal, *, noise_dn=math.nan,
                gain_dn_per_e=0.0):
    """Truth positives whose reference amplitude survives this water's extra loss, at
    least DETECTABLE_MARGIN_SIGMA noise sigmas above the threshold: the capture's measured
    noise and the peak's own shot noise, sqrt(noise^2 + gain x predicted)."""
    c = float(water.get("c_per_m", math.nan))
    c_ref = float(ref_water.get("c_per_m", 0.0))
    if not (math.isfinite(c) and cal is not None and cal.projector is not None):
        return None
    X = truth["point_cam1"]
    r_proj = np.linalg.norm(X - cal.projector.centre_cam1, axis=-1)
    path_m = (truth["range_mm"] + r_proj) / 1000.0
    a_ref = ref["cam1"]["amplitude"][:, :, 0]
    with np.errstate(invalid="ignore"):
        predicted = np.nan_to_num(a_ref * np.exp(-(c - c_ref) * path_m), nan=0.0)
        noise = 0.0 if not math.isfinite(noise_dn) else noise_dn
        sigma = np.sqrt(noise ** 2 + max(gain_dn_per_e, 0.0) * predicted)
        return predicted - DETECTABLE_MARGIN_SIGMA * sigma >= threshold


def _snow_points(truth, points, reported, t_mm, cal):
    """Reported pixels whose point is one of the truth's marine-snow particles (none
    without snow in the truth), within the wrong-depth tolerance at its depth: a flash of
    one or two frames is localised no better than a column."""
    if truth is None or "snow" not in truth:
        return np.zeros(np.shape(reported), bool)
    X, pix = truth["snow"]
    return at_particles(points, reported, X, pix, tol_mm=_tolerance(X, t_mm, cal),
                        radius_px=SNOW_RADIUS_PX)


def _calibration_of(run):
    """The calibration the run's cross-check was made with, or None if it has moved, is
    missing or cannot be read (results copied to another machine)."""
    path = run["attrs"].get("calibration")
    try:
        return read_calibration(path) if path else None
    except Turbid3dError:
        return None


def _rig_tolerance(rig, run):
    """The rig's t (mm), the evaluation's tolerance for depth jumps and wrong depths: the
    same for every input however each was cross-checked. An `auto` t comes from the
    calibration the first input names or, if that cannot be read (results moved to
    another machine) or gives no auto t (cameras that do not converge inside the gate:
    the cross-check then ran with --t-mm), from the t that input recorded."""
    if rig.processing.crosscheck.t_mm != "auto":
        return float(rig.processing.crosscheck.t_mm)
    path = run["attrs"].get("calibration")
    cal = _calibration_of(run)
    why = f"the calibration it was made with ({path}) cannot be read"
    if cal is not None:  # the t the rig's settings give (scaled: its law at Z_w)
        try:
            if rig.processing.crosscheck.t_mode == "scaled":
                return crosscheck.scaled_auto_threshold(rig, cal)
            return crosscheck.auto_threshold(rig, cal)
        except ValueError as exc:
            why = str(exc)
    recorded = float(run["attrs"].get("t_mm", math.nan))
    if math.isfinite(recorded):
        return recorded
    raise InputError(f"{run['path']}: the rig's processing.crosscheck.t_mm is auto, but {why}, "
                     f"and the input records no t (cross-checked with t_mode depth); give "
                     f"t_mm in mm in {rig.source}")


def _measured_labels(truth_labels, reported, points, true_points, tol_mm):
    """The truth labels with every positive the baseline does not measure at the right
    depth (within `tol_mm`) excluded: what a method loses of the amplitude baseline's
    correct points ("almost no lost true points", the paper's claim), wherever the
    detectable model (Beer-Lambert on the ballistic signal) does not reach: at long
    range or high turbidity forward-scattered light still gives right peaks."""
    with np.errstate(invalid="ignore"):
        right = np.asarray(reported, bool) & (
            np.linalg.norm(np.asarray(points, np.float64) - true_points, axis=-1) <= tol_mm)
    lab = truth_labels.copy()
    lab[(lab == POSITIVE) & ~right] = EXCLUDED
    return lab


def _tolerance(true_points, t_mm, cal):
    """Wrong-depth tolerance per pixel: the rig's t, or the depth step of one projector
    column at that depth (Z^2 / (f_p B)), whichever is larger. Finer errors are precision
    (reported as depth error), not a wrong peak."""
    if true_points is None or cal is None or cal.projector is None:
        return t_mm
    proj = cal.projector
    base = column_baseline_mm(cal, "cam1")
    if not base > 0.0:  # no depth from the sweep (check_sweep_geometry): t alone
        return t_mm
    z = true_points[..., 2]
    with np.errstate(invalid="ignore"):
        return np.fmax(t_mm, z * z / (proj.K[0, 0] * base))


def _assign_labels(runs, given, reporter):
    """Each run's label (text) and NTU (float or None): from `given` (PATH, TEXT) pairs, else
    the artifact's finite `ntu` attribute, else the file's stem (said on stderr)."""
    by_path = {}
    for path, text in given:
        text = str(text).strip()
        if not text or not text.isprintable():
            raise InputError(f"--label {path}={text}: the label after '=' must be printable "
                             f"text or a number (NTU), not empty")
        key = Path(path).resolve()
        if not any(Path(r["path"]).resolve() == key for r in runs):
            raise InputError(f"--label {path}={text}: {path} is not one of the crosscheck "
                             f"inputs")
        if by_path.get(key, text) != text:
            raise InputError(f"--label: {path} is labelled twice ({by_path[key]!r} and "
                             f"{text!r})")
        by_path[key] = text
    for r in runs:
        text = by_path.get(Path(r["path"]).resolve())
        if text is not None:
            ntu = float(text) if _NUMBER.fullmatch(text) else None
            r["label_from"] = "--label"
        elif math.isfinite(r["ntu"]):
            ntu, r["label_from"] = r["ntu"], "its ntu attribute"
        else:
            ntu, text, r["label_from"] = None, Path(r["path"]).stem, "its file name"
            reporter.info(f"{r['path']}: no --label and no NTU recorded: labelled {text!r} "
                          f"after its file name")
        r["label"] = f"{ntu:g}" if ntu is not None else text
        r["label_ntu"] = ntu


def _group_by_label(runs):
    """label -> runs, numeric labels (NTU) ascending, then text labels in input order.

    Runs share a label only as different t modes of one capture (their common baseline and
    truth come from the capture); anything else is ambiguous and refused."""
    groups = {}
    for r in runs:
        group = groups.setdefault(r["label"], [])
        for other in group:
            why = None
            if other["t_mode"] == r["t_mode"]:
                why = f"another {r['t_mode']!r} cross-check"
            elif _source(other) and _source(r) and _source(other) != _source(r):
                why = "a cross-check of another capture"
            if why:
                raise InputError(f"{r['path']}: label {r['label']!r} (from {r['label_from']}) "
                                 f"is also that of {other['path']}, {why}; inputs share a "
                                 f"label only as t modes of one capture: give each its own "
                                 f"--label PATH=TEXT")
        group.append(r)
    ntu = {label: group[0]["label_ntu"] for label, group in groups.items()}
    order = (sorted((k for k in groups if ntu[k] is not None), key=ntu.get)
             + [k for k in groups if ntu[k] is None])
    stems = {}
    for label in order:
        stem = _file_stem(label, ntu[label])
        if stem in stems:
            raise InputError(f"labels {stems[stem]!r} and {label!r} make the same figure file "
                             f"name {stem!r}: choose labels that differ in letters, digits, "
                             f"'.', '-' or '_'")
        stems[stem] = label
    return {label: groups[label] for label in order}


def _source(r):
    return r["attrs"].get("capture") or r["attrs"].get("points")


def _file_stem(label, ntu):
    """The label in figure file names: ntu<NTU>, or the text with anything but letters,
    digits, '.', '-' and '_' replaced by '_'."""
    if ntu is not None:
        return f"ntu{ntu:g}"
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).lstrip(".") or "_"


def _title(label, ntu):
    return f"NTU {label}" if ntu is not None else label


def run(rig_path, crosscheck_paths, output, *, reference=None, labels=(), other_methods=(),
        reporter: Reporter = QUIET):
    """Evaluate; write OUTPUT/metrics.json, metrics.csv, table.txt, evaluation.h5, figures/.

    `labels`: (PATH, TEXT) pairs naming inputs (see the module doc); every output uses the
    label. `other_methods`: (NAME, LABEL, DEPTH MAP PATH) triples, other methods' results for
    the input labelled LABEL (module doc). Returns (table text, metrics dict).
    """
    rig = load_rig(rig_path)
    out = Path(output)
    if out.exists() and not out.is_dir():  # (a file, a device: said now, not after the work)
        raise InputError(f"{out}: is not a folder; evaluate writes a folder of results "
                         f"(table, metrics, figures): give -o a folder's path")
    check_outputs([out / name for name in OUTPUT_FILES],
                  [rig_path, *crosscheck_paths, reference, *(m[2] for m in other_methods)])
    runs = [_load(p) for p in crosscheck_paths]
    if not runs:
        raise InputError("evaluate needs at least one crosscheck artifact")
    ref = _load(reference) if reference else None
    if ref is not None:
        _note_reference_among_inputs(runs, ref, reporter)
    tol = _rig_tolerance(rig, runs[0])
    for r in runs:  # one yardstick for every input: say so where an input used another t
        used = float(r["attrs"].get("t_mm", math.nan))
        if math.isfinite(used) and not math.isclose(used, tol, rel_tol=1e-6):
            reporter.info(f"{r['path']}: cross-checked with t = {used:.2f} mm; wrong depth "
                          f"is judged at the rig's t = {tol:.2f} mm for every input")
    if ref is not None:
        for r in runs:
            a, b = r["cam1"]["trust"].shape, ref["cam1"]["trust"].shape
            if a != b:
                raise InputError(f"{r['path']}: camera 1 is {a} pixels but the reference "
                                 f"{ref['path']} is {b}; a clear-water reference must be a "
                                 f"capture of the same rig and view")
    _check_rig_fits(rig, rig_path, runs + ([ref] if ref is not None else []), reporter)
    if ref is not None:
        _check_same_scene(runs, ref)
    ref_water, ref_truth, truth_files = {}, None, []
    if ref is not None:
        ref_truth, ref_water = _truth(ref, reporter)
        truth_files += [ref_truth["file"]] if ref_truth is not None else []
    cal = None
    _assign_labels(runs, labels or (), reporter)
    groups = _group_by_label(runs)
    others = _other_methods(other_methods, groups)
    metrics = {"tolerance_mm": tol, "ntu": []}
    rows = []
    roc_figs, fig_rows = [], {}
    detectable_noted = False
    for label, group in groups.items():
        first = group[0]
        ntu = first["label_ntu"]
        title = _title(label, ntu)
        truth, water = _truth(first, reporter)
        truth_files += [truth["file"]] if truth is not None else []
        if cal is None:
            cal = _calibration_of(first)
            problem = sweep_geometry_problem(cal) if cal is not None and cal.projector \
                is not None else None
            if problem:  # artifacts made before the stages refused such a rig
                reporter.warn(f"{first['path']}: its calibration: {problem}; its points "
                              f"measure no depth, whatever the rates below say")
        label_sets = {}
        edge = None
        if truth is not None and ref is None and not detectable_noted:
            detectable_noted = True
            reporter.info("no 'detectable' table (FNR against what each turbidity still "
                          "shows): it needs --reference, a clear-water capture of the same "
                          "scene processed the same way")
        if truth is not None:
            edge = boundary_pixels(truth["sees_surface"], truth["point_cam1"][..., 2],
                                   jump_mm=tol, surface_id=truth["surface_id"])
            measurable = _in_gate(truth, rig)
            label_sets["truth"] = labels_from_truth(truth["sees_surface"], measurable,
                                                    truth["seen_by_other"], boundary=edge)
        if ref is not None:
            rrep, _ = strongest_peak(ref["cam1"]["point"], ref["cam1"]["amplitude"],
                                     threshold=ref["threshold_dn"]
                                     if math.isfinite(ref["threshold_dn"]) else 0.0)
            rtrust = ref["cam1"]["trust"] == TRUSTED1
            label_sets["reference"] = labels_from_reference(rtrust, rrep)
            label_sets["reference"][boundary_pixels(
                rtrust, ref["cam1"]["chosen_point"][..., 2], jump_mm=tol)] = EXCLUDED
            # the reference's own particles are no surface that turbid water hides
            label_sets["reference"][_snow_points(ref_truth, ref["cam1"]["chosen_point"],
                                                 rtrust, tol, cal)] = EXCLUDED
            if truth is not None:
                det = _detectable(truth, ref, water, ref_water, first["threshold_dn"], cal,
                                  noise_dn=first["noise_dn"],
                                  gain_dn_per_e=rig.sensor.gain_dn_per_e)
                if det is not None:
                    label_sets["detectable"] = labels_from_truth(
                        truth["sees_surface"], measurable, truth["seen_by_other"],
                        detectable=det, boundary=edge)
        if not label_sets:
            raise InputError(f"{first['path']}: no ground truth found through its capture "
                             f"folder and no --reference given: nothing to evaluate against")
        thr = first["threshold_dn"]
        if not math.isfinite(thr):
            a = first["cam1"]["amplitude"]
            thr = float(np.nanmin(a)) if np.isfinite(a).any() else 0.0
        base_rep, base_pts = strongest_peak(first["cam1"]["point"], first["cam1"]["amplitude"],
                                            threshold=thr)
        sor_rep = statistical_outlier_filter(base_pts, base_rep)
        methods = {"baseline": (base_rep, base_pts), "baseline+SOR": (sor_rep, base_pts)}
        sigmas = {}  # a method's predicted depth sigma per pixel, where it has one
        table_only = {}  # the trust table alone: Trusted1 and what the surface check demoted
        for r in group:
            name = METHOD_OF_T_MODE.get(r["t_mode"], "cross-check t(Z)")
            methods[name] = (r["cam1"]["trust"] == TRUSTED1, r["cam1"]["chosen_point"])
            if "off_surface" in r["cam1"]:
                table_only[name + TABLE_ONLY] = (methods[name][0] | r["cam1"]["off_surface"],
                                                 methods[name][1])
            if "sigma" in r["cam1"]:
                sigmas[name] = r["cam1"]["sigma"]
                if name + TABLE_ONLY in table_only:  # (the same chosen points)
                    sigmas[name + TABLE_ONLY] = r["cam1"]["sigma"]
            if "fused_point" in r["cam1"]:  # the same points, fused with camera 2's
                methods[name + " fused"] = (methods[name][0], r["cam1"]["fused_point"])
                if "fused_sigma" in r["cam1"]:
                    sigmas[name + " fused"] = r["cam1"]["fused_sigma"]
        for name in [m for m in methods if m.startswith("cross-check")
                     and not m.endswith(" fused")]:
            rep, pts = methods[name]  # both filters in sequence
            methods[name + "+SOR"] = (statistical_outlier_filter(pts, rep), pts)
        methods.update(table_only)  # (after the SOR variants: none of them)
        for name, path in others.get(label, ()):  # (names of evaluate's own: refused)
            methods[name] = _depth_map_points(path, first, cal, reporter,
                                              gate=rig.processing.triangulate.depth_range_mm)
        if "truth" in label_sets:  # what the amplitude baseline measures right
            label_sets["measured"] = _measured_labels(label_sets["truth"], base_rep,
                                                      base_pts, truth["point_cam1"],
                                                      _tolerance(truth["point_cam1"], tol,
                                                                 cal))
        recorded = first["ntu"] if math.isfinite(first["ntu"]) else None
        entry = {"label": label, "ntu": ntu, "recorded_ntu": recorded, "threshold_dn": thr,
                 "labels": {}, "files": [r["path"] for r in group]}
        # a method's points at this capture's marine snow are real particles: neither a
        # false point nor a surface's depth, so excluded from that method's rates
        snow_at = {m: _snow_points(truth, pts, rep, tol, cal) for m, (rep, pts) in
                   methods.items()}
        for lname, lab in label_sets.items():
            tp = truth["point_cam1"] if (lname != "reference" and truth is not None) else \
                (ref["cam1"]["chosen_point"] if ref is not None else None)
            tol_map = _tolerance(tp, tol, cal)
            res = {"positives": int((lab == POSITIVE).sum()),
                   "negatives": int((lab == 0).sum()),
                   "excluded": int((lab == EXCLUDED).sum()), "methods": {}}
            for mname, (rep, pts) in methods.items():
                lab_m = np.where(snow_at[mname], EXCLUDED, lab).astype(lab.dtype)
                res["methods"][mname] = rates(rep, lab_m, points=pts, true_points=tp,
                                              tol_mm=tol_map)
                if lname == "reference":  # made with the same calibration: its scale cancels
                    res["methods"][mname]["range_scale_error"] = math.nan
                if truth is not None and "snow" in truth:
                    res["methods"][mname]["particle_points"] = int(snow_at[mname].sum())
                if tp is not None:
                    exc = np.where((lab == EXCLUDED) & ~snow_at[mname], POSITIVE,
                                   3).astype(np.uint8)
                    ex = rates(rep, exc, points=pts, true_points=tp, tol_mm=tol_map)
                    res["methods"][mname]["excluded_wrong_depth"] = ex.get("wrong_depth")
                    res["methods"][mname]["excluded_wrong_depth_rate"] = ex.get(
                        "wrong_depth_rate")
            a0 = np.where(np.isfinite(first["cam1"]["point"][:, :, 0, 0]),
                          first["cam1"]["amplitude"][:, :, 0], np.nan)
            hi = float(np.nanpercentile(a0, 99.5)) if np.isfinite(a0).any() else thr * 10
            ths = np.geomspace(max(thr, 1e-3), max(hi, thr * 1.01), ROC_POINTS)
            fpr, tpr = roc_curve(a0, np.isfinite(a0), np.where(
                snow_at["baseline"], EXCLUDED, lab).astype(lab.dtype), ths)
            res["roc"] = {"threshold_dn": ths.tolist(), "FPR": fpr.tolist(), "TPR": tpr.tolist()}
            entry["labels"][lname] = res
            for mname, m in res["methods"].items():
                # (a name label keeps the NTU the capture recorded)
                rows.append({"ntu": ntu if ntu is not None else recorded, "labels": lname,
                             "method": mname,
                             **{k: m.get(k) for k in ("FPR", "FNR", "wrong_depth_rate", "TP",
                                                      "FP", "TN", "FN", "reported",
                                                      "depth_error_median_mm",
                                                      "depth_error_rms_mm",
                                                      "range_scale_error",
                                                      "range_scale_points",
                                                      "particle_points")},
                             "label": label})
        if truth is not None and sigmas:
            true_tol = _tolerance(truth["point_cam1"], tol, cal)
            entry["sigma_calibration"] = {
                m: sigma_calibration(methods[m][1], truth["point_cam1"], sig,
                                     methods[m][0] & (label_sets["truth"] == POSITIVE)
                                     & ~snow_at[m], tol_mm=true_tol)
                for m, sig in sigmas.items()}
        if truth is not None:
            entry["planes"] = {}
            for sid in planar_surfaces(truth["point_cam1"], truth["surface_id"]):
                nm = (truth["object_names"][sid] if sid < len(truth["object_names"])
                      else str(sid))
                entry["planes"][nm] = {
                    mname: plane_precision(pts, rep & (label_sets["truth"] == POSITIVE),
                                           truth["surface_id"], sid,
                                           true_points=truth["point_cam1"])
                    for mname, (rep, pts) in methods.items()}
        metrics["ntu"].append(entry)
        main = "truth" if "truth" in label_sets else "reference"
        roc_figs.append(_roc_figure(title, entry["labels"][main]))
        fig_rows[_file_stem(label, ntu)] = _label_figures(title, first, truth, base_rep,
                                                          base_pts, methods, cal)
        reporter.info(f"{title}: evaluated {len(methods)} methods against "
                      f"{', '.join(label_sets)}")
    table = format_table(metrics)
    numeric = [e for e in metrics["ntu"] if e["ntu"] is not None]
    if not numeric:
        reporter.info("rates_vs_ntu.png: skipped, no label is a number (NTU)")
    elif len(numeric) < len(metrics["ntu"]):
        reporter.info(f"rates_vs_ntu.png: drawn from the {len(numeric)} of "
                      f"{len(metrics['ntu'])} labels that are numbers (NTU)")
    rates_fig = _rates_figure(numeric) if numeric else None
    _write_outputs(out, metrics, rows, table, roc_figs, rates_fig, fig_rows, rig_path,
                   crosscheck_paths, reference, {r["path"]: r["label"] for r in runs},
                   other_methods, truths=list(dict.fromkeys(truth_files)))
    return table, metrics


def _other_methods(methods, groups):
    """label -> [(name, depth map path)] of the `methods` triples, each name once per
    label and each label one of the inputs' (a number matches as a number: 1.40 is 1.4)."""
    out = {}
    for name, label, path in methods:
        name, text = str(name).strip(), str(label).strip()
        if not name or not name.isprintable():
            raise InputError(f"--method {name!r}: a method's name must be printable text")
        if name.startswith(("baseline", "cross-check")):  # the figures find those by name
            raise InputError(f"--method {name}: names that begin with 'baseline' or "
                             f"'cross-check' are evaluate's own methods'; give yours another")
        key = f"{float(text):g}" if _NUMBER.fullmatch(text) else text
        if key not in groups:
            raise InputError(f"--method {name} {label} {path}: no input is labelled {label!r} "
                             f"(the labels: {', '.join(groups)}); give an input's label, or "
                             f"name an input with --label PATH=TEXT")
        if any(n == name for n, _ in out.get(key, ())):
            raise InputError(f"--method {name} {label}: given twice for that label")
        out.setdefault(key, []).append((name, path))
    return out


def _depth_map_points(path, run, cal, reporter=QUIET, gate=None):
    """(reported, points in camera 1's frame) of another method's depth map, or of its
    point cloud (a .ply: first made a depth map of camera 1's image) (module doc). A map
    whose depths would lie in the rig's depth `gate` (mm) only if they were metres is
    refused: a depth in metres (ROS's float depth images hold metres) would make every
    point wrong."""
    shape = run["cam1"]["trust"].shape
    if cal is None or "cam1" not in cal.devices:
        raise InputError(f"{path}: the calibration {run['path']} was cross-checked with "
                         f"cannot be read, and camera 1's rays are needed to place the "
                         f"depths; keep the calibration where it was")
    if Path(path).suffix.lower() == ".ply":
        z = _cloud_depth(path, cal["cam1"], reporter)
    else:
        z = read_depth_map(path)
    if z.shape != shape:
        raise InputError(f"{path}: a depth map of {z.shape[0]} x {z.shape[1]} pixels, but "
                         f"camera 1's image is {shape[0]} x {shape[1]} (rows x cols); give "
                         f"the method's depth in camera 1's pixels")
    rays = device_rays(cal["cam1"])
    with np.errstate(invalid="ignore"):
        reported = np.isfinite(z) & (z > 0)
    if not reported.any():
        reporter.warn(f"{path}: holds no point (every depth NaN, 0 or negative): it is "
                      f"scored as reporting nothing")
    if gate is not None and reported.any():
        median = float(np.median(z[reported]))
        lo, hi = gate
        if median < lo and lo <= 1000.0 * median <= hi:
            raise InputError(f"{path}: its depths have a median of {median:.4g}, below the "
                             f"rig's depth gate ({lo:g}-{hi:g} mm), and inside it as metres: "
                             f"give z in mm (metres x 1000)")
    points = np.where(reported[..., None], rays * (z / rays[..., 2])[..., None], np.nan)
    return reported, points


#: a cloud where more than this share of its pixels hold several points is warned of
CLOUD_SEVERAL_WARN = 0.01


def _cloud_depth(path, cam1, reporter):
    """Another method's point cloud as camera 1's depth map: each point at the pixel it
    projects to, the nearest where several fall in one (`core.geometry`)."""
    try:
        ply = read_ply(path)
        xyz = np.stack([np.asarray(ply[c], np.float64) for c in "xyz"], axis=-1)
    except KeyError:
        raise InputError(f"{path}: its vertices have no x, y and z") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable point cloud ({exc})") from None
    z, several = depth_map_from_points(cam1, xyz)
    placed = int(np.isfinite(z).sum())
    if len(xyz) and not placed:
        raise InputError(f"{path}: none of its {len(xyz)} points is in front of camera 1 "
                         f"and inside its image; give the points in camera 1's frame, in mm")
    if several > CLOUD_SEVERAL_WARN * placed:  # a few: neighbours' points at an edge
        reporter.warn(f"{path}: {several} of the {placed} camera-1 pixels its {len(xyz)} "
                      f"points fall on hold several (candidates of one pixel?); each is "
                      f"judged by its nearest point: give one point per pixel, the one the "
                      f"method chose")
    elif several:
        reporter.info(f"{path}: {len(xyz)} points on {placed} pixels of camera 1; "
                      f"{several} pixels hold several, and keep the nearest")
    return z


# --------------------------------------------------------------------------- output


def format_table(metrics):
    """The Table 3 analogue: FPR / FNR (%) per label (NTU) and method, per label set."""
    buf = io.StringIO()
    width = max([5] + [len(e["label"]) for e in metrics["ntu"]])
    first = "NTU" if all(e["ntu"] is not None for e in metrics["ntu"]) else "label"
    label_names = []
    for e in metrics["ntu"]:
        for k in e["labels"]:
            if k not in label_names:
                label_names.append(k)
    for lname in label_names:
        methods = []
        for e in metrics["ntu"]:
            for m in e["labels"].get(lname, {}).get("methods", {}):
                if m not in methods:
                    methods.append(m)
        buf.write(f"\nFPR / FNR in % against {lname} (camera 1); wrong = wrong-depth rate "
                  f"of reported positives (> max(t = {metrics['tolerance_mm']:.3g} mm, "
                  f"one projector column))\n")
        head = f"{first:>{width}} |" + "|".join(f" {m:^26} " for m in methods) + "| FPR gain\n"
        buf.write(head)
        buf.write(f"{'':>{width}} |" + "|".join(f" {'FPR':>7} {'FNR':>7} {'wrong':>8} "
                                         for _ in methods) + "|\n")
        buf.write("-" * (len(head) - 1) + "\n")
        for e in metrics["ntu"]:
            res = e["labels"].get(lname)
            if not res:
                continue
            cells = []
            for m in methods:
                r = res["methods"].get(m)
                if r is None:
                    cells.append(f" {'':>7} {'':>7} {'':>8} ")
                    continue
                cells.append(f" {_pct(r['FPR']):>7} {_pct(r['FNR']):>7} "
                             f"{_pct(r.get('wrong_depth_rate'), 3):>8} ")
            base = res["methods"].get("baseline", {}).get("FPR", math.nan)
            cc = res["methods"].get(_main_cross_check(res["methods"]), {})
            ccf = cc.get("FPR", math.nan)
            gain = fpr_gain(base, ccf)
            gain_s = "inf" if gain == math.inf else ("-" if not math.isfinite(gain) else
                                                      f"{gain:.0f}x")
            buf.write(f"{e['label']:>{width}} |" + "|".join(cells) + f"| {gain_s}\n")
        sizes = [f"{e['label']} {e['labels'][lname]['positives']:,} / "
                 f"{e['labels'][lname]['negatives']:,}" for e in metrics["ntu"]
                 if e["labels"].get(lname)]  # a rate over 3 pixels reads like one over 30,000
        buf.write(f"{'':>{width}}   positives / negatives: {'; '.join(sizes)}\n")
    for e in metrics["ntu"]:
        if e.get("planes"):
            for nm, per in e["planes"].items():
                s = ", ".join(f"{m} {v['precision_mm']:.3f} mm ({v['points']}"
                              + (f"; {v['offset_mm']:+.2f} mm off" if math.isfinite(
                                  v.get("offset_mm", math.nan)) else "") + ")"
                              for m, v in per.items() if math.isfinite(v["precision_mm"]))
                if s:
                    buf.write(f"{_title(e['label'], e['ntu'])} plane precision on {nm} "
                              f"(points; mean offset from the true plane): {s}\n")
    for e in metrics["ntu"]:  # a calibration's scale error hides under the tolerance
        per = e["labels"].get("truth", {}).get("methods", {})
        s = ", ".join(f"{m} {100 * v['range_scale_error']:+.3f} % ({v['range_scale_points']})"
                      for m, v in per.items()
                      if math.isfinite(v.get("range_scale_error", math.nan)))
        if s:
            buf.write(f"{_title(e['label'], e['ntu'])} range scale error against truth "
                      f"(median |point| / |true point| - 1; points): {s}\n")
    for e in metrics["ntu"]:  # what the rates leave out: points on excluded surfaces
        per = e["labels"].get("truth", {}).get("methods", {})
        s = ", ".join(f"{m} {v['excluded_wrong_depth']} of {v['excluded_reported']}"
                      for m, v in per.items() if v.get("excluded_reported")
                      and v.get("excluded_wrong_depth") is not None)
        if s:
            buf.write(f"{_title(e['label'], e['ntu'])} points on excluded surfaces (shadows, "
                      f"silhouettes, hidden from camera 2) at a wrong depth, against truth: "
                      f"{s}\n")
    for e in metrics["ntu"]:  # is the predicted sigma (sigma_mm in the PLY) to be believed?
        s = ", ".join(f"{m} {v['ratio']:.2f} ({v['points']})"
                      for m, v in e.get("sigma_calibration", {}).items()
                      if math.isfinite(v["ratio"]))
        if s:
            buf.write(f"{_title(e['label'], e['ntu'])} depth error over predicted sigma "
                      f"against truth (robust std; 1: as predicted; points): {s}\n")
    for e in metrics["ntu"]:  # are the wrong depths wrong peaks, or the noise's tail?
        s = ", ".join(f"{m} {v['wrong']} / {v['expected_wrong']:.1f} / "
                      f"{v['expected_wrong_at_ratio']:.1f}"
                      for m, v in e.get("sigma_calibration", {}).items()
                      if v.get("wrong") and math.isfinite(v["expected_wrong_at_ratio"]))
        if s:
            buf.write(f"{_title(e['label'], e['ntu'])} points at a wrong depth against the "
                      f"Gaussian tail of their sigmas (observed / expected from the "
                      f"predicted sigma / from it times the ratio above): {s}\n")
    for e in metrics["ntu"]:  # marine snow: real returns, left out of the rates above
        per = next(iter(e["labels"].values()), {}).get("methods", {})
        s = ", ".join(f"{m} {v['particle_points']}" for m, v in per.items()
                      if v.get("particle_points") is not None)
        if s:
            buf.write(f"{_title(e['label'], e['ntu'])} points at marine-snow particles (real "
                      f"returns, left out of the rates): {s}\n")
    return buf.getvalue()


def fpr_gain(baseline_fpr, crosscheck_fpr):
    """The baseline's FPR over the cross-check's: inf where only the cross-check's is 0,
    NaN (no gain to claim, printed '-') where both are, or either is unknown."""
    if not (math.isfinite(baseline_fpr) and math.isfinite(crosscheck_fpr)):
        return math.nan
    if crosscheck_fpr > 0:
        return baseline_fpr / crosscheck_fpr
    return math.inf if baseline_fpr > 0 else math.nan


def _pct(v, digits=2):
    if v is None or not isinstance(v, (int, float)) or not math.isfinite(v):
        return "-"
    return f"{100 * v:.{digits}f}"


def _write_outputs(out, metrics, rows, table, roc_figs, rates_fig, fig_rows, rig_path, paths,
                   reference, labels, methods=(), truths=()):
    """Every output of the run, or (a failure half-way, a full disk) none of them: all are
    renamed into place together once each is complete (`io.atomic.atomic_files`).
    `truths`: the simulator's truth files read, inputs too."""
    inputs = ([rig_path] + list(paths) + ([reference] if reference else [])
              + [path for _, _, path in methods] + list(truths))
    prov = provenance("evaluate", {"reference": str(reference) if reference else None,
                                   "labels": labels,
                                   "methods": [{"name": n, "label": lab, "result": str(p)}
                                               for n, lab, p in methods]}, inputs)
    fig = out / "figures"
    with atomic_files() as outputs:
        with ArtifactWriter(out / "evaluation.h5", "evaluation", prov,
                            attrs={"metrics": json.dumps(metrics, default=_json)},
                            files=outputs) as w:
            w.put("table", np.bytes_(table), units="text", doc="the Table 3 analogue")
        put = outputs.put
        put(out / "metrics.json", json.dumps(metrics, indent=1, default=_json).encode())
        buf = io.StringIO()
        if rows:
            wr = csv.DictWriter(buf, fieldnames=list(rows[0]))
            wr.writeheader()
            wr.writerows(rows)
        put(out / "metrics.csv", buf.getvalue().encode())
        put(out / "table.txt", table.encode())
        images = {"roc.png": figures.tile(roc_figs, cols=min(3, len(roc_figs)))}
        if rates_fig is not None:
            images["rates_vs_ntu.png"] = rates_fig
        for stem, imgs in fig_rows.items():
            images.update({f"{name}_{stem}.png": img for name, img in imgs.items()})
        for name, img in images.items():
            put(fig / name, encode_png(img))
        for old in _figure_files(fig):  # an earlier run's, of labels this one does not
            if old.name not in images:  # have: they would look current
                outputs.remove(old)


FIGURE_NAMES = ("classes", "depth", "profile")  # per label: <name>_<label>.png (as
#                                                `_label_figures` names them)


def _figure_files(fig):
    """evaluate's own figures in `fig` (its names; other files there are not touched)."""
    if not fig.is_dir():
        return []
    return [p for p in fig.glob("*.png") if p.name in ("roc.png", "rates_vs_ntu.png")
            or p.name.split("_", 1)[0] in FIGURE_NAMES]


def _json(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# --------------------------------------------------------------------------- figures


FPR_FLOOR = 1e-5  # the log axes' lower end: smaller rates (0 included) are drawn there


def _fmt_floor():
    return f"{FPR_FLOOR:.0e}".replace("e-0", "e-")


def _roc_figure(title, res):
    ax = figures.Axes((FPR_FLOOR, 1.0), (0.0, 1.0), logx=True, size=(520, 380),
                      title=f"ROC, {title}", xlabel="FPR", ylabel="TPR",
                      floor_label=f"<={_fmt_floor()}")
    roc = res["roc"]
    fpr = np.maximum(np.asarray(roc["FPR"]), FPR_FLOOR)
    ax.line(fpr, roc["TPR"], colour=figures.PALETTE[1], label="baseline (swept)",
            marker=False)
    # a fused variant reports its base's pixels, so it has its base's point; earlier
    # markers are drawn larger, so that one on top of another still shows
    shown = [(i, m) for i, m in enumerate(res["methods"])
             if m != "baseline" and not m.endswith(" fused")]
    for j, (i, m) in enumerate(shown):
        r = res["methods"][m]
        ax.marker(max(r["FPR"], FPR_FLOOR), 1 - r["FNR"],
                  colour=figures.PALETTE[(i + 2) % len(figures.PALETTE)], label=m,
                  size=6 + 3 * (len(shown) - 1 - j))
    return ax.render()


def _rates_figure(entries):
    """FPR and FNR against NTU; `entries` are those whose label is a number (NTU)."""
    main = "truth" if entries and "truth" in entries[0]["labels"] else "reference"
    entries = [e for e in entries if main in e["labels"]]
    ntus = [e["ntu"] for e in entries]
    methods = []  # a fused variant reports the same pixels: its FPR and FNR are its base's
    for e in entries:
        for m in e["labels"].get(main, {}).get("methods", {}):
            if m not in methods and not m.endswith(" fused"):
                methods.append(m)
    lo, hi = (min(ntus), max(ntus)) if ntus else (0, 1)
    if hi <= lo:
        hi = lo + 1
    axf = figures.Axes((lo, hi), (FPR_FLOOR, 1.0), logy=True, title="FPR vs NTU",
                       xlabel="NTU", ylabel="FPR", size=(560, 380),
                       floor_label=f"<={_fmt_floor()}")
    # FNR against what the water leaves detectable, where known: the method's own losses
    nlab = "detectable" if entries and all("detectable" in e["labels"] for e in entries) \
        else main
    fnrs = [m.get("FNR", np.nan) for e in entries
            for m in e["labels"][nlab]["methods"].values()]
    top = np.nanmax(fnrs) if np.isfinite(fnrs).any() else 1.0
    axn = figures.Axes((lo, hi), (0, float(min(1.0, max(0.05, 1.2 * top)))),
                       title=f"FNR vs NTU ({nlab})", xlabel="NTU", ylabel="FNR",
                       size=(560, 380))
    for i, m in enumerate(methods):
        f = [max(e["labels"][main]["methods"].get(m, {}).get("FPR", np.nan), FPR_FLOOR)
             for e in entries]
        n = [e["labels"][nlab]["methods"].get(m, {}).get("FNR", np.nan) for e in entries]
        col = figures.PALETTE[i % len(figures.PALETTE)]
        # earlier methods wider: a method whose rates equal another's still shows, as a
        # band around it
        thick = 2 + (len(methods) - 1 - i)
        axf.line(ntus, f, colour=col, label=m, thickness=thick, radius=thick + 2)
        axn.line(ntus, n, colour=col, label=m, thickness=thick, radius=thick + 2)
    return figures.tile([axf.render(), axn.render()], cols=2)


def _label_figures(title, run, truth, base_rep, base_pts, methods, cal=None):
    imgs = {}
    imgs["classes"] = figures.class_map_image(run["cam1"]["trust"], run["cam2"]["trust"])
    z_base = np.where(base_rep, base_pts[..., 2], np.nan)
    cc_rep, cc_pts = methods[_main_cross_check(methods)]
    z_cc = np.where(cc_rep, cc_pts[..., 2], np.nan)
    ref = truth["point_cam1"][..., 2] if truth is not None else z_cc
    fin = np.isfinite(ref)
    lo = float(np.nanpercentile(ref, 1)) if fin.any() else None
    hi = float(np.nanpercentile(ref, 99)) if fin.any() else None
    tiles = [figures.depth_image(z_base, lo=lo, hi=hi, title="baseline"),
             figures.depth_image(z_cc, lo=lo, hi=hi, title="Trusted1")]
    if truth is not None:
        tiles.append(figures.depth_image(ref, lo=lo, hi=hi, title="truth"))
    imgs["depth"] = figures.tile(tiles, cols=len(tiles))
    imgs["profile"] = _profile(title, run, truth, cal)
    return imgs


def profile_points(run, cal=None):
    """(row m, camera 1's candidates on it, camera 2's) of the profile figure: camera 1's
    middle row; camera 2's candidates whose points project into that row of camera 1
    (within half a pixel: the cameras' rows need not be alike), or without a calibration
    camera 2's own middle row. Points (N, 3) in camera 1's frame."""
    m = run["cam1"]["point"].shape[0] // 2
    p1 = run["cam1"]["point"][m].reshape(-1, 3)
    p2 = run["cam2"]["point"].reshape(-1, 3)
    if cal is not None and "cam1" in cal.devices:
        cam1 = cal["cam1"]
        with np.errstate(invalid="ignore"):
            _, v, z = project(cam1, transform(cam1.T_dev_cam1, p2))
            p2 = p2[(np.abs(v - m) <= 0.5) & (z > 0)]
    else:
        p2 = run["cam2"]["point"][run["cam2"]["point"].shape[0] // 2].reshape(-1, 3)
    return m, p1, p2


def _profile(title, run, truth, cal=None):
    """Fig. 10 analogue: one row of camera 1, every candidate of both cameras on it, x vs
    z (`profile_points`)."""
    m, p1, p2 = profile_points(run, cal)
    allp = np.concatenate([p1, p2])
    allp = allp[np.isfinite(allp[:, 0])]
    if len(allp) == 0:
        allp = np.array([[0.0, 0.0, 500.0], [1.0, 0.0, 1500.0]])
    xlo, xhi = np.percentile(allp[:, 0], [0.5, 99.5])
    zlo, zhi = np.percentile(allp[:, 2], [0.5, 99.5])
    ax = figures.Axes((xlo - 10, xhi + 10), (zlo - 20, zhi + 20), size=(720, 440),
                      title=f"row {m}: candidates of both cameras, {title}",
                      xlabel="x (mm, camera 1)", ylabel="z (mm)")
    if truth is not None:
        t = truth["point_cam1"][m]
        ax.points(t[:, 0], t[:, 2], colour=(170, 170, 170), label="truth", radius=1)
    ax.points(p1[:, 0], p1[:, 2], colour=(200, 80, 30), label="camera 1", radius=2)
    ax.points(p2[:, 0], p2[:, 2], colour=(30, 30, 200), label="camera 2", radius=2)
    return ax.render()
