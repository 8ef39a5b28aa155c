"""The simulator against independent truth: analytic geometry through OpenCV's own camera
model, Beer-Lambert, and the geometry of the light sheet (issue 2, §4)."""

from __future__ import annotations

import cv2
import h5py
import numpy as np
import pytest

import yaml
from conftest import DEFAULT_SCENE, DEMO_RIG, simulate_in_subprocess, stack, write_rig, write_scene
from turbid3d_cli.io.calibration import read_calibration
from turbid3d_cli.stages import simulate

CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-14)

PLANE_SCENE = [
    {"name": "target", "type": "plane", "center_mm": [20.0, 10.0, 800.0],
     "normal": [0.25, -0.1, -1.0], "albedo": 0.7},
    {"name": "ball", "type": "sphere", "center_mm": [-90.0, -40.0, 700.0], "radius_mm": 45.0,
     "albedo": 0.5},
]


# ----------------------------------------------------------------- independent geometry

def cv_rays(dev, uv):
    """Unit rays for pixels (N, 2) by OpenCV's undistortion (iterated to convergence)."""
    n = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), dev.K, dev.dist,
                            criteria=CRIT).reshape(-1, 2)
    d = np.column_stack([n, np.ones(len(n))])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def cv_project(dev, T_dev_cam1, X):
    R, t = T_dev_cam1[:3, :3], T_dev_cam1[:3, 3]
    rvec, _ = cv2.Rodrigues(R)
    uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3).astype(np.float64), rvec, t, dev.K, dev.dist)
    return uv.reshape(-1, 2)


def plane_hit(origin, dirs, centre, normal):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    t = ((np.asarray(centre) - origin) @ normal) / (dirs @ normal)
    return origin + dirs * t[:, None]


def triangulate_columns(cal, cam, uv, columns):
    """Points in cam1's frame where each pixel's ray meets the (distorted) projector column,
    by bisection along the ray with cv2.projectPoints."""
    dev = cal[cam]
    T_cam1_cam = dev.T_cam1_dev
    d = cv_rays(dev, uv) @ T_cam1_cam[:3, :3].T
    C = T_cam1_cam[:3, 3]
    proj = cal["projector"]
    T_p = proj.T_dev_cam1
    lo = np.full(len(uv), 150.0)
    hi = np.full(len(uv), 3000.0)

    def u_at(s):
        return cv_project(proj, T_p, C + d * s[:, None])[:, 0]

    f_lo = u_at(lo) - columns
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        f_mid = u_at(mid) - columns
        same = np.sign(f_mid) == np.sign(f_lo)
        lo = np.where(same, mid, lo)
        f_lo = np.where(same, f_mid, f_lo)
        hi = np.where(same, hi, mid)
    ok = np.sign(u_at(np.full(len(uv), 3000.0)) - columns) != np.sign(u_at(
        np.full(len(uv), 150.0)) - columns)
    P = C + d * (0.5 * (lo + hi))[:, None]
    P[~ok] = np.nan
    return P


def gaussian_subframe(trace_stack, frame):
    """3-point Gaussian (log-parabola) refinement of integer peak frames."""
    n = trace_stack.shape[0]
    f = np.clip(frame, 1, n - 2)
    idx = np.arange(trace_stack.shape[1])
    y0 = np.log(np.maximum(trace_stack[f - 1, idx], 1e-30))
    y1 = np.log(np.maximum(trace_stack[f, idx], 1e-30))
    y2 = np.log(np.maximum(trace_stack[f + 1, idx], 1e-30))
    den = y0 - 2 * y1 + y2
    return f + np.where(den < 0, 0.5 * (y0 - y2) / den, 0.0)


def components(folder, cam, key):
    with h5py.File(folder / f"components_{cam}.h5", "r") as f:
        return f[key][()].astype(np.float64)


def truth(folder, cam, key):
    with h5py.File(folder / "truth.h5", "r") as f:
        return f[f"{cam}/{key}"][()]


def object_names(folder):
    import json

    with h5py.File(folder / "truth.h5", "r") as f:
        return json.loads(f.attrs["object_names"])


def iop_c(ntu):
    """Beer-Lambert attenuation of the documented default relation (docs/physics.md):
    b = 1.0 NTU, a = 0.045 + 0.03 b (1/m)."""
    b = 1.0 * ntu
    return 0.045 + 0.03 * b + b


# ----------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def plane_captures(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plane")
    rig = write_rig(tmp / "rig.yaml", scale=0.5)
    scene = write_scene(tmp / "scene.yaml", PLANE_SCENE)
    out = tmp / "out"
    simulate.run(rig, scene, out, simulate.SimulateOptions(ntu=(0.0, 3.3), poses=0,
                                                           components=True, jobs=2))
    return out, read_calibration(out / "calibration_true.yaml")


@pytest.fixture(scope="module")
def default_scene_turbid(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rods")
    out = tmp / "out"
    simulate.run(DEMO_RIG, DEFAULT_SCENE, out,
                 simulate.SimulateOptions(ntu=(1.6,), poses=0, components=True, jobs=2))
    return out, read_calibration(out / "calibration_true.yaml")


# ----------------------------------------------------------------- tests


def test_clear_water_peak_is_the_analytic_projector_column(plane_captures):
    out, cal = plane_captures
    folder = out / "scan_ntu0"
    seq_start, seq_step = 0.0, 1.0  # the demo rig's sweep: column = frame
    for cam in ("cam1", "cam2"):
        direct = components(folder, cam, "direct")  # (frames, H, W), noise-free
        lit = truth(folder, cam, "lit").astype(bool)
        sid = truth(folder, cam, "surface_id")
        n, H, W = direct.shape
        v, u = np.nonzero(lit & (sid == 0))  # the plane
        traces = direct[:, v, u]
        peak = traces.argmax(axis=0)
        keep = (peak > 2) & (peak < n - 3)
        sub = gaussian_subframe(traces[:, keep], peak[keep])
        col = seq_start + sub * seq_step
        # analytic truth: OpenCV ray -> plane -> OpenCV projection into the projector
        dev = cal[cam]
        uv = np.column_stack([u[keep], v[keep]]).astype(np.float64)
        d = cv_rays(dev, uv) @ dev.T_cam1_dev[:3, :3].T
        # the plane in cam1's frame
        T_cam1_rig = np.linalg.inv(_T_rig_cam1(cal))
        c1 = T_cam1_rig[:3, :3] @ np.array(PLANE_SCENE[0]["center_mm"]) + T_cam1_rig[:3, 3]
        n1 = T_cam1_rig[:3, :3] @ np.array(PLANE_SCENE[0]["normal"])
        X = plane_hit(dev.T_cam1_dev[:3, 3], d, c1, n1)
        u_true = cv_project(cal["projector"], cal["projector"].T_dev_cam1, X)[:, 0]
        err = np.abs(col - u_true)
        assert keep.sum() > 0.3 * H * W * 0.2
        assert np.max(err) < 0.1, f"{cam}: max column error {np.max(err):.3f}"


def _T_rig_cam1(cal):
    # the projector sits at the rig origin with the rig's axes: T_rig_cam1 = T_proj_cam1
    return cal["projector"].T_dev_cam1


def test_direct_peak_follows_beer_lambert(plane_captures):
    out, cal = plane_captures
    C_proj = cal["projector"].centre_cam1
    for cam in ("cam1", "cam2"):
        clear = components(out / "scan_ntu0", cam, "direct").max(axis=0)
        turbid = components(out / "scan_ntu3.3", cam, "direct").max(axis=0)
        lit = truth(out / "scan_ntu0", cam, "lit").astype(bool)
        P = truth(out / "scan_ntu0", cam, "point_cam1")
        C_cam = cal[cam].centre_cam1
        path_m = (np.linalg.norm(P - C_proj, axis=-1) + np.linalg.norm(P - C_cam, axis=-1)) / 1e3
        m = lit & (clear > 0.05 * clear[lit].max())
        ratio = turbid[m] / clear[m]
        expect = np.exp(-(iop_c(3.3) - iop_c(0.0)) * path_m[m])
        rel = np.abs(ratio / expect - 1)
        assert np.median(rel) < 0.01
        assert np.percentile(rel, 99) < 0.03


@pytest.mark.slow
def test_open_water_backscatter_hump(tmp_path):
    rig = write_rig(tmp_path / "rig.yaml", scale=0.5)
    scene = write_scene(tmp_path / "scene.yaml", [])
    out = tmp_path / "out"
    simulate.run(rig, scene, out, simulate.SimulateOptions(ntu=(0.0, 1.6, 6.0), poses=0,
                                                           components=True, jobs=2))
    cal = read_calibration(out / "calibration_true.yaml")
    # clear water: nothing but sensor noise (read noise 2.2 e-, DSNU 1 e-, gain 0.39 DN/e-)
    dn = stack(out / "scan_ntu0" / "cam1.tif")
    assert np.all(components(out / "scan_ntu0", "cam1", "backscatter") == 0)
    assert abs(dn.mean() - 4) < 0.2 and dn.std() < 1.5 and dn.max() < 4 + 10

    bs = components(out / "scan_ntu1.6", "cam1", "backscatter")  # (frames, H, W)
    n, H, W = bs.shape
    v, u = np.mgrid[0:H:6, 0:W:6]
    v, u = v.ravel(), u.ravel()
    traces = bs[:, v, u]
    has = traces.max(axis=0) > 0
    assert has.mean() > 0.5  # the hump is present in most of the image
    # where the sheet of column c crosses the ray at 20 mm .. 3 m (the water column)
    dev = cal["cam1"]
    d = cv_rays(dev, np.column_stack([u, v]).astype(float))
    proj = cal["projector"]
    near = cv_project(proj, proj.T_dev_cam1, d * 20.0)[:, 0]
    far = cv_project(proj, proj.T_dev_cam1, d * 3000.0)[:, 0]
    # the ballistic sheet meets the ray only for columns between these, inside the field
    lo = np.clip(np.minimum(near, far), -0.5, n - 0.5)
    hi = np.clip(np.maximum(near, far), -0.5, n - 0.5)
    peak = traces.argmax(axis=0).astype(float)
    k = has
    assert np.all((peak[k] >= lo[k] - 1.5) & (peak[k] <= hi[k] + 1.5))
    # most of the hump's energy (all but the forward-broadened skirt) lies in that span
    frames = np.arange(n)[:, None]
    inside = (frames >= np.floor(lo) - 1) & (frames <= np.ceil(hi) + 1)
    frac = (traces * inside).sum(axis=0)[k] / traces.sum(axis=0)[k]
    assert np.median(frac) > 0.8
    # broad: the hump spans many frames, unlike a surface peak (~2 frames)
    half = (traces >= 0.5 * traces.max(axis=0)).sum(axis=0)
    assert np.median(half[k]) > 5
    # strong turbidity: the hump stands clearly above the noise in the raw images
    # (the pixel mean of a frame has a standard error of ~0.05 DN here)
    hump6 = stack(out / "scan_ntu6" / "cam1.tif")[:, v, u].mean(axis=1)
    hump0 = dn[:, v, u].mean(axis=1)
    assert hump6.max() - hump0.max() > 1.0
    assert (hump6 > hump0.max() + 0.5).sum() > 10


@pytest.mark.slow
def test_forward_scatter_false_points_differ_between_cameras(default_scene_turbid):
    out, cal = default_scene_turbid
    folder = out / "scan_ntu1.6"
    names = object_names(folder)
    rods = [i for i, n in enumerate(names) if n.startswith("rod")]
    backdrop = names.index("backdrop")
    points, kinds = {}, {}
    for cam in ("cam1", "cam2"):
        sig = components(folder, cam, "direct") + components(folder, cam, "forward")
        sid = truth(folder, cam, "surface_id")
        is_rod = np.isin(sid, rods)
        lit = truth(folder, cam, "lit").astype(bool)
        pu = truth(folder, cam, "projector_u")
        n, H, W = sig.shape
        # pixels on the dark backdrop or open water, 1-3 px beside a rod
        grown = cv2.dilate(is_rod.astype(np.uint8), np.ones((1, 7), np.uint8)).astype(bool)
        beside = grown & ~is_rod & ((sid == backdrop) | (sid == -1))
        beside[:, :4] = beside[:, -4:] = False
        peak = sig.argmax(axis=0)
        # the line is on a rod when its column lights rod pixels of the same row
        rod_cols = [set(np.round(pu[r][is_rod[r] & lit[r]]).astype(int)) for r in range(H)]
        v, u = np.nonzero(beside)
        on_rod = np.array([int(peak[a, b]) in rod_cols[a] or int(peak[a, b]) + 1 in rod_cols[a]
                           or int(peak[a, b]) - 1 in rod_cols[a] for a, b in zip(v, u)])
        assert on_rod.mean() > 0.8, f"{cam}: only {on_rod.mean():.0%} peak on a rod"
        sub = gaussian_subframe(sig[:, v, u], peak[v, u])
        P = np.full((H, W, 3), np.nan)
        P[v, u] = triangulate_columns(cal, cam, np.column_stack([u, v]).astype(float), sub)
        # true rod points, interior of the rods
        seen = truth(folder, cam, "seen_by_other").astype(bool)
        interior = is_rod & lit & seen & cv2.erode(is_rod.astype(np.uint8),
                                                   np.ones((3, 3))).astype(bool)
        rv, ru = np.nonzero(interior)
        # the true (ballistic) peak; how well a scan stage finds it under forward scatter
        # is that stage's test (tests/test_pipeline*.py)
        direct = components(folder, cam, "direct")
        sub_t = gaussian_subframe(direct[:, rv, ru], direct[:, rv, ru].argmax(axis=0))
        P[rv, ru] = triangulate_columns(cal, cam, np.column_stack([ru, rv]).astype(float),
                                        sub_t)
        err = np.linalg.norm(P[rv, ru] - truth(folder, cam, "point_cam1")[rv, ru], axis=1)
        assert np.nanmedian(err) < 0.2
        points[cam] = P
        kind = np.zeros((H, W), np.int8)
        kind[v, u] = 1  # false candidates
        kind[rv, ru] = 2  # true rod points
        kinds[cam] = kind

    def cross_distance(kind_value):
        """For cam1 points of a kind: distance to cam2's point at their projection
        (bilinear over cam2 pixels of the same kind)."""
        P1 = points["cam1"][kinds["cam1"] == kind_value]
        uv2 = cv_project(cal["cam2"], cal["cam2"].T_dev_cam1, P1)
        P2 = points["cam2"].copy()
        P2[kinds["cam2"] != kind_value] = np.nan
        x0 = np.floor(uv2[:, 0]).astype(int)
        y0 = np.floor(uv2[:, 1]).astype(int)
        H, W = P2.shape[:2]
        ok = (x0 >= 0) & (y0 >= 0) & (x0 < W - 1) & (y0 < H - 1)
        dist = np.full(len(P1), np.nan)
        fx, fy = uv2[:, 0] - x0, uv2[:, 1] - y0
        for i in np.flatnonzero(ok):
            q = (P2[y0[i], x0[i]] * (1 - fx[i]) * (1 - fy[i]) + P2[y0[i], x0[i] + 1] * fx[i]
                 * (1 - fy[i]) + P2[y0[i] + 1, x0[i]] * (1 - fx[i]) * fy[i]
                 + P2[y0[i] + 1, x0[i] + 1] * fx[i] * fy[i])
            if np.all(np.isfinite(q)):
                dist[i] = np.linalg.norm(q - P1[i])
            else:  # cam2 has no point of this kind there: nearest of the 4 neighbours
                nb = P2[y0[i]:y0[i] + 2, x0[i]:x0[i] + 2].reshape(-1, 3)
                nb = nb[np.all(np.isfinite(nb), axis=1)]
                dist[i] = np.min(np.linalg.norm(nb - P1[i], axis=1)) if len(nb) else np.inf
        return dist[np.isfinite(dist) | np.isinf(dist)]

    true_d = cross_distance(2)
    true_d = true_d[np.isfinite(true_d)]
    false_d = cross_distance(1)
    assert len(true_d) > 50 and len(false_d) > 50
    assert np.median(true_d) < 0.3, f"true points disagree by {np.median(true_d):.2f} mm"
    assert np.percentile(true_d, 90) < 1.0
    # false (forward-scatter) points land at clearly different places for the two cameras
    assert np.median(false_d) > 10.0, f"false points agree to {np.median(false_d):.1f} mm"


def test_graycode_decodes_to_true_projector_pixel(tmp_path):
    rig = write_rig(tmp_path / "rig.yaml", scale=0.5, **{"board.square_mm": 15.0})
    scene = write_scene(tmp_path / "scene.yaml", None)
    out = tmp_path / "out"
    simulate.run(rig, scene, out, simulate.SimulateOptions(poses=1, scans=False, jobs=2))
    folder = out / "calibration" / "pose_00"
    import yaml

    seq = yaml.safe_load((folder / "capture.yaml").read_text())["sequence"]
    nc, nr = seq["column_bits"], seq["row_bits"]
    for cam in ("cam1", "cam2"):
        img = stack(folder / f"{cam}.tif")
        white, black = img[-2], img[-1]
        valid = (white - black) > 40

        def decode(offset, nbits):
            g = np.zeros(img.shape[1:], np.int64)
            for k in range(nbits):
                bit = img[offset + 2 * k] > img[offset + 2 * k + 1]
                g = (g << 1) | bit
            b = g.copy()
            shift = 1
            while shift < 64:
                b ^= b >> shift
                shift <<= 1
            return b

        col = decode(0, nc)
        row = decode(2 * nc, nr)
        pu = truth(folder, cam, "projector_u")
        pv = truth(folder, cam, "projector_v")
        lit = truth(folder, cam, "lit").astype(bool)
        # away from stripe edges, where a pixel straddles two projector pixels
        clean = lit & valid & (np.abs(pu - np.round(pu)) < 0.35) & (
            np.abs(pv - np.round(pv)) < 0.35)
        assert clean.sum() > 500
        ok = (col == np.round(pu)) & (row == np.round(pv))
        assert ok[clean].mean() > 0.995, f"{cam}: {ok[clean].mean():.4f}"


def test_simulation_is_deterministic(tmp_path):
    rig = write_rig(tmp_path / "rig.yaml", scale=0.25)
    scene = write_scene(tmp_path / "scene.yaml", PLANE_SCENE)
    a, b, c = (tmp_path / x for x in "abc")
    for folder, seed, jobs in ((a, 5, 1), (b, 5, 2), (c, 6, 2)):
        simulate.run(rig, scene, folder, simulate.SimulateOptions(ntu=(1.4,), poses=0,
                                                                  seed=seed, jobs=jobs))
    sa, sb, sc = (stack(f / "scan_ntu1.4" / "cam2.tif") for f in (a, b, c))
    assert np.array_equal(sa, sb)  # the same seed, whatever the number of workers
    assert not np.array_equal(sa, sc)


def test_marine_snow_flashes_in_one_or_two_frames(tmp_path):
    rig = write_rig(tmp_path / "rig.yaml", scale=0.5)
    scene = write_scene(tmp_path / "scene.yaml", [], marine_snow={
        "density_per_m3": 3000.0, "diameter_mm": [0.5, 2.0], "albedo": 0.8})
    out = tmp_path / "out"
    simulate.run(rig, scene, out, simulate.SimulateOptions(ntu=(0.3,), poses=0,
                                                           components=True, jobs=1))
    snow = components(out / "scan_ntu0.3", "cam1", "marine_snow")
    n = snow.shape[0]
    traces = snow.reshape(n, -1)
    peak = traces.max(axis=0)
    bright = np.flatnonzero(peak > 0.2 * peak.max())
    assert bright.size > 3  # particles were seen
    for j in bright:
        lit = np.flatnonzero(traces[:, j] > 0.1 * peak[j])
        assert 1 <= lit.size <= 3 and np.ptp(lit) <= 2  # a sharp spike in time
    # and it shows in the raw images as spikes above the open-water noise
    dn = stack(out / "scan_ntu0.3" / "cam1.tif").reshape(n, -1)
    assert dn[:, bright].max() > 4 + 20


def test_png_folder_captures_read_like_tiff(tmp_path):
    from turbid3d_cli.io.capture import read_capture

    rig = write_rig(tmp_path / "rig.yaml", scale=0.25)
    scene = write_scene(tmp_path / "scene.yaml", PLANE_SCENE)
    for fmt in ("tiff", "png"):
        simulate.run(rig, scene, tmp_path / fmt, simulate.SimulateOptions(
            ntu=(0.3,), poses=0, jobs=2, stack_format=fmt))
    a = read_capture(tmp_path / "tiff" / "scan_ntu0.3")
    b = read_capture(tmp_path / "png" / "scan_ntu0.3")
    assert b.stacks["cam1"].is_dir() and len(list(b.stacks["cam1"].glob("*.png"))) == len(
        b.sequence)
    with a.open("cam1") as ra, b.open("cam1") as rb:
        for i in (0, len(ra) // 2, len(ra) - 1):
            assert np.array_equal(ra.frame(i), rb.frame(i))


def _wide_camera_rig(path):
    """The demo rig with wide-angle cameras (focal 260 px for 515, barrel k1 -0.32) and
    its projector unchanged: the cameras see ~32 deg off axis, the projector ~17 deg."""
    rig = yaml.safe_load(DEMO_RIG.read_text())
    for cam in rig["cameras"].values():
        cam["focal_px"] = [260.0, 260.0]
        cam["distortion"] = [-0.32, 0.0, 0.0, 0.0, 0.0]
    path.write_text(yaml.safe_dump(rig))
    return path


def test_corner_poses_of_cameras_wider_than_the_projector_are_lit_and_found(tmp_path):
    """A review's wide-lens rig: every corner pose was chosen in a camera's image corner
    the projector does not light, so its board was dark in every frame and calibrate
    found it nowhere. Now each corner pose's inner corners lie on the projector's pixels
    (the true calibration's projection), and in most of them the camera that sees it whole
    finds the board in the white frame, within 0.5 px of the true corners; fewer poses
    come back than were asked for, as no lit board reaches farther."""
    from turbid3d_cli.config import load_rig
    from turbid3d_cli.core.board import object_points
    from turbid3d_cli.core.board_detect import detect_board
    from turbid3d_cli.core.geometry import in_image, project, transform
    from turbid3d_cli.io.capture import read_capture

    import io

    from turbid3d_cli.stages.common import Reporter

    rig_path = _wide_camera_rig(tmp_path / "wide.yaml")
    out = tmp_path / "sim"
    rep = Reporter(quiet=True, stream=io.StringIO())
    made = simulate.run(rig_path, DEFAULT_SCENE, out, simulate.SimulateOptions(
        poses=2, corner_poses=8, scans=False, jobs=1), reporter=rep)
    # the poses at 1 m, tilted away, are under the detector's reach: simulate says so
    assert "calibration poses show cam" in rep.stream.getvalue()
    assert len(made["corner_poses"]) >= 1
    truth = read_calibration(out / "calibration_true.yaml")
    board = load_rig(rig_path).board
    proj = truth["projector"]
    seen = []
    for rel in made["corner_poses"]:
        folder = out / rel
        bt = yaml.safe_load((folder / "board_truth.yaml").read_text())
        T_cam1_board = np.asarray(bt["T_cam1_board"])
        X = transform(np.linalg.inv(proj.T_cam1_dev) @ T_cam1_board, object_points(board))
        u, v, _ = project(proj, X)
        assert (X[:, 2] > 0).all() and in_image(proj, u, v, margin=0.0).all(), rel
        cap = read_capture(folder)
        whole = [c for c in ("cam1", "cam2") if all(bt["corners_in_image"][c])]
        assert whole, rel
        for cam in whole:
            with cap.open(cam) as rd:
                white = rd.frame(len(cap.sequence) - 2)
            det = detect_board(white, board)
            seen.append(det is not None)
            if det is not None:
                err = np.linalg.norm(det.corners - np.asarray(bt["corners_px"][cam]), axis=1)
                assert err[det.usable].max() < 0.5, (rel, cam)
    # (before: none of 8; a board tilted away at 1 m has 3-6 px squares here, below what
    # the saddle detector finds, ~5 px: the poses' distances do not follow the lens yet)
    assert np.mean(seen) >= 0.5, seen


def test_the_smallest_square_is_the_pinhole_s_f_s_over_d_on_a_board_square_on():
    """A board square on to camera 1 at 1 m on its axis: each square is f s / d px wide
    (the demo's mild distortion shrinks the outer ones a little); tilted 60 deg about its
    vertical axis its columns shrink by cos 60 deg, and simulate warns of such poses."""
    import io

    from turbid3d_cli.config import load_rig
    from turbid3d_cli.core.board import object_points
    from turbid3d_cli.models import make_transform, rotation_xyz_deg
    from turbid3d_cli.stages.common import Reporter

    rig = load_rig(DEMO_RIG)
    r = simulate._Rig(rig)
    board = rig.board
    centre = object_points(board).mean(axis=0)
    T_cam1_board = make_transform(np.eye(3), [0.0, 0.0, 1000.0] - centre)
    T = r.T_rig["cam1"] @ T_cam1_board
    want = rig.cameras[0].fx * board.square_mm / 1000.0
    assert simulate.smallest_square_px(r, board, T, "cam1") == pytest.approx(want, rel=0.03)
    R = rotation_xyz_deg(0.0, 60.0, 0.0)
    T_tilted = r.T_rig["cam1"] @ make_transform(R, [0.0, 0.0, 1000.0] - R @ centre)
    got = simulate.smallest_square_px(r, board, T_tilted, "cam1")
    # a pinhole's image of the tilted board (no distortion): its cells' shortest side
    P = (R @ (object_points(board) - centre).T).T + [0.0, 0.0, 1000.0]
    uv = (rig.cameras[0].fx * P[:, :2] / P[:, 2:]).reshape(board.inner_rows,
                                                             board.inner_cols, 2)
    pinhole = min(np.linalg.norm(np.diff(uv, axis=1), axis=-1).min(),
                  np.linalg.norm(np.diff(uv, axis=0), axis=-1).min())
    assert pinhole < 0.55 * want  # foreshortened by cos 60 deg, and farther
    assert got == pytest.approx(pinhole, rel=0.03)
    # a board the camera does not see (behind it, or beside its view) has no square in it
    behind = r.T_rig["cam1"] @ make_transform(np.eye(3), [0.0, 0.0, -1000.0] - centre)
    aside = r.T_rig["cam1"] @ make_transform(np.eye(3), [5000.0, 0.0, 1000.0] - centre)
    assert np.isnan(simulate.smallest_square_px(r, board, behind, "cam1"))
    assert np.isnan(simulate.smallest_square_px(r, board, aside, "cam1"))
    rep = Reporter(quiet=True, stream=io.StringIO())
    cc = type("CC", (), {"distance_mm": (600.0, 1000.0)})()
    far = r.T_rig["cam1"] @ make_transform(np.eye(3), [0.0, 0.0, 3000.0] - centre)
    simulate._warn_small_squares(r, board, [T, far, behind], cc, rep)
    lines = rep.stream.getvalue().splitlines()
    assert any("1 of 2 calibration poses show cam1 the board's squares under 6 px" in x
               for x in lines), lines


def test_simulating_another_rig_into_a_folder_is_warned_about(tmp_path):
    """A folder that holds another rig's simulation would mix two rigs' captures beside
    one calibration_true.yaml: one warning. Adding captures of the same rig (as the demo's
    Makefile does, one NTU at a time) gives none."""
    out = tmp_path / "sim"
    args = (DEFAULT_SCENE, "-o", out, "--poses", 0, "--no-scans")
    first = simulate_in_subprocess(DEMO_RIG, *args)
    again = simulate_in_subprocess(DEMO_RIG, *args)
    other = simulate_in_subprocess(DEMO_RIG.parent / "rig_paper.yaml", *args)
    assert "another rig" not in first.stderr + again.stderr
    (line,) = [x for x in other.stderr.splitlines() if "another rig" in x]
    assert "rig_paper.yaml" in line and "empty folder" in line


def test_an_object_no_camera_sees_is_warned_about(tmp_path):
    """A sphere given behind the rig (z < 0: a sign slipped) is in no image: simulate says
    so by name, and not of the objects the cameras see."""
    import io

    from turbid3d_cli.stages.common import Reporter

    objects = PLANE_SCENE + [{"name": "lost", "type": "sphere",
                              "center_mm": [0.0, 0.0, -500.0], "radius_mm": 40.0,
                              "albedo": 0.5}]
    scene = write_scene(tmp_path / "scene.yaml", objects)
    rep = Reporter(quiet=True, stream=io.StringIO())
    simulate.run(DEMO_RIG, scene, tmp_path / "sim",
                 simulate.SimulateOptions(poses=0, ntu=[0.0], jobs=1), reporter=rep)
    said = rep.stream.getvalue()
    assert "object 'lost' is in neither camera's image" in said, said
    assert "'target'" not in said and "'ball'" not in said


def test_a_stopped_simulation_leaves_no_capture_half_made(tmp_path, monkeypatch):
    """A capture folder appears whole or not at all (`io.atomic.atomic_folder`): stopped
    while the second of two turbidities is written (after its camera stacks, before its
    truth), the first capture is there with every file, the second is not there at all
    (it was a folder with cam1.tif and no capture.yaml), and nothing hidden is left."""
    rig = write_rig(tmp_path / "rig.yaml", scale=0.25)
    scene = write_scene(tmp_path / "scene.yaml", PLANE_SCENE)
    out = tmp_path / "out"
    real = simulate._write_truth
    calls = []

    def stop_at_the_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(simulate, "_write_truth", stop_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        simulate.run(rig, scene, out, simulate.SimulateOptions(ntu=(0.5, 3.0), poses=0,
                                                               jobs=1))
    first = out / simulate.scan_folder_name(0.5)
    assert {"cam1.tif", "cam2.tif", "capture.yaml", "truth.h5"} <= {
        p.name for p in first.iterdir()}
    assert not (out / simulate.scan_folder_name(3.0)).exists()
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
