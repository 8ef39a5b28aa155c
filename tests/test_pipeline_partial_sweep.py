"""A line sweep over part of the projector (columns 40-200 of 256: 161 frames, an odd
count), clear water, against the simulator's truth. Truth's `lit` is the projector's
field; the columns the sweep never lights, and those it lights only in its first or last
frame (no neighbour in time on one side: no peak to refine), are not positives. Before
`swept`, every method's clear-water FNR against truth was 39.9 %. Slow (~15 s)."""

import json

import pytest
from conftest import DEFAULT_SCENE, run_cli, simulate_in_subprocess, write_rig

from turbid3d_cli.io.hdf5 import read_artifact

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def partial(tmp_path_factory):
    out = tmp_path_factory.mktemp("partial")
    rig = write_rig(out / "rig.yaml", **{"sequences.line_sweep.start_px": 40.0,
                                         "sequences.line_sweep.stop_px": 200.0})
    simulate_in_subprocess(rig, DEFAULT_SCENE, "-o", out / "sim", "--ntu", "0", "--poses", 0)
    cap = out / "sim" / "scan_ntu0"
    run_cli("process", rig, cap, out / "sim" / "calibration_true.yaml", "-o", out / "res")
    run_cli("evaluate", rig, out / "res" / "crosscheck.h5", "-o", out / "eval")
    m = json.loads((out / "eval" / "metrics.json").read_text())
    return {"cap": cap, "truth": m["ntu"][0]["labels"]["truth"]}


def test_truth_marks_only_the_localisable_columns(partial):
    with read_artifact(partial["cap"] / "truth.h5", "ground_truth") as t:
        u = t["cam1/projector_u"]
        lit, swept = t["cam1/lit"].astype(bool), t["cam1/swept"].astype(bool)
    assert not (swept & ~lit).any()
    assert (u[swept] >= 40.5).all() and (u[swept] < 199.5).all()
    inside = lit & (u > 41) & (u < 199)
    assert swept[inside].all()
    assert (lit & ~swept).sum() > 0.2 * lit.sum()  # the unswept part of the field


def test_clear_water_measures_every_positive(partial):
    m = partial["truth"]["methods"]
    assert partial["truth"]["positives"] > 5000
    assert m["baseline"]["FNR"] <= 0.005
    assert m["cross-check"]["FNR"] <= 0.01
    assert m["cross-check"]["FPR"] <= 0.001
