"""demo.mk's rules follow the files: a rerun redoes exactly what depends on a changed or
missing file (README: "a rerun redoes only what changed"). Judged with `make -n` on a
tree of empty files whose times are in the pipeline's order, against the chain the
rules are meant to encode: simulate -> scan -> triangulate -> crosscheck -> evaluate."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NTUS = ["0.3", "1.4", "3.3", "6", "8"]
ALL = ["0"] + NTUS

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")


@pytest.fixture()
def tree(tmp_path):
    """Every file of a finished demo, each newer than what it is made from."""
    out = tmp_path / "out"
    files = [tmp_path / "rig.yaml", tmp_path / "scene.yaml", out / "sim/calibration/done",
             out / "cal/calibration.yaml"]
    for n in ALL:
        files += [out / f"sim/scan_ntu{n}/{f}" for f in ("capture.yaml", "cam1.tif",
                                                          "cam2.tif", "truth.h5")]
    for stage in ("peaks.h5", "points.h5", "crosscheck.h5", "crosscheck_trusted.ply",
                  "crosscheck_classes.ply", "crosscheck_classes.png"):
        files += [out / f"res/ntu{n}/{stage}" for n in ALL]
    files += [out / f"eval/{f}" for f in ("table.txt", "metrics.json", "metrics.csv",
                                          "evaluation.h5")]
    for i, f in enumerate(files):
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"")
        os.utime(f, (1e9 + 10 * i, 1e9 + 10 * i))
    return tmp_path


def _plan(tree):
    """The commands a rerun would run, as (stage, NTU or '') pairs."""
    r = subprocess.run(["make", "-n", "--no-print-directory", "-f", str(ROOT / "demo.mk"),
                        "T3D=t3d", f"OUT={tree / 'out'}", f"RIG={tree / 'rig.yaml'}",
                        f"SCENE={tree / 'scene.yaml'}"], capture_output=True, text=True,
                       cwd=tree)
    assert r.returncode == 0, r.stderr
    plan = set()
    for line in r.stdout.splitlines():
        words = line.split()
        if not words or words[0] != "t3d":
            continue
        stage = words[2]
        args = " ".join(words[3:])
        ntu = next((n for n in ALL if f"ntu{n}/" in args or f"ntu{n} " in args + " "), "")
        plan.add((stage, ntu if stage != "evaluate" else ""))
    return plan


def _chain(ntu, first="scan"):
    stages = ["simulate", "scan", "triangulate", "crosscheck"]
    return {(s, ntu) for s in stages[stages.index(first):]} | {("evaluate", "")}


def test_a_finished_demo_is_up_to_date(tree):
    assert _plan(tree) == set()


@pytest.mark.parametrize("name, first", [("peaks.h5", "scan"), ("points.h5", "triangulate"),
                                         ("crosscheck.h5", "crosscheck")])
def test_a_deleted_artifact_is_made_again_with_what_follows_it(tree, name, first):
    (tree / "out/res/ntu3.3" / name).unlink()
    assert _plan(tree) == _chain("3.3", first)


def test_a_deleted_cloud_or_metrics_file_is_made_again(tree):
    (tree / "out/res/ntu1.4/crosscheck_trusted.ply").unlink()
    assert _plan(tree) == _chain("1.4", "crosscheck")
    for f in ("metrics.json", "metrics.csv", "evaluation.h5"):
        (tree / "out/eval" / f).unlink()
    assert _plan(tree) == _chain("1.4", "crosscheck")  # evaluate once, whatever is gone


def test_a_cross_check_writes_its_artifact_whichever_of_its_files_is_missing(tree):
    (tree / "out/res/ntu6/crosscheck_classes.png").unlink()
    r = subprocess.run(["make", "-n", "--no-print-directory", "-f", str(ROOT / "demo.mk"),
                        "T3D=t3d", f"OUT={tree / 'out'}", f"RIG={tree / 'rig.yaml'}",
                        f"SCENE={tree / 'scene.yaml'}"], capture_output=True, text=True)
    (line,) = [x for x in r.stdout.splitlines() if " crosscheck " in x]
    assert line.split(" -o ")[1].split()[0] == str(tree / "out/res/ntu6/crosscheck.h5")


def test_a_deleted_capture_is_simulated_again(tree):
    shutil.rmtree(tree / "out/sim/scan_ntu6")
    assert _plan(tree) == _chain("6", "simulate")


def test_a_changed_stack_is_scanned_again(tree):
    stack = tree / "out/sim/scan_ntu1.4/cam1.tif"
    os.utime(stack, (2e9, 2e9))
    assert _plan(tree) == _chain("1.4", "scan")


def test_a_changed_truth_is_evaluated_again(tree):
    os.utime(tree / "out/sim/scan_ntu8/truth.h5", (2e9, 2e9))
    assert _plan(tree) == {("evaluate", "")}


@pytest.mark.parametrize("jobs, expect", [([], "-j2"), (["-j1"], None), (["-j", "3"], None)])
def test_make_demo_runs_two_jobs_unless_given_a_j(tmp_path, jobs, expect):
    """`make demo` passes -j2 to demo.mk; a -j of the user's (`make -j1 demo` to run one
    job at a time) is left to govern instead."""
    r = subprocess.run(["make", "-n", "--no-print-directory", *jobs, "demo",
                        f"VENV={tmp_path / 'venv'}", f"DEMO_OUT={tmp_path / 'out'}"],
                       capture_output=True, text=True, cwd=ROOT)
    (line,) = [x for x in r.stdout.splitlines() if "-f demo.mk" in x]
    flags = line.split("-f demo.mk")[0].split()
    assert ("-j2" in flags) == (expect == "-j2"), line
