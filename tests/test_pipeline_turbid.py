"""The pipeline at the low and high ends of the paper's range (NTU 0.3 and 3.3), against
simulator truth. Slow (~1 min): deselect with -m "not slow"."""

import json

import h5py
import numpy as np
import pytest
from conftest import DEFAULT_SCENE, DEMO_RIG, run_cli, simulate_in_subprocess


pytestmark = pytest.mark.slow
NTUS = ("0", "0.3", "3.3")


run = run_cli
simulate = simulate_in_subprocess


@pytest.fixture(scope="module")
def turbid_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("turbid")
    sim = out / "sim"
    simulate(DEMO_RIG, DEFAULT_SCENE, "-o", sim, "--ntu", ",".join(NTUS), "--poses", 0)
    cal = sim / "calibration_true.yaml"
    ccs = []
    for ntu in NTUS:
        d = out / f"ntu{ntu}"
        run("scan", DEMO_RIG, sim / f"scan_ntu{ntu}", "-o", d / "peaks.h5")
        run("triangulate", DEMO_RIG, d / "peaks.h5", cal, "-o", d / "points.h5")
        for mode in ("scaled", "depth"):  # "cross-check" and "cross-check t(Z)"
            run("crosscheck", DEMO_RIG, d / "points.h5", cal, "-o", d / f"cc_{mode}.h5",
                "--t-mode", mode)
            if ntu != "0":
                ccs.append(d / f"cc_{mode}.h5")
    run("evaluate", DEMO_RIG, *ccs, "-o", out / "eval", "--reference", out / "ntu0" /
        "cc_scaled.h5")
    m = json.loads((out / "eval" / "metrics.json").read_text())
    return out, {e["ntu"]: e["labels"] for e in m["ntu"]}


@pytest.fixture(scope="module")
def metrics(turbid_run):
    return turbid_run[1]


@pytest.mark.parametrize("ntu", [0.3, 3.3])
def test_trusted_points_are_at_the_right_depth(metrics, ntu):
    """Issue 4's < 0.1 % for the cross-check. t(Z) (t_mode depth, the alternative) meets
    it in clear water; at NTU 3.3 it widens t by each weak peak's own (shot-noise)
    uncertainty and is held to 0.2 % (docs/pipeline.md §3: 0.14 % on the demo)."""
    m = metrics[ntu]["truth"]["methods"]
    assert m["cross-check"]["wrong_depth_rate"] < 0.001
    assert m["cross-check t(Z)"]["wrong_depth_rate"] < (0.001 if ntu < 1 else 0.002)
    assert m["baseline"]["wrong_depth_rate"] >= m["cross-check"]["wrong_depth_rate"]


@pytest.mark.parametrize("ntu", [0.3, 3.3])
def test_crosscheck_fpr_is_below_the_baseline_and_the_density_filter(metrics, ntu):
    m = metrics[ntu]["truth"]["methods"]
    assert m["cross-check"]["FPR"] <= m["baseline+SOR"]["FPR"]
    assert m["cross-check"]["FPR"] * 4 <= m["baseline"]["FPR"]


def test_fpr_gain_50x_at_ntu_0_3(metrics):
    m = metrics[0.3]["truth"]["methods"]
    assert m["baseline"]["FPR"] > 0.005
    assert m["cross-check"]["FPR"] * 50 <= m["baseline"]["FPR"]


def test_candidates_explained_as_indirect_light_are_false(turbid_run):
    """The indirect-light test (core.indirect) against the simulator's truth: at NTU 0.3
    what it explains away is glow in open water or at a wrong depth, hardly ever a true
    surface point, and it explains the glow that reached the cross-check's FPR."""
    out, _ = turbid_run
    with h5py.File(out / "sim" / "scan_ntu0.3" / "truth.h5", "r") as t, \
            h5py.File(out / "ntu0.3" / "points.h5", "r") as p:
        sees = t["cam1/sees_surface"][()].astype(bool)
        truth = t["cam1/point_cam1"][()]
        pts = p["cam1/point"][()]
        explained = p["cam1/explained_by"][()] >= 0
    err = np.linalg.norm(pts - truth[:, :, None, :], axis=-1)
    true_point = sees[..., None] & (err < 5.0)
    assert explained.sum() > 100
    assert (explained & true_point).sum() <= 0.02 * explained.sum()
    void_glow = explained & ~sees[..., None]
    assert void_glow.sum() > 0.05 * explained.sum()


@pytest.mark.parametrize("method", ["cross-check", "cross-check t(Z)"])
def test_fnr_2_percent_at_ntu_3_3(metrics, method):
    """Both thresholds: the rig's t_mm (auto, from the calibration) and t(Z)."""
    assert metrics[3.3]["detectable"]["methods"][method]["FNR"] <= 0.02
