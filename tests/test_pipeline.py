"""The whole pipeline on the simulator: simulate -> scan -> triangulate -> crosscheck ->
evaluate, through the command line, checked against the simulator's ground truth.

NTU 0 (the clear-water reference) and 1.4 on the demo rig: ~40 s in all.
"""

import io
import json
import math
from pathlib import Path

import numpy as np
import yaml
import pytest
from click.testing import CliRunner
from conftest import DEFAULT_SCENE, DEMO_RIG, run_cli, simulate_in_subprocess

from turbid3d_cli.cli.main import cli
from turbid3d_cli.io.hdf5 import read_artifact
from turbid3d_cli.io.ply import read_ply

NTUS = ("0", "1.4")


run = run_cli
simulate = simulate_in_subprocess


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("pipeline")
    sim = out / "sim"
    simulate(DEMO_RIG, DEFAULT_SCENE, "-o", sim, "--ntu", ",".join(NTUS), "--poses", 0)
    cal = sim / "calibration_true.yaml"
    files = {}
    for ntu in NTUS:
        d = out / f"ntu{ntu}"
        cap = sim / f"scan_ntu{ntu}"
        run("scan", DEMO_RIG, cap, "-o", d / "peaks.h5", "-c", cal)  # as `process` does
        run("triangulate", DEMO_RIG, d / "peaks.h5", cal, "-o", d / "points.h5",
            "--ply", d / "points.ply")
        run("crosscheck", DEMO_RIG, d / "points.h5", cal, "-o", d / "crosscheck.h5")
        run("crosscheck", DEMO_RIG, d / "points.h5", cal, "-o", d / "crosscheck_tz.h5",
            "--t-mode", "depth", "--fuse")
        files[ntu] = {"dir": d, "capture": cap, "truth": cap / "truth.h5"}
    ev = out / "eval"
    table = run("evaluate", DEMO_RIG, *[files[n]["dir"] / f for n in NTUS
                                        for f in ("crosscheck.h5", "crosscheck_tz.h5")],
                "-o", ev, "--reference", files["0"]["dir"] / "crosscheck.h5")
    metrics = json.loads((ev / "metrics.json").read_text())
    return {"out": out, "files": files, "eval": ev, "table": table, "metrics": metrics,
            "cal": cal}


def _entry(demo, ntu):
    return next(e for e in demo["metrics"]["ntu"] if e["ntu"] == float(ntu))


def test_scan_finds_the_true_column_in_clear_water(demo):
    f = demo["files"]["0"]
    with read_artifact(f["dir"] / "peaks.h5", "peaks") as p, \
            read_artifact(f["truth"], "ground_truth") as t:
        for cam in ("cam1", "cam2"):
            ok = (t[f"{cam}/sees_surface"] == 1) & (t[f"{cam}/lit"] == 1)
            err = p[f"{cam}/column"][..., 0] - t[f"{cam}/projector_u"]
            assert (np.abs(err[ok]) < 1).mean() > 0.99
            assert np.nanmedian(np.abs(err[ok])) < 0.1
            void = t[f"{cam}/sees_surface"] == 0
            assert np.isfinite(p[f"{cam}/position"][..., 0][void]).mean() < 0.001


def test_predicted_position_sigma_matches_the_scatter_of_the_true_columns(demo):
    """In clear water the scan's column errors against the simulator's true projector
    column, over each peak's predicted sigma (`position_sigma_frames`: the capture's
    noise and the peak's shot noise, with the rig's sensor gain), have a robust standard
    deviation near 1; the capture's noise alone predicts them several times too small."""
    from turbid3d_cli.config import load_rig
    from turbid3d_cli.core.peaks import position_sigma_frames

    f = demo["files"]["0"]
    gain = load_rig(DEMO_RIG).sensor.gain_dn_per_e
    with read_artifact(f["dir"] / "peaks.h5", "peaks") as p, \
            read_artifact(f["truth"], "ground_truth") as t:
        step = json.loads(p.attrs["sequence"])["step_px"] \
            if isinstance(p.attrs["sequence"], str) else p.attrs["sequence"]["step_px"]
        for cam in ("cam1", "cam2"):
            noise = p.file[cam].attrs["noise_dn"]
            err = p[f"{cam}/column"][..., 0] - t[f"{cam}/projector_u"]
            ok = ((t[f"{cam}/sees_surface"] == 1) & (t[f"{cam}/lit"] == 1)
                  & (p[f"{cam}/saturated"][..., 0] == 0) & (np.abs(err) < 1))
            args = (p[f"{cam}/position"][..., 0][ok], p[f"{cam}/amplitude"][..., 0][ok],
                    p[f"{cam}/width"][..., 0][ok])
            z = err[ok] / (step * position_sigma_frames(*args, noise_dn=noise,
                                                        gain_dn_per_e=gain))
            z_dark = err[ok] / (step * position_sigma_frames(*args, noise_dn=noise,
                                                             gain_dn_per_e=0.0))
            robust = 1.4826 * np.median(np.abs(z - np.median(z)))
            assert 0.8 < robust < 1.4, (cam, robust)
            assert 1.4826 * np.median(np.abs(z_dark - np.median(z_dark))) > 2.5


def test_triangulated_points_lie_on_the_true_surface(demo):
    f = demo["files"]["0"]
    with read_artifact(f["dir"] / "points.h5", "points") as p, \
            read_artifact(f["truth"], "ground_truth") as t:
        ok = (t["cam1/sees_surface"] == 1) & (t["cam1/lit"] == 1)
        err = np.linalg.norm(p["cam1/point"][..., 0, :] - t["cam1/point_cam1"], axis=-1)
        assert np.nanmedian(err[ok]) < 1.0  # mm, at 0.7-1 m with 320 x 240 cameras
    ply = read_ply(f["dir"] / "points.ply")
    assert {"x", "y", "z", "quality", "scalar_amplitude", "scalar_candidate",
            "scalar_camera"} <= set(ply)


def test_crosscheck_outputs_and_both_directions_agree(demo):
    d = demo["files"]["1.4"]["dir"]
    with read_artifact(d / "crosscheck.h5", "crosscheck") as c:
        agree = c.attrs["agreement"]
        trust = c["cam1/trust"]
        t_mm = c.attrs["t_mm"]
    # the demo rig's t_mm is auto, scaled, reported at the distance its cameras (75 mm from
    # the projector, toed in 4.8 deg) are aimed at: 6 x the hypotenuse of sqrt(2) x 0.05
    # columns of depth there (f_p = 410 px) and the footprint of 1/sqrt(6) px (f 515 px)
    z_w = 75.0 / np.tan(np.radians(4.8))
    assert t_mm == pytest.approx(6.0 * np.hypot(np.sqrt(2.0) * 0.05 * z_w ** 2 / (410.0 * 75.0),
                                                z_w / np.sqrt(6.0) / 515.0), rel=0.02)
    for key, counts in agree.items():
        assert counts["Trusted1"] / max(sum(counts.values()), 1) > 0.8, key
    trusted = read_ply(d / "crosscheck_trusted.ply")
    assert len(trusted["x"]) == int((trust == 1).sum())
    classes = read_ply(d / "crosscheck_classes.ply")
    assert {"red", "green", "blue", "quality", "scalar_trust", "scalar_candidate",
            "scalar_match"} <= set(classes)
    assert (d / "crosscheck_classes.png").stat().st_size > 1000
    with read_artifact(d / "crosscheck_tz.h5", "crosscheck") as c:
        assert "cam1/fused_point" in c and "cam1/sigma_mm" in c
        trusted = c["cam1/trust"] == 1
        fused = c["cam1/fused_point"][trusted]
        fsig = c["cam1/fused_sigma_mm"][trusted]
        own = np.take_along_axis(c["cam1/sigma_mm"], c["cam1/chosen"][..., None].astype(
            np.intp), axis=2)[..., 0][trusted]
    # fusing two measurements leaves less uncertainty than either: at most 1/sqrt(2) of
    # camera 1's where the two are alike, never more than camera 1's own
    assert np.isfinite(fsig).all() and (fsig <= own * (1 + 1e-6)).all()
    assert np.median(fsig / own) < 0.8
    ply = read_ply(d / "crosscheck_tz_trusted.ply")  # --fuse: the trusted cloud is fused
    np.testing.assert_allclose(ply["scalar_sigma_mm"], fsig, rtol=1e-6)
    np.testing.assert_allclose(np.stack([ply["x"], ply["y"], ply["z"]], axis=-1), fused,
                               atol=1e-4)


def test_an_empty_trusted_cloud_is_written_and_said_to_be_empty(demo, tmp_path):
    # t of 1 nm: no pair is Close, so no pixel is Trusted1. The PLY is still written (a
    # Makefile's rule expects it) and valid, but CloudCompare and Open3D refuse a PLY
    # without points, so the run says so; the classes cloud is not empty and is not named
    d = demo["files"]["1.4"]["dir"]
    text = run("crosscheck", DEMO_RIG, d / "points.h5", demo["cal"], "-o",
               tmp_path / "cc.h5", "--t-mode", "fixed", "--t-mm", "1e-6")
    trusted = read_ply(tmp_path / "cc_trusted.ply")
    assert len(trusted["x"]) == 0
    assert f"{tmp_path / 'cc_trusted.ply'}: no Trusted1 points; CloudCompare" in text
    assert len(read_ply(tmp_path / "cc_classes.ply")["x"]) > 1000
    assert "cc_classes.ply: no valid" not in text
    rig = tmp_path / "rig.yaml"  # a depth gate that holds none of the scene
    rig.write_text(Path(DEMO_RIG).read_text().replace("depth_max_mm: 2000.0",
                                                      "depth_max_mm: 320.0"))
    text = run("triangulate", rig, d / "peaks.h5", demo["cal"], "-o", tmp_path / "p.h5",
               "--ply", tmp_path / "p.ply")
    assert len(read_ply(tmp_path / "p.ply")["x"]) == 0
    assert f"{tmp_path / 'p.ply'}: no valid candidate points; CloudCompare" in text


def test_fused_points_are_more_precise_on_the_plane(demo):
    d = demo["files"]["0"]["dir"]
    from turbid3d_cli.core.metrics import plane_precision

    with read_artifact(d / "crosscheck_tz.h5", "crosscheck") as c, \
            read_artifact(demo["files"]["0"]["truth"], "ground_truth") as t:
        sid = t["cam1/surface_id"]
        grey = t.attrs["object_names"].index("grey_plane")
        rep = c["cam1/trust"] == 1
        single = plane_precision(c["cam1/chosen_point"], rep, sid, grey)
        fused = plane_precision(c["cam1/fused_point"], rep, sid, grey)
    assert fused["precision_mm"] <= single["precision_mm"] * 0.85  # ~1/sqrt(2): independent noise


@pytest.mark.parametrize("labels", ["truth", "reference"])
def test_crosscheck_beats_the_baselines_at_ntu_1_4(demo, labels):
    m = _entry(demo, "1.4")["labels"][labels]["methods"]
    base, sor = m["baseline"], m["baseline+SOR"]
    assert base["FPR"] > 0.005  # the halo is there
    # the paper's fixed t: the issue's 50x; t(Z) trades some FPR for FNR (docs/pipeline.md)
    for name, gain in (("cross-check", 50), ("cross-check t(Z)", 20)):
        cc = m[name]
        assert cc["FPR"] * gain <= base["FPR"], (name, cc["FPR"], base["FPR"])
        assert cc["FPR"] < sor["FPR"], name
        assert cc["wrong_depth_rate"] < 0.001, name


def test_fnr_on_what_the_water_lets_through(demo):
    """Against the truth positives that are still detectable at NTU 1.4 (the clear-water
    amplitude after the extra Beer-Lambert loss is above the threshold)."""
    m = _entry(demo, "1.4")["labels"]["detectable"]["methods"]
    assert m["cross-check"]["FNR"] <= 0.02
    assert m["cross-check t(Z)"]["FNR"] <= 0.02
    clear = _entry(demo, "0")["labels"]["truth"]["methods"]
    assert clear["baseline"]["FNR"] < 0.01  # every truth positive is measured in clear water
    assert clear["cross-check"]["FNR"] <= 0.02


def test_fnr_on_what_the_baseline_measures_right(demo):
    """'measured': the truth positives the amplitude baseline reports at the right depth.
    In clear water the cross-check keeps them all; at NTU 1.4 it loses those at the
    detection limit whose camera-2 peak fell under the threshold (the black backdrop's)."""
    for ntu in NTUS:
        e = _entry(demo, ntu)["labels"]
        m = e["measured"]["methods"]
        assert 0 < e["measured"]["positives"] <= e["truth"]["positives"]
        assert m["baseline"]["FN"] == 0 and m["baseline"]["wrong_depth"] == 0
        assert m["baseline"]["FP"] == e["truth"]["methods"]["baseline"]["FP"]  # same negatives
    assert _entry(demo, "0")["labels"]["measured"]["methods"]["cross-check"]["FNR"] < 0.005
    lost = _entry(demo, "1.4")["labels"]["measured"]["methods"]["cross-check"]["FNR"]
    assert 0.0 < lost < 0.10


def test_evaluate_writes_table_metrics_and_figures(demo):
    print(demo["table"])
    assert "FPR / FNR in % against truth" in demo["table"]
    ev = demo["eval"]
    assert (ev / "metrics.csv").read_text().startswith("ntu,labels,method,FPR")
    for name in ("roc.png", "rates_vs_ntu.png", "classes_ntu1.4.png", "depth_ntu1.4.png",
                 "profile_ntu1.4.png"):
        assert (ev / "figures" / name).stat().st_size > 1000, name
    with read_artifact(ev / "evaluation.h5", "evaluation") as art:
        listed = {Path(i["path"]).resolve() for i in art.provenance["inputs"]}
    # the simulator's truth files are inputs of the evaluation too (a changed truth is
    # a changed result), each once
    truths = {f["truth"].resolve() for f in demo["files"].values()}
    assert truths <= listed
    grey = _entry(demo, "0")["planes"]["grey_plane"]["cross-check"]
    assert grey["precision_mm"] < 0.5
    # points on excluded surfaces (the halo in the rods' shadows, silhouettes) are left
    # out of the rates but not out of sight: the baseline puts many at a wrong depth there
    assert "NTU 1.4 points on excluded surfaces" in demo["table"]
    per = _entry(demo, "1.4")["labels"]["truth"]["methods"]
    assert per["baseline"]["excluded_wrong_depth"] > 10 * max(
        per["cross-check"]["excluded_wrong_depth"], 1)


def test_evaluate_checks_the_predicted_sigma_against_truth(demo):
    """The predicted depth sigma (the trusted PLY's sigma_mm) against the simulator's
    truth at NTU 1.4: the depth errors scatter as predicted within a factor 2 (robust,
    the wrong depths left out; the fused points' come out at ~0.6, as the 0.05-column
    floor in each camera's sigma is larger than the errors of bright peaks with the true
    calibration); the table says so in one line. The default run has the sigmas too: its
    surface check needs them."""
    cal = _entry(demo, "1.4")["sigma_calibration"]
    for m in ("cross-check", "cross-check t(Z)", "cross-check t(Z) fused"):
        assert cal[m]["points"] > 1000 and 0.5 < cal[m]["ratio"] < 2.0, (m, cal[m])
    assert "NTU 1.4 depth error over predicted sigma against truth" in demo["table"]


def test_a_scene_outside_the_depth_gate_is_named_as_a_cause_of_few_peaks(demo, tmp_path):
    """`scan -c` searches only the frames that triangulate inside the rig's gate: a gate at
    5-9 m, behind the demo's scene, leaves almost no pixel with a peak, and the warning
    names the gate beside the water and the light (it named only those). The whole sweep
    searched (no calibration), the scene is found, and nothing is warned of."""
    from turbid3d_cli.stages import scan
    from turbid3d_cli.stages.common import Reporter

    far = yaml.safe_load(DEMO_RIG.read_text())
    far["processing"]["triangulate"].update(depth_min_mm=5000, depth_max_mm=9000)
    rig = tmp_path / "far.yaml"
    rig.write_text(yaml.safe_dump(far))
    cap = demo["files"]["0"]["capture"]
    opts = scan.ScanOptions(threshold=200.0)  # (above the glow of the gated frames)
    for cal, named in ((demo["cal"], True), (None, False)):
        rep = Reporter(quiet=True, stream=io.StringIO())
        scan.run(rig, cap, tmp_path / "p.h5", opts, reporter=rep, calibration=cal)
        said = [x for x in rep.stream.getvalue().splitlines() if "hold a peak" in x]
        if named:
            assert len(said) in (1, 2)  # (a line per camera)
            for line in said:
                assert "or the scene is outside the depth gate searched (5000-9000 mm" in line
        else:  # the whole sweep searched: the scene is there
            assert said == []


def test_wrong_artifact_kind_is_one_line_exit_2(demo):
    d = demo["files"]["0"]["dir"]
    res = CliRunner().invoke(cli, ["triangulate", str(DEMO_RIG), str(d / "points.h5"),
                                   str(demo["cal"]), "-o", str(d / "x.h5")])
    assert res.exit_code == 2
    assert "is a 'points' artifact, expected 'peaks'" in res.output
    assert not (d / "x.h5").exists()


def test_scan_refuses_a_graycode_capture(tmp_path):
    from turbid3d_cli.core.patterns import graycode_sequence
    from turbid3d_cli.io.capture import write_capture
    from turbid3d_cli.io.stacks import write_stack

    seq = graycode_sequence(16, 8, columns=True, rows=False)
    n = len(seq)
    write_stack(tmp_path / "cam1.tif", (np.zeros((6, 8), np.uint16) for _ in range(n)),
                count=n, height=6, width=8)
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    res = CliRunner().invoke(cli, ["scan", str(DEMO_RIG), str(tmp_path), "-o",
                                   str(tmp_path / "peaks.h5")])
    assert res.exit_code == 2
    assert "scan needs a line_sweep capture" in res.output
    assert not (tmp_path / "peaks.h5").exists()


def _valid_points(path, cam):
    """{(row, col, point rounded to um)} of a points artifact's valid candidates."""
    with read_artifact(path, "points") as a:
        pts, ok = a[f"{cam}/point"], a[f"{cam}/status"] == 0
    m, n, i = np.nonzero(ok)
    return {(mm, nn, tuple(np.round(pts[mm, nn, ii], 3))) for mm, nn, ii in zip(m, n, i)}


@pytest.mark.parametrize("depth_max", [2000.0, 1010.0])
def test_depth_gated_scan_keeps_every_point_of_the_full_scan(demo, tmp_path, depth_max):
    """`scan --calibration` keeps each tile's peaks only in the frames that can
    triangulate inside the depth gate: every valid point of the full scan is there, the
    same, and the few extra ones are at pixels whose K slots the full scan had filled (a
    peak outside the gate took one). Also with the gate ending 10 mm behind the backdrop
    (1 m), whose points then lie near the windows' ends (a negative slack loses them)."""
    f = demo["files"]["1.4"]
    rig = tmp_path / "rig.yaml"
    rig.write_text(Path(DEMO_RIG).read_text().replace("depth_max_mm: 2000.0",
                                                      f"depth_max_mm: {depth_max}"))
    text = run("scan", rig, f["capture"], "-o", tmp_path / "full.h5")
    assert "depth gate" not in text
    text = run("scan", rig, f["capture"], "-o", tmp_path / "gated.h5", "-c", demo["cal"])
    assert "depth gate" in text
    for name in ("full", "gated"):
        run("triangulate", rig, tmp_path / f"{name}.h5", demo["cal"], "-o",
            tmp_path / f"p_{name}.h5")
    with read_artifact(tmp_path / "gated.h5", "peaks") as pk, \
            read_artifact(tmp_path / "full.h5", "peaks") as fk:
        assert pk.provenance["inputs"][-1]["path"].endswith("calibration_true.yaml")
        assert [float(v) for v in pk.attrs["gate_depth_mm"]] == [300.0, depth_max]
        for cam in ("cam1", "cam2"):
            full = _valid_points(tmp_path / "p_full.h5", cam)
            gated = _valid_points(tmp_path / "p_gated.h5", cam)
            assert len(full) > 10000
            assert full <= gated
            extra = gated - full
            assert len(extra) < 0.01 * len(full)
            count = fk[f"{cam}/count"]
            assert all(count[m, n] == 2 for m, n, _ in extra)  # K = 2 was full there


def test_depth_gated_scan_is_refused_with_a_wrong_calibration(demo, tmp_path):
    """One line and exit 2, nothing written: a calibration without the projector, or of
    cameras of another size; and a wider gate at triangulate than the scan's. Given a
    calibration that needs frames the scan did not search, triangulate warns (points near
    the gate's limits may be missing); the same calibration in another file passes."""
    import yaml

    f = demo["files"]["1.4"]
    base = yaml.safe_load(Path(demo["cal"]).read_text())
    for name, edit, words in (
            ("noproj", lambda c: c["devices"].pop("projector"), "has no projector"),
            ("small", lambda c: c["devices"]["cam1"].update(resolution=[160, 120]), "(240, 320)")):
        cal = yaml.safe_load(Path(demo["cal"]).read_text())
        edit(cal)
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(cal))
        res = CliRunner().invoke(cli, ["scan", str(DEMO_RIG), str(f["capture"]), "-o",
                                       str(tmp_path / f"{name}.h5"), "-c", str(path)])
        assert res.exit_code == 2, res.output
        assert words in res.output and len(res.output.strip().splitlines()) == 1
        assert not (tmp_path / f"{name}.h5").exists()
    assert base["devices"]["cam1"]["resolution"] == [320, 240]
    rig = tmp_path / "wide.yaml"
    rig.write_text(Path(DEMO_RIG).read_text().replace("depth_max_mm: 2000.0",
                                                      "depth_max_mm: 2500.0"))
    res = CliRunner().invoke(cli, ["triangulate", str(rig), str(f["dir"] / "peaks.h5"),
                                   str(demo["cal"]), "-o", str(tmp_path / "w.h5")])
    assert res.exit_code == 2 and "depth gate 300-2000 mm" in res.output
    assert not (tmp_path / "w.h5").exists()
    args = ["-q", "triangulate", str(DEMO_RIG), str(f["dir"] / "peaks.h5")]
    resaved = tmp_path / "resaved.yaml"  # the same calibration, another file: no warning
    resaved.write_text(Path(demo["cal"]).read_text() + "\n# re-saved\n")
    res = CliRunner().invoke(cli, args + [str(resaved), "-o", str(tmp_path / "o.h5")])
    assert res.exit_code == 0 and "warning" not in res.output
    moved = yaml.safe_load(Path(demo["cal"]).read_text())  # the projector's centre 6 px on:
    moved["devices"]["projector"]["intrinsics"][2] += 6.0  # columns beyond the margin
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(moved))
    res = CliRunner().invoke(cli, args + [str(other), "-o", str(tmp_path / "o.h5")])
    assert res.exit_code == 0 and "another calibration" in res.output
    assert "tiles need frames it did not search" in res.output


def _dataset_names(art):
    names = []
    art.file.visititems(lambda n, o: names.append(n) if hasattr(o, "shape") else None)
    return sorted(names)


def test_process_writes_what_the_three_stages_write(demo, tmp_path):
    """`process` is scan -> triangulate -> crosscheck in one process: the same arrays as
    the three commands run one by one, and each artifact with its own stage."""
    f = demo["files"]["1.4"]
    out = tmp_path / "proc"
    text = run("process", DEMO_RIG, f["capture"], demo["cal"], "-o", out)
    assert "crosscheck ->" in text and "seconds:" in text
    for name, kind, stage in (("peaks.h5", "peaks", "scan"),
                              ("points.h5", "points", "triangulate"),
                              ("crosscheck.h5", "crosscheck", "crosscheck")):
        with read_artifact(out / name, kind) as a, read_artifact(f["dir"] / name, kind) as b:
            assert a.provenance["stage"] == stage
            names = _dataset_names(a)  # every dataset (process hands them on in memory)
            assert names == _dataset_names(b) and len(names) > 10
            for n in names:
                np.testing.assert_array_equal(a[n], b[n], err_msg=f"{name}: {n}")
    assert (out / "crosscheck_trusted.ply").is_file()


def test_process_needs_both_cameras_and_says_so_first(demo, tmp_path):
    """A capture with only cam1: one line naming the capture, before anything is written."""
    cap = _cam1_only(demo, tmp_path / "cam1_only")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["-q", "process", str(DEMO_RIG), str(cap),
                                   str(demo["cal"]), "-o", str(out)], prog_name="turbid3d")
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "no cam2 stack" in lines[0] and _no_exception(res)
    assert not out.exists()


def test_auto_t_without_converging_cameras(demo, tmp_path):
    """A calibration whose cameras look parallel has no working distance: t_mode fixed with
    t_mm auto (which is the t at Z_w) is refused by crosscheck and process in one line
    before writing anything; the rig's scaled auto needs no Z_w (its law depends on the
    optics and baselines only) and reports t at the middle of the depth gate; depth mode
    runs, and so does --t-mm (which scaled mode then keeps at every depth, and says so)."""
    import yaml

    cal = yaml.safe_load(demo["cal"].read_text())
    T = cal["devices"]["cam2"]["T_cam1_cam2"]
    for i in range(3):  # the rotation of camera 2 -> identity: parallel optical axes
        for j in range(3):
            T[i][j] = 1.0 if i == j else 0.0
    bad = tmp_path / "parallel.yaml"
    bad.write_text(yaml.safe_dump(cal))
    f = demo["files"]["1.4"]
    for args in (["crosscheck", str(DEMO_RIG), str(f["dir"] / "points.h5"), str(bad),
                  "-o", str(tmp_path / "cc.h5"), "--t-mode", "fixed"],
                 ["process", str(DEMO_RIG), str(f["capture"]), str(bad),
                  "-o", str(tmp_path / "proc"), "--t-mode", "fixed"]):
        res = CliRunner().invoke(cli, ["-q"] + args, prog_name="turbid3d")
        assert res.exit_code == 2, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and "t_mm is auto" in lines[0] and "do not meet" in lines[0]
        assert "give t_mm in mm" in lines[0] and _no_exception(res)
    assert not (tmp_path / "cc.h5").exists() and not (tmp_path / "proc").exists()
    text = run("crosscheck", DEMO_RIG, f["dir"] / "points.h5", bad, "-o", tmp_path / "a.h5")
    assert "auto, scaled" in text and "the middle of the depth gate 1150 mm" in text
    for extra in (["--t-mode", "depth"], ["--t-mm", "7.5"]):
        text = run("crosscheck", DEMO_RIG, f["dir"] / "points.h5", bad, "-o",
                   tmp_path / "ok.h5", *extra)
        assert "Trusted1" in text
    assert "t = 7.50 mm (given in mm" in text and "not scaled (t_mode fixed)" in text


def test_a_t_in_mm_with_t_mode_depth_is_refused_not_dropped(demo, tmp_path, monkeypatch):
    """t(Z) takes no t in mm: `--t-mode depth --t-mm 3` was run as if --t-mm were not
    there (a helper found); now one line, exit 2, nothing written."""
    f = demo["files"]["1.4"]
    res = CliRunner().invoke(cli, ["-q", "crosscheck", str(DEMO_RIG), str(f["dir"] / "points.h5"),
                                   str(demo["cal"]), "-o", str(tmp_path / "cc.h5"),
                                   "--t-mode", "depth", "--t-mm", "3"], prog_name="turbid3d")
    assert res.exit_code == 2 and _no_exception(res), res.output
    (line,) = res.output.strip().splitlines()
    assert "--t-mm 3: t_mode depth takes no t in mm" in line
    assert not (tmp_path / "cc.h5").exists()
    # process says so before it scans (it scanned and triangulated first, a review found)
    from turbid3d_cli.stages import scan

    def no_scan(*args, **kwargs):
        raise AssertionError("scanned")

    monkeypatch.setattr(scan, "run", no_scan)
    res = CliRunner().invoke(cli, ["-q", "process", str(DEMO_RIG), str(f["capture"]),
                                   str(demo["cal"]), "-o", str(tmp_path / "proc"),
                                   "--t-mode", "depth", "--t-mm", "3"], prog_name="turbid3d")
    assert res.exit_code == 2 and _no_exception(res), res.output
    assert "t_mode depth takes no t in mm" in res.output
    assert not (tmp_path / "proc").exists()


def test_scaled_t_follows_its_law_of_each_pairs_depth(demo, tmp_path):
    """The stage's t_mode scaled (the demo rig's): a Close candidate's t is the law
    sqrt((a z^2)^2 + (b z)^2) of `scaled_threshold_law` for this calibration (z its pair's
    mean depth, within t of its own), the reported t_mm is the law at Z_w, where the
    cameras' axes meet; a t in mm scales the same law to hold at Z_w; with Z_w outside the
    depth gate a t in mm stays fixed, and says so, while auto needs no Z_w."""
    import h5py

    from turbid3d_cli.core.crosscheck import (CLOSE, convergence_depth_mm, law_threshold_mm,
                                              scaled_threshold_law)
    from turbid3d_cli.io.calibration import read_calibration

    cal = read_calibration(demo["cal"])
    law = scaled_threshold_law(cal, "cam2", t_sigma=6.0, column_sigma_px=0.05)
    d = demo["files"]["1.4"]["dir"]
    with h5py.File(d / "crosscheck.h5") as f:
        t, z_w = f.attrs["t_mm"], f.attrs["t_ref_mm"]
        assert f.attrs["t_mode"] == "scaled"
        tz = f["cam1/t_mm"][:]
        close = f["cam1/match"][:] == CLOSE
        z = f["cam1/point"][..., 2]
    assert z_w == pytest.approx(convergence_depth_mm(cal))
    assert t == pytest.approx(float(law_threshold_mm(law, z_w)), rel=1e-6)
    assert close.sum() > 10_000
    ratio = tz[close] / law_threshold_mm(law, z[close])
    assert np.abs(ratio - 1).max() < 0.02  # |z_pair - z| < t / 2: ~0.7 % of the depth
    assert np.ptp(tz[close]) > 0.3 * t  # the rods at 0.7 m and the backdrop at 1.1 m
    run("crosscheck", DEMO_RIG, d / "points.h5", demo["cal"], "-o", tmp_path / "mm.h5",
        "--t-mm", "7.5")
    with h5py.File(tmp_path / "mm.h5") as f:
        assert f.attrs["t_mode"] == "scaled" and f.attrs["t_mm"] == pytest.approx(7.5)
        tz = f["cam1/t_mm"][:]
        close = f["cam1/match"][:] == CLOSE
    ratio = tz[close] / (law_threshold_mm(law, z[close]) * 7.5 / t)
    assert np.abs(ratio - 1).max() < 0.02
    rig = tmp_path / "rig.yaml"  # the axes meet at 0.9 m, beyond this gate
    rig.write_text(Path(DEMO_RIG).read_text().replace("depth_max_mm: 2000.0",
                                                      "depth_max_mm: 850.0"))
    text = run("crosscheck", rig, d / "points.h5", demo["cal"], "-o", tmp_path / "cc.h5",
               "--t-mm", "7.5")
    assert "t = 7.50 mm" in text and "not scaled (t_mode fixed)" in text
    assert "outside the depth gate" in text
    with h5py.File(tmp_path / "cc.h5") as f:
        assert f.attrs["t_mode"] == "fixed" and np.isnan(f.attrs["t_ref_mm"])
        tz = f["cam1/t_mm"][:]
    assert np.all(tz[np.isfinite(tz)] == np.float32(7.5))
    text = run("crosscheck", rig, d / "points.h5", demo["cal"], "-o", tmp_path / "auto.h5")
    assert "the middle of the depth gate 575 mm" in text
    with h5py.File(tmp_path / "auto.h5") as f:
        assert f.attrs["t_mode"] == "scaled"
        assert f.attrs["t_mm"] == pytest.approx(float(law_threshold_mm(law, 575.0)), rel=1e-6)


def _cam1_only(demo, folder):
    """A copy of the clear-water capture without camera 2 (bad input for `process`)."""
    desc = _linked_capture(demo, folder)
    del desc["cameras"]["cam2"]
    _write_desc(folder, desc)
    return folder


def _linked_capture(demo, folder, ntu="0"):
    """A new capture folder whose stacks link to a simulated capture's; returns its
    description (not yet written, unless unchanged is wanted: `_write_desc`)."""
    import yaml

    src = demo["files"][ntu]["capture"]
    folder.mkdir(parents=True)
    for cam in ("cam1", "cam2"):
        (folder / f"{cam}.tif").symlink_to(src / f"{cam}.tif")
    desc = yaml.safe_load((src / "capture.yaml").read_text())
    desc.pop("truth", None)
    return desc


def _write_desc(folder, desc):
    import yaml

    (folder / "capture.yaml").write_text(yaml.safe_dump(desc))


def _short_capture(demo, folder):
    """A capture whose camera 2 stack is one frame short (found after camera 1 is
    scanned)."""
    from turbid3d_cli.io.stacks import StackReader, write_stack

    desc = _linked_capture(demo, folder)
    (folder / "cam2.tif").unlink()
    with StackReader(demo["files"]["0"]["capture"] / "cam2.tif") as r:
        frames = [r.frame(i) for i in range(len(r) - 1)]
    write_stack(folder / "cam2.tif", iter(frames), count=len(frames),
                height=frames[0].shape[0], width=frames[0].shape[1])
    _write_desc(folder, desc)


def _no_exception(res):
    """Nothing escaped the command but its exit (CliRunner keeps the exception)."""
    return res.exception is None or isinstance(res.exception, SystemExit)


def test_process_runs_a_batch_and_skips_a_bad_capture(demo, tmp_path):
    """Several captures: each into DIR/<folder name>, the same arrays as one at a time; a
    capture with bad input gets its one line and the others still run (exit 2 at the
    end). One that fails after its folder exists (camera 2's stack is short, found after
    camera 1 is scanned) leaves none of its artifacts: neither new ones nor those of an
    earlier run."""
    from turbid3d_cli.stages.process import OUTPUTS

    good = [demo["files"][n]["capture"] for n in ("0", "1.4")]
    bad = _cam1_only(demo, tmp_path / "broken_scan")
    short = tmp_path / "short_scan"
    _short_capture(demo, short)
    out = tmp_path / "dive"
    (out / "short_scan").mkdir(parents=True)
    (out / "short_scan" / "crosscheck.h5").write_text("an earlier run's result")
    res = CliRunner().invoke(cli, ["-q", "process", str(DEMO_RIG), str(good[0]), str(bad),
                                   str(short), str(good[1]), str(demo["cal"]), "-o", str(out)],
                             prog_name="turbid3d")
    assert res.exit_code == 2, res.output
    err = _errors(res.stderr)
    assert len(err) == 3 and _no_exception(res), res.stderr
    assert "no cam2 stack" in err[0] and str(bad) in err[0]
    assert "short_scan" in err[1] and "frames" in err[1]
    assert err[2].startswith("turbid3d: error: 2 of 4 captures failed")
    assert str(bad) in err[2] and str(short) in err[2]
    assert res.stdout.count("== ") == 2
    assert not (out / "broken_scan").exists()
    assert not any((out / "short_scan" / name).exists() for name in OUTPUTS)
    import csv

    with open(out / "process_summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["ok", "failed", "failed", "ok"]
    assert "no cam2 stack" in rows[1]["error"] and rows[2]["cam1_trusted1"] == ""
    for cap, ntu, row in zip(good, ("0", "1.4"), (rows[0], rows[3])):
        with read_artifact(out / cap.name / "crosscheck.h5", "crosscheck") as a, \
                read_artifact(demo["files"][ntu]["dir"] / "crosscheck.h5", "crosscheck") as b:
            for cam in ("cam1", "cam2"):
                np.testing.assert_array_equal(a[f"{cam}/trust"], b[f"{cam}/trust"])
            assert int(row["cam1_trusted1"]) == int((a["cam1/trust"] == 1).sum())
            assert int(row["cam1_untrusted"]) == int((a["cam1/trust"] >= 2).sum())
        assert row["capture"] == str(cap) and row["output"] == str(out / cap.name)
        assert (out / cap.name / "crosscheck_trusted.ply").is_file()
        with read_artifact(out / cap.name / "peaks.h5", "peaks") as p:
            clipped = int(p["cam1/saturated"].sum())
        assert int(row["cam1_clipped_peaks"]) == clipped
    assert int(rows[0]["cam1_clipped_peaks"]) > 0  # the demo's bright rods in clear water


def test_process_each_and_verbose_batches(demo, tmp_path):
    """--each puts even one capture into DIR/<folder name> (a glob that matched one); with
    -v a failing capture's traceback is shown and the batch goes on."""
    good = demo["files"]["1.4"]["capture"]
    out = tmp_path / "one"
    text = run("process", DEMO_RIG, good, demo["cal"], "-o", out, "--each")
    assert (out / good.name / "crosscheck.h5").is_file() and "1 of 1 captures" in text
    bad = _cam1_only(demo, tmp_path / "broken_scan")
    res = CliRunner().invoke(cli, ["-v", "process", str(DEMO_RIG), str(bad), str(good),
                                   str(demo["cal"]), "-o", str(tmp_path / "v")],
                             prog_name="turbid3d")
    assert "Traceback" in res.stderr and "no cam2 stack" in res.stderr
    assert (tmp_path / "v" / good.name / "crosscheck.h5").is_file()


def test_process_refuses_a_batch_whose_folder_names_clash(demo, tmp_path):
    """Two good captures in folders of one name, or one capture given twice: one line,
    before anything is scanned or written."""
    a = _linked_capture(demo, tmp_path / "a" / "scan")
    _write_desc(tmp_path / "a" / "scan", a)
    b = _linked_capture(demo, tmp_path / "b" / "scan", ntu="1.4")
    _write_desc(tmp_path / "b" / "scan", b)
    out = tmp_path / "out"
    for caps, why in (([tmp_path / "a" / "scan", tmp_path / "b" / "scan"],
                       "folder name 'scan'"),
                      ([tmp_path / "a" / "scan", tmp_path / "a" / "scan"], "given twice")):
        res = CliRunner().invoke(cli, ["-q", "process", str(DEMO_RIG), *map(str, caps),
                                       str(demo["cal"]), "-o", str(out)], prog_name="turbid3d")
        assert res.exit_code == 2 and _no_exception(res)
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and why in lines[0], res.output
        assert not out.exists()


def test_process_says_when_the_calibration_is_missing(demo, tmp_path):
    """The last argument is a capture's capture.yaml (the calibration forgotten)."""
    caps = [demo["files"][n]["capture"] for n in ("0", "1.4")]
    res = CliRunner().invoke(cli, ["-q", "process", str(DEMO_RIG), str(caps[0]),
                                   str(caps[1] / "capture.yaml"), "-o", str(tmp_path / "o")],
                             prog_name="turbid3d")
    assert res.exit_code == 2 and _no_exception(res)
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "not a calibration" in lines[0]
    assert "capture description" in lines[0]


def test_a_truncated_stack_is_one_line(demo, tmp_path):
    """A stack cut short (an interrupted copy): one line that says so, and none of
    tifffile's own complaints about the damaged file unless -v."""
    cap = tmp_path / "cut_scan"
    desc = _linked_capture(demo, cap)
    (cap / "cam2.tif").unlink()
    whole = (demo["files"]["0"]["capture"] / "cam2.tif").read_bytes()
    (cap / "cam2.tif").write_bytes(whole[:len(whole) // 2])
    _write_desc(cap, desc)
    import subprocess
    import sys

    # a real process: logging goes to the real stderr (pytest captures it in-process)
    res = subprocess.run([sys.executable, "-m", "turbid3d_cli.cli.main", "-q", "scan",
                          str(DEMO_RIG), str(cap), "-o", str(tmp_path / "peaks.h5")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2
    lines = _errors(res.stderr)
    assert len(lines) == 1 and "cam2.tif" in lines[0] and "cut short" in lines[0], res.stderr
    assert lines[0].startswith("turbid3d: error: ") and not res.stdout
    assert not (tmp_path / "peaks.h5").exists()


def test_artifacts_of_another_rig_are_one_line(demo, tmp_path):
    """Peaks or points of the demo rig (320 x 240) with the paper rig's calibration
    (1440 x 1080): triangulate and crosscheck each say so, write nothing (triangulate by
    the projector first: the demo's sweep is for its 256 x 200 projector). With the
    cameras' serial numbers in both, triangulate names the other cameras first."""
    from dataclasses import replace

    from turbid3d_cli.config import load_rig
    from turbid3d_cli.core.rig import nominal_calibration
    from turbid3d_cli.io.calibration import write_calibration

    paper = DEMO_RIG.parent / "rig_paper.yaml"
    cal = tmp_path / "paper_cal.yaml"
    nominal = nominal_calibration(load_rig(paper))
    write_calibration(tmp_path / "serials.yaml", nominal)
    write_calibration(cal, replace(nominal, devices={  # (the geometry checks speak)
        k: replace(v, serial="") for k, v in nominal.devices.items()}))
    d = demo["files"]["1.4"]["dir"]
    res = CliRunner().invoke(cli, ["-q", "triangulate", str(paper), str(d / "peaks.h5"),
                                   str(tmp_path / "serials.yaml"), "-o",
                                   str(tmp_path / "t.h5")], prog_name="turbid3d")
    assert res.exit_code == 2 and _no_exception(res), res.output
    (line,) = res.output.strip().splitlines()
    assert "cam1's stack is from camera DEMO-A" in line and "another rig's" in line
    for stage, src in (("triangulate", "peaks.h5"), ("crosscheck", "points.h5")):
        out = tmp_path / f"{stage}.h5"
        res = CliRunner().invoke(cli, ["-q", stage, str(paper), str(d / src), str(cal), "-o",
                                       str(out)], prog_name="turbid3d")
        assert res.exit_code == 2 and _no_exception(res), res.output
        lines = res.output.strip().splitlines()
        says = ("256 x 200 projector, but the projector of" if stage == "triangulate" else
                "(240, 320) but the calibrated camera")
        assert len(lines) == 1 and says in lines[0], lines
        assert str(d / src) in lines[0] and not out.exists()


def test_process_resume_skips_only_what_was_made_from_the_same_inputs(demo, tmp_path):
    """--resume: a capture whose outputs this version made from the same rig, capture and
    calibration files with the same settings is skipped, and its row of the summary is
    the one the run wrote; any change to those (an edited rig, another calibration,
    other options, a changed stack, a missing output) makes it run again."""
    import csv
    import shutil

    import yaml

    from turbid3d_cli.stages import process
    from turbid3d_cli.stages.crosscheck import CrosscheckOptions

    cap = tmp_path / "scan_a"  # a real copy: its stack is changed below
    shutil.copytree(demo["files"]["1.4"]["capture"], cap)
    rig, cal, out = tmp_path / "rig.yaml", demo["cal"], tmp_path / "dive"
    shutil.copy(DEMO_RIG, rig)
    other = _linked_capture(demo, tmp_path / "scan_b", ntu="0")
    _write_desc(tmp_path / "scan_b", other)
    args = ["-q", "process", str(rig), str(cap), str(tmp_path / "scan_b"), str(cal), "-o",
            str(out)]

    def rows():
        with open(out / process.SUMMARY, newline="") as f:
            return list(csv.DictReader(f))

    first = CliRunner().invoke(cli, args, prog_name="turbid3d")
    assert first.exit_code == 0, first.output
    made = rows()
    again = CliRunner().invoke(cli, args + ["--resume"], prog_name="turbid3d")
    assert again.exit_code == 0 and again.stdout.count(": up to date") == 2, again.output
    skipped = rows()
    assert [r["status"] for r in skipped] == ["up to date"] * 2
    for a, b in zip(made, skipped):  # the counts read back equal those the run reported
        assert {k: v for k, v in a.items() if k not in ("status", "seconds")} == \
               {k: v for k, v in b.items() if k not in ("status", "seconds")}
    run_dir = out / cap.name
    assert process.up_to_date(rig, cap, cal, run_dir) is not None
    assert process.up_to_date(rig, cap, cal, run_dir, CrosscheckOptions(t_mm=7.0)) is None
    assert process.up_to_date(rig, cap, cal, run_dir, CrosscheckOptions(fuse=True)) is None
    moved = yaml.safe_load(Path(cal).read_text())  # another calibration (same content
    moved["devices"]["projector"]["intrinsics"][2] += 0.5  # but for half a pixel)
    other_cal = tmp_path / "other_cal.yaml"
    other_cal.write_text(yaml.safe_dump(moved))
    assert process.up_to_date(rig, cap, other_cal, run_dir) is None
    resaved = tmp_path / "cal_copy.yaml"  # the same calibration elsewhere: still done
    shutil.copy(cal, resaved)
    assert process.up_to_date(rig, cap, resaved, run_dir) is not None
    edited = yaml.safe_load(rig.read_text())
    edited["processing"]["triangulate"]["depth_max_mm"] -= 1.0
    rig2 = tmp_path / "rig2.yaml"
    rig2.write_text(yaml.safe_dump(edited))
    assert process.up_to_date(rig2, cap, cal, run_dir) is None
    b_dir = out / "scan_b"  # the clouds and the class map cut short (a copy broken off):
    for name in ("crosscheck_trusted.ply", "crosscheck_classes.ply", "crosscheck_classes.png"):
        whole = (b_dir / name).read_bytes()  # made again, though their names are there
        (b_dir / name).write_bytes(whole[:-1])
        assert process.up_to_date(rig, tmp_path / "scan_b", cal, b_dir) is None, name
        (b_dir / name).write_bytes(whole)
    (run_dir / "crosscheck_classes.png").unlink()
    assert process.up_to_date(rig, cap, cal, run_dir) is None
    assert process.up_to_date(rig, tmp_path / "scan_b", cal, out / "scan_b") is not None
    with open(cap / "cam2.tif", "r+b") as f:  # one sample of camera 2 changed
        f.seek(-1, 2)
        last = f.read(1)
        f.seek(-1, 2)
        f.write(bytes([last[0] ^ 1]))
    assert process.up_to_date(rig, cap, cal, run_dir) is None
    third = CliRunner().invoke(cli, args + ["--resume"], prog_name="turbid3d")
    assert third.exit_code == 0, third.output
    assert [r["status"] for r in rows()] == ["ok", "up to date"]
    assert process.up_to_date(rig, cap, cal, run_dir) is not None


def test_resume_into_a_read_only_folder_tells_without_writing(demo, tmp_path, monkeypatch):
    """--resume of a batch into a folder that cannot be written (a read-only mount of a
    night's results; as root, permissions alone do not make one, so os.access says so):
    every capture up to date -> exit 0 and each says so, with nothing written (no lock,
    no summary); one not up to date -> one line naming it, exit 2 (bad input)."""
    import os
    import shutil

    from turbid3d_cli.stages import process

    a, b, out = tmp_path / "scan_a", tmp_path / "scan_b", tmp_path / "dive"
    _write_desc(a, _linked_capture(demo, a, ntu="1.4"))
    _write_desc(b, _linked_capture(demo, b, ntu="0"))
    args = ["-q", "process", str(DEMO_RIG), str(a), str(b), str(demo["cal"]), "-o", str(out)]
    first = CliRunner().invoke(cli, args, prog_name="turbid3d")
    assert first.exit_code == 0, first.output
    summary = (out / process.SUMMARY).read_bytes()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, *k, **kw: False if (
        Path(p) == out and mode & os.W_OK) else real_access(p, mode, *k, **kw))

    def no_writes(*_a, **_k):
        raise AssertionError("wrote into the read-only folder")

    monkeypatch.setattr(process, "exclusive", no_writes)
    monkeypatch.setattr(process, "write_text", no_writes)
    again = CliRunner().invoke(cli, args + ["--resume"], prog_name="turbid3d")
    assert again.exit_code == 0 and again.stdout.count(": up to date") == 2, again.output
    assert (out / process.SUMMARY).read_bytes() == summary
    shutil.rmtree(out / b.name)  # one capture's outputs gone
    stale = CliRunner().invoke(cli, args + ["--resume"], prog_name="turbid3d")
    assert stale.exit_code == 2 and "Traceback" not in stale.output
    err = stale.stderr.strip().splitlines()
    assert len(err) == 1 and "cannot be written" in err[0] and str(b) in err[0], err
    assert str(a) not in err[0].split("there:")[1]


def test_resume_tells_frames_renamed_into_another_order(demo, tmp_path):
    """A capture of PNG folders: two frames' names swapped is another sweep (the same
    files' checksums in another order), so `process` must run it again; a note added
    beside the frames is not (the folder's frames are the inputs)."""
    import os

    from turbid3d_cli.io.stacks import StackReader, write_folder
    from turbid3d_cli.stages import process

    cap = tmp_path / "cap"
    desc = _linked_capture(demo, cap, ntu="1.4")
    for cam in ("cam1", "cam2"):
        with StackReader(cap / f"{cam}.tif") as r:
            n, h, w = r.shape
            write_folder(cap / cam, iter(r), count=n, height=h, width=w, dtype=r.dtype)
        (cap / f"{cam}.tif").unlink()
        desc["cameras"][cam]["stack"] = cam
    _write_desc(cap, desc)
    out = tmp_path / "out"
    process.run(DEMO_RIG, cap, demo["cal"], out)
    assert process.up_to_date(DEMO_RIG, cap, demo["cal"], out) is not None
    (cap / "cam1" / "notes.txt").write_text("second pass")
    assert process.up_to_date(DEMO_RIG, cap, demo["cal"], out) is not None
    frames = sorted((cap / "cam1").glob("*.png"))
    a, b = frames[40], frames[41]
    os.rename(a, tmp_path / "swap.png")
    os.rename(b, a)
    os.rename(tmp_path / "swap.png", b)
    assert process.up_to_date(DEMO_RIG, cap, demo["cal"], out) is None


def test_a_crosscheck_that_fails_writing_leaves_its_earlier_outputs_alone(demo, tmp_path,
                                                                          monkeypatch):
    """The PLYs and the class map are made beside the HDF5 but written only once it is
    complete: a failure (a full disk) leaves an earlier run's four files as they were."""
    import errno

    from turbid3d_cli.stages import crosscheck

    f = demo["files"]["1.4"]
    out = tmp_path / "cc.h5"
    files = crosscheck.output_files(out)
    for p in files.values():
        p.write_bytes(b"an earlier run")

    def full_disk(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(crosscheck, "_write_camera", full_disk)
    with pytest.raises(OSError):
        crosscheck.run(DEMO_RIG, f["dir"] / "points.h5", demo["cal"], out)
    assert all(p.read_bytes() == b"an earlier run" for p in files.values())
    assert sorted(q.name for q in tmp_path.iterdir()) == sorted(p.name for p in files.values())


def test_a_crosscheck_whose_last_file_fails_leaves_the_earlier_set_whole(demo, tmp_path,
                                                                         monkeypatch):
    """The disk fills while the class map is written, after the HDF5 and both PLYs: none
    of the four is replaced (no new HDF5 beside old PLYs), and no temporary is left."""
    import errno

    from turbid3d_cli.io import atomic
    from turbid3d_cli.stages import crosscheck

    f = demo["files"]["1.4"]
    out = tmp_path / "cc.h5"
    files = crosscheck.output_files(out)
    for p in files.values():
        p.write_bytes(b"an earlier run")
    real = atomic._write_parts

    def full_at_the_png(path, data, *final):
        if ".cc_classes.png." in str(path):
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, data, *final)

    monkeypatch.setattr(atomic, "_write_parts", full_at_the_png)
    with pytest.raises(OSError):
        crosscheck.run(DEMO_RIG, f["dir"] / "points.h5", demo["cal"], out)
    assert all(p.read_bytes() == b"an earlier run" for p in files.values())
    assert sorted(q.name for q in tmp_path.iterdir()) == sorted(p.name for p in files.values())
    monkeypatch.setattr(atomic, "_write_parts", real)
    files["trusted_ply"].unlink()  # a folder where a PLY goes: refused before any rename
    (files["trusted_ply"] / "x").mkdir(parents=True)
    with pytest.raises(IsADirectoryError, match="is a folder") as err:
        crosscheck.run(DEMO_RIG, f["dir"] / "points.h5", demo["cal"], out)
    assert err.value.filename == str(files["trusted_ply"])
    assert all(p.read_bytes() == b"an earlier run" for k, p in files.items()
               if k != "trusted_ply")
    assert sorted(q.name for q in tmp_path.iterdir()) == sorted(p.name for p in files.values())
    (files["trusted_ply"] / "x").rmdir()
    files["trusted_ply"].rmdir()
    crosscheck.run(DEMO_RIG, f["dir"] / "points.h5", demo["cal"], out)  # with room: all new
    assert all(p.is_file() and p.read_bytes() != b"an earlier run" for p in files.values())


def test_an_evaluate_that_fails_writing_leaves_no_half_set(demo, tmp_path, monkeypatch):
    """A full disk half-way through evaluate's files (the third figure): an earlier run's
    outputs stay as they were, none of this run's appears, no temporary is left."""
    import errno

    from turbid3d_cli.io import atomic
    from turbid3d_cli.stages import evaluate

    runs = [demo["files"][n]["dir"] / "crosscheck.h5" for n in ("0", "1.4")]
    out = tmp_path / "eval"
    evaluate.run(DEMO_RIG, runs, out)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert len([p for p in before if p.suffix == ".png"]) >= 3
    real, pngs = atomic._write_parts, []

    def full_at_the_third_png(path, data, *final):
        if str(path).endswith(".tmp") and ".png." in Path(path).name:
            pngs.append(path)
            if len(pngs) == 3:
                raise OSError(errno.ENOSPC, "No space left on device")
        real(path, data, *final)

    monkeypatch.setattr(atomic, "_write_parts", full_at_the_third_png)
    with pytest.raises(OSError):
        evaluate.run(DEMO_RIG, runs[:1], out)  # other metrics, other table
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert len(pngs) == 3
    pngs.clear()  # into a folder that does not exist yet: none is left behind
    with pytest.raises(OSError):
        evaluate.run(DEMO_RIG, runs[:1], tmp_path / "new" / "eval")
    assert not (tmp_path / "new").exists()


def test_evaluate_again_with_fewer_labels_leaves_no_stale_figures(demo, tmp_path):
    """A second evaluate into the same folder with other inputs: the first run's
    per-label figures go (they would look current); a file of the user's stays."""
    from turbid3d_cli.stages import evaluate

    out = tmp_path / "eval"
    runs = [demo["files"][n]["dir"] / "crosscheck.h5" for n in ("0", "1.4")]
    evaluate.run(DEMO_RIG, runs, out)
    first = sorted(p.name for p in (out / "figures").iterdir())
    assert any("1.4" in n for n in first)
    (out / "figures" / "notes.txt").write_text("mine")
    evaluate.run(DEMO_RIG, runs[:1], out)
    second = sorted(p.name for p in (out / "figures").iterdir())
    assert not any("1.4" in n for n in second) and "notes.txt" in second
    assert "roc.png" in second and any(n.startswith("classes_") for n in second)


def test_process_into_new_nested_folders_leaves_none_on_failure(demo, tmp_path):
    """-o a/b, neither there: a capture that fails after they are made (camera 2's stack
    is short) leaves neither."""
    from turbid3d_cli.stages import process

    short = tmp_path / "short_scan"
    _short_capture(demo, short)
    with pytest.raises(Exception, match="frames"):
        process.run(DEMO_RIG, short, demo["cal"], tmp_path / "a" / "b")
    assert not (tmp_path / "a").exists()


def test_a_batch_makes_the_calibrations_rays_and_gate_once(demo, tmp_path, monkeypatch):
    """Over a dive, what follows from the calibration alone (each camera's rays, the depth
    gate's frame windows) is made once, and the results are those of single runs."""
    from turbid3d_cli.stages import process, scan, triangulate

    calls = {"rays": 0, "gate": 0}

    def counted(name, f):
        def wrapper(*a, **k):
            calls[name] += 1
            return f(*a, **k)
        return wrapper

    monkeypatch.setattr(triangulate, "camera_rays", counted("rays", triangulate.camera_rays))
    monkeypatch.setattr(scan, "gate_windows", counted("gate", scan.gate_windows))
    caps = [demo["files"][n]["capture"] for n in ("0", "1.4")]
    failed = process.run_batch(DEMO_RIG, caps, demo["cal"], tmp_path / "dive")
    assert failed == [] and calls == {"rays": 2, "gate": 2}
    for cap, ntu in zip(caps, ("0", "1.4")):
        with read_artifact(tmp_path / "dive" / cap.name / "crosscheck.h5", "crosscheck") as a, \
                read_artifact(demo["files"][ntu]["dir"] / "crosscheck.h5", "crosscheck") as b:
            for cam in ("cam1", "cam2"):
                np.testing.assert_array_equal(a[f"{cam}/trust"], b[f"{cam}/trust"])
                np.testing.assert_array_equal(a[f"{cam}/chosen_point"], b[f"{cam}/chosen_point"])


def _errors(stderr):
    """stderr's lines but the warnings (the demo scene's bright rods clip a few % of the
    peaks, and scan says so)."""
    return [ln for ln in stderr.strip().splitlines() if not ln.startswith("turbid3d: warning:")]


def test_a_sigterm_stops_process_cleanly(demo, tmp_path):
    """`kill` (SIGTERM, as a job scheduler or `timeout` sends it) while `process` writes:
    exit status 143 with one line that says so, and neither a temporary file nor the
    folder it made is left (before, the half-written peaks.h5 stayed beside its path)."""
    import signal
    import subprocess
    import sys
    import time

    cap = demo["files"]["1.4"]["capture"]
    for attempt in range(5):  # the signal must come while a temporary exists
        out = tmp_path / f"try{attempt}" / "out"
        proc = subprocess.Popen(
            [sys.executable, "-m", "turbid3d_cli.cli.main", "-q", "process", str(DEMO_RIG),
             str(cap), str(demo["cal"]), "-o", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if out.is_dir() and any(p.name.startswith(".") for p in out.iterdir()):
                proc.send_signal(signal.SIGTERM)
                break
            time.sleep(0.002)
        stdout, stderr = proc.communicate(timeout=120)
        if proc.returncode == 0:
            continue  # it finished before a temporary was seen: try again
        assert proc.returncode == 128 + signal.SIGTERM, stderr
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and "SIGTERM" in lines[0], stderr
        assert not (tmp_path / f"try{attempt}").exists()  # no temporary, no folder
        return
    pytest.fail("never caught `process` while it was writing")


@pytest.mark.parametrize("ply", ["peaks", "calibration", "output"])
def test_triangulate_refuses_a_ply_path_that_is_an_input_or_its_hdf5(demo, tmp_path, ply):
    """`--ply` onto the peaks, the calibration or `-o` itself: one line, exit 2, and the
    file there is left as it was (the PLY used to replace it, exit 0)."""
    import shutil

    d = demo["files"]["0"]["dir"]
    peaks = tmp_path / "peaks.h5"
    cal = tmp_path / "calibration.yaml"
    shutil.copy(d / "peaks.h5", peaks)
    shutil.copy(demo["cal"], cal)
    out = tmp_path / "points.h5"
    out.write_bytes(b"an earlier run")
    target = {"peaks": peaks, "calibration": cal, "output": out}[ply]
    before = target.read_bytes()
    res = CliRunner().invoke(cli, ["-q", "triangulate", str(DEMO_RIG), str(peaks), str(cal),
                                   "-o", str(out), "--ply", str(target)])
    assert res.exit_code == 2, res.output
    assert len(res.output.strip().splitlines()) == 1
    assert ("is an input" if ply != "output" else "two outputs") in res.output
    assert target.read_bytes() == before and out.read_bytes() == b"an earlier run"


def test_triangulate_writes_its_hdf5_and_ply_together(demo, tmp_path, monkeypatch):
    """With --ply, a failure while the PLY is written leaves neither new file (the HDF5
    was already in place before)."""
    from turbid3d_cli.stages import triangulate

    d = demo["files"]["0"]["dir"]

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(triangulate, "encode_ply", broken)
    out, ply = tmp_path / "points.h5", tmp_path / "points.ply"
    with pytest.raises(OSError):
        triangulate.run(DEMO_RIG, d / "peaks.h5", demo["cal"], out, ply=ply)
    assert sorted(tmp_path.iterdir()) == []


@pytest.mark.parametrize("stop", ["ctrl-c", "sigterm", "no hard links", "swallowed"])
def test_a_stopped_process_puts_the_earlier_set_back(demo, tmp_path, monkeypatch, stop):
    """Stopped after scan and triangulate replaced peaks.h5 and points.h5 (Ctrl-C, or
    the SIGTERM the command turns into `Terminated`): the earlier run's complete set is
    back, byte for byte (it used to be deleted); the command says so in one line with
    exit status 128 + the signal. "swallowed": a Ctrl-C that a library caught inside a
    callback and turned into an error of its own (as h5py can: "TypeError: Operation not
    defined for data type class") is still the stop, not a bug that deletes the set."""
    import os
    import shutil
    import signal

    from turbid3d_cli import errors
    from turbid3d_cli.errors import Terminated
    from turbid3d_cli.stages import crosscheck, process

    monkeypatch.setitem(errors._stop, "signum", None)  # and put back after the test

    cap = demo["files"]["1.4"]["capture"]
    out = tmp_path / "out"
    process.run(DEMO_RIG, cap, demo["cal"], out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert sorted(before) == sorted(process.OUTPUTS)
    inode = (out / "points.h5").stat().st_ino
    exc = Terminated(15) if stop == "sigterm" else KeyboardInterrupt()

    def stopped(*a, **k):
        assert (out / "points.h5").stat().st_ino != inode  # replaced by now
        if stop == "swallowed":
            errors.note_stop(signal.SIGINT)  # what the command's SIGINT handler does
            raise TypeError("Operation not defined for data type class")
        raise exc

    monkeypatch.setattr(crosscheck, "run", stopped)
    if stop == "no hard links":
        def no_links(src, dst):
            raise OSError(1, "Operation not permitted")
        monkeypatch.setattr(os, "link", no_links)
    res = CliRunner().invoke(cli, ["-q", "process", str(DEMO_RIG), str(cap), str(demo["cal"]),
                                   "-o", str(out)], prog_name="turbid3d")
    assert res.exit_code == (143 if stop == "sigterm" else 130), res.output
    (line,) = res.stderr.splitlines()
    assert "stopped by SIG" in line and "internal error" not in line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing else there
    shutil.rmtree(out)


def test_a_ctrl_c_swallowed_inside_a_library_is_reported_as_the_stop(demo, tmp_path):
    """The console command's own SIGINT handler notes the stop before it raises
    KeyboardInterrupt: a library that catches it in a callback and fails with an error of
    its own (a stand-in for h5py's) leaves the command reporting the Ctrl-C, exit 130,
    in one line, not an internal error."""
    import subprocess
    import sys

    d = demo["files"]["0"]["dir"]
    script = (
        "import signal, sys\n"
        "from turbid3d_cli.stages import crosscheck\n"
        "def swallowing(*a, **k):\n"
        "    try:\n"
        "        signal.raise_signal(signal.SIGINT)\n"
        "    except KeyboardInterrupt:\n"
        "        pass\n"
        "    raise TypeError('Operation not defined for data type class')\n"
        "crosscheck.run = swallowing\n"
        "from turbid3d_cli.cli.main import main\n"
        "sys.argv = ['turbid3d'] + sys.argv[1:]\n"
        "main()\n")
    res = subprocess.run([sys.executable, "-c", script, "-q", "crosscheck", str(DEMO_RIG),
                          str(d / "points.h5"), str(demo["cal"]), "-o",
                          str(tmp_path / "cc.h5")], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 130, res.stderr
    (line,) = res.stderr.splitlines()
    assert "stopped by SIGINT (Ctrl-C)" in line and "TypeError" not in line
    assert list(tmp_path.iterdir()) == []


def test_a_command_that_finishes_despite_a_swallowed_stop_says_it_arrived(demo, tmp_path):
    """A library that swallows the Ctrl-C and lets the command finish: the outputs are
    complete and stay, but the exit status is the stop's (130), with one line saying so,
    so that a script or scheduler that sent it is not told "done" (it was 0)."""
    import subprocess
    import sys

    d = demo["files"]["0"]["dir"]
    script = (
        "import signal, sys\n"
        "from turbid3d_cli.stages import crosscheck\n"
        "finish = crosscheck.run\n"
        "def swallowing(*a, **k):\n"
        "    try:\n"
        "        signal.raise_signal(signal.SIGINT)\n"
        "    except KeyboardInterrupt:\n"
        "        pass\n"
        "    return finish(*a, **k)\n"
        "crosscheck.run = swallowing\n"
        "from turbid3d_cli.cli.main import main\n"
        "sys.argv = ['turbid3d'] + sys.argv[1:]\n"
        "main()\n")
    out = tmp_path / "cc.h5"
    res = subprocess.run([sys.executable, "-c", script, "-q", "crosscheck", str(DEMO_RIG),
                          str(d / "points.h5"), str(demo["cal"]), "-o", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 130, res.stderr
    (line,) = res.stderr.splitlines()
    assert "SIGINT (Ctrl-C) arrived, but the command had finished" in line
    with read_artifact(out, "crosscheck") as f, \
            read_artifact(d / "crosscheck.h5", "crosscheck") as plain:  # complete
        assert np.array_equal(f["cam1/trust"], plain["cam1/trust"])


def test_swallowed_stops_in_resume_and_batches_stop_the_batch(demo, tmp_path, monkeypatch):
    """A stop noted (the command's handler) but swallowed by a library: in --resume's
    check of an earlier set it is the stop, not "not up to date, make it again"; after a
    capture that finished despite it, the batch stops before the next capture, whose row
    says "not started"."""
    import csv
    import signal

    from turbid3d_cli import errors
    from turbid3d_cli.stages import process

    monkeypatch.setitem(errors._stop, "signum", None)
    cap = demo["files"]["1.4"]["capture"]
    out = tmp_path / "out"
    process.run(DEMO_RIG, cap, demo["cal"], out)
    assert process.up_to_date(DEMO_RIG, cap, demo["cal"], out) is not None
    real = process.read_artifact

    def swallowing(*a, **k):
        errors.note_stop(signal.SIGINT)
        raise TypeError("Operation not defined for data type class")

    monkeypatch.setattr(process, "read_artifact", swallowing)
    with pytest.raises(KeyboardInterrupt):
        process.up_to_date(DEMO_RIG, cap, demo["cal"], out)
    monkeypatch.setattr(process, "read_artifact", real)
    errors.clear_stop()
    done = []

    def finishing(rig, capture, cal, o, *a, **k):  # finishes, a stop noted on the way
        done.append(capture)
        errors.note_stop(signal.SIGTERM)
        return {"seconds": {}}

    monkeypatch.setattr(process, "run", finishing)
    monkeypatch.setattr(process, "_summary_row", lambda c, o, s, e, status=None: {
        "capture": str(c), "status": status or "ok"})
    caps = [demo["files"][n]["capture"] for n in ("0", "1.4")]
    with pytest.raises(errors.Terminated):
        process.run_batch(DEMO_RIG, caps, demo["cal"], tmp_path / "dive")
    assert done == [caps[0]]
    with open(tmp_path / "dive" / process.SUMMARY, newline="") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["ok", "not started"]


@pytest.mark.parametrize("links", ["hard links", "no hard links", "fails part-way"])
def test_a_stop_held_while_the_earlier_set_is_put_aside_puts_it_back(demo, tmp_path,
                                                                   monkeypatch, links):
    """A Ctrl-C that arrives while an earlier run's outputs are being put aside is held
    until they all are, then raised: the outputs stay as they were and no hidden
    `.<name>.earlier-<pid>` file is left behind (they were, before). Where the file
    system has no hard links the outputs were moved aside, and are moved back. If putting
    aside fails part-way (the disk says no after the first file), what was put aside goes
    back, and the held Ctrl-C still comes out."""
    import os
    import signal

    from turbid3d_cli.stages import process

    cap = demo["files"]["1.4"]["capture"]
    out = tmp_path / "out"
    process.run(DEMO_RIG, cap, demo["cal"], out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real = process._set_aside

    def interrupted(o):
        signal.raise_signal(signal.SIGINT)  # held by signals_held
        return real(o)

    monkeypatch.setattr(process, "_set_aside", interrupted)
    if links != "hard links":
        def no_links(src, dst):
            raise OSError(1, "Operation not permitted")
        monkeypatch.setattr(os, "link", no_links)
    if links == "fails part-way":
        moves, replace = [], os.replace

        def second_move_fails(src, dst):
            if ".earlier-" in str(dst):
                moves.append(dst)
                if len(moves) == 2:
                    raise PermissionError(13, "Permission denied")
            replace(src, dst)
        monkeypatch.setattr(os, "replace", second_move_fails)
    with pytest.raises(KeyboardInterrupt):
        process.run(DEMO_RIG, cap, demo["cal"], out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_crosscheck_warns_when_the_points_were_triangulated_with_another_calibration(
        demo, tmp_path):
    """The cross-check's calibration must be the one the points were made with: one with
    camera 2 moved by 0.5 mm gets a warning; the same one, or a copy that differs only in
    a comment, its layout and what the points do not depend on (the water's temperature,
    a zero's sign; another checksum, the same geometry), none."""
    d = demo["files"]["0"]["dir"]
    data = yaml.safe_load(demo["cal"].read_text())
    data["water"]["temperature_c"] += 1.0
    data["devices"]["cam1"]["T_cam1_cam1"][0][1] = -0.0
    edited = tmp_path / "edited.yaml"
    edited.write_text("# checked by hand\n" + yaml.safe_dump(data, default_flow_style=True))
    data["devices"]["cam2"]["T_cam1_cam2"][0][3] += 0.5
    moved = tmp_path / "moved.yaml"
    moved.write_text(yaml.safe_dump(data))
    for name, path, warned in (("same", demo["cal"], False), ("edited", edited, False),
                               ("moved", moved, True)):
        res = CliRunner().invoke(cli, ["crosscheck", str(DEMO_RIG), str(d / "points.h5"),
                                       str(path), "-o", str(tmp_path / f"{name}.h5")])
        assert res.exit_code == 0, res.output
        assert ("triangulated with another calibration" in res.stderr) == warned, res.stderr


def test_scan_warns_of_a_rig_of_another_resolution(demo, tmp_path):
    """The paper rig (1440 x 1080) on the demo's 320 x 240 capture: a warning naming both
    sizes and the rig's key (it scanned with the paper rig's optics without a word); not
    an error, as a camera read out in a region of interest keeps its optics."""
    from conftest import PAPER_RIG

    cap = demo["files"]["0"]["capture"]
    res = CliRunner().invoke(cli, ["-q", "scan", str(PAPER_RIG), str(cap), "-o",
                                   str(tmp_path / "peaks.h5")])
    assert res.exit_code == 0, res.output
    warned = [w for w in res.stderr.splitlines() if "cameras.cam1.resolution" in w]
    assert len(warned) == 1 and "320 x 240" in warned[0] and "1440 x 1080" in warned[0]
    res = CliRunner().invoke(cli, ["-q", "scan", str(DEMO_RIG), str(cap), "-o",
                                   str(tmp_path / "peaks2.h5")])
    assert res.exit_code == 0 and "resolution" not in res.stderr, res.stderr


@pytest.mark.parametrize("stop", ["full disk", "ctrl-c"])
def test_a_batch_stopped_by_the_machine_or_the_user_says_where_in_its_summary(
        demo, tmp_path, monkeypatch, stop):
    """The second of three captures hits a full disk (or Ctrl-C): the batch stops there,
    and process_summary.csv has a row for each capture: ok, failed (with the error) or
    stopped, not started (it listed the first one only)."""
    import csv
    import shutil

    from turbid3d_cli.stages import process

    caps = [demo["files"][n]["capture"] for n in ("0", "1.4")]
    caps.append(tmp_path / "scan_other")  # a third, under another folder name
    shutil.copytree(caps[0], caps[2])
    real = process.run
    calls = []

    def second_fails(*a, **k):
        calls.append(a[1])
        if len(calls) == 2:
            raise (OSError(28, "No space left on device", str(tmp_path / "x.h5"))
                   if stop == "full disk" else KeyboardInterrupt())
        return real(*a, **k)

    monkeypatch.setattr(process, "run", second_fails)
    with pytest.raises(OSError if stop == "full disk" else KeyboardInterrupt):
        process.run_batch(DEMO_RIG, caps, demo["cal"], tmp_path / "dive")
    with open(tmp_path / "dive" / process.SUMMARY, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["capture"] for r in rows] == [str(c) for c in caps]
    assert [r["status"] for r in rows] == ["ok", "failed" if stop == "full disk" else "stopped",
                                           "not started"]
    assert ("No space left" in rows[1]["error"]) == (stop == "full disk")


def test_a_capture_given_by_a_symlink_keeps_its_own_name(tmp_path, monkeypatch):
    """dive3/scan_0001 -> sim/scan_ntu0.3 goes to DIR/scan_0001 (it went under the
    target's name); `.` is the folder's own name."""
    import os

    from turbid3d_cli.stages.process import output_dirs

    (tmp_path / "sim" / "scan_ntu0.3").mkdir(parents=True)
    (tmp_path / "dive3").mkdir()
    os.symlink(tmp_path / "sim" / "scan_ntu0.3", tmp_path / "dive3" / "scan_0001")
    out = tmp_path / "out"
    assert output_dirs([tmp_path / "dive3" / "scan_0001"], out, each=True) == [
        out / "scan_0001"]
    monkeypatch.chdir(tmp_path / "sim" / "scan_ntu0.3")
    assert output_dirs(["."], out, each=True) == [out / "scan_ntu0.3"]


@pytest.mark.parametrize("each", [False, True])
def test_process_refuses_a_folder_another_turbid3d_is_writing_into(demo, tmp_path, each):
    """A second `process` into the folder a first one is writing into (a second terminal,
    a second make): one line naming the first one's process id, exit 2, nothing written
    (two such runs left a capture's peaks from one and its points from the other). Once
    a run is done, its lock file is gone."""
    import os

    from turbid3d_cli.io.atomic import LOCK_NAME, exclusive

    cap = demo["files"]["1.4"]["capture"]
    out = tmp_path / "out"
    out.mkdir()
    args = ["-q", "process", str(DEMO_RIG), str(cap), str(demo["cal"]), "-o", str(out)]
    args += ["--each"] if each else []
    with exclusive(out):  # "the other run"
        res = CliRunner().invoke(cli, args, prog_name="turbid3d")
        assert (out / LOCK_NAME).read_text() == str(os.getpid())
    assert res.exit_code == 2, res.output
    (line,) = res.stderr.splitlines()
    assert f"another turbid3d (process {os.getpid()}) is writing into it" in line
    assert sorted(p.name for p in out.iterdir()) == []
    res = CliRunner().invoke(cli, args, prog_name="turbid3d")
    assert res.exit_code == 0, res.output
    assert not list(out.rglob(LOCK_NAME))


def test_evaluate_says_when_an_input_was_cross_checked_with_another_t(demo, tmp_path):
    """Wrong depth is judged at the rig's t for every input (one yardstick); an input
    cross-checked with --t-mm 5 is named with both values (it was silent)."""
    d = demo["files"]["1.4"]["dir"]
    run("crosscheck", DEMO_RIG, d / "points.h5", demo["cal"], "-o", tmp_path / "t5.h5",
        "--t-mm", "5")
    res = CliRunner().invoke(cli, ["evaluate", str(DEMO_RIG), str(tmp_path / "t5.h5"),
                                   str(d / "crosscheck.h5"), "-o", str(tmp_path / "ev"),
                                   "--label", f"{tmp_path / 't5.h5'}=t 5 mm"])
    assert res.exit_code == 0, res.output
    notes = [line for line in res.stderr.splitlines() if "cross-checked with t =" in line]
    assert len(notes) == 1 and "t5.h5" in notes[0] and "t = 5.00 mm" in notes[0], res.stderr
    # no --reference: why there is no 'detectable' table is said, once for both inputs
    assert sum("needs --reference" in line for line in res.stderr.splitlines()) == 1


def _process_warnings(demo, calibration, out, marker):
    """The lines of stderr holding `marker` of `process` on the NTU 1.4 capture."""
    cap = demo["files"]["1.4"]["capture"]
    res = CliRunner().invoke(cli, ["-q", "process", str(DEMO_RIG), str(cap), str(calibration),
                                   "-o", str(out)])
    assert res.exit_code == 0, res.output
    return [w for w in res.stderr.splitlines() if marker in w]


def test_a_poor_calibration_is_warned_about_once_by_the_pipeline(demo, tmp_path):
    """A calibration `calibrate` judged POOR (a review: used by process without a word):
    process warns once, naming its first problem; a GOOD one is used silently."""
    from turbid3d_cli.io.calibration import read_calibration, write_calibration

    cal = read_calibration(demo["cal"])
    poor, good = tmp_path / "poor.yaml", tmp_path / "good.yaml"
    write_calibration(poor, cal.with_quality({"verdict": "poor", "problems": [
        "only 3 poses used: 10-20 varied poses constrain distortion and extrinsics much "
        "better"]}))
    write_calibration(good, cal.with_quality({"verdict": "good", "problems": []}))
    for path, warned in ((poor, 1), (good, 0)):
        lines = _process_warnings(demo, path, tmp_path / path.stem, "judged this calibration")
        assert len(lines) == warned, lines
        if warned:
            assert "POOR (only 3 poses used" in lines[0] and str(poor) in lines[0]


def test_a_calibration_that_does_not_fit_the_rig_is_warned_about_once(demo, tmp_path):
    """The demo's own calibration is used in silence; one whose cam2 sits 20 % farther
    from cam1 than the rig places it (another rig's file) is named once by process, whose
    scan, triangulate and crosscheck all take it."""
    from turbid3d_cli.io.calibration import read_calibration, write_calibration
    from turbid3d_cli.models import Calibration

    cal = read_calibration(demo["cal"])
    cam2 = cal["cam2"]
    T = cam2.T_cam1_dev.copy()
    T[:3, 3] *= 1.2
    other = tmp_path / "other.yaml"
    write_calibration(other, Calibration(devices={**cal.devices, "cam2": type(cam2)(
        cam2.name, cam2.width, cam2.height, cam2.K, cam2.dist, T, kind=cam2.kind)},
        water=cal.water))
    for path, warned in ((demo["cal"], 0), (other, 1)):
        lines = _process_warnings(demo, path, tmp_path / path.stem, "does not fit the rig")
        assert len(lines) == warned, lines
        if warned:
            assert str(other) in lines[0] and "cam2 is" in lines[0] and "(+20 %)" in lines[0]


def test_a_run_killed_outright_leaves_its_earlier_set_to_the_next(tmp_path):
    """A process killed by SIGKILL (or a power cut) while the earlier set was aside: the
    next run puts back what was only aside (no hard links) and removes the links of what
    is still in place (they held ~84 MB of old artifacts each time, hidden)."""
    import os

    from turbid3d_cli.stages.process import _set_aside

    out = tmp_path / "out"
    out.mkdir()
    (out / "peaks.h5").write_text("the earlier peaks")
    (out / ".peaks.h5.earlier-999999").write_text("older peaks, linked aside")
    (out / ".points.h5.earlier-999999").write_text("the earlier points, moved aside")
    kept = _set_aside(out)
    assert (out / "points.h5").read_text() == "the earlier points, moved aside"
    assert (out / "peaks.h5").read_text() == "the earlier peaks"
    assert sorted(p.name for p in out.iterdir() if not p.name.endswith(f"-{os.getpid()}")) \
        == ["peaks.h5", "points.h5"]
    assert set(kept) == {out / "peaks.h5", out / "points.h5"}


def test_evaluate_reports_a_calibration_scale_error_under_the_tolerance(demo, tmp_path):
    """Every translation of the calibration 1 % long (a board square given 1 % too large)
    is a similar rig: every point moves 1 % away from camera 1 (9 mm at 0.9 m, under the
    wrong-depth tolerance, and both cameras agree, so the cross-check keeps them), and the
    range scale error reads +1 %; with the true calibration it reads ~0."""
    data = yaml.safe_load(demo["cal"].read_text())
    for name, dev in data["devices"].items():
        for row in dev[f"T_cam1_{name}"][:3]:
            row[3] *= 1.01
    cal = tmp_path / "calibration_long.yaml"
    cal.write_text(yaml.safe_dump(data))
    d = demo["files"]["0"]["dir"]
    run("triangulate", DEMO_RIG, d / "peaks.h5", cal, "-o", tmp_path / "points.h5")
    run("crosscheck", DEMO_RIG, tmp_path / "points.h5", cal, "-o", tmp_path / "cc.h5")
    run("evaluate", DEMO_RIG, tmp_path / "cc.h5", "-o", tmp_path / "eval", "--reference",
        demo["files"]["0"]["dir"] / "crosscheck.h5")
    long = json.loads((tmp_path / "eval" / "metrics.json").read_text())["ntu"][0]
    for method in ("baseline", "cross-check"):
        got = long["labels"]["truth"]["methods"][method]["range_scale_error"]
        assert got == pytest.approx(0.01, abs=5e-4), method
        true = _entry(demo, "0")["labels"]["truth"]["methods"][method]["range_scale_error"]
        assert abs(true) < 5e-4, method
        # the reference was made with the true calibration, but it cannot tell which of
        # two calibrations is right: against it the figure is not given
        assert math.isnan(long["labels"]["reference"]["methods"][method]["range_scale_error"])
    for plane in ("grey_plane", "backdrop"):  # 1 % farther: 9-10 mm behind the true plane
        off = long["planes"][plane]["cross-check"]["offset_mm"]
        assert 7 < off < 12, (plane, off)
    assert "range scale error against truth" in demo["table"]


def test_surfaces_beyond_the_rigs_depth_gate_are_excluded_not_missed(demo, tmp_path):
    """With a gate that ends before the backdrop (~0.9-1 m), no method can report the
    backdrop: it is excluded from the positives, as a projector shadow is, and the
    baseline's clear-water FNR stays ~0 instead of reading the backdrop's share as lost."""
    from turbid3d_cli.stages import evaluate

    cfg = yaml.safe_load(DEMO_RIG.read_text())
    cfg["processing"]["triangulate"]["depth_max_mm"] = 850.0
    short = tmp_path / "rig_short_gate.yaml"
    short.write_text(yaml.safe_dump(cfg))
    runs = [demo["files"]["0"]["dir"] / "crosscheck.h5"]
    res = {}
    for name, rig in (("full", DEMO_RIG), ("short", short)):
        evaluate.run(rig, runs, tmp_path / name)
        entry = json.loads((tmp_path / name / "metrics.json").read_text())["ntu"][0]
        res[name] = entry["labels"]["truth"]
    full, cut = res["full"], res["short"]
    assert cut["positives"] < 0.8 * full["positives"]  # the backdrop left the positives
    assert cut["excluded"] > full["excluded"]
    assert full["methods"]["baseline"]["FNR"] < 0.01
    assert cut["methods"]["baseline"]["FNR"] < 0.01


def test_peaks_nearly_all_outside_the_depth_gate_are_warned_about(demo, tmp_path):
    """A gate that misses the scene (1.4-2.5 m for a scene at 0.6-1 m) leaves every pixel
    Trusted0 with exit 0; the one warning names the gate, per camera. The rig's own gate
    gives none."""
    from turbid3d_cli.stages import triangulate
    from turbid3d_cli.stages.common import Reporter

    cfg = yaml.safe_load(DEMO_RIG.read_text())
    cfg["processing"]["triangulate"].update(depth_min_mm=1400.0, depth_max_mm=2500.0)
    far = tmp_path / "rig_far_gate.yaml"
    far.write_text(yaml.safe_dump(cfg))
    peaks = demo["files"]["1.4"]["dir"] / "peaks.h5"
    peaks_ungated = tmp_path / "peaks.h5"  # the demo's were scanned inside the rig's gate
    run("scan", DEMO_RIG, demo["files"]["1.4"]["capture"], "-o", peaks_ungated)
    for rig, source, warned in ((far, peaks_ungated, True), (DEMO_RIG, peaks, False)):
        rep = Reporter(quiet=True, stream=io.StringIO())
        triangulate.run(rig, source, demo["cal"], tmp_path / "points.h5", reporter=rep)
        lines = [x for x in rep.stream.getvalue().splitlines() if "outside the depth gate" in x]
        if warned:
            assert len(lines) == 2 and all("1400-2500 mm" in x and "depth_max_mm" in x
                                           for x in lines)
        else:
            assert lines == []


def test_a_sweep_made_for_another_projector_size_is_refused(demo, tmp_path):
    """The sweep's columns are the calibrated projector's pixels: a capture whose sequence
    is for another projector (another rig, another projector mode) would triangulate to
    wrong depths. scan -c and triangulate refuse it in one line, naming both sizes."""
    import shutil

    from turbid3d_cli.errors import InputError
    from turbid3d_cli.stages import scan, triangulate

    cap = tmp_path / "capture"
    shutil.copytree(demo["files"]["1.4"]["capture"], cap)
    data = yaml.safe_load((cap / "capture.yaml").read_text())
    data["sequence"]["projector"] = [912, 1140]
    (cap / "capture.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(InputError, match=r"912 x 1140 projector.* is 256 x 200"):
        scan.run(DEMO_RIG, cap, tmp_path / "gated.h5", calibration=demo["cal"])
    scan.run(DEMO_RIG, cap, tmp_path / "peaks.h5")  # no calibration: nothing to compare
    with pytest.raises(InputError, match=r"912 x 1140 projector.* is 256 x 200"):
        triangulate.run(DEMO_RIG, tmp_path / "peaks.h5", demo["cal"], tmp_path / "points.h5")
    assert not (tmp_path / "gated.h5").exists() and not (tmp_path / "points.h5").exists()


def test_evaluate_warns_when_the_rig_is_not_the_inputs(demo, tmp_path):
    """Another rig's config (1440 x 1080 for 320 x 240 artifacts) would judge wrong depths
    and the gate by its own settings: one warning per input; the inputs' own rig none."""
    from turbid3d_cli.stages import evaluate
    from turbid3d_cli.stages.common import Reporter

    paper = DEMO_RIG.parent / "rig_paper.yaml"
    runs = [demo["files"][n]["dir"] / "crosscheck.h5" for n in ("0", "1.4")]
    for rig, expected in ((paper, 2), (DEMO_RIG, 0)):
        rep = Reporter(quiet=True, stream=io.StringIO())
        evaluate.run(rig, runs, tmp_path / rig.stem, reporter=rep)
        lines = [x for x in rep.stream.getvalue().splitlines() if "camera 1's image" in x]
        assert len(lines) == expected
        assert all("320 x 240" in x and "1440 x 1080" in x for x in lines)


def test_a_reader_that_leaves_stops_the_batch_but_the_summary_lists_the_rest(demo, tmp_path,
                                                                          monkeypatch):
    """`process a b c | head -1`: telling of the first capture fails (a broken pipe) and
    ends the batch, as it ends any producer; the summary still has a row for every capture,
    the ones after it 'not started' (it used to hold the first only)."""
    import csv

    from turbid3d_cli.stages import process

    monkeypatch.setattr(process, "run", lambda *a, **k: {"seconds": {}})
    monkeypatch.setattr(process, "_summary_row", lambda c, o, s, e, status=None: {
        "capture": str(c), "status": status or "ok"})

    def reader_gone(*args):
        raise BrokenPipeError(32, "Broken pipe")

    caps = [demo["files"][n]["capture"] for n in ("0", "1.4")]
    with pytest.raises(BrokenPipeError):
        process.run_batch(DEMO_RIG, caps, demo["cal"], tmp_path / "dive", on_done=reader_gone)
    with open(tmp_path / "dive" / process.SUMMARY, newline="") as f:
        assert [(r["capture"], r["status"]) for r in csv.DictReader(f)] == [
            (str(caps[0]), "ok"), (str(caps[1]), "not started")]


def test_a_sweep_from_right_to_left_gives_the_same_verified_points(demo, tmp_path):
    """A scanner may sweep its line from right to left (capture.yaml: a negative step_px,
    starting at the last column). The NTU 1.4 capture with its frames in reverse order,
    described so, is the same sweep: every stage gives the same trust classes and the
    same points (it was refused with an internal error: "step_px must be positive")."""
    import tifffile

    src = demo["files"]["1.4"]["capture"]
    cap = tmp_path / "reversed"
    cap.mkdir()
    for cam in ("cam1", "cam2"):
        tifffile.imwrite(cap / f"{cam}.tif", tifffile.imread(src / f"{cam}.tif")[::-1])
    desc = yaml.safe_load((src / "capture.yaml").read_text())
    seq = desc["sequence"]
    seq["start_px"] = seq["start_px"] + (seq["count"] - 1) * seq["step_px"]
    seq["step_px"] = -seq["step_px"]
    (cap / "capture.yaml").write_text(yaml.safe_dump(desc))
    out = tmp_path / "out"
    run("process", DEMO_RIG, cap, demo["cal"], "-o", out)
    fwd = tmp_path / "fwd"
    run("process", DEMO_RIG, src, demo["cal"], "-o", fwd)
    with read_artifact(out / "crosscheck.h5", "crosscheck") as r, \
            read_artifact(fwd / "crosscheck.h5", "crosscheck") as f:
        for cam in ("cam1", "cam2"):
            tr, tf = r[f"{cam}/trust"], f[f"{cam}/trust"]
            assert (tf == 1).sum() > 10000
            assert (tr != tf).mean() < 5e-4  # threshold-level peaks (the noise estimate's
            both = (tr == 1) & (tf == 1)     # blocks are other frames) may differ
            d = np.linalg.norm(r[f"{cam}/chosen_point"][both] - f[f"{cam}/chosen_point"][both],
                               axis=-1)
            assert d.max() < 0.01  # mm
    with read_artifact(out / "peaks.h5", "peaks") as r, \
            read_artifact(fwd / "peaks.h5", "peaks") as f:
        n = seq["count"]
        for cam in ("cam1", "cam2"):  # the depth gate's windows, mirrored in time
            wr, wf = r[f"{cam}/gate_windows"], f[f"{cam}/gate_windows"]
            seen = wf[..., 1] > wf[..., 0]
            assert seen.mean() > 0.5 and (wr[~seen] == 0).all()
            assert np.array_equal(wr[seen], n - wf[seen][:, ::-1])


def test_another_methods_depth_map_is_judged_by_the_same_labels(demo, tmp_path):
    """`evaluate --method NAME LABEL DEPTH`: a researcher's own result, a depth map in
    camera 1's image. The simulator's true depth scores FPR = FNR = 0 and no wrong depth;
    the cross-check's own Trusted1 points written as a depth map score what the
    cross-check does (each depth placed back on its pixel's ray)."""
    import tifffile

    f = demo["files"]["1.4"]
    with read_artifact(f["truth"], "ground_truth") as t:
        true_z = t["cam1/point_cam1"][..., 2]
    tifffile.imwrite(tmp_path / "truth.tif", true_z.astype(np.float32))  # NaN: open water
    with read_artifact(f["dir"] / "crosscheck.h5", "crosscheck") as c:
        trusted = c["cam1/trust"] == 1
        z = np.where(trusted, c["cam1/chosen_point"][..., 2], 0.0)  # 0: no point
        cloud = c["cam1/chosen_point"][trusted]
    np.save(tmp_path / "again.npy", z)
    # the same points as a cloud, in an ascii PLY as other software writes one
    (tmp_path / "cloud.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex %d\nproperty double x\nproperty double y\n"
        "property double z\nend_header\n" % len(cloud)
        + "".join("%.9g %.9g %.9g\n" % tuple(p) for p in cloud))
    ev = tmp_path / "ev"
    table = run("evaluate", DEMO_RIG, f["dir"] / "crosscheck.h5", "-o", ev,
                "--method", "perfect", "1.40", tmp_path / "truth.tif",
                "--method", "again", "1.4", tmp_path / "again.npy",
                "--method", "cloud", "1.4", tmp_path / "cloud.ply")
    assert "perfect" in table and "again" in table and "cloud" in table
    m = json.loads((ev / "metrics.json").read_text())["ntu"][0]["labels"]["truth"]["methods"]
    assert m["perfect"]["FP"] == 0 and m["perfect"]["FN"] == 0 and m["perfect"]["TP"] > 10000
    assert m["perfect"]["wrong_depth"] == 0
    for k in ("TP", "FP", "FN", "TN", "wrong_depth"):
        assert m["again"][k] == m["cross-check"][k], k
        assert m["cloud"][k] == m["cross-check"][k], k
    for name in ("again", "cloud"):
        assert m[name]["depth_error_median_mm"] == pytest.approx(
            m["cross-check"]["depth_error_median_mm"], abs=1e-4)
    with read_artifact(ev / "evaluation.h5", "evaluation") as art:
        listed = [Path(i["path"]).name for i in art.provenance["inputs"]]
    assert "truth.tif" in listed and "again.npy" in listed
    # triangulate's cloud (every candidate of both cameras) and an empty map: said so
    np.save(tmp_path / "none.npy", np.full(z.shape, np.nan))
    text = run("evaluate", DEMO_RIG, f["dir"] / "crosscheck.h5", "-o", tmp_path / "ev2",
               "--method", "cands", "1.4", f["dir"] / "points.ply",
               "--method", "none", "1.4", tmp_path / "none.npy")
    assert "hold several (candidates of one pixel?)" in text
    assert "none.npy: holds no point" in text


def test_the_profile_takes_camera_2s_candidates_on_camera_1s_row(demo, tmp_path):
    """The Fig. 10 profile: camera 2's candidates are those that project into camera 1's
    middle row (by OpenCV's projection), whatever camera 2's own rows; a camera 2 with
    fewer rows than half of camera 1's made evaluate fail with an IndexError (a helper's
    rig with a 160 x 120 camera 2 beside a 320 x 240 camera 1)."""
    import cv2
    import shutil

    from turbid3d_cli.io.calibration import read_calibration
    from turbid3d_cli.stages.evaluate import profile_points

    d = demo["files"]["1.4"]["dir"]
    cal = read_calibration(demo["cal"])
    with read_artifact(d / "crosscheck.h5", "crosscheck") as c:
        arrays = {"cam1": {"point": c["cam1/point"]},
                  "cam2": {"point": c["cam2/point"][70:170]}}  # another camera's 100 rows
    m, p1, p2 = profile_points(arrays, cal)
    assert m == arrays["cam1"]["point"].shape[0] // 2
    p2 = p2[np.isfinite(p2[:, 0])]
    assert len(p2) > 50
    K, dist = cal["cam1"].K, cal["cam1"].dist
    uv, _ = cv2.projectPoints(p2.astype(np.float64), np.zeros(3), np.zeros(3), K, dist)
    assert np.abs(uv[:, 0, 1] - m).max() <= 0.5 + 1e-6
    short = tmp_path / "short.h5"  # camera 2 cut to 100 of 240 rows: evaluate still runs
    import h5py

    shutil.copy(d / "crosscheck.h5", short)
    with h5py.File(short, "r+") as f:
        for name in list(f["cam2"]):
            data, attrs = f["cam2"][name][70:170], dict(f["cam2"][name].attrs)
            del f["cam2"][name]
            f["cam2"].create_dataset(name, data=data)
            f["cam2"][name].attrs.update(attrs)
    run("evaluate", DEMO_RIG, short, "-o", tmp_path / "ev")
    assert (tmp_path / "ev" / "figures" / "profile_ntu1.4.png").is_file()


@pytest.mark.parametrize("args, says", [
    (("mine", "3.3", "{good}"), "no input is labelled '3.3' (the labels: 1.4)"),
    (("mine", "1.4", "{small}"), "a depth map of 10 x 12 pixels, but camera 1's image is"),
    (("baseline", "1.4", "{good}"), "begin with 'baseline' or 'cross-check'"),
    (("cross-check mine", "1.4", "{good}"), "begin with 'baseline' or 'cross-check'"),
    (("mine", "1.4", "{text}"), "not a readable depth map"),
    (("mine", "1.4", "{behind}"), "none of its 2 points is in front of camera 1"),
    (("mine", "1.4", "{metres}"), "a median of 0.9, below the rig's depth gate (300-2000 mm)"),
    (("mine", "1.4", "{noxyz}"), "its vertices have no x, y and z"),
    (("mine", "1.4", "{junk}"), "not a readable point cloud"),
])
def test_another_methods_depth_map_that_does_not_fit_is_refused_in_one_line(demo, tmp_path,
                                                                           args, says):
    f = demo["files"]["1.4"]
    with read_artifact(f["dir"] / "crosscheck.h5", "crosscheck") as c:
        shape = c["cam1/trust"].shape
    files = {"good": tmp_path / "good.npy", "small": tmp_path / "small.npy",
             "text": tmp_path / "text.tif"}
    np.save(files["good"], np.full(shape, 900.0))
    np.save(files["small"], np.full((10, 12), 900.0))
    files["metres"] = tmp_path / "metres.npy"  # a float depth image as ROS holds it
    np.save(files["metres"], np.full(shape, 0.9))
    files["text"].write_text("not an image")
    head = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float {}\nproperty float y\n"
    head += "property float z\nend_header\n"
    files.update(behind=tmp_path / "behind.ply", noxyz=tmp_path / "noxyz.ply",
                 junk=tmp_path / "junk.ply")
    files["behind"].write_text(head.format("x") + "0 0 -900\n10 5 -950\n")
    files["noxyz"].write_text(head.format("u") + "0 0 900\n10 5 950\n")
    files["junk"].write_text("solid cube\n")
    name, label, path = args
    res = CliRunner().invoke(cli, ["-q", "evaluate", str(DEMO_RIG), str(f["dir"] / "crosscheck.h5"),
                                   "-o", str(tmp_path / "ev"), "--method", name, label,
                                   path.format(**{k: str(v) for k, v in files.items()})])
    assert res.exit_code != 0
    line = res.output.strip().splitlines()[-1]
    assert says in line, res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "ev").exists()


def test_a_rerun_into_a_nights_folder_keeps_the_other_captures_rows(tmp_path):
    """process_summary.csv lists the night: a later run of one capture into the same folder
    replaced the whole list with its one row. Its row is replaced now, the others kept (in
    their order, before this run's); a file that is no summary of ours is not merged."""
    import csv

    from turbid3d_cli.stages import process

    path = tmp_path / process.SUMMARY
    night = [{"capture": f"cap{i}", "output": str(tmp_path / f"cap{i}"), "status": "ok",
              "cam1_peaks": str(100 + i)} for i in range(3)]
    process._write_summary(path, night)
    rerun = {"capture": "cap1", "output": "night/cap1", "status": "failed",  # another cwd
             "error": "cam1.tif: cut short"}
    process._write_summary(path, [rerun])
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["capture"], r["status"]) for r in rows] == [("cap0", "ok"), ("cap2", "ok"),
                                                           ("cap1", "failed")]
    assert rows[0]["cam1_peaks"] == "100" and rows[2]["error"] == "cam1.tif: cut short"
    path.write_text("something,else\n1,2\n")
    process._write_summary(path, [rerun])
    with open(path, newline="") as f:
        assert [r["capture"] for r in csv.DictReader(f)] == ["cap1"]
