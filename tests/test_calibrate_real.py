"""Calibrating the real kamino410 captures (one camera + projector, four poses) and
comparing with what a plain OpenCV pipeline reaches on them (data README)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from turbid3d_cli.cli.main import cli
from turbid3d_cli.io.calibration import read_calibration

DATA = Path("/work/shared/data/procam-graycode-kamino410")
pytestmark = [pytest.mark.skipif(not DATA.is_dir(), reason="kamino410 data not available"),
              pytest.mark.slow]

OPENCV_RMS = {"cam1": 0.336, "projector": 0.821}  # README: plain OpenCV on these poses


@pytest.fixture(scope="module")
def kamino(tmp_path_factory):
    out = tmp_path_factory.mktemp("kamino")
    poses = [str(DATA / f"capture_{k}") for k in range(4)]
    r = CliRunner().invoke(cli, ["-q", "calibrate", *poses, "--projector", "1024x768",
                                 "--inner-corners", "9x7", "--square-mm", "75", "-o",
                                 str(out)])
    assert r.exit_code == 0, r.output
    return out, r.output, read_calibration(out / "calibration.yaml")


def test_rms_no_worse_than_plain_opencv(kamino):
    _, _, cal = kamino
    for dev, ref in OPENCV_RMS.items():
        assert cal.quality["devices"][dev]["rms_px"] <= 1.1 * ref


def test_distortion_is_physically_sensible_and_overfit_is_reported(kamino):
    _, out, cal = kamino
    for dev in ("cam1", "projector"):
        assert np.all(np.abs(cal[dev].dist) < 1.0), cal[dev].dist
    # the five-term model on four poses gives k2 ~ -27: it must be seen and refused
    cands = cal.quality["model_selection"]["cam1"]["candidates"]
    assert abs(cands["k1k2p1p2k3"]["distortion"][1]) > 5
    assert not cands["k1k2p1p2k3"]["sane"]
    assert cal.quality["devices"]["cam1"]["distortion_model"] != "k1k2p1p2k3"
    assert "over-fitted distortion detected" in out


def test_says_how_well_four_poses_constrain_the_model(kamino):
    _, out, cal = kamino
    q = cal.quality
    assert q["verdict"] == "poor" and any("only 4 poses" in p for p in q["problems"])
    for dev in ("cam1", "projector"):
        loo = q["devices"][dev]["leave_one_out_px"]
        assert loo is not None and loo < 0.6
        assert q["devices"][dev]["std"]["fx"] > 0
    assert "leave-one-pose-out" in out and "+-" in out
    # the projector sits ~0.65 m from the camera (README: |T| ~ 646 mm)
    assert 600 < np.linalg.norm(cal["projector"].T_cam1_dev[:3, 3]) < 720


def test_report_files(kamino):
    out, _, _ = kamino
    img = cv2.imread(str(out / "report.png"))
    assert img is not None and img.shape[1] >= 1000
    assert (out / "summary.txt").read_text().startswith("turbid3d calibration")
