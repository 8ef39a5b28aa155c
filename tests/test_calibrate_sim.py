"""Calibration and decoding on simulated captures, judged against the simulator's truth
(calibration_true.yaml and board_truth.yaml), never against earlier outputs.

One 12-pose simulation of the demo rig in clear water and one at NTU 1.6 are rendered
per module (about half a minute each on two cores).
"""

from __future__ import annotations

import cv2


import io
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from turbid3d_cli.cli.main import cli
from turbid3d_cli.config import BoardConfig, load_rig
from turbid3d_cli.core.board import albedo
from turbid3d_cli.core.board import coverage as board_coverage
from turbid3d_cli.core.board_detect import detect_board
from turbid3d_cli.core.calibration import rotation_angle_deg
from turbid3d_cli.core.geometry import device_rays, project, transform
from turbid3d_cli.errors import InputError
from turbid3d_cli.io.calibration import read_calibration
from turbid3d_cli.io.capture import read_capture
from turbid3d_cli.stages import calibrate, simulate
from turbid3d_cli.stages.common import Reporter
from turbid3d_cli.stages.decode_graycode import decode_capture

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "configs" / "rig_demo.yaml"
SCENE = ROOT / "configs" / "scene_default.yaml"
POSES = 12

pytestmark = pytest.mark.slow


def _simulate(out, calib_ntu):
    simulate.run(RIG, SCENE, out, simulate.SimulateOptions(poses=POSES, scans=False,
                                                           calib_ntu=calib_ntu, jobs=1))
    return out


@pytest.fixture(scope="module")
def sim_clear(tmp_path_factory):
    return _simulate(tmp_path_factory.mktemp("sim_clear"), 0.0)


@pytest.fixture(scope="module")
def sim_turbid(tmp_path_factory):
    return _simulate(tmp_path_factory.mktemp("sim_turbid"), 1.6)


def _calibrate(sim, out, **opts):
    board = calibrate.board_from_options(RIG)
    res = calibrate.run([sim], out, board=board, options=calibrate.CalibrateOptions(**opts))
    return res, read_calibration(out / "calibration.yaml")


@pytest.fixture(scope="module")
def cal_clear(sim_clear, tmp_path_factory):
    return _calibrate(sim_clear, tmp_path_factory.mktemp("cal_clear"))


@pytest.fixture(scope="module")
def cal_turbid(sim_turbid, tmp_path_factory):
    return _calibrate(sim_turbid, tmp_path_factory.mktemp("cal_turbid"))


def errors(truth, est):
    """Per device: focal error (fraction), principal point error (px), centre error (mm),
    rotation error (deg) against the truth."""
    out = {}
    for name, d in est.devices.items():
        t = truth[name]
        D = t.T_dev_cam1 @ d.T_cam1_dev
        out[name] = {
            "focal": max(abs(d.K[0, 0] / t.K[0, 0] - 1), abs(d.K[1, 1] / t.K[1, 1] - 1)),
            "pp": max(abs(d.K[0, 2] - t.K[0, 2]), abs(d.K[1, 2] - t.K[1, 2])),
            "t_mm": float(np.linalg.norm(d.T_cam1_dev[:3, 3] - t.T_cam1_dev[:3, 3])),
            "r_deg": rotation_angle_deg(D[:3, :3]),
        }
    return out


def _check(sim, cal_result, tol):
    res, est = cal_result
    truth = read_calibration(sim / "calibration_true.yaml")
    q = res["quality"]
    err = errors(truth, est)
    print({k: {kk: round(vv, 5) for kk, vv in v.items()} for k, v in err.items()})
    assert set(est.devices) == {"cam1", "cam2", "projector"}
    for name, e in err.items():
        std = q["devices"][name]["std"]
        assert e["focal"] < tol["focal"], f"{name} focal off by {e['focal']:.3%}"
        # ... and the reported uncertainty covers the error
        assert e["focal"] * truth[name].K[0, 0] < 3.5 * max(std["fx"], std["fy"]), name
        assert e["pp"] < tol["pp"], f"{name} principal point off by {e['pp']:.2f} px"
        if name != "cam1":
            assert e["t_mm"] < tol["t_mm"], f"{name} centre off by {e['t_mm']:.3f} mm"
            assert e["r_deg"] < tol["r_deg"], f"{name} rotation off by {e['r_deg']:.4f} deg"
    for cam in ("cam1", "cam2"):
        assert q["devices"][cam]["rms_px"] <= tol["rms_cam"]
    assert q["devices"]["projector"]["rms_px"] <= tol["rms_proj"]
    assert q["loop_closure"]["mm"] < tol["loop_mm"]
    for d in ("cam1", "cam2", "projector"):
        assert q["devices"][d]["leave_one_out_px"] < 2 * tol["rms_proj"]
    return q, err


# Measured on this rig (320 x 240 cameras, 12 poses, 13-18 px squares): the corner noise
# of the rendered images (~0.09 px) puts the focal lengths' standard deviation at about
# 0.13 % and the baseline depth's at 0.4 mm, so the tolerances below are the where
# the data can meet them and about 2 sigma of the reported uncertainty where it cannot
# (rotations: 0.03 deg, 1.5x the paper rig's target for 4.5x coarser pixels). The paper
# rig (1440 x 1080) meets them: bench/bench_calibrate.py --rig configs/rig_paper.yaml.
CLEAR = {"focal": 0.0025, "pp": 1.0, "t_mm": 0.6, "r_deg": 0.03, "rms_cam": 0.15,
         "rms_proj": 0.25, "loop_mm": 0.1}
TURBID = {"focal": 0.005, "pp": 1.5, "t_mm": 1.0, "r_deg": 0.1, "rms_cam": 0.2,
          "rms_proj": 0.3, "loop_mm": 0.3}


def test_clear_water_calibration_matches_truth(sim_clear, cal_clear):
    q, _ = _check(sim_clear, cal_clear, CLEAR)
    assert q["verdict"] == "good", q["problems"]
    assert q["model_selection"]["cam1"]["chosen"] in ("k1", "k1k2", "k1k2k3", "k1k2p1p2",
                                                      "k1k2p1p2k3")


def test_turbid_water_calibration_matches_truth(sim_turbid, cal_turbid):
    _check(sim_turbid, cal_turbid, TURBID)


def test_outputs_and_summary(cal_clear, sim_clear):
    res, est = cal_clear
    s = res["summary"]
    assert "turbid3d calibration: GOOD" in s and "+-" in s and "loop closure" in s
    assert "leave-one-pose-out" in s and "CALIB_FIX_INTRINSIC" in s
    assert est.source == "estimated" and est.inputs
    # each camera's serial number, as the poses' capture.yaml (the rig's) gave it
    assert (est["cam1"].serial, est["cam2"].serial) == ("DEMO-A", "DEMO-B")
    assert est["projector"].serial == ""
    assert "rectification" in est.quality and "R1" in est.quality["rectification"]["cam1_cam2"]


def test_corner_poses_reach_the_image_corners(sim_clear, cal_clear):
    """The 12 poses every device sees whole reach ~70 % of the way to the cameras' image
    corners (their views differ); the 8 corner poses, each seen whole by one camera,
    take the board's corners into every cell, and calibrate finds and uses them."""
    res, _ = cal_clear
    poses = sorted((sim_clear / "calibration").glob("pose_*"))
    assert len(poses) == POSES + 8
    for cam in ("cam1", "cam2"):
        got = res["quality"]["devices"][cam]["coverage"]
        assert got["cells"] >= 0.95 and got["reach"] >= 0.8, (cam, got)
        first = np.concatenate([yaml.safe_load((p / "board_truth.yaml").read_text())[
            "corners_px"][cam] for p in poses[:POSES]])
        assert board_coverage(first, (320, 240))["reach"] < got["reach"] - 0.05
    whole = {}  # the devices with every corner on their pixels, per pose
    for p in poses:
        bt = yaml.safe_load((p / "board_truth.yaml").read_text())
        whole[p.name] = set()
        for dev, flags in bt["corners_in_image"].items():
            inside = np.asarray(flags)
            assert len(inside) == len(bt["corners_px"][dev])
            if dev != "projector":  # a flagged corner is on the image, another one off it
                uv = np.asarray(bt["corners_px"][dev])
                on = ((uv >= -0.5) & (uv <= np.array([319.5, 239.5]))).all(axis=1)
                assert (inside == on).all(), (p.name, dev)
            if inside.all():
                whole[p.name].add(dev)
    assert all(len(whole[p.name]) == 3 for p in poses[:POSES])  # every device sees it whole
    corner = [whole[p.name] for p in poses[POSES:]]  # one camera at least
    assert all(w & {"cam1", "cam2"} for w in corner), corner


# --------------------------------------------------------------------------- detection


def test_board_detection_identity_and_accuracy(sim_clear):
    rig = load_rig(RIG)
    errs = []
    for k in range(POSES):
        folder = sim_clear / "calibration" / f"pose_{k:02d}"
        truth = yaml.safe_load((folder / "board_truth.yaml").read_text())["corners_px"]
        cap = read_capture(folder)
        for cam in ("cam1", "cam2"):
            with cap.open(cam) as rd:
                white = rd.frame(len(cap.sequence) - 2)
            for rot in (0, 2):  # the image turned by 180 deg: same corner identities
                img = np.rot90(white, rot)
                det = detect_board(img, rig.board)
                assert det is not None, f"pose {k} {cam} rot {rot}"
                t = np.asarray(truth[cam])
                if rot:
                    h, w = white.shape
                    t = np.stack([w - 1 - t[:, 0], h - 1 - t[:, 1]], 1)
                e = np.linalg.norm(det.corners - t, axis=1)[det.usable]
                assert det.usable.sum() >= 52
                assert e.max() < 0.5, f"pose {k} {cam}: corner error {e.max():.2f} px"
                errs.append(e)
    assert np.sqrt(np.mean(np.concatenate(errs) ** 2)) < 0.12


def test_a_board_cut_by_the_image_edge_is_detected_from_its_visible_corners(sim_clear):
    """Each white frame cropped so that the board's leftmost corner lies 1-2 px outside:
    the grid is found with that corner (and any with it) filled in and not used, the
    others within 0.5 px of the truth. (The filled-in corner went to OpenCV's sub-pixel
    refinement, which refused the whole call: calibrate lost the pose for every device.)"""
    rig = load_rig(RIG)
    tried = 0
    for k in range(POSES):
        folder = sim_clear / "calibration" / f"pose_{k:02d}"
        truth = np.asarray(yaml.safe_load((folder / "board_truth.yaml").read_text())[
            "corners_px"]["cam1"])
        i = int(np.argmin(truth[:, 0]))
        if np.sort(truth[:, 0])[1] - truth[i, 0] < 4:  # a column of corners: not one
            continue
        cap = read_capture(folder)
        with cap.open("cam1") as rd:
            white = rd.frame(len(cap.sequence) - 2)
        cut = int(np.floor(truth[i, 0])) + 2
        det = detect_board(np.ascontiguousarray(white[:, cut:]), rig.board)
        assert det is not None, f"pose {k}"
        assert not det.usable[i] and det.usable.sum() >= 45, f"pose {k}"
        err = np.linalg.norm(det.corners - (truth - [cut, 0]), axis=1)[det.usable]
        assert err.max() < 0.5, f"pose {k}: {err.max():.2f} px"
        tried += 1
    assert tried >= 2


def test_a_rerun_with_fewer_poses_leaves_no_stale_pose_folder(tmp_path):
    """calibrate takes every capture in the folder: poses an earlier run made beyond the
    new count would be calibrated too. The simulator's own go; another folder stays."""
    out = tmp_path / "sim"
    simulate.run(RIG, SCENE, out, simulate.SimulateOptions(poses=3, corner_poses=1,
                                                           scans=False, jobs=1))
    (out / "calibration" / "pose_90").mkdir()  # not the simulator's: kept
    simulate.run(RIG, SCENE, out, simulate.SimulateOptions(poses=2, corner_poses=0,
                                                           scans=False, jobs=1))
    names = sorted(p.name for p in (out / "calibration").iterdir())
    assert names == ["pose_00", "pose_01", "pose_90"], names


# --------------------------------------------------------------------------- decoding


def _decode_truth(sim, max_poses=6):
    """Decoded maps vs the projector pixel each camera pixel truly sees (ray-board-plane
    intersection with the true calibration, projected into the projector)."""
    cal = read_calibration(sim / "calibration_true.yaml")
    tallies = []
    for k in range(max_poses):
        folder = sim / "calibration" / f"pose_{k:02d}"
        bt = yaml.safe_load((folder / "board_truth.yaml").read_text())
        board = BoardConfig(**{a: tuple(b) if isinstance(b, list) else b
                               for a, b in bt["board"].items()})
        maps, _ = decode_capture(read_capture(folder))
        for cam in ("cam1", "cam2"):
            dev, P = cal[cam], cal["projector"]
            T_cam_board = dev.T_dev_cam1 @ np.asarray(bt["T_cam1_board"])
            rays = device_rays(dev)
            n, o = T_cam_board[:3, 2], T_cam_board[:3, 3]
            X = rays * ((o @ n) / (rays @ n))[..., None]
            Xb = transform(np.linalg.inv(T_cam_board), X)
            on_board = np.isfinite(albedo(board, Xb[..., 0], Xb[..., 1]))
            u, v, z = project(P, transform(P.T_dev_cam1 @ dev.T_cam1_dev, X))
            lit = on_board & (z > 0) & (u > -0.5) & (u < P.width - 0.5) & (v > -0.5) & (
                v < P.height - 0.5)
            m = maps[cam]
            err = np.maximum(np.abs(m.col - u), np.abs(m.row - v))
            exact = (m.col == np.floor(u + 0.5)) & (m.row == np.floor(v + 0.5))
            tallies.append((lit.sum(), (m.valid & lit & (err <= 1)).sum(),
                            (m.valid & lit & exact).sum(), (m.valid & lit).sum(),
                            (m.valid & lit & (err > 1)).sum()))
    lit, ok, exact, valid, wrong = np.sum(tallies, axis=0)
    return {"correct": ok / lit, "exact": exact / lit, "valid": valid / lit,
            "wrong_valid": wrong / max(valid, 1), "lit": int(lit)}


def test_decoding_clear_water_matches_truth(sim_clear):
    r = _decode_truth(sim_clear)
    print(r)
    # within one projector pixel: a camera pixel on a stripe edge sees both columns
    assert r["correct"] >= 0.995
    assert r["exact"] >= 0.95
    assert r["wrong_valid"] == 0


def test_decoding_turbid_water_rejects_wrong_codes(sim_turbid):
    r = _decode_truth(sim_turbid)
    print(r)
    assert r["wrong_valid"] < 0.001
    assert r["valid"] > 0.35  # the black squares drown in forward scatter at NTU 1.6


# --------------------------------------------------------------------------- rig variants


def test_two_cameras_without_projector(sim_clear, tmp_path):
    res, est = _calibrate(sim_clear, tmp_path / "c", use_projector=False, leave_one_out=False)
    truth = read_calibration(sim_clear / "calibration_true.yaml")
    assert set(est.devices) == {"cam1", "cam2"}
    e = errors(truth, est)
    assert e["cam2"]["t_mm"] < CLEAR["t_mm"] and e["cam2"]["r_deg"] < CLEAR["r_deg"]
    assert e["cam2"]["focal"] < CLEAR["focal"]


def test_one_camera_and_projector_via_cli(sim_clear, tmp_path):
    out = tmp_path / "c"
    r = CliRunner().invoke(cli, ["-q", "calibrate", str(sim_clear), "--rig", str(RIG), "-o",
                                 str(out), "--camera", "cam1", "--no-loo"])
    assert r.exit_code == 0, r.output
    est = read_calibration(out / "calibration.yaml")
    truth = read_calibration(sim_clear / "calibration_true.yaml")
    assert set(est.devices) == {"cam1", "projector"}
    e = errors(truth, est)
    assert e["projector"]["t_mm"] < 0.6 and e["projector"]["r_deg"] < 0.05
    assert e["projector"]["focal"] < 0.005 and e["projector"]["pp"] < 1.0
    for f in ("summary.txt", "report.png", "corners.yaml"):
        assert (out / f).is_file()


def _copy_poses(sim, dest):
    dest.mkdir()
    for p in sorted((sim / "calibration").iterdir()):
        q = dest / p.name
        q.mkdir()
        for f in p.iterdir():
            (q / f.name).symlink_to(f)
    return dest


def test_bad_pose_is_dropped_with_a_reason_and_unreadable_pose_is_a_warning(sim_clear,
                                                                            tmp_path):
    poses = _copy_poses(sim_clear, tmp_path / "poses")
    # pose_03's cam2 stack is really pose_07's: each camera alone is consistent, but not
    # with the other camera and the projector.
    (poses / "pose_03" / "cam2.tif").unlink()
    (poses / "pose_03" / "cam2.tif").symlink_to(sim_clear / "calibration" / "pose_07"
                                                / "cam2.tif")
    # pose_05's cam1 stack is unreadable.
    (poses / "pose_05" / "cam1.tif").unlink()
    (poses / "pose_05" / "cam1.tif").write_bytes(b"not a tiff")
    res, est = _calibrate(poses, tmp_path / "c", leave_one_out=False)
    q = res["quality"]
    assert any("pose_05" in w and "skipped" in w for w in q["warnings"])
    dropped = [d for d in q["dropped_views"] if d["pose"] == "pose_03"]
    assert dropped and all(d["reason"] for d in dropped)
    assert "dropped pose_03" in res["summary"]
    truth = read_calibration(sim_clear / "calibration_true.yaml")
    e = errors(truth, est)
    # ten good poses are left: the statistical floor is higher than with twelve
    assert e["cam2"]["t_mm"] < CLEAR["t_mm"] and e["cam2"]["focal"] < 0.004


def _swap_top_gray_bits(pose):
    """Rewrite a pose's stacks with the (pattern, inverse) frames of its two highest column
    bits the other way round: its projector corners come out some 30 px off."""
    import tifffile

    for cam in ("cam1", "cam2"):
        frames = tifffile.imread((pose / f"{cam}.tif").resolve())
        order = list(range(len(frames)))
        order[0:2], order[2:4] = order[2:4], order[0:2]
        (pose / f"{cam}.tif").unlink()
        tifffile.imwrite(pose / f"{cam}.tif", frames[order])


def test_a_fit_that_fails_says_so_not_that_its_calibration_cannot_be_written(sim_clear,
                                                                             tmp_path):
    """Four poses, two of them with their Gray code out of order: the projector's fit has
    a focal length near 0. That was 'calibration.yaml: focal lengths must be positive'."""
    poses = tmp_path / "poses"
    poses.mkdir()
    for i, src in enumerate(sorted((sim_clear / "calibration").iterdir())[:4]):
        shutil.copytree(src, poses / src.name, symlinks=True)
        if i in (1, 3):
            _swap_top_gray_bits(poses / src.name)
    with pytest.raises(InputError, match=r"projector: the fit failed \(focal length .* px\) "
                                         r"over 4 poses: .*; add good poses"):
        _calibrate(poses, tmp_path / "c", leave_one_out=False)
    assert not (tmp_path / "c" / "calibration.yaml").exists()


def test_an_outlier_kept_for_want_of_poses_is_said_so(sim_clear, tmp_path):
    """Three poses, one bad: it cannot be dropped before the joint fit (three are the
    least), so a warning says it was kept; the joint fit drops it, and the run is refused
    for too few poses, not written with it."""
    poses = tmp_path / "poses"
    poses.mkdir()
    for i, src in enumerate(sorted((sim_clear / "calibration").iterdir())[:3]):
        shutil.copytree(src, poses / src.name, symlinks=True)
        if i == 1:
            _swap_top_gray_bits(poses / src.name)
    rep = Reporter(quiet=True, stream=io.StringIO())
    board = calibrate.board_from_options(RIG)
    with pytest.raises(InputError, match="too few good poses for projector after dropping"):
        calibrate.run([poses], tmp_path / "c", board=board, reporter=rep,
                      options=calibrate.CalibrateOptions(leave_one_out=False))
    said = rep.stream.getvalue()
    assert re.search(r"pose_01: projector: kept though an outlier \(reprojection RMS .*\): "
                     r"only 3 poses are left", said), said
    assert not (tmp_path / "c" / "calibration.yaml").exists()


@pytest.mark.parametrize("bad_poses", [(4,), (1, 4, 6, 9, 11, 13)])
def test_a_pose_with_its_gray_code_out_of_order_does_not_spoil_the_projector(
        sim_clear, tmp_path, bad_poses):
    """The projector corners of a pose whose two highest column bits were captured the
    other way round are some 30 px off. Chosen with that pose in, the projector's model
    was 'no distortion', kept once the pose was dropped (POOR, the board's tilt blamed);
    the good poses it spoiled were dropped as outliers too. Only the bad poses are dropped
    now, one at a time, the model chosen again without each: six of twenty as well (a cap
    of one in four kept the sixth, silently, and the calibration went 4 % off)."""
    poses = _copy_poses(sim_clear, tmp_path / "poses")
    bad = [sorted(poses.iterdir())[i] for i in bad_poses]
    for pose in bad:
        _swap_top_gray_bits(pose)
    res, est = _calibrate(poses, tmp_path / "c", leave_one_out=True)
    q = res["quality"]
    assert sorted((d["pose"], d["device"]) for d in q["dropped_views"]) == sorted(
        (pose.name, "projector") for pose in bad)
    assert q["verdict"] == "good", q["problems"]
    truth = read_calibration(sim_clear / "calibration_true.yaml")
    e = errors(truth, est)
    for name in ("cam2", "projector"):
        assert e[name]["t_mm"] < CLEAR["t_mm"] and e[name]["focal"] < CLEAR["focal"], name
    # the true projector lens is distorted: its model must say so
    assert q["model_selection"]["projector"]["chosen"] != "none"


def test_a_view_whose_every_corner_the_joint_fit_rejects_is_dropped(sim_clear, tmp_path,
                                                                    monkeypatch):
    """Such a view has no RMS: it was printed as 'nan', left out of the outlier test and
    counted among the poses used. The joint fit is made to reject all of one view's
    corners (its first call only), as it does for corners far off the others' solution."""
    from turbid3d_cli.core import calibration as core

    real, calls = core.solve_rig, []

    def rejecting(*args, **kwargs):
        sol = real(*args, **kwargs)
        calls.append(1)
        if len(calls) == 1:
            row = next(p for p in sol.report["joint"]["per_obs"]
                       if p["device"] == "cam2" and p["view"] == 2)
            row.update(rms=np.nan, n=0, dropped=len(row["kept"]))
        return sol

    monkeypatch.setattr(core, "solve_rig", rejecting)
    res, _ = _calibrate(sim_clear / "calibration", tmp_path / "c", leave_one_out=False)
    q = res["quality"]
    (d,) = [d for d in q["dropped_views"] if d["device"] == "cam2"]
    assert d["pose"] == "pose_02" and "corners are outliers" in d["reason"]
    assert "pose_02" not in q["devices"]["cam2"]["per_view_rms_px"]
    assert "nan" not in res["summary"]


def test_poses_that_disagree_on_a_cameras_serial_are_refused(sim_clear, tmp_path):
    """A pose whose cam1 and cam2 were named the other way round (its serials say so) is
    not averaged into the calibration with the others."""
    poses = tmp_path / "poses"
    shutil.copytree(sim_clear / "calibration", poses)
    last = sorted(poses.iterdir())[-1] / "capture.yaml"
    d = yaml.safe_load(last.read_text())
    d["cameras"]["cam1"], d["cameras"]["cam2"] = d["cameras"]["cam2"], d["cameras"]["cam1"]
    last.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError, match="says cam1 is camera DEMO-B, but .*pose_00 says "
                                         "DEMO-A"):
        _calibrate(poses, tmp_path / "cal")
    assert not (tmp_path / "cal" / "calibration.yaml").exists()


def test_poses_of_another_rig_are_refused_before_any_detection(sim_clear, tmp_path,
                                                               monkeypatch):
    """`calibrate --rig` with another rig's config: the poses' serials are checked against
    it as each pose is opened, before its decoding and board detection (minutes on a
    large set), and the run is refused rather than every pose skipped."""
    from turbid3d_cli.stages import calibrate as stage

    def no_detection(*args, **kwargs):
        raise AssertionError("the board was searched for")

    monkeypatch.setattr(stage, "detect_board", no_detection)
    nominal = {"cam1": ("PAPER-A", (320, 240)), "cam2": ("PAPER-B", (320, 240))}
    with pytest.raises(InputError, match="says cam1 is camera DEMO-A, but the rig config "
                                         r"\(--rig\) has PAPER-A: poses of another rig"):
        _calibrate(sim_clear / "calibration", tmp_path / "cal", nominal_devices=nominal)
    assert not (tmp_path / "cal" / "calibration.yaml").exists()


def test_a_projector_that_gave_no_corners_makes_the_calibration_poor(sim_clear, tmp_path):
    """Poses with the projector off (or its Gray code not decoded, as in turbid water) gave
    a GOOD calibration of the two cameras alone: a scanner without its projector, said
    only in per-pose warnings. Nothing decodes at a contrast of the whole white - black."""
    res, cal = _calibrate(sim_clear / "calibration", tmp_path / "cal",
                          decode={"contrast_rel": 1.0})
    assert set(cal.devices) == {"cam1", "cam2"}
    assert res["quality"]["verdict"] == "poor"
    (line,) = [p for p in res["quality"]["problems"] if p.startswith("projector is not")]
    assert "gave no usable corners in any" in line and "--contrast-rel" in line


def test_pose_names_are_unique_and_a_decoded_file_is_named_by_its_folder(tmp_path):
    """decode-graycode writes DIR/decoded.h5: twenty of them were one pose, 'decoded', in
    the summary and corners.yaml."""
    from turbid3d_cli.stages.calibrate import _pose_name

    taken = []
    for p in ("d/pose_00/decoded.h5", "d/pose_01/decoded.h5", "x/pose_00/decoded.h5",
              "poses/pose_02", "poses/p3.h5"):
        taken.append(_pose_name(Path(p), taken))
    assert taken == ["pose_00", "pose_01", "pose_00#2", "pose_02", "p3"]


def test_too_few_poses_is_a_clear_error(sim_clear, tmp_path):
    poses = tmp_path / "poses"
    poses.mkdir()
    for k in (0, 1):
        shutil.copytree(sim_clear / "calibration" / f"pose_{k:02d}", poses / f"pose_{k:02d}")
    r = CliRunner().invoke(cli, ["calibrate", str(poses), "--rig", str(RIG), "-o",
                                 str(tmp_path / "c")])
    assert r.exit_code == 2
    assert "too few good poses" in r.output and "Traceback" not in r.output
    assert "only 2 poses could be read; give at least 3" in r.output


def test_the_few_poses_hint_names_what_to_check():
    board = load_rig(RIG).board
    hint = calibrate._few_poses_hint
    assert "--inner-corners" in hint(board, "cam1", 12, 10, 12, 3)
    assert "--marker-square" in hint(board, "cam1", 12, 10, 12, 3)
    assert hint(board, "cam1", 12, 2, 12, 3) == "see the warnings above"  # found: other
    assert "--contrast-dn" in hint(board, "projector", 12, 0, 12, 3)  # reasons
    assert "--inner-corners" not in hint(board, "projector", 12, 0, 12, 3)
    assert hint(board, "cam1", 2, 0, 2, 3) == "only 2 poses could be read; give at least 3"


def test_a_wrong_corner_count_says_what_to_check(sim_clear, tmp_path):
    """The rig's board has 9x6 inner corners; told 8x6, the detector finds the board in
    few poses (a grid of exactly that size is required), and the error names the board it
    looked for and the options that describe it."""
    r = CliRunner().invoke(cli, ["calibrate", str(sim_clear / "calibration"), "--rig",
                                 str(RIG), "--inner-corners", "8x6", "-o",
                                 str(tmp_path / "c")])
    assert r.exit_code == 2 and "Traceback" not in r.output
    last = r.output.strip().splitlines()[-1]
    assert "too few good poses" in last and "8x6 inner corners" in last, last
    assert "--inner-corners" in last


def test_a_board_found_in_no_pose_is_described(sim_clear, tmp_path):
    """Told a plain checkerboard of 12x9 inner corners, the detector finds none in the
    rig's marked 9x6 board: the error names what it looked for, not a generic 'check the
    board options'."""
    r = CliRunner().invoke(cli, ["calibrate", str(sim_clear / "calibration"), "--board",
                                 "checkerboard", "--inner-corners", "12x9", "--square-mm", "25",
                                 "-o", str(tmp_path / "c")])
    assert r.exit_code == 2 and "Traceback" not in r.output
    last = r.output.strip().splitlines()[-1]
    n = len(list((sim_clear / "calibration").iterdir()))
    assert f"in any camera image of the {n} poses read" in last, last
    assert "checkerboard with 12x9 inner corners" in last and "--inner-corners" in last


def test_calibrate_from_decoded_files(sim_clear, tmp_path):
    files = []
    for k in range(POSES):
        out = tmp_path / f"dec{k:02d}"
        r = CliRunner().invoke(cli, ["-q", "decode-graycode", str(sim_clear / "calibration" /
                                                                 f"pose_{k:02d}"), "-o",
                                     str(out), "--no-previews"])
        assert r.exit_code == 0, r.output
        files.append(out / "decoded.h5")
    board = calibrate.board_from_options(RIG)
    res = calibrate.run(files, tmp_path / "c", board=board,
                        options=calibrate.CalibrateOptions(leave_one_out=False))
    truth = read_calibration(sim_clear / "calibration_true.yaml")
    e = errors(truth, res["calibration"])
    assert all(v["focal"] < CLEAR["focal"] for v in e.values())
    assert e["projector"]["t_mm"] < CLEAR["t_mm"]


def test_rectification_puts_true_corners_on_the_same_row(sim_clear, cal_clear):
    _, est = cal_clear
    rect = {k: np.asarray(v) for k, v in est.quality["rectification"]["cam1_cam2"].items()
            if k != "doc"}
    dy = []
    for k in range(POSES):
        truth = yaml.safe_load((sim_clear / "calibration" / f"pose_{k:02d}" /
                                "board_truth.yaml").read_text())["corners_px"]
        ys = []
        for cam, R, P in (("cam1", rect["R1"], rect["P1"]), ("cam2", rect["R2"], rect["P2"])):
            pts = np.asarray(truth[cam], np.float64).reshape(-1, 1, 2)
            d = est[cam]
            r = cv2.undistortPoints(pts, d.K, d.dist, R=R, P=P,
                                    criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                                              50, 1e-10))
            ys.append(r[:, 0, 1])
        dy.append(ys[0] - ys[1])
    dy = np.concatenate(dy)
    assert np.sqrt(np.mean(dy ** 2)) < 0.3, f"rectified rows differ by {np.abs(dy).max():.2f}"


def test_a_wrong_square_size_is_caught_by_the_rigs_baselines(sim_clear, tmp_path):
    """A wrong --square-mm (36 mm for the rig's board) scales every length, and depth, by
    36 / its square without raising any reprojection error: the baselines against the
    rig's nominal ones catch it (POOR, saying what to check); the right size passes."""
    factor = 36.0 / calibrate.board_from_options(RIG).square_mm
    assert abs(factor - 1) > 0.15
    board = calibrate.board_from_options(RIG, square_mm=36.0)
    opts = calibrate.CalibrateOptions(**calibrate.rig_options(RIG), leave_one_out=False)
    res = calibrate.run([sim_clear], tmp_path / "wrong", board=board, options=opts)
    q = res["quality"]
    assert q["verdict"] == "poor"
    scaled = [p for p in q["problems"] if "--square-mm" in p]
    assert scaled and all(f"{100 * (factor - 1):+.0f} %" in p for p in scaled), q["problems"]
    assert q["devices"]["cam2"]["baseline_mm"] == pytest.approx(
        factor * q["devices"]["cam2"]["nominal_baseline_mm"], rel=0.01)
    ok = calibrate.run([sim_clear], tmp_path / "right", board=calibrate.board_from_options(RIG),
                       options=opts)["quality"]
    assert not [p for p in ok["problems"] if "--square-mm" in p]


def test_focal_lengths_far_from_the_rigs_are_a_problem_named_as_such(sim_clear, tmp_path):
    """Poses of the demo rig judged against a rig config whose lenses are given in air
    (the water's 515 px over 1.33): every camera's focal length is 33 % above the config's
    and the calibration is POOR for that reason; against the right config it is not."""
    rig = yaml.safe_load(RIG.read_text())
    for cam in rig["cameras"].values():
        cam["focal_px"] = [f / 1.33 for f in cam["focal_px"]]
    in_air = tmp_path / "rig_in_air.yaml"
    in_air.write_text(yaml.safe_dump(rig))
    board = calibrate.board_from_options(RIG)
    for name, config, far in (("air", in_air, True), ("water", RIG, False)):
        res = calibrate.run([sim_clear], tmp_path / name, board=board, options=(
            calibrate.CalibrateOptions(**calibrate.rig_options(config), leave_one_out=False)))
        focal = [p for p in res["quality"]["problems"] if "focal length fx" in p]
        if far:
            assert res["quality"]["verdict"] == "poor"
            assert len(focal) == 2 and all("in air" in p for p in focal)
            shares = [float(re.search(r"\(([+-][0-9.]+) %\)", p).group(1)) for p in focal]
            assert all(abs(x - 33.0) < 0.5 for x in shares), focal
            assert not any(p.startswith("projector") for p in focal)
        else:
            assert not focal and res["quality"]["verdict"] == "good"


def test_the_four_outputs_are_written_as_one_set(sim_clear, cal_clear, tmp_path, monkeypatch):
    """A full disk at the last file (the report) leaves an earlier run's four files as
    they were, and a first run's folder is not left behind: never a new calibration.yaml
    beside an old report.png, which a Makefile would take for a finished run."""
    import errno

    from turbid3d_cli.io import atomic

    out = tmp_path / "cal"
    opts = calibrate.CalibrateOptions(leave_one_out=False)
    board = calibrate.board_from_options(RIG)
    calibrate.run([sim_clear], out, board=board, options=opts)
    names = ("calibration.yaml", "summary.txt", "corners.yaml", "report.png")
    def state():
        return {n: ((out / n).read_bytes(), (out / n).stat().st_mtime_ns) for n in names}

    before = state()
    real = atomic._write_parts

    def full_at_the_report(path, data, final=None):
        if str(final).endswith("report.png"):
            raise OSError(errno.ENOSPC, "No space left on device", str(final))
        return real(path, data, final)

    monkeypatch.setattr(atomic, "_write_parts", full_at_the_report)
    changed = calibrate.CalibrateOptions(leave_one_out=False, outlier_factor=2.5)
    with pytest.raises(OSError, match="report.png"):
        calibrate.run([sim_clear], out, board=board, options=changed)
    assert state() == before
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    with pytest.raises(OSError):
        calibrate.run([sim_clear], tmp_path / "new" / "cal", board=board, options=opts)
    assert not (tmp_path / "new").exists()


def test_no_usable_pose_is_said_as_such_not_as_a_missing_board(sim_clear, tmp_path):
    """Inputs that are no calibration pose (an empty folder, a camera --camera names that
    the poses do not hold) end in one line that says so, with each pose's reason in the
    warnings: not 'the board was not found', which sent the user to the board options."""
    import io

    from turbid3d_cli.errors import InputError
    from turbid3d_cli.stages.common import Reporter

    board = calibrate.board_from_options(RIG)
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = [([empty], calibrate.CalibrateOptions(), "no capture.yaml"),
             ([sim_clear], calibrate.CalibrateOptions(cameras=("cam3",)),
              "holds cam1, cam2, not cam3 (--camera)")]
    for inputs, opts, why in cases:
        rep = Reporter(quiet=True, stream=io.StringIO())
        with pytest.raises(InputError) as err:
            calibrate.run(inputs, tmp_path / "out", board=board, options=opts, reporter=rep)
        assert "is a calibration pose that could be read" in str(err.value)
        assert "board options" not in str(err.value)
        assert why in rep.stream.getvalue()
    assert not (tmp_path / "out").exists()
