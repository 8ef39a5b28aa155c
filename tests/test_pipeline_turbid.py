"""The pipeline at NTU 0.3, 3.3 and 6 of the paper's range, against simulator truth.
Slow (~1.5 min): deselect with -m "not slow"."""

import json
import math

import h5py
import numpy as np
import pytest
from conftest import DEFAULT_SCENE, DEMO_RIG, run_cli, simulate_in_subprocess

from turbid3d_cli.core.crosscheck import OFF_SURFACE, TRUSTED1, UNTRUSTED3


pytestmark = pytest.mark.slow
NTUS = ("0", "0.3", "3.3", "6")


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


def test_surface_check_cuts_the_coincident_wrong_depths_at_ntu_6(metrics):
    """At NTU 6 peaks are at the detection limit: a camera-1 point a column off finds a
    camera-2 candidate off the same way among the ~18 it is compared with, and the trust
    table alone reports it (here 1.99 % of the Trusted1 positives). The surface check
    (core.surface) demotes those (0.13 % left); it costs few true points there and none
    in clear water."""
    m6 = metrics[6]["truth"]["methods"]
    plain, table = m6["cross-check"], m6["cross-check table only"]
    assert table["wrong_depth_rate"] > 0.005  # the effect is there to be cut
    assert plain["wrong_depth_rate"] <= 0.25 * table["wrong_depth_rate"]
    # what it costs, on what the amplitude baseline measures right there (at NTU 6 most
    # truth positives are out of reach for every method): measured 4.5 points of 100
    mp, mt = (metrics[6]["measured"]["methods"][k] for k in ("cross-check",
                                                             "cross-check table only"))
    assert 0 < mp["FNR"] - mt["FNR"] < 0.06
    for ntu, lost in ((0.3, 1e-4), (3.3, 1e-3)):  # (measured: 0 and 0.01 %)
        m = metrics[ntu]["truth"]["methods"]
        assert m["cross-check"]["FNR"] - m["cross-check table only"]["FNR"] < lost


def test_the_wrong_depths_left_at_ntu_6_are_the_tail_of_their_noise(turbid_run):
    """What the surface check leaves at NTU 6 is precision, not wrong peaks: no more points
    beyond the tolerance than Gaussian errors of the points' own sigmas (scaled by the
    errors' measured size over them) put there, while the trust table alone has several
    times that many (measured on the demo: 2 against 5.5 expected, and 32 against 10)."""
    m = json.loads((turbid_run[0] / "eval" / "metrics.json").read_text())
    cal = next(e for e in m["ntu"] if e["ntu"] == 6)["sigma_calibration"]
    left, table = cal["cross-check"], cal["cross-check table only"]
    assert table["wrong"] > 2 * table["expected_wrong_at_ratio"]
    tail = left["expected_wrong_at_ratio"]
    assert left["wrong"] <= tail + 3 * math.sqrt(tail)


def test_surface_check_only_demotes_and_says_why(turbid_run):
    """Round trip against the trust table alone (--no-surface-check on the same points):
    the check turns some Trusted1 pixels into Untrusted3 and nothing else; each demoted
    pixel's chosen candidate is Off-surface, with a residual (its own or its partner's)
    of at least the threshold it was judged with."""
    d = turbid_run[0] / "ntu6"
    out = run("crosscheck", DEMO_RIG, d / "points.h5", d.parent / "sim" /
              "calibration_true.yaml", "-o", d / "cc_table.h5", "--no-surface-check")
    assert "off their surface" not in out
    with h5py.File(d / "cc_scaled.h5") as a, h5py.File(d / "cc_table.h5") as b:
        assert a.attrs["surface_check"] and not b.attrs["surface_check"]
        assert "cam1/surface_residual_mm" not in b
        for cam in ("cam1", "cam2"):
            ta, tb = a[f"{cam}/trust"][()], b[f"{cam}/trust"][()]
            demoted = ta != tb
            assert demoted.sum() == json.loads(a.attrs["off_surface"])[cam] > 10
            assert (tb[demoted] == TRUSTED1).all() and (ta[demoted] == UNTRUSTED3).all()
            match, chosen = a[f"{cam}/match"][()], a[f"{cam}/chosen"][()]
            picked = np.take_along_axis(match, chosen[..., None].astype(np.int64), 2)[..., 0]
            np.testing.assert_array_equal(picked == OFF_SURFACE, demoted)
            np.testing.assert_array_equal(match[~demoted], b[f"{cam}/match"][()][~demoted])
            res = np.fmax(np.abs(a[f"{cam}/surface_residual_mm"][()]),
                          np.abs(a[f"{cam}/partner_surface_residual_mm"][()]))
            t = np.take_along_axis(a[f"{cam}/t_mm"][()], chosen[..., None].astype(np.int64),
                                   2)[..., 0]
            assert (res[demoted] > t[demoted]).all()


@pytest.mark.parametrize("method", ["cross-check", "cross-check t(Z)"])
def test_fnr_2_percent_at_ntu_3_3(metrics, method):
    """Both thresholds: the rig's t_mm (auto, from the calibration) and t(Z)."""
    assert metrics[3.3]["detectable"]["methods"][method]["FNR"] <= 0.02
