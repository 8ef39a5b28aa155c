"""A multi-line sweep end to end (docs/sequences.md): eight lines per frame, 32 columns
apart, so the sweep takes 32 frames instead of 256; the line of each peak is resolved by
the depth gate in `triangulate`, and the sweep is scanned cyclically, so that columns lit
in its first and last frames (every 32nd column) are measured too. Against the
simulator's truth, in clear water."""

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import DEFAULT_SCENE, run_cli, simulate_in_subprocess, write_rig

from turbid3d_cli.cli.main import cli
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
    # the depth gate applies to single-line sweeps: with a calibration, the same scan
    res_c = CliRunner().invoke(cli, ["scan", str(rig), str(out / "sim" / "scan_ntu0"), "-o",
                                     str(out / "peaks_c.h5"), "-c", str(cal)])
    assert res_c.exit_code == 0 and "warning" in res_c.output, res_c.output
    with read_artifact(out / "peaks.h5", "peaks") as p, \
            read_artifact(out / "peaks_c.h5", "peaks") as q:
        assert "gate_depth_mm" not in q.attrs
        np.testing.assert_array_equal(p["cam1/position"], q["cam1/position"])
    return truth, res, frames, {"out": out, "rig": rig, "cal": cal}


def _positives(truth):
    b = boundary_pixels(truth["sees_surface"], truth["depth_mm"], jump_mm=5.0)
    return (truth["sees_surface"].astype(bool) & truth["lit"].astype(bool)
            & truth["seen_by_other"].astype(bool) & ~b)


def test_the_sweep_is_one_spacing(multiline):
    assert multiline[2] == SPACING


def test_every_line_is_resolved_and_verified(multiline):
    truth, res, _, _ = multiline
    pos = _positives(truth)
    trusted = res["trust"] == 1
    assert pos.sum() > 20000
    assert (trusted & pos).sum() >= 0.98 * pos.sum()
    sel = trusted & pos
    err = np.linalg.norm(res["chosen_point"] - truth["point_cam1"], axis=-1)[sel]
    # wrong depth as `evaluate` counts it: more than one projector column of depth
    # (Z^2 / (f_p B), demo rig f_p = 410 px, B = 75 mm); a wrong line is >= 32 columns off
    column_mm = truth["depth_mm"][sel] ** 2 / (410.0 * 75.0)
    assert np.mean(err > column_mm) < 0.001


def test_columns_lit_at_the_ends_of_the_sweep_are_measured(multiline):
    """Columns within one of a seam (lit in the sweep's first or last frame) have their
    temporal neighbours at the other end of the capture: without the cyclic scan they
    were all lost (stripes every 32 columns)."""
    truth, res, _, _ = multiline
    pos = _positives(truth)
    offset = np.mod(truth["projector_u"], SPACING)
    seam = pos & ((offset < 1.0) | (offset > SPACING - 1.0))
    assert seam.sum() > 500
    assert ((res["trust"] == 1) & seam).sum() >= 0.95 * seam.sum()


def _short_stack(tmp_path, n, lit):
    """A 12 x 40 stack of `n` frames: column c < 24 is lit in frame lit[c] (a Gaussian
    pulse in time of sigma 0.6 frames, wrapping around the sweep's end), the others see
    open water; on a flat background."""
    from turbid3d_cli.io.stacks import write_stack

    rng = np.random.default_rng(2)
    t = np.arange(n)[:, None]
    d = np.abs(t - np.asarray(lit)[None, :])
    d = np.minimum(d, n - d)  # cyclic distance
    pulse = 800.0 * np.exp(-0.5 * (d / 0.6) ** 2) * (np.arange(40) < 24)  # (n, 40)
    cube = 100.0 + pulse[:, None, :] + rng.normal(0, 2.0, (n, 12, 40))
    path = tmp_path / "cam1.tif"
    write_stack(path, iter(np.clip(cube, 0, 4095).astype(np.uint16)), count=n, height=12,
                width=40, bit_depth=12)
    return path


@pytest.mark.parametrize("n", [4, 6, 12, 30])
def test_a_short_cyclic_sweep_is_scanned_whole(tmp_path, n):
    """Sweeps about as short as the filter's window (21 frames here) are what multi-line
    patterns make; each column's pulse, including those at frame 0 and n - 1, is found
    at its frame, and the noise is that of the open-water pixels."""
    from turbid3d_cli.core.highpass import HighPassDesign
    from turbid3d_cli.io.stacks import StackReader
    from turbid3d_cli.stages.scan import scan_camera

    lit = np.arange(40) % n
    with StackReader(_short_stack(tmp_path, n, lit)) as reader:
        pk, info = scan_camera(reader, HighPassDesign(2, 10), nframes=n, peaks=2,
                               threshold="auto", threshold_sigma=6.0,
                               interpolator="gaussian", cyclic=True)
    assert info["noise_dn"] == pytest.approx(2.0, rel=0.15)  # the added noise
    pos = pk.position[0][:, :24]  # (12, 24)
    err = np.abs(pos - lit[None, :24])
    err = np.minimum(err, n - err)
    assert np.all(err < 0.1)


def test_a_short_sweep_that_does_not_wrap_needs_a_fixed_threshold(tmp_path):
    from turbid3d_cli.core.highpass import HighPassDesign
    from turbid3d_cli.errors import InputError
    from turbid3d_cli.io.stacks import StackReader
    from turbid3d_cli.stages.scan import scan_camera

    with StackReader(_short_stack(tmp_path, 12, np.arange(40) % 12)) as reader:
        with pytest.raises(InputError, match="too few to measure the noise"):
            scan_camera(reader, HighPassDesign(2, 10), nframes=12, peaks=2,
                        threshold="auto", threshold_sigma=6.0, interpolator="gaussian")
        pk, info = scan_camera(reader, HighPassDesign(2, 10), nframes=12, peaks=2,
                               threshold=200.0, threshold_sigma=6.0, interpolator="gaussian")
    assert np.isnan(info["noise_dn"]) and np.isfinite(pk.position[0][:, :24]).mean() > 0.5


def test_a_spacing_the_depth_gate_exceeds_is_reported(multiline, tmp_path):
    """With the default gate (300-2000 mm) the disparity range exceeds the 32-column
    spacing: the ambiguous peaks are refused and the user is told, in one warning per
    camera; the fixture's gate (600-1100 mm) gives no such warning."""
    paths = multiline[3]
    ok = CliRunner().invoke(cli, ["triangulate", str(paths["rig"]), str(paths["out"] /
                                  "peaks.h5"), str(paths["cal"]), "-o", str(tmp_path / "a.h5")])
    assert ok.exit_code == 0 and "ambiguous" not in ok.output, ok.output
    wide = write_rig(tmp_path / "wide.yaml", **{
        "sequences.line_sweep.lines_per_frame": 8,
        "sequences.line_sweep.spacing_px": SPACING,
        "processing.triangulate.depth_min_mm": 300.0,
        "processing.triangulate.depth_max_mm": 2000.0})
    res = CliRunner().invoke(cli, ["-q", "triangulate", str(wide), str(paths["out"] /
                                   "peaks.h5"), str(paths["cal"]), "-o", str(tmp_path / "b.h5")])
    assert res.exit_code == 0, res.output
    lines = [x for x in res.stderr.splitlines() if "ambiguous" in x]
    assert len(lines) == 2 and "spacing_px" in lines[0] and "cam1" in lines[0], res.stderr
    with read_artifact(tmp_path / "b.h5", "points") as p:
        share = float((p["cam1/status"] == 5).sum() / np.isin(p["cam1/status"], (0, 5)).sum())
    assert f"{100 * share:.1f} %" in lines[0]
