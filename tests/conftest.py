"""Shared fixtures: small rigs and scenes written as YAML, so tests go through the same
validated loaders as users do."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
DEMO_RIG = CONFIGS / "rig_demo.yaml"
PAPER_RIG = CONFIGS / "rig_paper.yaml"
DEFAULT_SCENE = CONFIGS / "scene_default.yaml"


def write_rig(path, scale=1.0, **overrides):
    """The demo rig, its resolution scaled by `scale` (same fields of view)."""
    rig = yaml.safe_load(DEMO_RIG.read_text())
    devices = [rig["cameras"]["cam1"], rig["cameras"]["cam2"], rig["projector"]]
    for d in devices:
        w, h = d["resolution"]
        nw, nh = int(round(w * scale)), int(round(h * scale))
        sx, sy = nw / w, nh / h
        d["resolution"] = [nw, nh]
        d["focal_px"] = [d["focal_px"][0] * sx, d["focal_px"][1] * sy]
        d["principal_px"] = [(nw - 1) / 2, (nh - 1) / 2]
    for key, value in overrides.items():
        node = rig
        parts = key.split(".")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    Path(path).write_text(yaml.safe_dump(rig))
    return Path(path)


def write_scene(path, objects, **acquisition):
    scene = yaml.safe_load(DEFAULT_SCENE.read_text())
    if objects is not None:
        scene["objects"] = objects
    scene["acquisition"].update(acquisition)
    Path(path).write_text(yaml.safe_dump(scene))
    return Path(path)


def run_cli(*args):
    """Run a turbid3d command in-process (quiet); fail the test on a non-zero exit."""
    from click.testing import CliRunner

    from turbid3d_cli.cli.main import cli

    res = CliRunner().invoke(cli, ["-q", *map(str, args)], prog_name="turbid3d")
    assert res.exit_code == 0, res.output
    return res.output


def simulate_in_subprocess(*args):
    """`turbid3d simulate` in a fresh process: the simulator forks worker processes, and a
    fork after numba's parallel threads have started (any earlier test) can deadlock."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "turbid3d_cli.cli.main", "-q", "simulate", *map(str, args)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return res


def stack(path):
    import tifffile

    return tifffile.imread(path).astype(np.float64)


@pytest.fixture
def tiny_rig(tmp_path):
    return write_rig(tmp_path / "rig.yaml", scale=0.5)
