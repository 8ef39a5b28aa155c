"""A calibration that does not fit the rig config is warned about by every stage that
takes both (a field engineer with several rigs gives the wrong file)."""

import io
from dataclasses import replace
from pathlib import Path

import numpy as np

from turbid3d_cli.config import load_rig
from turbid3d_cli.core.rig import nominal_calibration
from turbid3d_cli.models import Calibration
from turbid3d_cli.stages.common import (Reporter, calibration_rig_mismatch,
                                        warn_about_calibration)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _moved(cal, name, *, baseline_scale=1.0, focal_scale=1.0):
    """`cal` with device `name`'s centre moved along the line from cam1 (the origin) by
    `baseline_scale` and its focal lengths scaled by `focal_scale`."""
    dev = cal[name]
    T = dev.T_cam1_dev.copy()
    T[:3, 3] *= baseline_scale
    K = dev.K.copy()
    K[:2, :2] *= focal_scale
    return Calibration(devices={**cal.devices, name: replace(dev, K=K, T_cam1_dev=T)},
                       water=cal.water, source=cal.source)


def test_the_rig_s_own_geometry_fits_and_another_rig_s_does_not():
    demo = load_rig(CONFIGS / "rig_demo.yaml")
    paper = load_rig(CONFIGS / "rig_paper.yaml")
    assert calibration_rig_mismatch(demo, nominal_calibration(demo)) == []
    far = calibration_rig_mismatch(demo, nominal_calibration(paper))
    # the paper rig's cameras have 4.5x the demo's focal length (and its own baselines)
    assert any(m.startswith("cam1's focal length fx is 2318 px, the rig's 515 px") for m in far)
    assert any(m.startswith("cam2's focal length") for m in far)


def test_a_baseline_or_focal_length_off_by_more_than_its_tolerance_is_named():
    rig = load_rig(CONFIGS / "rig_demo.yaml")
    cal = nominal_calibration(rig)
    b0 = float(np.linalg.norm(cal["cam2"].centre_cam1))
    # a real rig differs from its design values a little: 5 % is no other rig
    assert calibration_rig_mismatch(rig, _moved(cal, "cam2", baseline_scale=1.05,
                                                focal_scale=0.9)) == []
    (msg,) = calibration_rig_mismatch(rig, _moved(cal, "cam2", baseline_scale=1.2))
    assert msg == (f"cam2 is {1.2 * b0:.1f} mm from cam1, the rig places it {b0:.1f} mm "
                   f"away (+20 %)")
    (msg,) = calibration_rig_mismatch(rig, _moved(cal, "projector", focal_scale=1.33))
    assert msg.startswith("projector's focal length fx is 545 px, the rig's 410 px (+33 %)")
    # a projector calibrated with square pixels where the rig's DMD has diamond ones (fy
    # twice fx, as the paper rig's): fx fits, fy does not
    cal_fy = _moved(cal, "projector")
    K = cal_fy["projector"].K.copy()
    K[1, 1] *= 2.0
    cal_fy = Calibration(devices={**cal_fy.devices, "projector": replace(cal_fy["projector"],
                                                                         K=K)})
    (msg,) = calibration_rig_mismatch(rig, cal_fy)
    assert msg == "projector's focal length fy is 820 px, the rig's 410 px (+100 %)"


def test_the_warning_is_one_line_once_per_calibration():
    rig = load_rig(CONFIGS / "rig_demo.yaml")
    cal = nominal_calibration(load_rig(CONFIGS / "rig_paper.yaml"))
    rep = Reporter(quiet=True, stream=io.StringIO())
    for _ in range(3):  # scan, triangulate and crosscheck in one process
        warn_about_calibration(cal, "cal/paper.yaml", rep, rig)
    lines = rep.stream.getvalue().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("turbid3d: warning: cal/paper.yaml: does not fit the rig ")
    assert "cam1's focal length fx is 2318 px" in lines[0]
    rep2 = Reporter(quiet=True, stream=io.StringIO())
    warn_about_calibration(nominal_calibration(rig), "cal/demo.yaml", rep2, rig)
    assert rep2.stream.getvalue() == ""
