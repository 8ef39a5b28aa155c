"""Decoding the real kamino410 captures (one camera, 1024 x 768 projector, 4 poses)
against the OpenCV reference maps shipped with the data."""

from __future__ import annotations



from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from turbid3d_cli.cli.main import cli
from turbid3d_cli.core.board_detect import detect_board
from turbid3d_cli.core.procam import projector_corners
from turbid3d_cli.io.hdf5 import read_artifact
from turbid3d_cli.stages.calibrate import board_from_options
from turbid3d_cli.stages.decode_graycode import decode_capture, open_capture

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "procam-graycode-kamino410"
if not DATA.is_dir():
    DATA = Path("/work/shared/data/procam-graycode-kamino410")
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="kamino410 data not available")

OPENCV_RULE = {"shadow_dn": 40.0, "contrast_dn": 5.0, "contrast_rel": 0.0,
               "consistency": False, "edge_tolerant": False}


def reference(pose):
    return np.load(DATA / "reference" / f"reference_capture_{pose}_decoded.npz")


def corners_csv(pose):
    return np.genfromtxt(DATA / "reference" / f"reference_capture_{pose}_corners.csv",
                         delimiter=",", names=True)


@pytest.fixture(scope="module")
def decoded():
    out = {}
    for pose in range(4):
        cap = open_capture(DATA / f"capture_{pose}", projector=(1024, 768))
        default, _ = decode_capture(cap)
        ocv, _ = decode_capture(cap, overrides=OPENCV_RULE)
        out[pose] = (default["cam1"], ocv["cam1"])
    return out


@pytest.mark.parametrize("pose", range(4))
def test_opencv_rule_reproduces_the_reference(decoded, pose):
    ref = reference(pose)
    _, m = decoded[pose]
    rv = ref["proj_col"] >= 0
    both = rv & m.valid
    agree = (m.col == ref["proj_col"]) & (m.row == ref["proj_row"])
    assert agree[both].mean() >= 0.999
    assert (rv == m.valid).mean() >= 0.999  # the same pixels are called valid


@pytest.mark.parametrize("pose", range(4))
def test_default_decoding_agrees_with_the_reference(decoded, pose):
    ref = reference(pose)
    m, _ = decoded[pose]
    both = (ref["proj_col"] >= 0) & m.valid
    agree = (m.col == ref["proj_col"]) & (m.row == ref["proj_row"])
    assert both.sum() > 0.3 * m.valid.size
    assert agree[both].mean() >= 0.999


def test_projector_corners_match_the_reference(decoded):
    board = board_from_options(None, inner=(9, 7), square_mm=75.0)
    diffs = []
    for pose in range(4):
        m, _ = decoded[pose]
        ref = corners_csv(pose)
        det = detect_board(m.white, board)
        assert det is not None
        cam_ref = np.stack([ref["cam_u_cornerSubPix"], ref["cam_v_cornerSubPix"]], 1)
        c = det.corners
        if np.linalg.norm(c[0] - cam_ref[0]) > 5:  # the board is symmetric: order may flip
            c = c[::-1]
        assert np.median(np.linalg.norm(c - cam_ref, axis=1)) < 0.1
        pj, ok, _, _ = projector_corners(c, np.ones(len(c), bool), m.col, m.row, m.valid,
                                         spacing_px=det.spacing_px)
        pref = np.stack([ref["proj_u_localH"], ref["proj_v_localH"]], 1)
        good = ok & np.isfinite(pref[:, 0])
        assert good.sum() >= 55
        diffs.append(np.linalg.norm(pj[good] - pref[good], axis=1))
    assert np.median(np.concatenate(diffs)) < 0.15


def test_cli_plain_folder_of_real_images(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["-q", "decode-graycode", str(DATA / "capture_0"), "-o",
                                   str(out), "--projector", "1024x768"])
    assert res.exit_code == 0, res.output
    with read_artifact(out / "decoded.h5", "decoded") as art:
        assert art["cam1/col"].shape == (1024, 1280)
        assert art.attrs["column_bits"] == 10 and art.attrs["row_bits"] == 10
