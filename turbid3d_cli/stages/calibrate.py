"""`calibrate`: board poses with Gray code -> calibration.yaml, summary and report.

Inputs are pose captures: capture folders (capture.yaml), a folder whose pose_*/
subfolders are captures (what `simulate` writes), plain folders of numbered images
(one camera; give the projector size), or decoded.h5 files from decode-graycode.

Writes:
    OUT/calibration.yaml   the calibration (io.calibration) with the quality figures
    OUT/summary.txt        the human summary (also returned for stdout)
    OUT/report.png         per-view error bars, corner coverage, residual vectors
    OUT/corners.yaml       the corners used, per pose and device (for inspection)
"""

from __future__ import annotations

import datetime as _dt
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..config import BoardConfig, load_rig
from ..core import calibration as calib
from ..core.board import COVERAGE_GRID, object_points
from ..core.board import coverage as board_coverage
from ..core.board_detect import detect_board
from ..core.calib_report import report_image
from ..core.procam import projector_corners
from ..core.rig import nominal_calibration
from ..errors import ArtifactError, InputError
from ..io.atomic import atomic_files
from ..io.calibration import encode_calibration
from ..io.capture import CAPTURE_FILE
from ..io.images import encode_png
from ..io.yamlio import dump_yaml
from ..models import Calibration, Device
from .common import (BASELINE_REL_TOLERANCE, CHECKSUM, QUIET, Reporter, describe_inputs,
                     focal_mismatch)
from .decode_graycode import decode_capture, open_capture, read_decoded

PROJECTOR = "projector"


@dataclass
class CalibrateOptions:
    projector: tuple | None = None  # plain folders: projector (w, h)
    cameras: tuple | None = None  # use only these cameras (default: all in the captures)
    use_projector: bool = True
    decode: dict = field(default_factory=dict)  # DecodeParams overrides
    models: tuple = tuple(calib.DISTORTION_MODELS)
    patch_half_px: int | None = None
    min_patch_fraction: float = 0.15
    outlier_factor: float = 3.0
    outlier_floor_px: float = 0.5
    leave_one_out: bool = True
    min_views: int = 3
    water: dict | None = None  # what it was calibrated in (default: from the captures)
    sensor_bits: int | None = None  # the rig's sensor.bit_depth, where a capture says none
    nominal_centres: dict | None = None  # the rig's device centres (mm, cam1's frame)
    nominal_devices: dict | None = None  # the rig's {device: (serial, (width, height))}
    nominal_focal: dict | None = None  # the rig's {device: (fx, fy)} (px)


def rig_options(rig) -> dict:
    """What `calibrate` checks against in the rig config (none without a rig), as
    CalibrateOptions fields: the sensor's bit depth (where a capture says none), the
    devices' serials and resolutions (poses of another rig are said to be that, not blamed
    on the board), their centres in camera 1's frame (mm: the estimated baselines) and
    their focal lengths (px)."""
    if rig is None:
        return {}
    cfg = load_rig(rig)
    cal = nominal_calibration(cfg)
    return {"sensor_bits": cfg.sensor.bit_depth,
            "nominal_centres": {d: [float(v) for v in dev.centre_cam1]
                                for d, dev in cal.devices.items()},
            "nominal_devices": {d: (dev.serial, (dev.width, dev.height))
                                for d, dev in cal.devices.items()},
            "nominal_focal": {d: (float(dev.K[0, 0]), float(dev.K[1, 1]))
                              for d, dev in cal.devices.items()}}


class RigMismatch(InputError):
    """Poses that are not of the rig config's cameras: the whole run is refused, not the
    pose skipped (every pose would be, and the message lost among the warnings)."""


def check_poses_fit_rig(serials, sizes, nominal, rig_path="the rig config (--rig)"):
    """InputError where the poses' cameras are not the rig config's: a serial number that
    is another camera's (or another device's of the rig: cam1 and cam2 named the other way
    round), or an image size that is not the device's resolution."""
    if not nominal:
        return
    for cam, (got, where) in serials.items():
        want = nominal.get(cam, ("", None))[0]
        if not got or not want or got == want:
            continue
        other = next((d for d, (s, _) in nominal.items() if s == got), None)
        if other is not None:
            raise RigMismatch(f"{where}: says {cam} is camera {got}, which is {other} in "
                             f"{rig_path}: cam1 and cam2 named the other way round in the "
                             f"poses")
        raise RigMismatch(f"{where}: says {cam} is camera {got}, but {rig_path} has {want}: "
                         f"poses of another rig, or the wrong --rig")
    for dev, size in sizes.items():
        want = nominal.get(dev, (None, None))[1]
        if want is not None and tuple(size) != tuple(want):
            raise RigMismatch(f"{dev} images are {size[0]}x{size[1]} in the poses, but "
                             f"{rig_path} gives {want[0]}x{want[1]}: poses of another "
                             f"rig, or the wrong --rig (or its resolution is not the "
                             f"camera's mode)")


def board_from_options(rig=None, *, kind=None, inner=None, square_mm=None,
                       marker_square=None, marker_fill=None) -> BoardConfig:
    """The board: a rig config's `board` section, with any explicit option on top."""
    if rig is not None:
        b = load_rig(rig).board
    else:
        if inner is None or square_mm is None:
            raise InputError("say which board was used: give --rig RIG.yaml, or "
                             "--inner-corners COLSxROWS and --square-mm")
        b = BoardConfig(kind="checkerboard", inner_cols=inner[0], inner_rows=inner[1],
                        square_mm=square_mm, marker_square=(3, 2), marker_fill=0.5,
                        white_albedo=0.85, black_albedo=0.05)
    kw = asdict(b)
    if kind is not None:
        kw["kind"] = kind
    if inner is not None:
        kw["inner_cols"], kw["inner_rows"] = inner
    if square_mm is not None:
        kw["square_mm"] = square_mm
    if marker_square is not None:
        kw["marker_square"] = tuple(marker_square)
    if marker_fill is not None:
        kw["marker_fill"] = marker_fill
    kw["marker_square"] = tuple(kw["marker_square"])
    return BoardConfig(**kw)


def _captures_in(folder) -> list:
    """The capture folders in `folder`, by name; hidden ones (a run stopped with SIGKILL
    leaves `simulate`'s `.pose_03.*.partial`) are none."""
    return sorted(q for q in Path(folder).iterdir()
                  if not q.name.startswith(".") and (q / CAPTURE_FILE).is_file())


def expand_inputs(paths) -> list:
    """Pose inputs in a stable order: capture folders, pose_* folders, decoded.h5, plain."""
    out = []
    for p in map(Path, paths):
        if p.is_file() and p.suffix in (".h5", ".hdf5"):
            out.append(p)
        elif (p / CAPTURE_FILE).is_file():
            out.append(p)
        elif p.is_dir():
            subs = _captures_in(p)
            if not subs and (p / "calibration").is_dir():
                subs = _captures_in(p / "calibration")
            out.extend(subs if subs else [p])
        else:
            raise InputError(f"{p}: no such capture folder or decoded file")
    if not out:
        raise InputError("no calibration poses given")
    return out


# --------------------------------------------------------------------------- gather


def _holds_a_camera(path, held, opts: CalibrateOptions):
    """InputError (the pose is skipped) if `--camera` names none of the cameras it holds."""
    if opts.cameras and not any(c in held for c in opts.cameras):
        raise InputError(f"{path}: holds {', '.join(held) or 'no camera'}, not "
                         f"{', '.join(opts.cameras)} (--camera)")


def _gather_pose(path: Path, board: BoardConfig, opts: CalibrateOptions, reporter, label):
    """Detect the board and (optionally) the projector corners in one pose.

    Returns (observations {device: (ids, pts, extra)}, sizes {device: (w, h)}, water,
    warnings list, inputs list, serials {camera: serial number, where the pose says})."""
    warnings = []
    if path.suffix in (".h5", ".hdf5"):
        maps, attrs = read_decoded(path)
        proj_size = tuple(int(v) for v in attrs["projector"])
        water = attrs.get("water") or {}
        serials = dict(attrs.get("serials") or {})
        check_poses_fit_rig({c: (v, path) for c, v in serials.items()}, {},
                            opts.nominal_devices)
        inputs = [path]
        have_proj = attrs.get("column_bits", 0) > 0 and attrs.get("row_bits", 0) > 0
        _holds_a_camera(path, list(maps), opts)
    else:
        cap = open_capture(path, projector=opts.projector)
        _holds_a_camera(path, list(cap.cameras), opts)
        proj_size = (cap.sequence.projector_width, cap.sequence.projector_height)
        water = cap.water
        serials = dict(cap.serials)
        check_poses_fit_rig({c: (v, path) for c, v in serials.items()}, {},
                            opts.nominal_devices)  # before minutes of decoding and detection
        inputs = [cap.stacks[c] for c in cap.cameras]
        if (cap.folder / CAPTURE_FILE).is_file():
            inputs.append(cap.folder / CAPTURE_FILE)
        have_proj = cap.sequence.column_bits > 0 and cap.sequence.row_bits > 0
        maps = {}
        if opts.use_projector and have_proj:
            maps, _ = decode_capture(cap, cameras=[c for c in cap.cameras if not opts.cameras
                                                   or c in opts.cameras],
                                     overrides=opts.decode, sensor_bits=opts.sensor_bits,
                                     reporter=reporter.warnings_only(), label=label)
        else:
            from ..core.graycode import DecodedMaps
            for cam in cap.cameras:
                with cap.open(cam) as rd:
                    white = rd.frame(len(cap.sequence) - 2) if cap.sequence.kind == \
                        "graycode" else rd.frame(0)
                z = np.zeros(white.shape, bool)
                maps[cam] = DecodedMaps(col=z.astype(np.int32) - 1, row=z.astype(np.int32) - 1,
                                        valid=z, reason=z.astype(np.uint8),
                                        contrast=z.astype(np.float32),
                                        contrast_ratio=z.astype(np.float32),
                                        dynamic=z.astype(np.float32), white=white, black=white)
    use_proj = opts.use_projector and have_proj
    obs, sizes = {}, {}
    proj_parts = []
    for cam, m in maps.items():
        if opts.cameras and cam not in opts.cameras:
            continue
        h, w = m.white.shape
        sizes[cam] = (w, h)
        try:
            det = detect_board(m.white, board)
        except cv2.error as exc:  # this camera's image only: the pose's others still count
            warnings.append(f"{cam}: board detection failed (OpenCV: "
                            f"{str(exc).strip().splitlines()[-1]})")
            continue
        if det is None:
            warnings.append(f"{cam}: board not found in the white frame")
            continue
        for note in det.notes:
            reporter.debug(f"{path.name} {cam}: {note}")
        ids = np.nonzero(det.usable)[0]
        obs[cam] = (ids, det.corners[ids], {"method": det.method,
                                            "spacing_px": det.spacing_px,
                                            "orientation_margin": det.orientation_margin})
        if use_proj:
            pj, ok, npx, rms = projector_corners(det.corners, det.usable, m.col, m.row,
                                                 m.valid, half=opts.patch_half_px,
                                                 spacing_px=det.spacing_px,
                                                 min_fraction=opts.min_patch_fraction)
            proj_parts.append((pj, ok, npx))
            if ok.sum() < 0.5 * det.usable.sum():
                warnings.append(f"projector from {cam}: only {int(ok.sum())} of "
                                f"{int(det.usable.sum())} corners had enough decoded pixels")
    if use_proj and proj_parts:
        stack = np.stack([p for p, _, _ in proj_parts])
        oks = np.stack([o for _, o, _ in proj_parts])
        if len(proj_parts) > 1:
            # Each camera gives the projector pixel of a corner independently; corners on
            # which they disagree by more than a pixel are not trusted from either.
            both = oks.all(axis=0)
            gap = np.linalg.norm(stack[0] - stack[1], axis=1)
            split = both & (gap > 1.0)
            if split.any():
                oks[:, split] = False
                warnings.append(f"projector: cameras disagree by > 1 px on "
                                f"{int(split.sum())} corner(s) (median "
                                f"{float(np.median(gap[split])):.1f} px); not used")
        n_ok = oks.sum(axis=0)
        mean = np.where(n_ok[:, None] > 0,
                        np.nansum(np.where(oks[..., None], stack, 0), axis=0)
                        / np.maximum(n_ok, 1)[:, None], np.nan)
        agree = None
        if len(proj_parts) > 1:
            both = oks.all(axis=0)
            if both.any():
                agree = float(np.sqrt(np.mean(np.sum((stack[0][both] - stack[1][both]) ** 2,
                                                     axis=1))))
        ids = np.nonzero(n_ok > 0)[0]
        obs[PROJECTOR] = (ids, mean[ids], {"cameras_agree_rms_px": agree,
                                           "pixels_median": float(np.median(np.concatenate(
                                               [n[o] for _, o, n in proj_parts]))) if ids.size
                                           else 0})
        sizes[PROJECTOR] = proj_size
    return obs, sizes, water, warnings, inputs, serials


# --------------------------------------------------------------------------- run


def run(inputs, output, *, board: BoardConfig, options: CalibrateOptions = CalibrateOptions(),
        reporter: Reporter = QUIET) -> dict:
    """Calibrate from pose captures; write OUT/calibration.yaml, summary.txt, report.png.

    Returns {"calibration": Calibration, "summary": text, "quality": dict}."""
    poses = expand_inputs(inputs)
    objp = object_points(board)
    out = Path(output)
    all_obs = []  # calib.Observation
    sizes = {}
    waters = []
    serials = {}  # camera -> (serial number, the first pose input that gave it)
    warnings = []
    input_files = []
    pose_names = []
    extras = {}
    looked, missed = Counter(), Counter()  # per device: poses searched, board not found
    skipped = 0  # inputs that are no readable pose
    for k, path in enumerate(reporter.progress(poses, length=len(poses), label="poses")):
        name = _pose_name(path, pose_names)
        pose_names.append(name)
        try:
            obs, sz, water, warn, inp, serial = _gather_pose(path, board, options, reporter,
                                                             f"{name} ")
        except RigMismatch:
            raise
        except (InputError, ArtifactError) as exc:
            warnings.append(f"{name}: skipped: {exc}")
            skipped += 1
            continue
        except (cv2.error, ValueError) as exc:  # an image OpenCV cannot work with
            warnings.append(f"{name}: skipped: {type(exc).__name__}: "
                            f"{str(exc).strip().splitlines()[-1]}")
            skipped += 1
            continue
        waters.append(water)
        input_files += inp
        for cam, s in serial.items():  # a camera is one camera in every pose
            first = serials.setdefault(cam, (s, path))
            if first[0] != s:
                raise InputError(f"{path}: says {cam} is camera {s}, but {first[1]} says "
                                 f"{first[0]}: a pose of another camera, or cam1 and cam2 "
                                 f"named the other way round there")
        for w in warn:
            warnings.append(f"{name}: {w}")
        for dev, s in sz.items():
            looked[dev] += 1  # an image of this device was searched for the board
            missed[dev] += dev not in obs
            if dev in sizes and sizes[dev] != s:
                raise InputError(f"{path}: {dev} is {s[0]}x{s[1]} here but "
                                 f"{sizes[dev][0]}x{sizes[dev][1]} in earlier poses")
            sizes[dev] = s
        for dev, (ids, pts, extra) in obs.items():
            if len(ids) < 8:
                warnings.append(f"{name}: {dev}: only {len(ids)} corners, not used")
                continue
            all_obs.append(calib.Observation(k, dev, ids.astype(np.int64),
                                             np.asarray(pts, np.float64)))
            extras[(k, dev)] = extra
    check_poses_fit_rig(serials, sizes, options.nominal_devices)
    for w in warnings:
        reporter.warn(w)
    devices_seen = sorted({o.device for o in all_obs}, key=_device_order)
    cameras = [d for d in devices_seen if d != PROJECTOR]
    if not cameras:
        if skipped == len(poses):
            raise InputError(f"none of the {len(poses)} input(s) is a calibration pose that "
                             f"could be read (see the warnings above); give Gray code "
                             f"captures of the board, such as simulate's calibration/pose_NN "
                             f"folders, or their decode-graycode artifacts")
        raise InputError(f"the board was not found in any camera image of the "
                         f"{len(poses) - skipped} poses read: " + _board_question(board))
    reference = "cam1" if "cam1" in cameras else cameras[0]
    copts = calib.CalibOptions(models=tuple(options.models),
                               outlier_factor=options.outlier_factor,
                               outlier_floor_px=options.outlier_floor_px,
                               reference=reference, leave_one_out=options.leave_one_out)

    # 1-2. Zhang with model selection, and outlier views, per device.
    dev_models, selection, dropped, zhang_fit, kept_outliers = {}, {}, [], {}, []
    for dev in devices_seen:
        obs_d = [o for o in all_obs if o.device == dev]
        if len(obs_d) < options.min_views:
            raise InputError(f"too few good poses for {dev}: {len(obs_d)} (need at least "
                             f"{options.min_views}); "
                             + _few_poses_hint(board, dev, looked[dev], missed[dev],
                                               len(waters), options.min_views))
        # Outlier views are dropped one at a time, the worst first, and the model is
        # chosen again each time. One pose of wrong corners (Gray-code frames out of
        # order: 30 px) took every model's error to 7 px and the choice to no
        # distortion; the views it spoiled passed for outliers too, and the choice
        # stayed after they were dropped.
        rounds = 0
        while True:
            reporter.info(f"{dev}: choosing the distortion model over {len(obs_d)} poses"
                          + (f" ({rounds} dropped)" if rounds else ""))
            chosen, fits, notes = calib.select_model(obs_d, objp, sizes[dev], copts)
            if chosen is None:
                raise InputError(f"{dev}: OpenCV could not calibrate it from these poses")
            fit = fits[chosen]
            per_view = {o.view: e for o, e in zip(obs_d, fit["per_view"])}
            bad = calib.outlier_views(per_view, copts)
            if bad and len(obs_d) <= options.min_views:  # kept: say so, in the verdict too
                for v, why in bad.items():
                    kept_outliers.append((v, dev, f"{pose_names[v]}: {dev}: {why}"))
                    warnings.append(f"{pose_names[v]}: {dev}: kept though an outlier "
                                    f"({why}): only {len(obs_d)} poses are left")
                    reporter.warn(warnings[-1])
            if not bad or len(obs_d) <= options.min_views:
                break
            rounds += 1
            v = max(bad, key=per_view.get)
            dropped.append({"pose": pose_names[v], "device": dev, "reason": bad[v]})
            warnings.append(f"{pose_names[v]}: {dev}: dropped: {bad[v]}")
            reporter.warn(f"{pose_names[v]}: {dev}: dropped: {bad[v]}")
            all_obs = [o for o in all_obs if not (o.device == dev and o.view == v)]
            obs_d = [o for o in obs_d if o.view != v]
        kind = "projector" if dev == PROJECTOR else "camera"
        dev_models[dev] = calib.DeviceModel(dev, kind, sizes[dev], fit["K"], fit["dist"],
                                            chosen)
        zhang_fit[dev] = fit
        selection[dev] = {"chosen": chosen, "notes": notes, "candidates": {
            n: {"rms_px": f["rms"], "loo_px": f["loo_rms"], "sane": f["sane"],
                "reasons": f["reasons"], "distortion": f["dist"].tolist(),
                "fx": float(f["K"][0, 0])} for n, f in fits.items()}}
        for n in notes:
            reporter.info(f"{dev}: {n}")

    # 4. Joint refinement.
    names = list(dev_models)
    reporter.info(f"joint refinement of {len(names)} devices over "
                  f"{len({o.view for o in all_obs})} poses")
    sol = calib.solve_rig(dev_models, all_obs, objp, copts)
    if sol is None:
        raise InputError("no pose is seen by the reference camera and another device "
                         "together, so the rig's extrinsics cannot be found")
    joint = sol.report["joint"]
    # Views that are consistent for each device alone but not across devices (a swapped
    # or mislabelled stack, a board that moved between cameras) show up here.
    # A view whose every corner was rejected as an outlier has no RMS: it is one too.
    bad = {}
    for dev in names:
        rows = [p for p in joint["per_obs"] if p["device"] == dev]
        for p in rows:
            if p["n"] == 0:
                bad[(p["view"], dev)] = f"all {p['dropped']} corners are outliers"
        for v, why in calib.outlier_views({p["view"]: p["rms"] for p in rows if p["n"]},
                                          copts).items():
            bad[(v, dev)] = why
    if bad:
        for (v, dev), why in bad.items():
            why = f"joint fit: {why}"
            dropped.append({"pose": pose_names[v], "device": dev, "reason": why})
            warnings.append(f"{pose_names[v]}: {dev}: dropped: {why}")
            reporter.warn(f"{pose_names[v]}: {dev}: dropped: {why}")
        all_obs = [o for o in all_obs if (o.view, o.device) not in bad]
        for dev in names:
            n_left = len({o.view for o in all_obs if o.device == dev})
            if n_left < options.min_views:
                raise InputError(f"too few good poses for {dev} after dropping outliers: "
                                 f"{n_left} (need at least {options.min_views})")
        sol = calib.solve_rig(dev_models, all_obs, objp, copts)
        if sol is None:
            raise InputError("after dropping outlier views no pose links the devices")
        joint = sol.report["joint"]

    # 5. Pairwise stereo (the paper's way) with the joint intrinsics fixed, and its loop
    # closure: do the three pairs, each calibrated on its own, agree?
    pairs = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            pairs[(a, b)] = calib.pairwise_stereo([o for o in all_obs if o.device == a],
                                                  [o for o in all_obs if o.device == b],
                                                  objp, sol.devices[a], sol.devices[b])
    loop = None
    if {"cam1", "cam2", PROJECTOR} <= set(names):
        loop = calib.loop_closure(pairs, "cam1", PROJECTOR, "cam2")

    # 6. Leave one pose out.
    loo, loo_overall, loo_focal = ({}, {}, {})
    if options.leave_one_out:
        reporter.info("leave-one-pose-out validation")
        loo, loo_overall, loo_focal = calib.leave_one_pose_out(sol, all_obs, objp, copts)

    # Outliers kept for want of poses that the joint fit did not drop either are problems;
    # a fit that went astray (a focal length not positive) is said as such, not as a
    # calibration.yaml that cannot be written: too few poses, or outliers left among them.
    used = {(o.view, o.device) for o in all_obs}
    kept_outliers = [text for v, d, text in kept_outliers if (v, d) in used]
    for d, m in sol.devices.items():
        f = (float(m.K[0, 0]), float(m.K[1, 1]))
        if not all(np.isfinite(v) and v > 0 for v in f):
            kept = [k for k in kept_outliers if f": {d}: " in k]
            why = (f"the outlier poses kept for want of others ({'; '.join(kept)})" if kept
                   else "the poses are too few or disagree")
            raise InputError(f"{d}: the fit failed (focal length {f[0]:.3g} x {f[1]:.3g} "
                             f"px) over {len({o.view for o in all_obs if o.device == d})} "
                             f"poses: {why}; add good poses (10-20, varied)")
    # Assemble the calibration (cam1 frame).
    T_ref_dev = {d: calib.inv_T(sol.T_dev_ref[d]) for d in names}
    devices = {}
    for d in names:
        m = sol.devices[d]
        devices[d] = Device(d, int(m.size[0]), int(m.size[1]), m.K, m.dist, T_ref_dev[d],
                            kind=m.kind, serial=serials.get(d, ("",))[0])
    if reference != "cam1":
        devices["cam1"] = devices.pop(reference)
        devices["cam1"] = Device("cam1", *devices["cam1"].size, devices["cam1"].K,
                                 devices["cam1"].dist, np.eye(4),
                                 serial=devices["cam1"].serial)
    quality = _quality(sol, joint, selection, dropped, pairs, loop, loo, loo_overall, loo_focal,
                       zhang_fit, pose_names, extras, warnings, all_obs, board, copts, options)
    for d in sorted((d for d in looked if looked[d] and d not in sol.devices),
                    key=_device_order):  # searched for in the poses, found in none
        why = (" (the projector off, or its Gray code not decoded: in turbid water lower "
               "--contrast-rel or try --robust)" if d == PROJECTOR else "")
        quality["problems"].append(f"{d} is not calibrated: it was searched in {looked[d]} "
                                   f"poses and gave no usable corners in any{why}; the "
                                   f"calibration holds no {d}")
        quality["verdict"] = "poor"
    for kept in kept_outliers:  # too few poses were left to drop them
        quality["problems"].append(f"an outlier pose is in the calibration ({kept}): too "
                                   f"few good poses were left to drop it; add poses or "
                                   f"remove the bad ones")
        quality["verdict"] = "poor"
    if "cam1" in sol.devices and "cam2" in sol.devices:
        quality["rectification"] = {"cam1_cam2": {
            k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in
            calib.rectification(sol.devices["cam1"], sol.devices["cam2"],
                                sol.T_dev_ref["cam2"]).items()}}
    water = options.water if options.water is not None else (waters[0] if waters else {})
    cal = Calibration(devices=devices, water=dict(water), quality=quality,
                      inputs=[{"path": i["path"], CHECKSUM: i[CHECKSUM]}
                              for i in describe_inputs(sorted(set(map(str, input_files))))],
                      source="estimated")
    summary = format_summary(cal, quality)
    texts = {"calibration.yaml": encode_calibration(cal, out / "calibration.yaml"),
             "summary.txt": summary,
             "corners.yaml": dump_yaml(_corners_dump(all_obs, pose_names),
                                       "# turbid3d calibrate: corners used (px), per pose "
                                       "and device; ids index core.board.object_points "
                                       "(row-major)")}
    report = encode_png(report_image(cal, quality, all_obs, joint, pose_names),
                        where=out / "report.png")
    with atomic_files() as files:  # all four or none: never a new calibration beside an
        for name, text in texts.items():  # old run's report (a full disk, a Ctrl-C)
            files.put(out / name, text.encode("utf-8"))
        files.put(out / "report.png", report)
    return {"calibration": cal, "summary": summary, "quality": quality}


def _device_order(name):
    return (0 if name == "cam1" else 1 if name == "cam2" else 3 if name == PROJECTOR else 2, name)


def _quality(sol, joint, selection, dropped, pairs, loop, loo, loo_overall, loo_focal, zhang_fit,
             pose_names, extras, warnings, all_obs, board, copts, options) -> dict:
    per_dev = {}
    for d in sol.devices:
        rows = [p for p in joint["per_obs"] if p["device"] == d]
        e2 = np.concatenate([np.sum(p["residuals"][p["kept"]] ** 2, axis=1) for p in rows])
        per_dev[d] = {
            "rms_px": float(np.sqrt(np.mean(e2))) if e2.size else None,
            "zhang_rms_px": zhang_fit[d]["rms"],
            "poses": len(rows), "corners": int(e2.size),
            "per_view_rms_px": {pose_names[p["view"]]: p["rms"] for p in rows},
            "distortion_model": sol.devices[d].model,
            "std": joint["std"][d],
            "focal_rel_std_fit": max(joint["std"][d].get("fx", 0.0) / sol.devices[d].K[0, 0],
                                     joint["std"][d].get("fy", 0.0) / sol.devices[d].K[1, 1]),
            "focal_rel_std_jackknife": calib.jackknife_focal_rel_std(
                loo_focal.get(d, []), sol.devices[d].K[0, 0], sol.devices[d].K[1, 1]),
            "leave_one_out_px": loo_overall.get(d),
            "coverage": board_coverage(np.concatenate(
                [o.pts for o in all_obs if o.device == d] or [np.zeros((0, 2))]),
                sol.devices[d].size),
        }
    for s in per_dev.values():
        s["focal_rel_std"] = judged_focal_rel_std(s)
    T = sol.T_dev_ref
    pair_out = {}
    for (a, b), r in pairs.items():
        if not r:
            continue
        Tba = r["T_b_a"]
        joint_ba = T[b] @ calib.inv_T(T[a])
        D = calib.inv_T(joint_ba) @ Tba
        pair_out[f"{a}-{b}"] = {
            "rms_px": r["rms"], "poses": len(r["views"]), "flags": r["flags"],
            f"T_{b}_{a}": Tba.tolist(), "baseline_mm": float(np.linalg.norm(
                calib.inv_T(Tba)[:3, 3])),
            "vs_joint_mm": float(np.linalg.norm(D[:3, 3])),
            "vs_joint_deg": calib.rotation_angle_deg(D[:3, :3])}
    ref = copts.reference
    for d in per_dev:  # each device's distance from the reference, against the rig's
        if d != ref and d in T and ref in T and options.nominal_centres and {d, ref} <= set(
                options.nominal_centres):
            per_dev[d]["baseline_mm"] = float(np.linalg.norm(
                calib.inv_T(T[d])[:3, 3] - calib.inv_T(T[ref])[:3, 3]))
            per_dev[d]["nominal_baseline_mm"] = float(np.linalg.norm(
                np.subtract(options.nominal_centres[d], options.nominal_centres[ref])))
    for d in per_dev:
        if options.nominal_focal and d in options.nominal_focal:
            per_dev[d]["focal_px"] = [float(sol.devices[d].K[0, 0]),
                                      float(sol.devices[d].K[1, 1])]
            per_dev[d]["nominal_focal_px"] = list(options.nominal_focal[d])
    verdict, problems = _verdict(per_dev, loop, loo_overall, options)
    q = {
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "verdict": verdict,
        "problems": problems,
        "method": "Zhang per device (OpenCV calibrateCameraExtended, distortion model chosen "
                  "by leave-one-pose-out error), joint Levenberg-Marquardt over all devices "
                  "and poses; pairwise stereoCalibrate (CALIB_FIX_INTRINSIC at the joint "
                  "intrinsics) as a consistency check",
        "reference": copts.reference,
        "board": asdict(board),
        "poses": {"given": len(pose_names), "names": pose_names},
        "devices": per_dev,
        "model_selection": selection,
        "dropped_views": dropped,
        "dropped_corners": joint["dropped_corners"],
        "warnings": warnings,
        "pairwise": pair_out,
        "joint": {"iterations": joint["iterations"], "sigma_px": joint["sigma_px"],
                  "parameters": joint["n_params"], "residuals": joint["n_residuals"]},
        "leave_one_out": {"per_pose_px": {pose_names[v]: e for v, e in loo.items()},
                          "overall_px": loo_overall,
                          "doc": "refit without the pose; its board pose from the cameras' "
                                 "corners; RMS of every device's predicted corners"},
    }
    if loop is not None:
        q["loop_closure"] = {"mm": loop[0], "deg": loop[1],
                             "doc": "pairwise cam1->projector->cam2 against cam1->cam2"}
    proj_agree = [e.get("cameras_agree_rms_px") for (v, d), e in extras.items()
                  if d == PROJECTOR and e.get("cameras_agree_rms_px") is not None]
    if proj_agree:
        q["projector_corners_cameras_agree_rms_px"] = float(np.sqrt(np.mean(np.square(
            proj_agree))))
    return q


#: the largest relative uncertainty of a focal length a GOOD calibration may have: depths
#: scale with it (0.3 % is 3 mm at 1 m; the demo's 20 poses give 0.07 % from the fit and
#: 0.17-0.19 % from the jackknife; fronto-parallel poses only ~1 %, which cannot tell
#: focal length from distance). It is judged on the larger of the fit's sigma^2
#: (J^T J)^-1 and the pose jackknife (core.calibration.jackknife_focal_rel_std): the fit
#: takes every corner's error as independent, and a wide-lens rig whose boards spanned
#: a quarter of the image (a projector narrower than the cameras) had +-0.21-0.27 % from
#: the fit, 0.27-0.40 % from the jackknife and true errors up to +0.64 % (GOOD before)
FOCAL_REL_STD_GOOD = 0.003


def judged_focal_rel_std(s) -> float:
    """The focal-length uncertainty a device's verdict is judged on: the larger of the
    fit's and the pose jackknife's (absent without leave-one-out)."""
    return max(s.get("focal_rel_std_fit", 0.0), s.get("focal_rel_std_jackknife") or 0.0)


COVERAGE_REACH = 0.8  # the share of the half-diagonal the corners should reach


def _pose_name(path: Path, taken) -> str:
    """A pose's name in the summary and corners.yaml: its folder's name, or a decoded
    file's stem; decode-graycode's DIR/decoded.h5 is named DIR. Made unique (name#2)."""
    if path.suffix in (".h5", ".hdf5"):
        name = path.parent.name if path.stem == "decoded" and path.parent.name else path.stem
    else:
        name = path.name
    unique, k = name, 2
    while unique in taken:
        unique, k = f"{name}#{k}", k + 1
    return unique


def _few_poses_hint(board: BoardConfig, dev, looked, missed, read, need) -> str:
    """What to check when device `dev` has too few poses: too few poses read; for the
    projector, the decoding its corners come from; the board's description where it was
    not found in most of the poses searched (a wrong corner count finds no grid); else the
    warnings."""
    if read < need:
        return f"only {read} poses could be read; give at least {need}"
    if dev == PROJECTOR:
        return ("its corners come from the Gray code decoded around the cameras' corners: "
                "see the warnings above, and check the decoding (--contrast-dn, "
                "--contrast-rel, --shadow-dn, --robust) and that the poses hold the "
                "projector's Gray code")
    if looked and missed > looked / 2:
        return (f"the board was not found in {missed} of the {looked} poses searched: "
                + _board_question(board))
    return "see the warnings above"


def _board_question(board: BoardConfig) -> str:
    """The board that was looked for, and the options that describe it."""
    c, r = board.inner_cols, board.inner_rows
    return (f"is it a {board.kind} with {c}x{r} inner corners (where four squares meet: "
            f"{c + 1}x{r + 1} squares)? Check --rig or --board / --inner-corners"
            + (" / --marker-square" if board.kind == "marked_checkerboard" else ""))


def _verdict(per_dev, loop, loo, options):
    problems = []
    for d, s in per_dev.items():
        limit = 1.0 if d == PROJECTOR else 0.5
        if s["rms_px"] is not None and s["rms_px"] > limit:
            problems.append(f"{d} reprojection RMS {s['rms_px']:.2f} px is above {limit} px")
        rel = judged_focal_rel_std(s)
        if rel > FOCAL_REL_STD_GOOD:
            how = ("the refits without one pose each scatter that much (jackknife; the fit "
                   f"alone says +-{100 * s['focal_rel_std_fit']:.2f} %)"
                   if rel > s.get("focal_rel_std_fit", rel) else "")
            problems.append(f"{d} focal length uncertain by +-{100 * rel:.2f} % (a depth scale "
                            f"error of that size; above {100 * FOCAL_REL_STD_GOOD:.1f} %"
                            f"{'; ' + how if how else ''}): the "
                            f"poses do not separate focal length from distance; tilt the "
                            f"board 20-40 deg in varied directions, and bring it closer so "
                            f"that it spans more of the image")
        if loo.get(d) is not None and s["rms_px"] and loo[d] > 3 * max(s["rms_px"], 0.1):
            problems.append(f"{d} leave-one-out error {loo[d]:.2f} px is far above its fit "
                            f"({s['rms_px']:.2f} px): the poses do not constrain the model")
        est, nominal = s.get("baseline_mm"), s.get("nominal_baseline_mm")
        if est is not None and nominal and abs(est - nominal) > BASELINE_REL_TOLERANCE * nominal:
            problems.append(f"{d} is {est:.1f} mm from the reference but the rig places it "
                            f"{nominal:.1f} mm away ({100 * (est / nominal - 1):+.0f} %): a "
                            f"wrong square size or corner count of the board scales every "
                            f"length and depth; check --square-mm / --inner-corners (or the "
                            f"rig's board and geometry)")
        far = ("focal_px" in s and focal_mismatch(d, s["focal_px"], s["nominal_focal_px"]))
        if far:
            problems.append(f"{far}: poses of another rig or lens (or of two mixed), or a "
                            f"calibration in air for a rig in water (a flat port scales it "
                            f"by ~1.33); check the poses and --rig")
    if loop is not None and loop[0] > 1.0:
        problems.append(f"loop closure {loop[0]:.2f} mm: the pairwise calibrations disagree")
    used = min((s["poses"] for s in per_dev.values()), default=0)  # in the joint fit
    if used < 6:
        problems.append(f"only {used} poses used: 10-20 varied poses constrain distortion and "
                        f"extrinsics much better")
    return ("good" if not problems else "poor"), problems


def _corners_dump(all_obs, pose_names):
    out = {}
    for o in all_obs:
        out.setdefault(pose_names[o.view], {})[o.device] = {
            "ids": o.ids.tolist(), "px": np.round(o.pts, 4).tolist()}
    return out


# --------------------------------------------------------------------------- summary


def format_summary(cal: Calibration, q: dict) -> str:
    L = []
    v = q["verdict"].upper()
    L.append(f"turbid3d calibration: {v}" + ("" if v == "GOOD" else "  <-- READ THE PROBLEMS"))
    for p in q["problems"]:
        L.append(f"  PROBLEM: {p}")
    used = min((s["poses"] for s in q["devices"].values()), default=0)
    L.append(f"poses: {q['poses']['given']} given, {used} used; reference frame "
             f"{q['reference']}")
    for d, s in q["devices"].items():
        dev = cal.devices["cam1" if d == q["reference"] else d]
        std = s["std"]
        L.append("")
        L.append(f"{d} ({dev.kind}, {dev.width}x{dev.height}), distortion model "
                 f"{s['distortion_model']}, {s['poses']} poses, {s['corners']} corners")
        cov = s.get("coverage")
        if cov:
            L.append(f"  the corners cover {100 * cov['cells']:.0f} % of the image's "
                     f"{COVERAGE_GRID[0]} x {COVERAGE_GRID[1]} cells and reach "
                     f"{100 * cov['reach']:.0f} % of the way to its corners"
                     + ("" if cov["reach"] >= COVERAGE_REACH else
                        "  <-- distortion beyond is extrapolated: add poses near the "
                        "image's corners"))
        L.append(f"  fx {dev.K[0, 0]:.3f} +- {std['fx']:.3f}   fy {dev.K[1, 1]:.3f} +- "
                 f"{std['fy']:.3f}   cx {dev.K[0, 2]:.3f} +- {std['cx']:.3f}   cy "
                 f"{dev.K[1, 2]:.3f} +- {std['cy']:.3f}  (px)")
        if s.get("focal_rel_std_jackknife") is not None:
            L.append(f"  focal length +- {100 * s['focal_rel_std_fit']:.3f} % (fit), +- "
                     f"{100 * s['focal_rel_std_jackknife']:.3f} % (jackknife over the poses)")
        terms = []
        for i, t in enumerate(("k1", "k2", "p1", "p2", "k3")):
            if t in std:
                terms.append(f"{t} {dev.dist[i]:+.5f} +- {std[t]:.5f}")
        L.append("  " + ("   ".join(terms) if terms else "no distortion"))
        if d != q["reference"]:
            c = dev.T_cam1_dev[:3, 3]
            sc = std.get("centre_mm", [0, 0, 0])
            L.append(f"  centre in cam1 frame ({c[0]:.3f} +- {sc[0]:.3f}, {c[1]:.3f} +- "
                     f"{sc[1]:.3f}, {c[2]:.3f} +- {sc[2]:.3f}) mm, baseline "
                     f"{np.linalg.norm(c):.3f} +- {std.get('baseline_mm', 0):.3f} mm, "
                     f"rotation +- {std.get('rotation_deg', 0):.4f} deg")
        loo = s.get("leave_one_out_px")
        L.append(f"  RMS {s['rms_px']:.3f} px (joint), {s['zhang_rms_px']:.3f} px (Zhang alone)"
                 + (f", leave-one-pose-out {loo:.3f} px" if loo is not None else ""))
        views = "  ".join(f"{k} {e:.3f}" for k, e in s["per_view_rms_px"].items())
        L.append(f"  per pose RMS (px): {views}")
        for n in q["model_selection"][d]["notes"]:
            L.append(f"  note: {n}")
        cands = q["model_selection"][d]["candidates"]
        L.append("  model        RMS px   LOO px   sane")
        for name, c in cands.items():
            mark = "*" if name == s["distortion_model"] else " "
            loo_px = f"{c['loo_px']:7.3f}" if np.isfinite(c["loo_px"]) else "      -"
            L.append(f"  {mark}{name:<11} {c['rms_px']:7.3f}  {loo_px}   "
                     f"{'yes' if c['sane'] else 'no: ' + '; '.join(c['reasons'])}")
    if q["pairwise"]:
        L.append("")
        L.append("pairwise stereo (intrinsics fixed, CALIB_FIX_INTRINSIC):")
        for k, p in q["pairwise"].items():
            L.append(f"  {k}: RMS {p['rms_px']:.3f} px over {p['poses']} poses, baseline "
                     f"{p['baseline_mm']:.3f} mm; differs from the joint solution by "
                     f"{p['vs_joint_mm']:.3f} mm / {p['vs_joint_deg']:.4f} deg")
    if "loop_closure" in q:
        lc = q["loop_closure"]
        L.append(f"loop closure cam1->projector->cam2 vs cam1->cam2: {lc['mm']:.3f} mm, "
                 f"{lc['deg']:.4f} deg")
    if "projector_corners_cameras_agree_rms_px" in q:
        L.append(f"projector corners from cam1 and cam2 agree to "
                 f"{q['projector_corners_cameras_agree_rms_px']:.3f} px RMS")
    L.append(f"joint fit: {q['joint']['iterations']} iterations, sigma "
             f"{q['joint']['sigma_px']:.3f} px, {q['dropped_corners']} outlier corners dropped")
    for dv in q["dropped_views"]:
        L.append(f"dropped {dv['pose']} for {dv['device']}: {dv['reason']}")
    for w in q["warnings"]:
        if "dropped" not in w:
            L.append(f"warning: {w}")
    return "\n".join(L) + "\n"
