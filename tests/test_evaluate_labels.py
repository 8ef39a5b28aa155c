"""`evaluate --label PATH=TEXT`: inputs named by the user (a number is an NTU, anything else
a name), else by their recorded NTU, else by their file name.

The inputs are small crosscheck artifacts written here, so every rate is known by
construction: columns 0-11 see a plane at z = 800 mm (Trusted1 in both the clear-water
reference and the input), columns 12-23 open water, where an input has a scatter candidate
(z = 600 mm, weaker, Untrusted2) on its first `scatter_rows` rows. Against the reference,
columns 11 and 12 are the silhouette (excluded), so there are 11 x 20 = 220 positives and
220 negatives, and the baseline reports 11 * scatter_rows false positives:
FPR = scatter_rows / 20. The cross-check reports none.
"""

import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import DEMO_RIG, write_rig

from turbid3d_cli.cli.main import cli
from turbid3d_cli.core.crosscheck import TRUSTED1, UNTRUSTED2
from turbid3d_cli.core.patterns import line_sweep_sequence
from turbid3d_cli.io.capture import write_capture
from turbid3d_cli.io.hdf5 import ArtifactWriter
from turbid3d_cli.stages.common import provenance

H, W, K = 20, 24, 2
PLANE_COLS = 12


def write_crosscheck(path, *, scatter_rows=0, ntu=None, t_mode="scaled", capture="capture_a",
                     t_mm=5.0, size=(H, W)):
    h, w = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    plane = u < PLANE_COLS
    scatter = ~plane & (v < scatter_rows)
    point = np.full((h, w, K, 3), np.nan)
    amplitude = np.full((h, w, K), np.nan)
    xy = np.stack([(u - w / 2) * 2.0, (v - h / 2) * 2.0], axis=-1)
    for where, z_mm, amplitude_dn in ((plane, 800.0, 100.0), (scatter, 600.0, 50.0)):
        point[where, 0, :2], point[where, 0, 2] = xy[where], z_mm
        amplitude[where, 0] = amplitude_dn
    trust = np.where(plane, TRUSTED1, np.where(scatter, UNTRUSTED2, 0)).astype(np.uint8)
    folder = path.parent / capture  # a capture.yaml there (no stacks, no truth: real data)
    if not (folder / "capture.yaml").exists():
        folder.mkdir(parents=True, exist_ok=True)
        write_capture(folder, line_sweep_sequence(16, 16), {"cam1": "cam1.tif"}, {"cam1": 12})
    attrs = {"t_mode": t_mode, "capture": str(folder.resolve())}
    if t_mm is not None:  # the t the cross-check used (no calibration file here)
        attrs["t_mm"] = t_mm
    if ntu is not None:
        attrs["ntu"] = ntu
    prov = provenance("crosscheck", {}, [])
    with ArtifactWriter(path, "crosscheck", prov, attrs=attrs) as w:
        for cam in ("cam1", "cam2"):
            w.put(f"{cam}/trust", trust, units="class", doc="trust class")
            w.put(f"{cam}/chosen_point", point[:, :, 0], units="mm", doc="chosen point")
            w.put(f"{cam}/point", point, units="mm", doc="candidates")
            w.put(f"{cam}/amplitude", amplitude, units="DN", doc="amplitudes")
    return path


@pytest.fixture
def ref(tmp_path):
    return write_crosscheck(tmp_path / "clear.h5", ntu=0.0, capture="clear")


def evaluate(tmp_path, ref, *args, quiet=True):
    rig = tmp_path / "rig_small.yaml"  # the demo rig at the artifacts' size
    if not rig.exists():
        rig.parent.mkdir(parents=True, exist_ok=True)
        write_rig(rig, **{f"cameras.{c}.resolution": [W, H] for c in ("cam1", "cam2")})
    argv = (["-q"] if quiet else []) + ["evaluate", str(rig), *map(str, args),
                                        "--reference", str(ref), "-o", str(tmp_path / "eval")]
    return CliRunner().invoke(cli, argv, prog_name="turbid3d")


def outputs(tmp_path):
    ev = tmp_path / "eval"
    metrics = json.loads((ev / "metrics.json").read_text())
    with open(ev / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {e["label"]: e for e in metrics["ntu"]}, rows, ev / "figures"


def baseline_fpr(entry):
    return entry["labels"]["reference"]["methods"]["baseline"]["FPR"]


def table_row(stdout, label):
    """The first table row of `label`: its cells (FPR FNR wrong per method)."""
    line = next(ln for ln in stdout.splitlines() if ln.split("|")[0].strip() == label)
    return [c.split() for c in line.split("|")[1:-1]]


def assert_one_line_error(res, *fragments):
    assert res.exit_code == 2, res.output
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("turbid3d: error: "), res.stderr
    for f in fragments:
        assert f in lines[0]
    assert "Traceback" not in res.output


def test_text_and_numeric_labels_name_every_output(tmp_path, ref):
    dive = write_crosscheck(tmp_path / "a.h5", scatter_rows=10)        # FPR 0.5
    turbid = write_crosscheck(tmp_path / "b.h5", scatter_rows=4, capture="capture_b")  # 0.2
    res = evaluate(tmp_path, ref, dive, turbid, "--label", f"{dive}=dive3-0412",
                   "--label", f"{turbid}=1.40", quiet=False)
    assert res.exit_code == 0, res.output
    entries, rows, figs = outputs(tmp_path)
    assert list(entries) == ["1.4", "dive3-0412"]  # numbers (NTU) first, then names
    assert entries["1.4"]["ntu"] == 1.4 and entries["dive3-0412"]["ntu"] is None
    assert baseline_fpr(entries["dive3-0412"]) == pytest.approx(0.5)
    assert baseline_fpr(entries["1.4"]) == pytest.approx(0.2)
    for e in entries.values():
        m = e["labels"]["reference"]["methods"]
        assert m["cross-check"]["FPR"] == 0 and m["cross-check"]["FNR"] == 0
        assert e["labels"]["reference"]["positives"] == 220
        assert e["labels"]["reference"]["negatives"] == 220
    assert entries["dive3-0412"]["files"] == [str(dive)]
    # the table on stdout: a 'label' column (not every label is an NTU), baseline FPR in %
    assert "label |" in res.stdout
    assert table_row(res.stdout, "dive3-0412")[0][0] == "50.00"
    assert table_row(res.stdout, "1.4")[0][0] == "20.00"
    base = {(r["label"], r["ntu"]): float(r["FPR"]) for r in rows
            if r["method"] == "baseline" and r["labels"] == "reference"}
    assert base == {("1.4", "1.4"): pytest.approx(0.2), ("dive3-0412", ""): pytest.approx(0.5)}
    for kind in ("classes", "depth", "profile"):
        assert (figs / f"{kind}_dive3-0412.png").stat().st_size > 1000
        assert (figs / f"{kind}_ntu1.4.png").stat().st_size > 1000
    # one numeric label: the NTU figure is drawn from it alone, and says so
    assert (figs / "rates_vs_ntu.png").stat().st_size > 1000
    assert ("rates_vs_ntu.png: drawn from the 1 of 2 labels that are numbers (NTU)"
            in res.stderr)


def test_without_labels_the_recorded_ntu_names_the_input(tmp_path, ref):
    a = write_crosscheck(tmp_path / "a.h5", scatter_rows=2, ntu=3.3)
    b = write_crosscheck(tmp_path / "b.h5", scatter_rows=6, ntu=0.3, capture="capture_b")
    c = write_crosscheck(tmp_path / "c.h5", scatter_rows=8, ntu=1.4, capture="capture_c")
    res = evaluate(tmp_path, ref, a, b, c, "--label", f"{c}=dive3")
    assert res.exit_code == 0, res.output
    entries, _, figs = outputs(tmp_path)
    assert list(entries) == ["0.3", "3.3", "dive3"]  # --label overrides c's recorded NTU
    assert baseline_fpr(entries["0.3"]) == pytest.approx(0.3)
    assert baseline_fpr(entries["3.3"]) == pytest.approx(0.1)
    assert baseline_fpr(entries["dive3"]) == pytest.approx(0.4)
    assert (figs / "classes_ntu0.3.png").is_file() and (figs / "classes_dive3.png").is_file()
    assert (figs / "rates_vs_ntu.png").is_file()


def test_only_numeric_labels_make_an_ntu_table(tmp_path, ref):
    a = write_crosscheck(tmp_path / "a.h5", scatter_rows=2, ntu=1.4)
    res = evaluate(tmp_path, ref, a)
    assert res.exit_code == 0, res.output
    assert "  NTU |" in res.stdout and table_row(res.stdout, "1.4")[0][0] == "10.00"


def test_no_label_and_no_ntu_falls_back_to_the_file_name(tmp_path, ref):
    # scan records NaN when the capture says nothing of the water (a real capture)
    real = write_crosscheck(tmp_path / "dive7.h5", scatter_rows=10, ntu=float("nan"))
    other = write_crosscheck(tmp_path / "dive8.h5", scatter_rows=4, capture="capture_b")
    res = evaluate(tmp_path, ref, real, other, quiet=False)
    assert res.exit_code == 0, res.output
    assert (f"{real}: no --label and no NTU recorded: labelled 'dive7' after its file name"
            in res.stderr)
    assert "labelled 'dive8'" in res.stderr
    entries, _, figs = outputs(tmp_path)
    assert list(entries) == ["dive7", "dive8"]
    assert baseline_fpr(entries["dive7"]) == pytest.approx(0.5)
    assert (figs / "classes_dive7.png").is_file()
    # no number among the labels: no NTU axis, one line says why
    assert not (figs / "rates_vs_ntu.png").exists()
    assert res.stderr.count("rates_vs_ntu.png") == 1
    assert "rates_vs_ntu.png: skipped, no label is a number (NTU)" in res.stderr


def test_labels_are_sanitised_for_file_names_only(tmp_path, ref):
    a = write_crosscheck(tmp_path / "a.h5", scatter_rows=2)
    res = evaluate(tmp_path, ref, a, "--label", f"{a}=dive 3/04:12")
    assert res.exit_code == 0, res.output
    entries, rows, figs = outputs(tmp_path)
    assert list(entries) == ["dive 3/04:12"] and rows[0]["label"] == "dive 3/04:12"
    assert (figs / "classes_dive_3_04_12.png").is_file()


def test_t_modes_of_one_capture_share_a_label(tmp_path, ref):
    """As before labels: several t modes of the same capture are evaluated side by side."""
    fixed = write_crosscheck(tmp_path / "fixed.h5", scatter_rows=2, ntu=1.4)
    depth = write_crosscheck(tmp_path / "depth.h5", scatter_rows=2, ntu=1.4, t_mode="depth")
    res = evaluate(tmp_path, ref, fixed, depth)
    assert res.exit_code == 0, res.output
    entries, _, _ = outputs(tmp_path)
    assert list(entries) == ["1.4"] and entries["1.4"]["files"] == [str(fixed), str(depth)]
    assert {"cross-check", "cross-check t(Z)"} <= set(entries["1.4"]["labels"]["reference"]
                                                      ["methods"])


def test_a_duplicate_label_is_one_line_exit_2(tmp_path, ref):
    a = write_crosscheck(tmp_path / "a.h5", scatter_rows=2)
    b = write_crosscheck(tmp_path / "b.h5", scatter_rows=4, capture="capture_b")
    res = evaluate(tmp_path, ref, a, b, "--label", f"{a}=dive3", "--label", f"{b}=dive3")
    assert_one_line_error(res, str(b), "label 'dive3' (from --label) is also that of",
                          str(a), "give each its own --label PATH=TEXT")
    assert not (tmp_path / "eval").exists()


def test_an_auto_t_without_calibration_or_recorded_t_is_one_line_exit_2(tmp_path, ref):
    """The demo rig's t_mm is auto; these inputs name no calibration: the evaluation's
    tolerance falls back to the t the first input recorded, and without one says so."""
    a = write_crosscheck(tmp_path / "a.h5", ntu=1.4, t_mm=7.0)
    assert evaluate(tmp_path, ref, a).exit_code == 0
    assert json.loads((tmp_path / "eval" / "metrics.json").read_text())["tolerance_mm"] == 7.0
    b = write_crosscheck(tmp_path / "b.h5", ntu=1.4, t_mm=None)
    res = evaluate(tmp_path / "b", ref, b)
    assert_one_line_error(res, str(b), "t_mm is auto", "records no t", "give t_mm in mm")


def test_a_reference_of_another_size_is_one_line_exit_2(tmp_path):
    big = write_crosscheck(tmp_path / "big.h5", ntu=0.0, capture="clear", size=(H + 2, W))
    a = write_crosscheck(tmp_path / "a.h5", ntu=1.4)
    res = evaluate(tmp_path, big, a)
    assert_one_line_error(res, str(a), f"({H}, {W}) pixels", str(big), "same rig and view")
    assert not (tmp_path / "eval").exists()


def test_the_same_recorded_ntu_twice_is_one_line_exit_2(tmp_path, ref):
    a = write_crosscheck(tmp_path / "a.h5", ntu=1.4)
    b = write_crosscheck(tmp_path / "b.h5", ntu=1.4, capture="capture_b", t_mode="depth")
    res = evaluate(tmp_path, ref, a, b)
    assert_one_line_error(res, "label '1.4' (from its ntu attribute)",
                          "a cross-check of another capture")


def test_the_same_file_name_twice_is_one_line_exit_2(tmp_path, ref):
    (tmp_path / "d1").mkdir()
    (tmp_path / "d2").mkdir()
    a = write_crosscheck(tmp_path / "d1" / "crosscheck.h5")
    b = write_crosscheck(tmp_path / "d2" / "crosscheck.h5", capture="capture_b")
    res = evaluate(tmp_path, ref, a, b)
    assert_one_line_error(res, "label 'crosscheck' (from its file name)")


def test_labels_that_make_one_file_name_are_one_line_exit_2(tmp_path, ref):
    a = write_crosscheck(tmp_path / "a.h5")
    b = write_crosscheck(tmp_path / "b.h5", capture="capture_b")
    res = evaluate(tmp_path, ref, a, b, "--label", f"{a}=dive 3", "--label", f"{b}=dive/3")
    assert_one_line_error(res, "make the same figure file name 'dive_3'")


@pytest.mark.parametrize("option, message", [
    ("dive3", "--label 'dive3': expected PATH=TEXT"),
    ("{a}=", "expected PATH=TEXT"),
    ("=dive3", "expected PATH=TEXT"),
    ("{tmp}/nope.h5=dive3", "nope.h5 is not one of the crosscheck inputs"),
    ("{ref}=clear", "clear.h5 is not one of the crosscheck inputs"),
])
def test_a_malformed_label_is_one_line_exit_2(tmp_path, ref, option, message):
    a = write_crosscheck(tmp_path / "a.h5")
    res = evaluate(tmp_path, ref, a, "--label", option.format(a=a, tmp=tmp_path, ref=ref))
    assert_one_line_error(res, message)
    assert not (tmp_path / "eval").exists()


def test_one_input_labelled_twice_differently_is_one_line_exit_2(tmp_path, ref):
    a = write_crosscheck(tmp_path / "a.h5")
    res = evaluate(tmp_path, ref, a, "--label", f"{a}=x", "--label", f"{a}=y")
    assert_one_line_error(res, "is labelled twice ('x' and 'y')")


def test_an_auto_t_the_calibration_cannot_give_falls_back_to_the_recorded_t(tmp_path):
    """A far gate (1.5-3.5 m) on the demo rig, whose cameras converge at 0.89 m, with t_mode
    fixed: no auto t (the t at Z_w), so the cross-check ran with --t-mm; evaluate uses the
    t the input recorded (and says, if there is none, what to set: evaluate has no
    --t-mm). Scaled, the same rig has an auto t (its law, at the gate's middle)."""
    from conftest import write_rig

    from turbid3d_cli.config import load_rig
    from turbid3d_cli.core.crosscheck import law_threshold_mm, scaled_threshold_law
    from turbid3d_cli.core.rig import nominal_calibration
    from turbid3d_cli.errors import InputError
    from turbid3d_cli.io.calibration import write_calibration
    from turbid3d_cli.stages import evaluate

    gate = {"processing.triangulate.depth_min_mm": 1500.0,
            "processing.triangulate.depth_max_mm": 3500.0}
    far = load_rig(write_rig(tmp_path / "far.yaml", **gate,
                             **{"processing.crosscheck.t_mode": "fixed"}))
    cal = nominal_calibration(far)
    write_calibration(tmp_path / "cal.yaml", cal)
    scaled = load_rig(write_rig(tmp_path / "far_scaled.yaml", **gate))
    law = scaled_threshold_law(cal, "cam2", t_sigma=6.0, column_sigma_px=0.05)
    assert evaluate._rig_tolerance(scaled, {"path": "x", "attrs": {
        "calibration": str(tmp_path / "cal.yaml"), "t_mm": 86.0}}) == pytest.approx(
        float(law_threshold_mm(law, 2500.0)))
    run = {"path": str(tmp_path / "crosscheck.h5"),
           "attrs": {"calibration": str(tmp_path / "cal.yaml"), "t_mm": 86.0}}
    assert evaluate._rig_tolerance(far, run) == 86.0
    run["attrs"]["t_mm"] = float("nan")  # cross-checked with t(Z): no single t
    with pytest.raises(InputError) as err:
        evaluate._rig_tolerance(far, run)
    assert "axes meet" in str(err.value) and "--t-mm" not in str(err.value)
    assert "give t_mm in mm in" in str(err.value)
    # where the calibration gives an auto t, it is the rig's t, whatever the input used
    demo = load_rig(DEMO_RIG)
    write_calibration(tmp_path / "demo.yaml", nominal_calibration(demo))
    run = {"path": "x", "attrs": {"calibration": str(tmp_path / "demo.yaml"), "t_mm": 86.0}}
    assert 9.0 < evaluate._rig_tolerance(demo, run) < 13.0  # 11.0 mm: pipeline.md §3


def test_detectable_needs_two_sigma_above_the_threshold():
    """Clear-water amplitudes 8, 10, 14, 20 DN, no extra loss (same water), threshold 6 DN,
    noise 1 DN, gain 0.25 DN/e-: sigma = sqrt(1 + 0.25 a) = 1.73, 1.87, 2.12, 2.45, so
    a - 2 sigma = 4.5, 6.3, 9.8, 15.1: the first is not detectable, the others are. Without
    shot noise (gain 0) the margin is 2 DN: 8 passes too."""
    from types import SimpleNamespace

    from turbid3d_cli.stages import evaluate

    amp = np.array([[8.0, 10.0, 14.0, 20.0]])
    truth = {"point_cam1": np.zeros((1, 4, 3)), "range_mm": np.full((1, 4), 500.0)}
    ref = {"cam1": {"amplitude": amp[..., None]}}
    cal = SimpleNamespace(projector=SimpleNamespace(centre_cam1=np.array([0.0, 0.0, -500.0])))
    water = {"c_per_m": 0.5}
    det = evaluate._detectable(truth, ref, water, water, 6.0, cal, noise_dn=1.0,
                               gain_dn_per_e=0.25)
    np.testing.assert_array_equal(det, [[False, True, True, True]])
    det = evaluate._detectable(truth, ref, water, water, 6.0, cal, noise_dn=1.0)
    np.testing.assert_array_equal(det, [[True, True, True, True]])
    # the extra loss of murkier water: exp(-1 x 1 m) = 0.37 of 20 is 7.4, below 6 + 2
    det = evaluate._detectable(truth, ref, {"c_per_m": 1.5}, water, 6.0, cal, noise_dn=1.0)
    np.testing.assert_array_equal(det, [[False, False, False, False]])


def test_the_fpr_gain_claims_nothing_when_neither_method_reports_a_false_point():
    """Both FPRs 0 (clear water, or a capture with nothing reported): no gain, printed
    '-' (it read 'inf'); only the cross-check's 0 against a baseline's > 0 is 'inf'."""
    import math

    from turbid3d_cli.stages.evaluate import fpr_gain

    assert fpr_gain(0.84, 0.0) == math.inf
    assert math.isnan(fpr_gain(0.0, 0.0))
    assert fpr_gain(0.70, 0.00614) == pytest.approx(114.0, rel=0.01)
    assert math.isnan(fpr_gain(0.5, math.nan)) and math.isnan(fpr_gain(math.nan, 0.1))


def test_the_reference_among_the_inputs_is_said_to_be_compared_with_itself(tmp_path, ref):
    """A shell glob over a night's outputs takes the clear-water reference too. Against
    the truth its rates are its own (kept); against the reference its row is zeros by
    construction, and a note says why."""
    a = write_crosscheck(tmp_path / "a.h5", scatter_rows=10, ntu=1.4)
    res = evaluate(tmp_path, ref, a, ref, quiet=False)
    assert res.exit_code == 0, res.output
    entries, _, _ = outputs(tmp_path)
    assert set(entries) == {"0", "1.4"}
    assert baseline_fpr(entries["0"]) == 0
    assert "is the reference and an input: its row against the reference compares it " \
           "with itself" in res.stderr


def test_a_reference_of_another_simulated_scene_is_one_line_exit_2(tmp_path):
    """The simulator records the scene and rig in capture.yaml (`extra`): a clear-water
    reference of another scene scored every cross-check point as wrong without a word."""
    for name, scene in (("clear", "seabed"), ("capture_a", "rods")):
        folder = tmp_path / name
        folder.mkdir()
        write_capture(folder, line_sweep_sequence(16, 16), {"cam1": "cam1.tif"}, {"cam1": 12},
                      extra={"simulated": True, "rig": "demo", "scene": scene})
    ref = write_crosscheck(tmp_path / "clear.h5", ntu=0.0, capture="clear")
    a = write_crosscheck(tmp_path / "a.h5", ntu=1.4)
    res = evaluate(tmp_path, ref, a)
    assert_one_line_error(res, str(a), "scene 'rods'", "is of scene 'seabed'",
                          "same scene, rig and view")


def test_a_capture_that_moved_is_said_to_leave_out_the_truth(tmp_path, ref):
    """The truth is found through the capture folder scan recorded; where that folder is
    gone the truth tables used to vanish without a word."""
    import shutil

    a = write_crosscheck(tmp_path / "a.h5", scatter_rows=10, ntu=1.4)
    shutil.rmtree(tmp_path / "capture_a")
    res = evaluate(tmp_path, ref, a)
    assert res.exit_code == 0, res.output
    (line,) = [x for x in res.stderr.splitlines() if "capture_a" in x]
    assert "is not there (moved?)" in line and "left out" in line


def test_a_label_may_hold_an_equals_sign_and_a_name_keeps_the_recorded_ntu(tmp_path, ref):
    """--label PATH=TEXT splits where PATH is a file (a label 'night 3 scan=01' was split
    at its own '='); the CSV of a named input keeps the NTU its artifact recorded."""
    a = write_crosscheck(tmp_path / "a.h5", scatter_rows=10, ntu=1.4)
    res = evaluate(tmp_path, ref, a, "--label", f"{a}=night 3 scan=01")
    assert res.exit_code == 0, res.output
    entries, rows, _ = outputs(tmp_path)
    assert list(entries) == ["night 3 scan=01"]
    assert entries["night 3 scan=01"]["ntu"] is None
    assert entries["night 3 scan=01"]["recorded_ntu"] == 1.4
    assert {r["ntu"] for r in rows} == {"1.4"}
