"""Calibration time for 12 poses (demo rig; --rig configs/rig_paper.yaml for 1440 x 1080).

    python bench/bench_calibrate.py [--rig RIG] [--poses 12] [--keep DIR]

Simulates the calibration captures once (not timed), then times `calibrate` end to end
(decoding, board detection, projector corners, model selection, joint refinement,
leave-one-pose-out) and prints the stages' share and the accuracy against the truth.
"""

from __future__ import annotations

from turbid3d_cli.runtime import small_pages_for_numpy

small_pages_for_numpy()  # numpy's memory as the command has it: set before numpy loads

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path

import numpy as np

from turbid3d_cli.core.calibration import rotation_angle_deg
from turbid3d_cli.io.calibration import read_calibration
from turbid3d_cli.stages import calibrate, simulate

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default=str(ROOT / "configs" / "rig_demo.yaml"))
    ap.add_argument("--scene", default=str(ROOT / "configs" / "scene_default.yaml"))
    ap.add_argument("--poses", type=int, default=12)
    ap.add_argument("--keep", help="simulate into (or reuse) this folder")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sim = Path(args.keep or tmp) / "sim"
        if not (sim / "calibration_true.yaml").is_file():
            t = time.perf_counter()
            simulate.run(args.rig, args.scene, sim,
                         simulate.SimulateOptions(poses=args.poses, scans=False, jobs=1))
            print(f"simulate {args.poses} poses: {time.perf_counter() - t:.1f} s (not counted)")
        board = calibrate.board_from_options(args.rig)
        prof = cProfile.Profile()
        t = time.perf_counter()
        prof.enable()
        res = calibrate.run([sim], Path(args.keep or tmp) / "cal", board=board)
        prof.disable()
        total = time.perf_counter() - t
        print(f"calibrate {args.poses} poses, 2 cameras + projector: {total:.1f} s")
        st = pstats.Stats(prof)
        for label, fn in (("decode", "decode_graycode"), ("board detection", "detect_board"),
                          ("projector corners", "projector_corners"),
                          ("model selection", "select_model"), ("joint refinement", "solve_rig"),
                          ("leave-one-pose-out", "leave_one_pose_out")):
            cum = sum(v[3] for k, v in st.stats.items() if k[2] == fn)
            print(f"  {label:<20} {cum:6.1f} s")
        truth = read_calibration(sim / "calibration_true.yaml")
        est = res["calibration"]
        for name, d in est.devices.items():
            tr = truth[name]
            D = tr.T_dev_cam1 @ d.T_cam1_dev
            print(f"  {name:<9} focal {100 * (d.K[0, 0] / tr.K[0, 0] - 1):+.3f} %  pp "
                  f"{d.K[0, 2] - tr.K[0, 2]:+.2f} {d.K[1, 2] - tr.K[1, 2]:+.2f} px  centre "
                  f"{np.linalg.norm(d.T_cam1_dev[:3, 3] - tr.T_cam1_dev[:3, 3]):.3f} mm  "
                  f"rotation {rotation_angle_deg(D[:3, :3]):.4f} deg  RMS "
                  f"{res['quality']['devices'][name]['rms_px']:.3f} px")


if __name__ == "__main__":
    main()
