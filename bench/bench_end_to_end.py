"""A whole full-resolution capture from TIFF to verified PLY, wall clock per command.

    python bench/bench_end_to_end.py [--capture DIR --calibration CAL.yaml] [--reps 2]

Without --capture, simulates the paper rig (configs/rig_paper.yaml, 1440 x 1080, 912
frames) in the default scene at NTU 1.6 once (about 4-5 minutes on 2 cores) into
$TURBID3D_CACHE/bench or ~/.cache/turbid3d/bench, and reuses it. Then times, as a user
would run them (fresh processes, page cache warm after a first read):

1. `turbid3d scan --calibration` (the depth gate, as `process` scans), `triangulate`,
   `crosscheck` one after the other;
2. `turbid3d process` (the same three in one process);
3. `turbid3d process` as on a capture it has not seen (a field night: every capture is
   new), its stacks hashed for provenance afresh (an empty checksum cache each run).

Issue 4 asks for < 3 s in all; the rig captures the 912 frames in ~4 s (227 frames/s).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "configs" / "rig_paper.yaml"
SCENE = ROOT / "configs" / "scene_default.yaml"
T3D = [sys.executable, "-m", "turbid3d_cli.cli.main", "-q"]


def _cache():
    base = os.environ.get("TURBID3D_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "turbid3d") / "bench"


def _capture():
    out = _cache() / "paper_ntu1.6"
    cap, cal = out / "scan_ntu1.6", out / "calibration_true.yaml"
    if not (cap / "capture.yaml").is_file() or not cal.is_file():
        print(f"simulating the paper rig at NTU 1.6 into {out} (once; minutes) ...",
              flush=True)
        subprocess.run(T3D + ["simulate", str(RIG), str(SCENE), "-o", str(out), "--ntu", "1.6",
                              "--poses", "0"], check=True)
    return cap, cal


def _timed(args, env=None):
    t0 = time.perf_counter()
    subprocess.run(T3D + [str(a) for a in args], check=True, stdout=subprocess.DEVNULL,
                   env=env)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, help="a line-sweep capture folder")
    ap.add_argument("--calibration", type=Path, help="its calibration.yaml")
    ap.add_argument("--rig", type=Path, default=RIG)
    ap.add_argument("--reps", type=int, default=2)
    a = ap.parse_args()
    if a.capture:
        cap, cal = a.capture, a.calibration
    else:
        cap, cal = _capture()
    for stack in sorted(Path(cap).glob("cam*.tif")):  # into the page cache
        with open(stack, "rb") as f:
            while f.read(64 << 20):
                pass
    with tempfile.TemporaryDirectory(dir="/tmp") as tmp:
        d = Path(tmp)
        runs = {}
        for _ in range(a.reps):
            s = _timed(["scan", a.rig, cap, "-o", d / "peaks.h5", "--calibration", cal])
            t = _timed(["triangulate", a.rig, d / "peaks.h5", cal, "-o", d / "points.h5"])
            c = _timed(["crosscheck", a.rig, d / "points.h5", cal, "-o", d / "cc.h5"])
            p = _timed(["process", a.rig, cap, cal, "-o", d / "proc"])
            with tempfile.TemporaryDirectory(dir=d) as empty:  # no remembered checksum
                n = _timed(["process", a.rig, cap, cal, "-o", d / "proc"],
                           env=dict(os.environ, TURBID3D_CACHE=empty))
            for k, v in (("scan", s), ("triangulate", t), ("crosscheck", c), ("process", p),
                         ("unseen", n)):
                runs.setdefault(k, []).append(v)
    best = {k: min(v) for k, v in runs.items()}
    three = best["scan"] + best["triangulate"] + best["crosscheck"]
    print(f"TIFF -> verified PLY ({cap}): scan {best['scan']:.2f} s + triangulate "
          f"{best['triangulate']:.2f} s + crosscheck {best['crosscheck']:.2f} s = "
          f"{three:.2f} s as three commands; process {best['process']:.2f} s "
          f"(best of {a.reps})")
    # a batch takes the typical run, not the best: stalls of the machine show here
    for key, what in (("process", "process"), ("unseen", "process of an unseen capture")):
        v = runs[key]
        print(f"{what} over the {a.reps} runs: median {statistics.median(v):.2f} s, "
              f"best {min(v):.2f} s, worst {max(v):.2f} s, mean {statistics.fmean(v):.2f} s")


if __name__ == "__main__":
    main()
