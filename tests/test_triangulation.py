"""Triangulation against analytic geometry (the shared camera model of core.geometry)."""

import numpy as np
import pytest

from turbid3d_cli.config import load_rig
from turbid3d_cli.core.geometry import device_rays, project, rotate, transform
from turbid3d_cli.core.rig import nominal_calibration
from turbid3d_cli.core.triangulation import (AMBIGUOUS, NO_PEAK, OK, OUT_OF_FIELD,
                                             OUT_OF_GATE, camera_rays,
                                             depth_sigma_mm, frame_windows,
                                             triangulate_columns)
from turbid3d_cli.models import Calibration, Device


@pytest.fixture(scope="module")
def cal():
    from conftest import DEMO_RIG

    return nominal_calibration(load_rig(DEMO_RIG))


def _columns_of(cal, cam, depth):
    """True projector column of the point at range `depth` along every pixel's ray."""
    o, d = cal[cam].centre_cam1, rotate(cal[cam].T_cam1_dev, device_rays(cal[cam]))
    X = o + depth[..., None] * d
    u, v, _ = project(cal.projector, transform(cal.T("projector", "cam1"), X))
    return X, u, v


def test_rays_match_the_geometry_model(cal):
    for cam in ("cam1", "cam2"):
        o, r = camera_rays(cal, cam)
        ref = rotate(cal[cam].T_cam1_dev, device_rays(cal[cam]))
        np.testing.assert_allclose(r, ref, atol=1e-10)
        np.testing.assert_allclose(o, cal[cam].centre_cam1)


@pytest.mark.parametrize("cam", ["cam1", "cam2"])
def test_distorted_column_recovers_the_point(cal, cam):
    """Points at known ranges on each ray, projected with the projector's full distortion:
    solving for the distorted column returns them (the undistorted plane would not)."""
    h, w = cal[cam].height, cal[cam].width
    rng = np.random.default_rng(3)
    s = rng.uniform(500, 1500, (h, w))
    X, u, v = _columns_of(cal, cam, s)
    inside = (v > -0.5) & (v < cal.projector.height - 0.5) & (u > 0) & (u < 255)
    cols = np.where(inside, u, np.nan)[..., None]
    o, r = camera_rays(cal, cam)
    out = triangulate_columns(o, r, cols, cal.projector, cal.T("projector", "cam1"),
                              depth_range_mm=(100, 5000))
    ok = out["status"][..., 0] == OK
    assert ok[inside].all()
    err = np.linalg.norm(out["points"][..., 0, :] - X, axis=-1)
    assert np.nanmax(err[inside]) < 1e-3
    assert np.nanmax(out["residual_px"]) < 1e-5
    np.testing.assert_allclose(out["projector_row"][..., 0][inside], v[inside], atol=1e-4)
    assert (out["status"][..., 0][~inside] == NO_PEAK).all()


def test_each_candidate_gets_its_own_point_among_gaps(cal):
    """K = 3 candidates a pixel at three depths, a random half of them missing (as peaks
    are): every present one is solved to its own point, every missing one is 'no peak'
    (the solver gathers a row's present candidates, solves them together and puts each
    solution back in its place)."""
    o, r = camera_rays(cal, "cam1")
    h, w = r.shape[:2]
    rng = np.random.default_rng(11)
    depths = [rng.uniform(lo, hi, (h, w)) for lo, hi in ((500, 700), (800, 1100), (1300, 1600))]
    truth, cols, inside = [], [], []
    for s in depths:
        X, u, v = _columns_of(cal, "cam1", s)
        ok = (v > -0.5) & (v < cal.projector.height - 0.5) & (u > 0) & (u < 255)
        truth.append(X)
        inside.append(ok)
        cols.append(np.where(ok & (rng.random((h, w)) < 0.5), u, np.nan))
    cols = np.stack(cols, axis=-1)
    out = triangulate_columns(o, r, cols, cal.projector, cal.T("projector", "cam1"),
                              depth_range_mm=(100, 5000))
    present = np.isfinite(cols)
    assert 0.3 < present.mean() < 0.6
    assert (out["status"][present] == OK).all()
    assert (out["status"][~present] == NO_PEAK).all()
    for i in range(3):
        got = out["points"][..., i, :][present[..., i]]
        np.testing.assert_allclose(got, truth[i][present[..., i]], atol=1e-3)


def test_undistorted_projector_is_a_plane_intersection():
    """Without distortion the solution is the closed-form ray-plane intersection."""
    K = np.array([[400.0, 0, 127.5], [0, 400.0, 99.5], [0, 0, 1]])
    proj = Device("projector", 256, 200, K, np.zeros(5),
                  np.array([[1, 0, 0, 75.0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
                  kind="projector")
    cam = Device("cam1", 8, 6, np.array([[300.0, 0, 3.5], [0, 300.0, 2.5], [0, 0, 1]]),
                 np.zeros(5), np.eye(4))
    cal = Calibration({"cam1": cam, "projector": proj})
    o, r = camera_rays(cal, "cam1")
    u = np.full((6, 8, 1), 100.0)
    out = triangulate_columns(o, r, u, proj, cal.T("projector", "cam1"),
                              depth_range_mm=(10, 1e5))
    # plane in cam1's frame: (x - 75) = xn * z with xn = (100 - 127.5) / 400
    xn = -27.5 / 400
    s = 75.0 / (r[..., 0] - xn * r[..., 2])
    np.testing.assert_allclose(out["points"][..., 0, :], s[..., None] * r, rtol=1e-6)  # float32


def test_depth_gate_field_and_status(cal):
    o, r = camera_rays(cal, "cam1")
    h, w = r.shape[:2]
    s = np.full((h, w), 700.0)
    X, u, v = _columns_of(cal, "cam1", s)
    cols = np.stack([u, np.full_like(u, np.nan)], axis=-1)
    out = triangulate_columns(o, r, cols, cal.projector, cal.T("projector", "cam1"),
                              depth_range_mm=(800, 2000))
    inside = (v > -0.5) & (v < cal.projector.height - 0.5)
    assert (out["status"][..., 0][inside] == OUT_OF_GATE).all()
    assert (out["status"][..., 1] == NO_PEAK).all()
    assert np.isnan(out["points"][..., 0, :][inside]).all()
    # rows outside the projector's field: a column solution exists but is not lit
    outside = ~inside & np.isfinite(u)
    if outside.any():
        assert (out["status"][..., 0][outside] == OUT_OF_FIELD).all()


def test_several_lines_per_frame_are_resolved_by_the_depth_range(cal):
    o, r = camera_rays(cal, "cam1")
    s = np.full(r.shape[:2], 900.0)
    X, u, v = _columns_of(cal, "cam1", s)
    spacing = 64.0
    first = u - spacing  # the peak's frame lights u - 64, u and u + 64
    cols = first[..., None]
    out = triangulate_columns(o, r, cols, cal.projector, cal.T("projector", "cam1"),
                              depth_range_mm=(800, 1000), lines_per_frame=3,
                              spacing_px=spacing)
    ok = out["status"][..., 0] == OK
    assert ok.mean() > 0.5
    assert (out["line"][..., 0][ok] == 1).all()
    np.testing.assert_allclose(out["points"][..., 0, :][ok], X[ok], atol=1e-3)
    wide = triangulate_columns(o, r, cols, cal.projector, cal.T("projector", "cam1"),
                               depth_range_mm=(100, 5000), lines_per_frame=3,
                               spacing_px=spacing)
    assert (wide["status"][..., 0] == AMBIGUOUS).any()


def test_depth_sigma_matches_the_triangulation_derivative(cal):
    """Z^2 / (f B) against the measured dZ/du of the solver near the image centre."""
    o, r = camera_rays(cal, "cam1")
    m, n = r.shape[0] // 2, r.shape[1] // 2
    rr = r[m:m + 1, n:n + 1]
    for z in (700.0, 1000.0, 1400.0):
        s = np.array([[z / rr[0, 0, 2]]])
        X, u, _ = _columns_of(cal, "cam1", np.full(r.shape[:2], s[0, 0]))
        u0 = u[m, n]
        cols = np.array([[[u0, u0 + 0.1]]])
        out = triangulate_columns(o, rr, cols, cal.projector, cal.T("projector", "cam1"),
                                  depth_range_mm=(100, 5000))
        dz = abs(out["points"][0, 0, 1, 2] - out["points"][0, 0, 0, 2]) / 0.1
        B = np.linalg.norm(cal["cam1"].centre_cam1 - cal.projector.centre_cam1)
        pred = depth_sigma_mm(z, focal_px=cal.projector.K[0, 0], baseline_mm=B,
                              column_sigma_px=1.0)
        assert dz == pytest.approx(pred, rel=0.25)


@pytest.mark.parametrize("cam_x, sign, some_empty", [(0.0, -1.0, False), (150.0, 1.0, True)])
def test_frame_windows_hold_every_column_the_gate_allows(cam_x, sign, some_empty):
    """Rectified rig (translations only, no distortion): a pixel's ray at depth z meets
    projector column f_p ((u - c) / f + sign 75 / z) + c_p, so the depth gate allows the
    frames between its values at z_min and z_max. Every tile's window holds its pixels'
    frames with at least a frame to spare on each side (a peak's sample frame is within
    one of its position), is at most 4 frames wider than that, and tiles that see only
    outside the sweep get none."""
    K = np.array([[400.0, 0, 127.5], [0, 400.0, 99.5], [0, 0, 1]])
    proj = Device("projector", 256, 200, K, np.zeros(5),
                  np.array([[1, 0, 0, 75.0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
                  kind="projector")
    T = np.eye(4)
    T[0, 3] = cam_x
    cam = Device("cam", 150, 20, np.array([[300.0, 0, 74.5], [0, 300.0, 9.5], [0, 0, 1]]),
                 np.zeros(5), T)
    start, step, nframes, zr, tile = 20.0, 0.5, 300, (400.0, 1500.0), (8, 32)
    win = frame_windows(cam, proj, start_px=start, step_px=step, nframes=nframes,
                        depth_range_mm=zr, tile=tile)
    u = np.arange(150.0)
    f = [((400 * ((u - 74.5) / 300 + sign * 75 / z) + 127.5) - start) / step for z in zr]
    fmin, fmax = np.minimum(*f), np.maximum(*f)
    assert win.shape == (3, 5, 2)
    for c in range(5):
        cols = slice(c * 32, min(150, c * 32 + 32))
        need_lo = max(0, np.floor(fmin[cols].min()) - 1)
        need_hi = min(nframes, np.ceil(fmax[cols].max()) + 2)  # exclusive
        lo, hi = win[:, c, 0], win[:, c, 1]
        if need_hi <= need_lo:  # the whole tile sees columns outside the sweep
            np.testing.assert_array_equal(hi, 0)
            continue
        assert np.all(lo <= need_lo) and np.all(hi >= need_hi)
        assert np.all(lo >= need_lo - 2) and np.all(hi <= need_hi + 2)
    inside = win[..., 1] > win[..., 0]
    assert inside.any() and inside.all() != some_empty  # cam2's right tiles see past the end


def test_frame_windows_are_safe_on_a_distorted_rig(cal):
    """The demo rig (toed-in cameras, lens distortion), every pixel's ray at 64 depths
    across a gate that begins behind camera 2's centre: each frame a peak inside the gate
    can be found at (its position's nearest frame, +-1) lies in its tile's window."""
    from turbid3d_cli.core.peaks import TILE, pixel_windows

    proj = cal.projector
    for cam in ("cam1", "cam2"):
        dev = cal[cam]
        win = frame_windows(dev, proj, start_px=3.0, step_px=0.75, nframes=330,
                            depth_range_mm=(5.0, 2000.0), tile=TILE)
        o, d = dev.centre_cam1, rotate(dev.T_cam1_dev, device_rays(dev))
        lo, hi = pixel_windows(win, (dev.height, dev.width))
        checked = 0
        for z in np.geomspace(max(5.0, o[2] + 1.0), 2000.0, 64):
            s = (z - o[2]) / d[..., 2]
            X = o + s[..., None] * d
            pu, _, pz = project(proj, transform(cal.T("projector", "cam1"), X))
            f = np.rint((pu - 3.0) / 0.75)
            for df in (-1, 0, 1):
                g = f + df
                sel = (pz > 0) & (g >= 0) & (g < 330)
                assert np.all((g[sel] >= lo[sel]) & (g[sel] < hi[sel]))
                checked += sel.sum()
        assert checked > 10 * dev.width * dev.height


@pytest.mark.parametrize("cam", ["cam1", "cam2"])
def test_a_ray_nearly_in_the_column_plane_is_still_solved(tmp_path, cam):
    """A 40 mm baseline, toed in: near the projector's distorted edge a camera ray runs
    almost along the column's surface, where Newton's method from the undistorted plane
    overshoots (it used to report 'no solution' for real points of a plane at 1 m)."""
    from conftest import write_rig

    small_baseline = {f"cameras.{name}.{key}": value for name, x, ry in
                      (("cam1", -20.0, 1.27), ("cam2", 20.0, -1.27))
                      for key, value in (("position_mm", [x, 0.0, 0.0]),
                                         ("rotation_deg", [0.0, ry, 0.0]))}
    cal = nominal_calibration(load_rig(write_rig(tmp_path / "rig.yaml", **small_baseline)))
    o, r = camera_rays(cal, cam)
    depth = (1000.0 - o[2]) / r[..., 2]  # the plane z = 1000 mm
    X, u, v = _columns_of(cal, cam, depth)
    inside = (v > -0.5) & (v < cal.projector.height - 0.5) & (u > 0) & (u < 255)
    out = triangulate_columns(o, r, np.where(inside, u, np.nan)[..., None], cal.projector,
                              cal.T("projector", "cam1"), depth_range_mm=(300, 2000))
    st = out["status"][..., 0]
    assert (st[inside] == OK).all(), f"{(st[inside] != OK).sum()} of {inside.sum()} unsolved"
    err = np.linalg.norm(out["points"][..., 0, :] - X, axis=-1)
    assert np.nanmax(err[inside]) < 1e-3
    assert np.nanmax(out["residual_px"]) < 1e-5


def test_an_ok_point_lies_on_its_column(tmp_path):
    """Strong barrel distortion and a gate of 1 mm to 1 km, random rays and columns: every
    candidate reported OK projects onto its own column (a review found a diverged Newton
    iterate, 26 px off, reported OK when the fallback found no root either)."""
    from conftest import write_rig

    rig = write_rig(tmp_path / "rig.yaml", **{"projector.distortion": [-0.45, 0.15, 0, 0, -0.02]})
    cal = nominal_calibration(load_rig(rig))
    o, r = camera_rays(cal, "cam2")
    rng = np.random.default_rng(5)
    rays = r.reshape(-1, 3)[rng.integers(0, r.shape[0] * r.shape[1], 20000)]
    rays = np.vstack([rays, [[-0.0799088212678982, 0.8476064844133598, 0.5245739488994854]]])
    cols = rng.uniform(-5, cal.projector.width + 5, (rays.shape[0], 1, 2))
    cols[-1, 0, 0] = 254.23267527352606  # the review's case
    out = triangulate_columns(o, rays[:, None, :], cols, cal.projector,
                              cal.T("projector", "cam1"), depth_range_mm=(1, 1e6))
    ok = out["status"] == OK
    assert ok.mean() > 0.3
    u, _, _ = project(cal.projector, transform(cal.T("projector", "cam1"),
                                               out["points"][ok].astype(np.float64)))
    # the point is float32: its column is good to ~1e-4 px at these ranges
    assert np.max(np.abs(u - cols[ok])) < 2e-3
    assert np.nanmax(out["residual_px"]) < 1e-3


def test_a_point_cloud_becomes_a_depth_map_at_the_pixels_opencv_projects_it_to():
    """`core.geometry.depth_map_from_points` (evaluate's other methods' clouds): each point
    at the pixel OpenCV's own projection puts it nearest to, z in the device frame; the
    nearest of several in one pixel; points behind the camera or outside its image
    left out. Here the device is camera 2 of a rig (its frame is not camera 1's)."""
    import cv2

    from turbid3d_cli.core.geometry import depth_map_from_points
    from turbid3d_cli.models import Device

    K = np.array([[300.0, 0, 80.5], [0, 310.0, 60.25], [0, 0, 1]])
    dist = np.array([-0.12, 0.03, 0.001, -0.002, 0.0])
    R, _ = cv2.Rodrigues(np.array([0.02, -0.08, 0.01]))
    T_cam1_dev = np.eye(4)
    T_cam1_dev[:3, :3], T_cam1_dev[:3, 3] = R, [150.0, -5.0, 3.0]
    cam = Device("cam2", 160, 120, K, dist, T_cam1_dev)
    rng = np.random.default_rng(4)
    X_dev = np.column_stack([rng.uniform(-300, 300, 400), rng.uniform(-250, 250, 400),
                             rng.uniform(600, 1500, 400)])
    X_dev[:3] = [[0, 0, -900.0], [5000.0, 0, 500.0], [np.nan, 0, 800.0]]  # left out
    X_cam1 = X_dev @ R.T + T_cam1_dev[:3, 3]
    uv, _ = cv2.projectPoints(X_dev, np.zeros(3), np.zeros(3), K, dist)
    col, row = np.rint(uv[:, 0, 0]), np.rint(uv[:, 0, 1])
    inside = (col >= 0) & (col < 160) & (row >= 0) & (row < 120) & (X_dev[:, 2] > 0)
    inside[:3] = False
    z, several = depth_map_from_points(cam, X_cam1)
    want = {}
    for c, r, d in zip(col[inside].astype(int), row[inside].astype(int), X_dev[inside, 2]):
        want[(int(r), int(c))] = min(d, want.get((int(r), int(c)), np.inf))
    got = {(int(r), int(c)): z[r, c] for r, c in zip(*np.nonzero(np.isfinite(z)))}
    assert got.keys() == want.keys() and len(want) > 200
    for key, d in want.items():
        assert got[key] == pytest.approx(d, rel=1e-9)
    assert several == sum(np.bincount(row[inside].astype(int) * 160 + col[inside].astype(int))
                          > 1)
    far = X_cam1[5] + 200.0 * (X_cam1[5] - T_cam1_dev[:3, 3]) / np.linalg.norm(
        X_cam1[5] - T_cam1_dev[:3, 3])  # behind point 5 on its ray: the pixel keeps point 5
    z2, several2 = depth_map_from_points(cam, np.vstack([X_cam1, far]))
    r5, c5 = int(row[5]), int(col[5])
    assert inside[5] and z2[r5, c5] == pytest.approx(want[(r5, c5)], rel=1e-9)
    assert several2 >= several


def test_projecting_points_at_infinity_or_nan_warns_of_nothing():
    # simulate projects every pixel's point, open water's at infinity among them: numpy
    # printed "invalid value encountered in multiply" from the distortion (a helper's rigs)
    import warnings

    cam = Device("cam1", 64, 48, np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]]),
                 np.array([-0.2, 0.05, 0.001, 0.001, 0.01]), np.eye(4))
    X = np.array([[np.inf, 0, np.inf], [np.nan, np.nan, np.nan], [0, np.inf, 1e300],
                  [10.0, -5.0, 900.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u, v, z = project(cam, X)
    assert np.isfinite(u[3]) and np.isfinite(v[3]) and not np.isfinite(u[:2]).any()
