"""Marine snow (2000 particles per m^3) on the demo rig at NTU 0.3, against truth. A floc
lit by the sheet is a real 3D point that both cameras see alike: the cross-check verifies
it, by design. Truth lists the particles each camera sees, and evaluate leaves the points
at them out of the rates (and counts them): before, they were the cross-check's false
points in open water (FPR 0.54 % at 5000 per m^3, against the baseline's 1.56 %).
Slow (~20 s)."""

import json

import numpy as np
import pytest
from conftest import DEFAULT_SCENE, DEMO_RIG, run_cli, simulate_in_subprocess, write_scene

from turbid3d_cli.core.geometry import project, transform
from turbid3d_cli.io.calibration import read_calibration
from turbid3d_cli.io.hdf5 import read_artifact

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def snowy(tmp_path_factory):
    import yaml

    out = tmp_path_factory.mktemp("snow")
    snow = yaml.safe_load(DEFAULT_SCENE.read_text())["acquisition"]["marine_snow"]
    scene = write_scene(out / "scene.yaml", None,
                        marine_snow=dict(snow, density_per_m3=2000.0))
    simulate_in_subprocess(DEMO_RIG, scene, "-o", out / "sim", "--ntu", "0.3", "--poses", 0)
    cap = out / "sim" / "scan_ntu0.3"
    cal = out / "sim" / "calibration_true.yaml"
    run_cli("process", DEMO_RIG, cap, cal, "-o", out / "res")
    table = run_cli("evaluate", DEMO_RIG, out / "res" / "crosscheck.h5", "-o", out / "eval")
    m = json.loads((out / "eval" / "metrics.json").read_text())
    return {"cap": cap, "cal": cal, "table": table,
            "truth": m["ntu"][0]["labels"]["truth"]["methods"]}


def test_truth_lists_the_particles_where_each_camera_sees_them(snowy):
    cal = read_calibration(snowy["cal"])
    with read_artifact(snowy["cap"] / "truth.h5", "ground_truth") as t:
        for cam in ("cam1", "cam2"):
            X, pix = t[f"{cam}/snow_point_cam1"], t[f"{cam}/snow_pixel"]
            assert len(X) > 100 and pix.shape == (len(X), 2)
            u, v, z = project(cal[cam], transform(cal.T(cam, "cam1"), X))
            assert (z > 0).all()
            np.testing.assert_array_equal(np.rint(v), pix[:, 0])
            np.testing.assert_array_equal(np.rint(u), pix[:, 1])


def test_particle_points_are_counted_and_left_out(snowy):
    m = snowy["truth"]
    assert m["cross-check"]["particle_points"] > 50
    assert m["baseline"]["particle_points"] >= m["cross-check"]["particle_points"]
    assert m["cross-check"]["FPR"] <= 0.0005  # 0.00 % on the demo rig without snow
    assert m["cross-check"]["FPR"] < m["baseline"]["FPR"]
    assert m["cross-check"]["wrong_depth_rate"] < 0.001
    assert "points at marine-snow particles" in snowy["table"]
