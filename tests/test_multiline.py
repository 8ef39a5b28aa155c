"""A multi-line sweep end to end (docs/sequences.md): eight lines per frame, 32 columns
apart, so the sweep takes 32 frames instead of 256; the line of each peak is resolved by
the depth gate in `triangulate`, and the sweep is scanned cyclically, so that columns lit
in its first and last frames (every 32nd column) are measured too. Against the
simulator's truth, in clear water."""

import numpy as np
import pytest
from conftest import DEFAULT_SCENE, run_cli, simulate_in_subprocess, write_rig

from turbid3d_cli.core.metrics import boundary_pixels
from turbid3d_cli.io.hdf5 import read_artifact

pytestmark = pytest.mark.slow
SPACING = 32.0


@pytest.fixture(scope="module")
def multiline(tmp_path_factory):
    out = tmp_path_factory.mktemp("multiline")
    rig = write_rig(out / "rig.yaml", **{
        "sequences.line_sweep.lines_per_frame": 8,
        "sequences.line_sweep.spacing_px": SPACING,
        "processing.triangulate.depth_min_mm": 600.0,  # the gate spans < 32 columns
        "processing.triangulate.depth_max_mm": 1100.0})
    simulate_in_subprocess(rig, DEFAULT_SCENE, "-o", out / "sim", "--ntu", "0", "--poses", 0)
    cal = out / "sim" / "calibration_true.yaml"
    run_cli("scan", rig, out / "sim" / "scan_ntu0", "-o", out / "peaks.h5")
    run_cli("triangulate", rig, out / "peaks.h5", cal, "-o", out / "points.h5")
    run_cli("crosscheck", rig, out / "points.h5", cal, "-o", out / "cc.h5")
    with read_artifact(out / "sim" / "scan_ntu0" / "truth.h5", "ground_truth") as t:
        truth = {k: t[f"cam1/{k}"] for k in ("sees_surface", "lit", "seen_by_other",
                                              "depth_mm", "point_cam1", "projector_u")}
    with read_artifact(out / "cc.h5", "crosscheck") as c:
        res = {k: c[f"cam1/{k}"] for k in ("trust", "chosen_point")}
    with read_artifact(out / "peaks.h5", "peaks") as p:
        frames = int(p.attrs["sequence"]["frames"])
    return truth, res, frames


def _positives(truth):
    b = boundary_pixels(truth["sees_surface"], truth["depth_mm"], jump_mm=5.0)
    return (truth["sees_surface"].astype(bool) & truth["lit"].astype(bool)
            & truth["seen_by_other"].astype(bool) & ~b)


def test_the_sweep_is_one_spacing(multiline):
    assert multiline[2] == SPACING


def test_every_line_is_resolved_and_verified(multiline):
    truth, res, _ = multiline
    pos = _positives(truth)
    trusted = res["trust"] == 1
    assert pos.sum() > 20000
    assert (trusted & pos).sum() >= 0.98 * pos.sum()
    err = np.linalg.norm(res["chosen_point"] - truth["point_cam1"], axis=-1)[trusted & pos]
    assert np.mean(err > 5.0) < 0.001  # a wrong line would be >= 32 columns off


def test_columns_lit_at_the_ends_of_the_sweep_are_measured(multiline):
    """Columns within one of a seam (lit in the sweep's first or last frame) have their
    temporal neighbours at the other end of the capture: without the cyclic scan they
    were all lost (stripes every 32 columns)."""
    truth, res, _ = multiline
    pos = _positives(truth)
    offset = np.mod(truth["projector_u"], SPACING)
    seam = pos & ((offset < 1.0) | (offset > SPACING - 1.0))
    assert seam.sum() > 500
    assert ((res["trust"] == 1) & seam).sum() >= 0.95 * seam.sum()
