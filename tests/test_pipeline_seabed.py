"""The pipeline on a scene it was not developed on (configs/scene_seabed.yaml: a textured
seabed tilted towards the rig, a polished sphere, a dark pipe, a bright panel), at NTU
0.5, against the simulator's truth: the issue's targets hold without any tuning.
Slow (~30 s)."""

import json
from pathlib import Path

import pytest
from conftest import DEMO_RIG, run_cli, simulate_in_subprocess

pytestmark = pytest.mark.slow
SEABED = Path(__file__).resolve().parents[1] / "configs" / "scene_seabed.yaml"


@pytest.fixture(scope="module")
def methods(tmp_path_factory):
    out = tmp_path_factory.mktemp("seabed")
    simulate_in_subprocess(DEMO_RIG, SEABED, "-o", out / "sim", "--ntu", "0.5", "--poses", 0)
    cal = out / "sim" / "calibration_true.yaml"
    run_cli("process", DEMO_RIG, out / "sim" / "scan_ntu0.5", cal, "-o", out / "res", "--fuse")
    run_cli("evaluate", DEMO_RIG, out / "res" / "crosscheck.h5", "-o", out / "eval")
    m = json.loads((out / "eval" / "metrics.json").read_text())
    return m["ntu"][0]["labels"]


def test_false_positives_50x_below_the_baseline_and_below_the_density_filter(methods):
    m = methods["truth"]["methods"]
    assert m["baseline"]["FPR"] > 0.005
    assert m["cross-check"]["FPR"] * 50 <= m["baseline"]["FPR"]
    assert m["cross-check"]["FPR"] <= m["baseline+SOR"]["FPR"]


def test_few_true_points_lost_and_trusted_points_at_the_right_depth(methods):
    assert methods["truth"]["methods"]["cross-check"]["FNR"] <= 0.02  # measured 1.3 %
    assert methods["truth"]["methods"]["cross-check"]["wrong_depth_rate"] < 0.001
