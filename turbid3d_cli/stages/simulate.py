"""`simulate`: render calibration and scan captures of the rig in turbid water.

Output folder layout:

    OUT/simulation.yaml                    what was made, with the resolved parameters
    OUT/calibration_true.yaml              the true calibration (same format as calibrate's)
    OUT/calibration/pose_NN/capture.yaml   Gray code captures of the board, both cameras
                           cam1.tif cam2.tif
                           board_truth.yaml  T_cam1_board and true corner pixels per device
    OUT/scan_ntu<NTU>/capture.yaml         line-sweep captures of the scene per turbidity
                     cam1.tif cam2.tif
                     truth.h5              per-pixel ground truth (kind ground_truth)
                     components.h5         with --components: noise-free direct, forward
                                           and backscatter radiance in electrons (per frame)

Rendering is deterministic for a seed: the noise of frame f of camera c of capture k is
drawn from a generator seeded with (seed, k, c, f), whichever worker renders it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import RigConfig, SceneConfig, load_rig, load_scene, to_plain
from ..core import board as board_geom
from ..core.geometry import in_image, project, transform
from ..core.render import (FrameRenderer, backscatter_geometry, camera_view, projector_view,
                           reference_radiance, water_kernels)
from ..core.rig import T_rig_device, nominal_calibration
from ..core.scene import Plane, build_primitive, occluded
from ..core.sensor import Sensor
from ..core.snow import sample_particles, snow_view
from ..core.water import iop_from_ntu
from ..errors import InputError, Turbid3dError
from ..io.atomic import atomic_folder
from ..io.calibration import as_stored, read_calibration, write_calibration
from ..io.capture import write_capture
from ..io.hdf5 import ArtifactWriter
from ..io.stacks import write_folder, write_stack
from ..io.yamlio import write_yaml
from ..models import invert_transform
from .common import QUIET, Reporter, check_sweep_geometry, geometry_digest, provenance
from .sequences import graycode_for, line_sweep_for
from .workers import ForkWorkers

CAMERAS = ("cam1", "cam2")
COMPONENT_DOCS = {
    "direct": "ballistic direct light",
    "forward": "projector- and camera-side forward scatter",
    "backscatter": "single-scatter backscatter of the light sheet",
    "marine_snow": "light returned by marine snow",
}


@dataclass(frozen=True)
class SimulateOptions:
    ntu: tuple | None = None  # None: the scene's acquisition.ntu
    poses: int | None = None  # None: the scene's acquisition.calibration.poses; 0: none
    corner_poses: int | None = None  # None: the scene's acquisition.calibration.corner_poses
    calib_ntu: float | None = None
    scans: bool = True
    components: bool = False
    seed: int | None = None
    jobs: int | None = None
    stack_format: str = "tiff"  # "tiff": cam1.tif; "png": cam1/0000.png ...


def ntu_label(ntu: float) -> str:
    return f"{ntu:g}"


def scan_folder_name(ntu: float) -> str:
    return f"scan_ntu{ntu_label(ntu)}"


class BoardPrimitive(Plane):
    """The calibration board as a scene primitive (albedo from core.board)."""

    def __init__(self, board, T_rig_board):
        self.board = board
        self.T_rig_board = T_rig_board
        self.T_board_rig = invert_transform(T_rig_board)
        c = transform(T_rig_board, board_geom.centre(board))
        R = T_rig_board[:3, :3]
        x0, y0, x1, y1 = board_geom.outline(board)
        super().__init__(c, R[:, 2], R[:, 1], (x1 - x0, y1 - y0))
        self.name = "board"

    def albedo_at(self, P):
        Pb = transform(self.T_board_rig, P)
        a = board_geom.albedo(self.board, Pb[..., 0], Pb[..., 1])
        return np.nan_to_num(a, nan=self.board.white_albedo)


# --------------------------------------------------------------------------- workers

_JOB = {}  # set before forking the pool; the workers inherit it


def _render_task(args):
    cam, i = args
    job = _JOB[cam]
    comp = job["renderer"].render(job["sequence"], i)
    sensor = job["sensor"]
    rng = np.random.default_rng([job["seed"], job["capture_id"], job["cam_index"], i])
    total = sensor.electrons(comp.total)
    dn = sensor.digitize(total, rng)
    if not job["components"]:
        return dn, None
    snow = np.broadcast_to(np.float32(comp.snow), comp.direct.shape)
    return dn, tuple(sensor.electrons(c) for c in (comp.direct, comp.forward, comp.back, snow))


def _pool(jobs):
    """Forked render workers (they inherit the renderers set up in _JOB), or None for one.

    Frames are the unit of parallelism, so OpenCV runs single-threaded in the workers.
    That must be set before forking: a child that calls into a thread pool the parent had
    started would wait forever for threads that fork did not copy."""
    if jobs <= 1:
        return None
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return ForkWorkers(_render_task, jobs)
    finally:
        cv2.setNumThreads(before)


def _frames(pool, cam, n):
    tasks = [(cam, i) for i in range(n)]
    if pool is None:
        return map(_render_task, tasks)
    return pool.imap(tasks)


# --------------------------------------------------------------------------- stage


class _Rig:
    """Everything geometric about the rig that does not depend on the scene."""

    def __init__(self, rig: RigConfig):
        self.cfg = rig
        self.calibration = nominal_calibration(rig)
        self.T_rig = {c.name: T_rig_device(c) for c in rig.cameras}
        self.T_rig["projector"] = T_rig_device(rig.projector)


def _warn_if_another_rigs(out, cal, rig_path, reporter):
    """Warn when `out` holds a simulation of another rig (its calibration_true.yaml has
    another geometry): this run's captures would sit beside the old ones, and the old
    ones would no longer match the calibration_true.yaml this run writes."""
    path = out / "calibration_true.yaml"
    if not path.is_file():
        return
    try:
        old = read_calibration(path)
    except Turbid3dError:  # not ours to judge: it is replaced like any output
        return
    if geometry_digest(old) != geometry_digest(as_stored(cal)):
        reporter.warn(f"{out}: holds the simulation of another rig (its "
                      f"calibration_true.yaml is not {rig_path}'s); this run's captures go "
                      f"beside the earlier ones, which will no longer match the "
                      f"calibration_true.yaml it writes: simulate into an empty folder")


def run(rig_path, scene_path, output, options: SimulateOptions = SimulateOptions(),
        reporter: Reporter = QUIET) -> dict:
    rig = load_rig(rig_path)
    scene = load_scene(scene_path)
    if options.scans:  # before anything is made: no stage could measure such scans
        check_sweep_geometry(rig, nominal_calibration(rig), rig_path)
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    seed = scene.acquisition.seed if options.seed is None else options.seed
    jobs = options.jobs or os.cpu_count() or 1
    r = _Rig(rig)
    _warn_if_another_rigs(out, r.calibration, rig_path, reporter)
    params = {
        "rig": to_plain(rig), "scene": to_plain(scene), "seed": seed,
        "options": to_plain(options),
        "physics": "docs/physics.md; research/optics.md recipe R (direct, projector- and "
                   "camera-side small-angle forward scatter, single-scatter backscatter, "
                   "EMVA sensor)",
    }
    prov = provenance("simulate", params, [rig_path, scene_path])
    made = {"calibration": [], "corner_poses": [], "scans": []}

    cc = scene.acquisition.calibration
    poses = cc.poses if options.poses is None else options.poses
    corner = cc.corner_poses if options.corner_poses is None else options.corner_poses
    if options.corner_poses and not poses:
        raise InputError(f"--corner-poses {options.corner_poses} needs the poses every "
                         f"device sees whole, which they add to: give --poses N > 0")
    if poses:
        made["calibration"], made["corner_poses"] = _calibration_captures(
            r, scene, out, poses, corner, seed, jobs, options, prov, reporter)
    if options.scans:
        ntus = scene.acquisition.ntu if options.ntu is None else options.ntu
        made["scans"] = _scan_captures(r, scene, out, ntus, seed, jobs, options, prov,
                                       reporter)
    cal = r.calibration
    cal = type(cal)(devices=cal.devices, water={"refractive_index": scene.water.refractive_index,
                                               "salinity_psu": scene.water.salinity_psu,
                                               "temperature_c": scene.water.temperature_c},
                    quality={"note": "exact: the simulator's ground truth"},
                    inputs=prov["inputs"], source="simulator-truth")
    write_calibration(out / "calibration_true.yaml", cal)
    write_yaml(out / "simulation.yaml", {"made": made, "provenance": prov},
               "# turbid3d simulate: what was made")
    return made


def _calibration_captures(r: _Rig, scene: SceneConfig, out, poses, corner_poses, seed, jobs,
                          options, prov, reporter):
    rig = r.cfg
    board = rig.board
    if board.kind == "marked_checkerboard" and not board_geom.marker_is_valid(board):
        raise InputError(f"{rig.source}: board.marker_square {board.marker_square} must be a "
                         f"white square ((a + b) odd) on the board")
    cc = scene.acquisition.calibration
    ntu = cc.ntu if options.calib_ntu is None else options.calib_ntu
    iop = iop_from_ntu(ntu, scene.water)
    rng = np.random.default_rng([seed, 0xCA1B])
    seq = graycode_for(rig)
    found = []
    for T in board_geom.board_pose_candidates(board, rng, distance_mm=cc.distance_mm,
                                              max_tilt_deg=cc.max_tilt_deg, count=4000):
        if _pose_ok(r, board, T, cc.max_board_fraction):
            found.append(T)
            if len(found) == poses:
                break
    if len(found) < poses:
        raise InputError(f"only {len(found)} of {poses} board poses fit in every device's "
                         f"view; use a smaller board, a larger distance_mm or fewer poses")
    whole = len(found)
    if corner_poses:  # their own random stream: the poses above stay as they were
        found += _corner_poses(r, board, cc, found, corner_poses,
                               np.random.default_rng([seed, 0xC0C0]))
        if len(found) - whole < corner_poses:
            reporter.warn(f"{len(found) - whole} of the {corner_poses} corner poses asked "
                          f"for: no other candidate adds an image cell")
    _warn_small_squares(r, board, found, cc, reporter)
    made = []
    for k, T_rig_board in enumerate(found):
        final = out / "calibration" / f"pose_{k:02d}"
        objects = [BoardPrimitive(board, T_rig_board)]
        with atomic_folder(final) as folder:  # a stopped run leaves no pose half-made
            views = _render_capture(r, scene, objects, iop, seq, folder, seed, 100000 + k,
                                    jobs, options.components, prov, reporter,
                                    label=f"pose {k:02d}",
                                    supersample=max(4, scene.acquisition.supersample),
                                    stack_format=options.stack_format)
            _write_board_truth(r, board, T_rig_board, folder)
            _write_truth(r, objects, views, folder / "truth.h5", prov)
        made.append(str(final.relative_to(out)))
    # poses an earlier run made beyond these would be calibrated with them (calibrate
    # takes every capture in the folder): the simulator's own (with a board truth) go
    stale = sorted(p for p in (out / "calibration").glob("pose_*")
                   if p.is_dir() and str(p.relative_to(out)) not in made
                   and (p / "board_truth.yaml").is_file())
    for p in stale:
        shutil.rmtree(p)
    if stale:
        reporter.info(f"removed {len(stale)} pose folders of an earlier run "
                      f"({stale[0].name} ... {stale[-1].name})")
    return made, made[whole:]


def _pose_ok(r: _Rig, board, T_rig_board, max_fraction):
    """Every device sees the board whole."""
    return all(_seen_whole(r, board, T_rig_board, name, max_fraction)
               for name in r.calibration.devices)


def _seen_whole(r: _Rig, board, T_rig_board, name, max_fraction, margin=0.05):
    """Device `name` sees the board whole (its squares around the inner corners) a
    `margin` (a share of its size) inside its image, not wider than `max_fraction` of it
    and not too obliquely."""
    x0, y0, x1, y1 = board_geom.outline(board)
    s = board.square_mm
    corners = np.array([[x0 + s, y0 + s, 0], [x1 - s, y0 + s, 0], [x1 - s, y1 - s, 0],
                        [x0 + s, y1 - s, 0]], dtype=np.float64)
    pts = transform(T_rig_board, corners)
    dev = r.calibration.devices[name]
    u, v, z = project(dev, transform(invert_transform(r.T_rig[name]), pts))
    if np.any(z <= 0):
        return False
    mu, mv = margin * dev.width, margin * dev.height
    if np.any((u < mu) | (u > dev.width - mu) | (v < mv) | (v > dev.height - mv)):
        return False
    if u.max() - u.min() > max_fraction * dev.width:
        return False
    view_dir = pts.mean(axis=0) - r.T_rig[name][:3, 3]
    view_dir /= np.linalg.norm(view_dir)
    return abs(view_dir @ T_rig_board[:3, 2]) >= 0.35  # else too oblique for its corners


def _lit(r: _Rig, board, T_rig_board):
    """The projector lights the board's inner corners: each projects onto the projector's
    pixels. A board outside the projector's frustum is dark in every Gray code frame,
    white included, so no camera finds it and no corner gets a projector pixel (a camera
    wider than the projector has image corners that no lit board reaches)."""
    dev = r.calibration.devices["projector"]
    X = transform(invert_transform(r.T_rig["projector"]) @ T_rig_board,
                  board_geom.object_points(board))
    if np.any(X[:, 2] <= 0):
        return False
    u, v, _ = project(dev, X)
    return bool(np.all(in_image(dev, u, v, margin=0.0)))


CORNER_MARGIN = 0.01  # corner poses: the board's outer squares this close to the edge
#: a board whose squares are narrower than this in a camera's image is found there in few
#: poses, if any (the saddle detector: 3 of 12 found at ~4 px on a wide-lens rig, all at
#: 6.7 px and above, each without a bias in its corners)
MIN_SQUARE_PX = 6.0


def smallest_square_px(r: _Rig, board, T_rig_board, name) -> float:
    """The shortest side (px) of the board's inner-corner grid cells in device `name`'s
    image: a square as the camera sees it, foreshortened where the board is tilted. Only
    sides whose corners are in front of the camera and in its image count (a corner pose
    may show a camera part of the board, or none: NaN then)."""
    dev = r.calibration.devices[name]
    X = transform(invert_transform(r.T_rig[name]) @ T_rig_board,
                  board_geom.object_points(board))
    u, v, _ = project(dev, X)
    seen = ((X[:, 2] > 0) & in_image(dev, u, v, margin=0.0)).reshape(board.inner_rows,
                                                                     board.inner_cols)
    uv = np.stack([u, v], axis=-1).reshape(board.inner_rows, board.inner_cols, 2)
    along = np.where(seen[:, 1:] & seen[:, :-1],
                     np.linalg.norm(np.diff(uv, axis=1), axis=-1), np.nan)
    across = np.where(seen[1:] & seen[:-1], np.linalg.norm(np.diff(uv, axis=0), axis=-1),
                      np.nan)
    sides = np.concatenate([along.ravel(), across.ravel()])
    return float(np.nanmin(sides)) if np.isfinite(sides).any() else float("nan")


def _warn_small_squares(r: _Rig, board, poses, cc, reporter):
    """One warning per camera where some poses' squares are under MIN_SQUARE_PX."""
    for cam in (c.name for c in r.cfg.cameras):
        sizes = [s for s in (smallest_square_px(r, board, T, cam) for T in poses)
                 if np.isfinite(s)]  # the poses that show this camera the board
        small = [s for s in sizes if s < MIN_SQUARE_PX]
        if small:
            reporter.warn(f"{len(small)} of {len(sizes)} calibration poses show {cam} the "
                          f"board's squares under {MIN_SQUARE_PX:g} px (the smallest "
                          f"{min(small):.1f} px): few of those boards will be found; bring "
                          f"the board closer (the scene's acquisition.calibration."
                          f"distance_mm, now {cc.distance_mm[0]:g}-{cc.distance_mm[1]:g}) "
                          f"or use larger squares")


def _corner_poses(r: _Rig, board, cc, chosen, count, rng):
    """Up to `count` more poses, each seen whole by at least one camera (the others may
    see part of the board, or none), chosen in turn to cover the most cells of the
    cameras' images (`core.board.image_cells`) that the poses `chosen` left empty: the
    image corners, which poses every device sees whole do not reach (the views differ),
    and where the distortion terms are decided. Real calibrations take such poses too.
    Each must be lit by the projector (`_lit`): a camera wider than the projector has
    image corners no lit board reaches, and fewer poses come back, which the caller says."""
    obj = board_geom.object_points(board)
    cams = [c.name for c in r.cfg.cameras]

    def cells(T, names):
        out = set()
        for name in names:
            dev = r.calibration.devices[name]
            u, v, _ = project(dev, transform(invert_transform(r.T_rig[name]) @ T, obj))
            out |= {(name, c) for c in board_geom.image_cells(np.stack([u, v], -1),
                                                              dev.size)}
        return out

    covered = set().union(*(cells(T, cams) for T in chosen))
    candidates, sets = [], []
    for T in board_geom.board_pose_candidates(board, rng, distance_mm=cc.distance_mm,
                                              max_tilt_deg=cc.max_tilt_deg, count=2000,
                                              square_on=True):
        if not _lit(r, board, T):  # the projector must light it (the others see it whole)
            continue
        seen = [n for n in cams if _seen_whole(r, board, T, n, cc.max_board_fraction,
                                               margin=CORNER_MARGIN)]
        if seen:
            candidates.append(T)
            sets.append(cells(T, seen))
    return [candidates[i] for i in board_geom.pick_covering(sets, covered, count)]


def _write_board_truth(r: _Rig, board, T_rig_board, folder):
    obj = board_geom.object_points(board)
    T_cam1_rig = invert_transform(r.T_rig["cam1"])
    data = {"T_cam1_board": (T_cam1_rig @ T_rig_board).tolist(),
            "board": to_plain(board), "corners_px": {}, "corners_in_image": {}}
    for name, dev in r.calibration.devices.items():
        Xd = transform(invert_transform(r.T_rig[name]) @ T_rig_board, obj)
        u, v, _ = project(dev, Xd)
        data["corners_px"][name] = np.stack([u, v], axis=-1).round(6).tolist()
        # a corner pose need be seen whole by one camera only: another's corners_px can
        # run past its image edges, where no detector can find them
        data["corners_in_image"][name] = [bool(b) for b in
                                          (in_image(dev, u, v) & (Xd[:, 2] > 0))]
    write_yaml(folder / "board_truth.yaml", data,
               "# turbid3d simulate: true board pose and corner pixels (row-major inner "
               "corners, every one, also those outside a device's image: see "
               "corners_in_image)")


def _scan_captures(r: _Rig, scene: SceneConfig, out, ntus, seed, jobs, options, prov,
                   reporter):
    objects = [build_primitive(o) for o in scene.objects]
    seq = line_sweep_for(r.cfg)
    made = []
    views = {}
    for ntu in ntus:
        iop = iop_from_ntu(ntu, scene.water)
        final = out / scan_folder_name(ntu)
        capture_id = zlib.crc32(f"scan{ntu:.6g}".encode())
        with atomic_folder(final) as folder:  # a stopped run leaves no capture half-made
            views = _render_capture(r, scene, objects, iop, seq, folder, seed, capture_id,
                                    jobs, options.components, prov, reporter,
                                    label=f"NTU {ntu_label(ntu):>4}", views=views,
                                    supersample=scene.acquisition.supersample,
                                    stack_format=options.stack_format)
            _write_truth(r, objects, views, folder / "truth.h5", prov, seq)
        if not made:  # (the views are the same at every turbidity)
            for name in unseen_objects([o.name for o in scene.objects],
                                       [views[cam].obj for cam in CAMERAS]):
                reporter.warn(f"{scene.source}: object {name!r} is in neither camera's "
                              f"image (behind the rig, outside both views, or hidden "
                              f"behind other objects): check its center_mm")
        made.append(str(final.relative_to(out)))
    return made


def unseen_objects(names, object_maps) -> list:
    """The names of the objects that no pixel of any of `object_maps` (per camera, (H, W)
    index into `names`, -1: open water) sees."""
    seen = set()
    for obj in object_maps:
        seen |= {int(i) for i in np.unique(obj) if i >= 0}
    return [n for i, n in enumerate(names) if i not in seen]


def _render_capture(r: _Rig, scene, objects, iop, seq, folder, seed, capture_id, jobs,
                    components, prov, reporter, *, label, views=None, supersample=2,
                    stack_format="tiff"):
    rig = r.cfg
    folder = Path(folder)
    views = {} if views is None else views
    if "projector" not in views:
        views["projector"] = projector_view(r.calibration["projector"], r.T_rig["projector"],
                                            objects, rig.projector.line_blur_px)
    pv = views["projector"]
    snow_cfg = scene.acquisition.marine_snow
    particles = None
    views["snow"] = None  # this capture's particles as each camera sees them (truth)
    if snow_cfg.density_per_m3 > 0:
        particles = sample_particles(snow_cfg, r.calibration["projector"], r.T_rig["projector"],
                                     np.random.default_rng([seed, capture_id, 0x5E0]),
                                     far_mm=scene.water.extent_mm)
    for ci, cam in enumerate(CAMERAS):
        if cam not in views:
            views[cam] = camera_view(r.calibration[cam], r.T_rig[cam], objects, pv,
                                     supersample=supersample, extent_mm=scene.water.extent_mm)
        view = views[cam]
        wk = water_kernels(iop, view, pv, range_bins=scene.acquisition.range_bins,
                           extent_mm=scene.water.extent_mm)
        bs = backscatter_geometry(view, pv, wk) if iop.b > 0 else None
        sensor = Sensor(rig.sensor, (view.height, view.width), seed=seed + 7919 * ci,
                        exposure=scene.acquisition.exposure,
                        reference_radiance=reference_radiance())
        sv = None
        if particles is not None:
            sv = snow_view(particles, r.calibration[cam], r.T_rig[cam], pv, iop.c,
                           view.s_end_mm)
            views["snow"] = views["snow"] or {"particles": particles}
            views["snow"][cam] = sv
        _JOB[cam] = {"renderer": FrameRenderer(view, pv, wk, bs, sv), "sequence": seq,
                     "sensor": sensor, "seed": seed, "capture_id": capture_id,
                     "cam_index": ci, "components": components}
    n = len(seq)
    dtype = np.uint8 if rig.sensor.bit_depth <= 8 else np.uint16
    pool = None
    try:
        pool = _pool(min(jobs, n))
        for cam in CAMERAS:
            view = views[cam]
            H, W = view.height, view.width
            with contextlib.ExitStack() as stack:
                sinks = {}
                if components:
                    w = stack.enter_context(ArtifactWriter(
                        folder / f"components_{cam}.h5", "components", prov,
                        attrs={"water": iop.as_dict(), "camera": cam}))
                    for key, doc in COMPONENT_DOCS.items():
                        sinks[key] = w.create(
                            key, (n, H, W), np.float32, chunks=(1, H, W), units="electrons",
                            doc=f"noise-free {doc}, mean electrons per pixel "
                                f"(frame, row, column)")

                def frames(cam=cam, sinks=sinks):
                    it = _frames(pool, cam, n)
                    for i, (dn, comp) in enumerate(reporter.progress(
                            it, length=n, label=f"{label} {cam}")):
                        if comp is not None:
                            for key, c in zip(COMPONENT_DOCS, comp):
                                sinks[key][i] = c
                        yield dn

                if stack_format == "png":
                    write_folder(folder / cam, frames(), count=n, height=H, width=W,
                                 dtype=dtype)
                else:
                    write_stack(folder / f"{cam}.tif", frames(), count=n, height=H, width=W,
                                dtype=dtype, bit_depth=rig.sensor.bit_depth)
        if pool is not None:
            pool.close()
    except BaseException:  # a stop or a failure: the frames still due are not wanted
        if pool is not None:
            pool.kill()
        raise
    finally:
        _JOB.clear()
    write_capture(folder, seq, {c: (f"{c}.tif" if stack_format == "tiff" else c)
                                for c in CAMERAS},
                  {c: rig.sensor.bit_depth for c in CAMERAS},
                  water=iop.as_dict(), truth="truth.h5",
                  extra={"simulated": True, "rig": rig.name, "scene": scene.name},
                  provenance={k: prov[k] for k in ("stage", "tool_version", "command",
                                                   "created")},
                  serials={c: rig.camera(c).serial for c in CAMERAS})
    return views


def _write_truth(r: _Rig, objects, views, path, prov, seq=None):
    """truth.h5 of a capture; with the line sweep `seq`, also which lit points it can
    localise (`swept`)."""
    T_cam1_rig = invert_transform(r.T_rig["cam1"])
    names = [getattr(o, "name", "") for o in objects]
    with ArtifactWriter(path, "ground_truth", prov, attrs={"object_names": names}) as w:
        for cam, other in (("cam1", "cam2"), ("cam2", "cam1")):
            v = views[cam]
            X = v.point_rig.reshape(-1, 3)
            surf = v.surface.reshape(-1)
            P1 = transform(T_cam1_rig, X)
            P1[~surf] = np.nan
            T_dev_rig = invert_transform(r.T_rig[cam])
            depth = transform(T_dev_rig, X)[:, 2]
            depth[~surf] = np.nan
            seen = _seen_by(r, objects, X, surf, other)
            sh = (v.height, v.width)
            g = f"{cam}/"
            w.put(g + "point_cam1", P1.reshape(sh + (3,)).astype(np.float32), units="mm",
                  doc="true surface point in camera 1's frame (NaN: open water)")
            w.put(g + "depth_mm", depth.reshape(sh).astype(np.float32), units="mm",
                  doc="z of the true surface point in this camera's frame")
            w.put(g + "range_mm", np.where(v.surface, v.s_mm, np.nan).astype(np.float32),
                  units="mm", doc="distance along the pixel's ray to the surface")
            w.put(g + "surface_id", v.obj.astype(np.int16), units="index",
                  doc="index into the root attribute object_names; -1: open water")
            w.put(g + "sees_surface", v.surface.astype(np.uint8), units="bool",
                  doc="the pixel's ray meets a surface")
            w.put(g + "lit", v.lit.astype(np.uint8), units="bool",
                  doc="the surface point is inside the projector's field, faces it and is "
                      "not shadowed")
            w.put(g + "seen_by_other", seen.reshape(sh).astype(np.uint8), units="bool",
                  doc="the surface point is visible from the other camera")
            snow = views.get("snow")
            if snow is not None:  # the particles this camera sees in front of its surfaces
                sv = snow[cam]
                w.put(g + "snow_point_cam1",
                      transform(T_cam1_rig, snow["particles"].X_rig[sv.index]).reshape(-1, 3)
                      .astype(np.float32), units="mm",
                      doc="centre of each marine-snow particle this camera sees, camera 1's "
                          "frame")
                w.put(g + "snow_pixel", np.stack([sv.py, sv.px], axis=1).astype(np.int32),
                      units="px", doc="(row, column) of each particle's image centre")
            if seq is not None:
                swept = v.lit & v.surface & seq.localisable(v.u_s)
                w.put(g + "swept", swept.astype(np.uint8), units="bool",
                      doc="lit, and the line sweep localises its peak (its column is swept, "
                          "and not only in the first or last frame)")
            w.put(g + "projector_u", np.where(v.surface, v.u_s, np.nan).astype(np.float32),
                  units="px", doc="true projector column of the surface point")
            w.put(g + "projector_v", np.where(v.surface, v.v_s, np.nan).astype(np.float32),
                  units="px", doc="true projector row of the surface point")
            w.put(g + "albedo", np.where(v.surface, v.albedo, np.nan).astype(np.float32),
                  units="1", doc="diffuse albedo of the surface point (supersampled)")


def _seen_by(r: _Rig, objects, X, surf, other):
    dev = r.calibration[other]
    T_dev_rig = invert_transform(r.T_rig[other])
    u, v, z = project(dev, transform(T_dev_rig, X))
    seen = surf & (z > 0) & in_image(dev, u, v)
    C = r.T_rig[other][:3, 3]
    idx = np.flatnonzero(seen)
    if idx.size:
        to = C - X[idx]
        dist = np.linalg.norm(to, axis=-1)
        to /= dist[:, None]
        # nothing may stand in between (a closed object occludes its own back side)
        seen[idx] = ~occluded(objects, X[idx] + to * 1e-3, to, dist)
    return seen
