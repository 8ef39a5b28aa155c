"""The calibration core on synthetic observations made with the exact camera model:
the solver must recover the rig it was given."""

from __future__ import annotations



import numpy as np
import pytest

from turbid3d_cli.config import BoardConfig
from turbid3d_cli.core import calibration as calib
from turbid3d_cli.core.board import object_points
from turbid3d_cli.core.geometry import project, transform
from turbid3d_cli.models import Device, make_transform, rotation_xyz_deg

BOARD = BoardConfig("marked_checkerboard", 9, 6, 25.0, (3, 2), 0.5, 0.85, 0.05)


def rig():
    def dev(name, kind, size, f, c, dist, T):
        K = np.array([[f[0], 0, c[0]], [0, f[1], c[1]], [0, 0, 1.0]])
        return Device(name, size[0], size[1], K, np.array(dist), T, kind=kind)

    T2 = make_transform(rotation_xyz_deg(0.3, -9.6, 0.2), [150.0, 0.5, 12.0])
    Tp = make_transform(rotation_xyz_deg(-0.2, -4.8, 0.1), [75.0, -0.3, 6.0])
    return {
        "cam1": dev("cam1", "camera", (640, 480), (1030, 1031), (319, 241),
                    [0.2, 0.1, 0.0, 0.0, 0.0], np.eye(4)),
        "cam2": dev("cam2", "camera", (640, 480), (1028, 1027), (322, 238),
                    [0.19, 0.12, 0.0, 0.0, 0.0], T2),
        "projector": dev("projector", "projector", (512, 400), (820, 821), (255, 230),
                         [0.05, 0.0, 0.0, 0.0, 0.0], Tp),
    }


def observations(devs, n_views=10, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    objp = object_points(BOARD)
    centre = objp.mean(axis=0)
    obs, poses = [], {}
    v = 0
    while v < n_views:
        R = rotation_xyz_deg(*rng.uniform(-30, 30, 2), rng.uniform(-180, 180))
        t = np.array([rng.uniform(-80, 150), rng.uniform(-60, 60), rng.uniform(600, 900)])
        T = make_transform(R, t - R @ centre)
        views = []
        for name, d in devs.items():
            u, vv, z = project(d, transform(d.T_dev_cam1 @ T, objp))
            if np.any(z <= 0) or u.min() < 5 or vv.min() < 5 or u.max() > d.width - 5 or \
                    vv.max() > d.height - 5:
                views = None
                break
            pts = np.stack([u, vv], 1) + rng.normal(0, noise, (len(u), 2))
            views.append(calib.Observation(v, name, np.arange(len(u)), pts))
        if views is None:
            continue
        obs += views
        poses[v] = T
        v += 1
    return obs, objp, poses


def solve(devs, obs, objp, model="k1k2"):
    models = {}
    for name, d in devs.items():
        f = calib.zhang([o for o in obs if o.device == name], objp, d.size, model)
        models[name] = calib.DeviceModel(name, d.kind, d.size, f["K"], f["dist"], model)
    return calib.solve_rig(models, obs, objp, calib.CalibOptions())


def test_joint_refinement_recovers_an_exact_rig():
    devs = rig()
    obs, objp, poses = observations(devs)
    sol = solve(devs, obs, objp)
    for name, d in devs.items():
        m = sol.devices[name]
        assert np.allclose(m.K, d.K, atol=1e-4), name
        assert np.allclose(m.dist, d.dist, atol=1e-6), name
        assert np.allclose(calib.inv_T(sol.T_dev_ref[name]), d.T_cam1_dev, atol=1e-5), name
    for v, T in poses.items():
        assert np.allclose(sol.T_ref_board[v], T, atol=1e-4)
    assert sol.report["joint"]["sigma_px"] < 1e-5


def test_uncertainties_describe_the_errors_under_noise():
    devs = rig()
    obs, objp, _ = observations(devs, n_views=12, noise=0.1, seed=3)
    sol = solve(devs, obs, objp)
    std = sol.report["joint"]["std"]
    for name, d in devs.items():
        err = abs(sol.devices[name].K[0, 0] - d.K[0, 0])
        assert err < 4 * std[name]["fx"], (name, err, std[name]["fx"])
        assert 0.0 < std[name]["fx"] < 2.0
    assert 0.07 < sol.report["joint"]["sigma_px"] < 0.13
    loo, overall, _ = calib.leave_one_pose_out(sol, obs, objp, calib.CalibOptions())
    assert set(overall) == set(devs)
    # a held-out pose is predicted about as well as the fit's noise allows
    assert all(0.05 < e < 0.3 for e in overall.values()), overall


def test_loop_closure_of_consistent_pairs_is_zero():
    devs = rig()
    obs, objp, _ = observations(devs, n_views=8)
    models = {n: calib.DeviceModel(n, d.kind, d.size, d.K, d.dist, "k1k2")
              for n, d in devs.items()}
    pairs = {}
    names = list(models)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            pairs[(a, b)] = calib.pairwise_stereo([o for o in obs if o.device == a],
                                                  [o for o in obs if o.device == b],
                                                  objp, models[a], models[b])
    mm, deg = calib.loop_closure(pairs, "cam1", "projector", "cam2")
    assert mm < 1e-3 and deg < 1e-4
    assert "CALIB_FIX_INTRINSIC" in pairs[("cam1", "cam2")]["flags"]
    assert np.allclose(pairs[("cam1", "cam2")]["T_b_a"], devs["cam2"].T_dev_cam1, atol=1e-4)


def test_overfit_checks():
    # the kamino five-term fit: k2 and k3 fight each other
    assert calib.radial_cancellation(np.array([0.034, -27.9, 0, 0, 782]), 0.19) > 3
    # a flat-port lens: all terms positive, no cancellation
    assert calib.radial_cancellation(np.array([0.388, 0.226, 0, 0, 0.147]), 0.39) < 1.5
    assert calib.radial_monotonic(np.array([0.388, 0.226, 0, 0, 0.147]), 0.5)
    assert not calib.radial_monotonic(np.array([-0.9, 0.0, 0, 0, 0]), 0.8)


def test_outlier_views_need_both_factor_and_floor():
    opts = calib.CalibOptions()
    rms = {0: 0.1, 1: 0.12, 2: 0.11, 3: 0.9, 4: 0.1}
    assert list(calib.outlier_views(rms, opts)) == [3]
    assert "median" in calib.outlier_views(rms, opts)[3]
    assert calib.outlier_views({0: 0.1, 1: 0.12, 2: 0.11, 3: 0.4}, opts) == {}


@pytest.mark.parametrize("model,flags", [("k1", {"CALIB_FIX_K2", "CALIB_FIX_K3",
                                                 "CALIB_ZERO_TANGENT_DIST"}),
                                         ("k1k2p1p2k3", set())])
def test_opencv_flags_are_explicit(model, flags):
    names = set(calib.flag_names(calib.opencv_flags(model)))
    assert flags <= names
    if not flags:
        assert not names & {"CALIB_FIX_K1", "CALIB_FIX_K2", "CALIB_FIX_K3"}


def test_the_verdict_counts_the_poses_used_and_judges_the_focal_lengths_uncertainty():
    """A review's cases: six poses given of which three had no board (GOOD with '6
    given'), and fronto-parallel poses only (GOOD, with every focal length 1.7 % off and
    +-1 % reported). Both are POOR now, each saying why; a well-posed fit stays GOOD."""
    from turbid3d_cli.stages.calibrate import FOCAL_REL_STD_GOOD, _verdict

    def dev(poses, rel):
        return {"rms_px": 0.1, "poses": poses, "std": {}, "focal_rel_std_fit": rel,
                "leave_one_out_px": 0.12}

    good = {"cam1": dev(12, 0.0008), "cam2": dev(12, 0.0009), "projector": dev(12, 0.0008)}
    assert _verdict(good, None, {}, None) == ("good", [])
    few = dict(good, cam2=dev(3, 0.0009))
    verdict, problems = _verdict(few, None, {}, None)
    assert verdict == "poor" and any("only 3 poses used" in p for p in problems)
    fronto = dict(good, cam1=dev(12, 0.0099))
    verdict, problems = _verdict(fronto, None, {}, None)
    assert verdict == "poor" and len(problems) == 1
    assert "cam1 focal length uncertain by +-0.99 %" in problems[0]
    assert FOCAL_REL_STD_GOOD < 0.0099


def test_the_boards_coverage_of_an_image():
    """Corners everywhere cover every cell and reach the corners; the centre and a point
    half-way to a corner cover 2 of the 48 cells and reach half-way."""
    from turbid3d_cli.core.board import coverage

    xs, ys = np.meshgrid(np.linspace(0, 319, 40), np.linspace(0, 239, 30))
    assert coverage(np.c_[xs.ravel(), ys.ravel()], (320, 240)) == {"cells": 1.0,
                                                                   "reach": 1.0}
    got = coverage(np.array([[159.5, 119.5], [239.25, 179.25]]), (320, 240))
    assert got["cells"] == 2 / 48 and got["reach"] == pytest.approx(0.5)
    assert coverage(np.zeros((0, 2)), (320, 240)) == {"cells": 0.0, "reach": 0.0}


def test_image_cells_and_the_greedy_cover():
    from turbid3d_cli.core.board import image_cells, pick_covering

    # outside the image counts in the nearest cell; the grid's last cell ends at the edge
    assert image_cells([[-5, -5], [319.9, 239.9], [400, 10]], (320, 240)) == {
        (0, 0), (7, 5), (7, 0)}
    cells = [{1, 2}, {2, 3, 4}, {4, 5}, {1}]
    assert pick_covering(cells, set(), 3) == [1, 0, 2]  # most new first; ties: the first
    assert pick_covering(cells, {2, 3, 4}, 5) == [0, 2]  # stops when nothing is new
    assert pick_covering(cells, set(), 0) == []


def _corner_views(dist, n, noise, seed):
    """`n` views of the board by a 320 x 240 camera with distortion `dist`, rolled square
    on and spread to the image corners, with corner noise (px)."""
    K = np.array([[520.0, 0, 160], [0, 520, 120], [0, 0, 1]])
    cam = Device("cam1", 320, 240, K, np.array(dist), np.eye(4))
    rng = np.random.default_rng(seed)
    objp = object_points(BOARD)
    c = objp.mean(axis=0)
    obs = []
    while len(obs) < n:
        R = rotation_xyz_deg(*rng.uniform(-30, 30, 2),
                             90 * rng.integers(4) + rng.uniform(-10, 10))
        z = rng.uniform(700, 1100)
        t = np.array([rng.uniform(-0.3, 0.3) * z, rng.uniform(-0.22, 0.22) * z, z])
        u, v, zz = project(cam, transform(make_transform(R, t - R @ c), objp))
        if np.any(zz <= 0) or u.min() < 3 or v.min() < 3 or u.max() > 317 or v.max() > 237:
            continue
        pts = np.stack([u, v], 1) + rng.normal(0, noise, (len(u), 2))
        obs.append(calib.Observation(len(obs), "cam1", np.arange(len(u)), pts))
    return obs, objp, cam


def _corner_error(cam, f):
    """px between the image's corner and the true ray through it projected with f."""
    import cv2
    ray = cv2.undistortPoints(np.array([[[0.0, 0.0]]]), cam.K, cam.dist).reshape(2)
    uv, _ = cv2.projectPoints(np.array([[*ray, 1.0]]), np.zeros(3), np.zeros(3), f["K"],
                              f["dist"])
    return float(np.hypot(*uv.reshape(2)))


@pytest.mark.slow
def test_a_determined_k2_is_kept_though_the_error_barely_sees_it():
    """The demo's lens (k1 0.39, k2 0.23, k3 0.15), 40 views reaching the corners with
    0.1 px of noise, six draws: the leave-one-out error alone keeps k1 (k1k2's is within
    its 2 %), but k2 is determined in most draws, and with it the estimate is closer to
    the true lens at the image's corner on average (a single draw can go either way near
    3 sigma). A lens with k1 only keeps k1 in every draw (20 views)."""
    chosen, err, err_k1 = [], [], []
    for seed in range(6):
        obs, objp, cam = _corner_views([0.39, 0.23, 0, 0, 0.15], 40, 0.1, seed)
        c, fits, notes = calib.select_model(obs, objp, cam.size, calib.CalibOptions())
        assert fits["k1k2"]["loo_rms"] >= fits["k1"]["loo_rms"] / (1 + 0.02)  # no help
        chosen.append(c)
        err.append(_corner_error(cam, fits[c]))
        err_k1.append(_corner_error(cam, fits["k1"]))
        if c != "k1":
            assert any("rather than k1" in n for n in notes), notes
    assert set(chosen) <= {"k1", "k1k2", "k1k2k3"} and chosen.count("k1k2") >= 4, chosen
    assert np.mean(err) < 0.8 * np.mean(err_k1), (err, err_k1)
    for seed in range(6):
        obs, objp, cam = _corner_views([0.39, 0, 0, 0, 0], 20, 0.1, seed)
        assert calib.select_model(obs, objp, cam.size, calib.CalibOptions())[0] == "k1"


def test_the_pose_jackknife_of_a_focal_length_is_the_standard_error_of_a_mean():
    """For an estimate that is a mean, the delete-one jackknife's standard deviation is the
    textbook standard error std(x, ddof=1) / sqrt(n) (an independent truth): the refits'
    focal lengths here are the means of n samples with one left out each."""
    rng = np.random.default_rng(7)
    # a projector of diamond pixels: fy = 2 fx; fy scatters more in px, less relative to
    # itself (the larger in px over fx would be 1.5x too high)
    f = np.array([500.0, 1000.0])
    x = f + rng.normal(0.0, 1.0, size=(15, 2)) * np.array([1.0, 1.5])
    n = len(x)
    folds = [(x.sum(axis=0) - x[i]) / (n - 1) for i in range(n)]
    per_axis = np.std(x, axis=0, ddof=1) / np.sqrt(n) / f
    sd_px = np.std(x, axis=0, ddof=1) / np.sqrt(n)
    assert per_axis[0] > per_axis[1] and sd_px[1] > sd_px[0]
    got = calib.jackknife_focal_rel_std(folds, *f)
    assert got == pytest.approx(per_axis[0], rel=1e-9)
    # fy's scatter over its own value: the larger when it is larger
    folds_y = [(b, a * 2.0) for a, b in folds]  # fx <- old fy's samples, fy <- 2 x old fx's
    assert calib.jackknife_focal_rel_std(folds_y, 1000.0, 1000.0) == pytest.approx(
        per_axis[0], rel=1e-9)
    assert calib.jackknife_focal_rel_std(folds[:2], *f) is None


def test_the_verdict_takes_the_larger_of_the_fits_and_the_jackknifes_focal_uncertainty():
    """A wide-lens review case: the fit said +-0.21 % (GOOD) where the poses' own scatter
    said +-0.39 % and the true focal lengths were up to 0.64 % off: POOR, naming both."""
    from turbid3d_cli.stages.calibrate import _verdict

    def dev(fit, jack):
        return {"rms_px": 0.1, "poses": 12, "std": {}, "focal_rel_std_fit": fit,
                "focal_rel_std_jackknife": jack, "leave_one_out_px": 0.12}

    assert _verdict({"cam1": dev(0.0007, 0.0017)}, None, {}, None) == ("good", [])
    assert _verdict({"cam1": dev(0.0007, None)}, None, {}, None) == ("good", [])  # no LOO
    verdict, (fit_only,) = _verdict({"cam1": dev(0.0035, 0.0010)}, None, {}, None)
    assert verdict == "poor" and "+-0.35 %" in fit_only and "jackknife" not in fit_only
    verdict, problems = _verdict({"cam1": dev(0.0021, 0.0039)}, None, {}, None)
    assert verdict == "poor" and len(problems) == 1
    assert "+-0.39 %" in problems[0] and "jackknife" in problems[0] and "+-0.21 %" in problems[0]


def test_poses_of_another_rig_are_said_to_be_that_not_a_bad_board():
    """`calibrate POSES --rig` with another rig's config blamed the board ("a wrong square
    size or corner count") for the baselines it could not match. The poses' serials and
    image sizes are checked against the rig config first."""
    from turbid3d_cli.errors import InputError
    from turbid3d_cli.stages.calibrate import check_poses_fit_rig

    rig = {"cam1": ("DEMO-A", (320, 240)), "cam2": ("DEMO-B", (320, 240)),
           "projector": ("", (256, 200))}
    fine = {"cam1": (320, 240), "cam2": (320, 240), "projector": (256, 200)}
    check_poses_fit_rig({"cam1": ("DEMO-A", "p0"), "cam2": ("DEMO-B", "p0")}, fine, rig)
    check_poses_fit_rig({}, fine, rig)  # poses without serials: sizes only
    check_poses_fit_rig({"cam1": ("X", "p0")}, fine, None)  # no --rig: nothing to check
    with pytest.raises(InputError, match="p3: says cam1 is camera DEMO-B, which is cam2 in "
                                         "the rig config .--rig.: cam1 and cam2 named the "
                                         "other way round"):
        check_poses_fit_rig({"cam1": ("DEMO-B", "p3")}, fine, rig)
    with pytest.raises(InputError, match="says cam2 is camera PAPER-B, but the rig config "
                                         ".--rig. has DEMO-B: poses of another rig"):
        check_poses_fit_rig({"cam2": ("PAPER-B", "p0")}, fine, rig)
    with pytest.raises(InputError, match="cam1 images are 1440x1080 in the poses, but the rig "
                                         "config .--rig. gives 320x240: poses of another rig"):
        check_poses_fit_rig({}, {**fine, "cam1": (1440, 1080)}, rig)
