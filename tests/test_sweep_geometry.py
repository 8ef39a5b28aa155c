"""A column sweep measures depth with the part of each baseline across the projector's
columns: cameras beside the projector work, cameras above or below it cannot."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from turbid3d_cli.config import load_rig
from turbid3d_cli.core.crosscheck import scaled_threshold_law
from turbid3d_cli.core.rig import nominal_calibration
from turbid3d_cli.core.triangulation import (column_baseline_mm, sweep_geometry_problem,
                                             triangulate_columns)
from turbid3d_cli.errors import InputError
from turbid3d_cli.models import Calibration, Device, make_transform
from turbid3d_cli.stages.common import check_sweep_geometry

DEMO_RIG = Path(__file__).resolve().parents[1] / "configs" / "rig_demo.yaml"
F_P = 300.0


def _cal(cam2_offset):
    """cam1 at the origin; the projector 60 mm to its right (beside it); cam2 at
    `cam2_offset` from the projector. No distortion, parallel axes."""
    K = np.array([[400.0, 0, 31.5], [0, 400.0, 23.5], [0, 0, 1]])
    Kp = np.array([[F_P, 0, 127.5], [0, F_P, 99.5], [0, 0, 1]])
    proj_at = np.array([60.0, 0, 0])
    cam1 = Device("cam1", 64, 48, K, np.zeros(5), np.eye(4))
    cam2 = Device("cam2", 64, 48, K, np.zeros(5),
                  make_transform(np.eye(3), proj_at + np.asarray(cam2_offset, float)))
    proj = Device("projector", 256, 200, Kp, np.zeros(5), make_transform(np.eye(3), proj_at),
                  kind="projector")
    return Calibration({"cam1": cam1, "cam2": cam2, "projector": proj})


def _depth_per_column(cal, cam, point):
    """Measured: how far the triangulated depth of `point` moves when its projector column
    moves by 0.01 (finite difference through triangulate_columns), mm per column."""
    dev, proj = cal[cam], cal.projector
    p_proj = proj.T_dev_cam1 @ np.append(point, 1.0)
    u = F_P * p_proj[0] / p_proj[2] + 127.5
    ray = point - dev.centre_cam1
    rays = np.tile(ray / np.linalg.norm(ray), (1, 1, 1)).reshape(1, 1, 3)
    cols = np.array([[[u, u + 0.01]]])
    res = triangulate_columns(dev.centre_cam1, rays, cols, proj, cal.T("projector", "cam1"),
                              depth_range_mm=(100.0, 10000.0))
    z = res["points"][0, 0, :, 2].astype(np.float64)
    assert np.isfinite(z).all()
    assert z[0] == pytest.approx(point[2], abs=0.05)  # the true column gives the point
    return abs(z[1] - z[0]) / 0.01


def test_depth_per_column_follows_the_baseline_across_the_columns():
    """cam2 100 mm from the projector, 60 across its columns and 80 below: one column is
    Z^2 / (f_p x 60) of depth, not Z^2 / (f_p x 100); cam1 (beside it) its full 60 mm."""
    cal = _cal([60.0, 80.0, 0.0])
    assert column_baseline_mm(cal, "cam2") == pytest.approx(60.0, abs=1e-9)
    assert column_baseline_mm(cal, "cam1") == pytest.approx(60.0, abs=1e-9)
    point = np.array([60.0, 0.0, 1000.0])  # on the projector's axis
    for cam in ("cam1", "cam2"):
        measured = _depth_per_column(cal, cam, point)
        assert measured == pytest.approx(1000.0 ** 2 / (F_P * 60.0), rel=0.01)
    # the cross-check's column floor is that depth step, for both cameras alike
    a, _ = scaled_threshold_law(cal, "cam2", t_sigma=6.0, column_sigma_px=0.05)
    assert a == pytest.approx(6.0 * 0.05 * np.sqrt(2.0) / (F_P * 60.0), rel=1e-9)


def test_a_camera_above_the_projector_is_refused_one_beside_it_is_not():
    assert sweep_geometry_problem(_cal([60.0, 0.0, 0.0])) is None
    assert sweep_geometry_problem(_cal([60.0, 80.0, 0.0])) is None  # diagonal: 60 of 100
    problem = sweep_geometry_problem(_cal([0.0, 75.0, 0.0]))
    assert problem is not None and problem.startswith("cam2 is 75.0 mm from the projector "
                                                      "but only 0.0 mm across its columns")
    # a vertical rig 6 mm out of line (8 % across) is still one; 10 % is the line
    assert "above or below" in sweep_geometry_problem(_cal([6.0, 75.0, 0.0]))
    assert sweep_geometry_problem(_cal([8.0, 75.0, 0.0])) is None


def test_a_narrow_depth_gate_is_no_reason_to_refuse():
    """A review: the demo rig with a gate of 1900-2000 mm, where one column is 130 mm of
    depth, was refused before (sub-column peaks resolve ~6 mm there)."""
    from dataclasses import replace

    demo = load_rig(DEMO_RIG)
    narrow = replace(demo, processing=replace(demo.processing, triangulate=replace(
        demo.processing.triangulate, depth_min_mm=1900.0, depth_max_mm=2000.0)))
    check_sweep_geometry(narrow, nominal_calibration(narrow), "cal.yaml")


def test_the_stages_refuse_a_rig_with_its_cameras_above_and_below(tmp_path):
    """The demo rig with its cameras stacked vertically about the projector (which still
    sweeps columns): simulate, triangulate, crosscheck and process refuse it in one line
    (exit 2) before reading their other inputs; evaluate warns of old artifacts."""
    cfg = yaml.safe_load(DEMO_RIG.read_text())
    cfg["cameras"]["cam1"].update(position_mm=[0.0, -75.0, 0.0], rotation_deg=[-4.8, 0.0, 0.0])
    cfg["cameras"]["cam2"].update(position_mm=[0.0, 75.0, 0.0], rotation_deg=[4.8, 0.0, 0.0])
    path = tmp_path / "rig_vertical.yaml"
    path.write_text(yaml.safe_dump(cfg))
    rig = load_rig(path)
    with pytest.raises(InputError, match=r"cal\.yaml: cam1 is 75\.0 mm from the projector "
                                         r"but only 0\.0 mm across its columns"):
        check_sweep_geometry(rig, nominal_calibration(rig), "cal.yaml")
    demo = load_rig(DEMO_RIG)
    check_sweep_geometry(demo, nominal_calibration(demo), "cal.yaml")  # beside: fine
    # simulate refuses its scans before rendering anything, in one line, exit 2
    from click.testing import CliRunner

    from turbid3d_cli.cli.main import cli

    scene = Path(__file__).resolve().parents[1] / "configs" / "scene_default.yaml"
    res = CliRunner().invoke(cli, ["-q", "simulate", str(path), str(scene), "-o",
                                   str(tmp_path / "sim"), "--poses", "0", "--ntu", "1"])
    assert res.exit_code == 2, res.output
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"turbid3d: error: {path}: cam1 is 75.0 mm from the projector")
    assert not list((tmp_path / "sim").glob("scan_*"))
    from turbid3d_cli.io.calibration import write_calibration

    cal_path = tmp_path / "vertical.yaml"
    write_calibration(cal_path, nominal_calibration(rig))
    dummy = tmp_path / "dummy.h5"
    dummy.write_bytes(b"")
    from turbid3d_cli.core.patterns import line_sweep_sequence
    from turbid3d_cli.io.capture import write_capture
    from turbid3d_cli.io.stacks import write_stack

    capture = tmp_path / "capture"
    capture.mkdir()
    for cam in ("cam1", "cam2"):
        write_stack(capture / f"{cam}.tif", iter(np.full((40, 240, 320), 100, np.uint16)),
                    count=40, height=240, width=320, bit_depth=12)
    write_capture(capture, line_sweep_sequence(40, 256), {"cam1": "cam1.tif",
                                                          "cam2": "cam2.tif"},
                  {"cam1": 12, "cam2": 12})
    for args in (["triangulate", str(path), str(dummy), str(cal_path), "-o",
                  str(tmp_path / "points.h5")],
                 ["crosscheck", str(path), str(dummy), str(cal_path), "-o",
                  str(tmp_path / "cc.h5")],
                 ["process", str(path), str(capture), str(cal_path), "-o",
                  str(tmp_path / "proc")]):
        res = CliRunner().invoke(cli, ["-q", *args])
        assert res.exit_code == 2, (args[0], res.output)
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith(f"turbid3d: error: {cal_path}: cam1 is 75.0 mm"), args[0]
        assert "above or below the projector" in line
