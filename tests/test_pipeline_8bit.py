"""The pipeline with an 8-bit camera (many machine-vision cameras deliver Mono8): the
demo rig with `sensor.bit_depth: 8`, default scene, NTU 0.8, against the simulator's
truth. Its dark frames are one value, so a noise estimate by MAD alone is 0 and its
threshold takes every change of one count for a peak (before the quantization floor of
`core.peaks.estimate_noise`: threshold 6e-6 DN, cross-check FPR 1.9 % and 16 % of the
Trusted1 points at a wrong depth on a wider rig at NTU 2.5). Slow (~30 s)."""

import json

import numpy as np
import pytest
import yaml
from conftest import DEFAULT_SCENE, DEMO_RIG, run_cli, simulate_in_subprocess

from turbid3d_cli.io.hdf5 import read_artifact

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run8(tmp_path_factory):
    out = tmp_path_factory.mktemp("eightbit")
    rig = yaml.safe_load(DEMO_RIG.read_text())
    rig["sensor"]["bit_depth"] = 8
    rig_path = out / "rig8.yaml"
    rig_path.write_text(yaml.safe_dump(rig, sort_keys=False))
    simulate_in_subprocess(rig_path, DEFAULT_SCENE, "-o", out / "sim", "--ntu", "0,0.8",
                           "--poses", 0)
    cal = out / "sim" / "calibration_true.yaml"
    run_cli("process", rig_path, out / "sim" / "scan_ntu0", out / "sim" / "scan_ntu0.8", cal,
            "-o", out / "res")
    res = out / "res" / "scan_ntu0.8"
    run_cli("evaluate", rig_path, res / "crosscheck.h5", "-o", out / "eval",  # the clear
            "--reference", out / "res" / "scan_ntu0" / "crosscheck.h5")  # water: detectable
    m = json.loads((out / "eval" / "metrics.json").read_text())
    entry = next(e for e in m["ntu"] if e["ntu"] == 0.8)
    return {"out": out, "res": res, "labels": entry["labels"]}


def test_the_scan_threshold_is_not_below_the_rounding_error(run8):
    from turbid3d_cli.io.stacks import StackReader

    with StackReader(run8["out"] / "sim" / "scan_ntu0.8" / "cam1.tif") as r:
        assert r.dtype == np.uint8
    with read_artifact(run8["res"] / "peaks.h5", "peaks") as p:
        for cam in ("cam1", "cam2"):
            assert p.file[cam].attrs["noise_dn"] >= 1.0 / np.sqrt(12.0) - 1e-9


def test_eight_bit_meets_the_targets(run8):
    m = run8["labels"]["truth"]["methods"]
    assert m["cross-check"]["FPR"] < 0.001
    assert m["cross-check"]["FPR"] <= m["baseline"]["FPR"]
    assert m["cross-check"]["wrong_depth_rate"] < 0.001
    assert run8["labels"]["detectable"]["methods"]["cross-check"]["FNR"] <= 0.02
