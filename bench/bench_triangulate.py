"""Speed of `triangulate` per camera at the paper rig's resolution.

    python bench/bench_triangulate.py [--peaks 2]

Rays (compiled Newton undistortion), the distorted-column solve and the indirect-light
test (`core.indirect`), for every pixel and K candidates, on the true calibration of
configs/rig_paper.yaml; columns are the true columns of a plane at 1 m (plus noise), so
every candidate is solved and every one is in the indirect test's buckets.
"""

from __future__ import annotations

from turbid3d_cli.runtime import small_pages_for_numpy

small_pages_for_numpy()  # numpy's memory as the command has it: set before numpy loads

import argparse
import time
from pathlib import Path

import numpy as np

from turbid3d_cli.config import load_rig
from turbid3d_cli.core.geometry import project, transform
from turbid3d_cli.core.indirect import column_tolerance, explained_by, row_tolerance
from turbid3d_cli.stages.triangulate import glow_px
from turbid3d_cli.core.rig import nominal_calibration
from turbid3d_cli.core.triangulation import camera_rays, triangulate_columns

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peaks", type=int, default=2)
    a = ap.parse_args()
    rig = load_rig(ROOT / "configs" / "rig_paper.yaml")
    cal = nominal_calibration(rig)
    o, r = camera_rays(cal, "cam1")  # compile
    X = o + r * (1000.0 / r[..., 2:3])
    u, _, _ = project(cal.projector, transform(cal.T("projector", "cam1"), X))
    rng = np.random.default_rng(0)
    cols = np.stack([u + rng.normal(0, 0.1, u.shape) for _ in range(a.peaks)], axis=-1)
    triangulate_columns(o, r[:8, :8], cols[:8, :8], cal.projector, cal.T("projector", "cam1"),
                        depth_range_mm=(300, 2000))
    amp = rng.uniform(10, 1000, cols.shape).astype(np.float32)
    size = (cal.projector.width, cal.projector.height)
    explained_by(cols[:8, :8], cols[:8, :8], amp[:8, :8], tol_u=0.5, tol_v=1, ratio=20,
                 glow_px=3)
    tol_u = column_tolerance(1.0, 0.5)
    for cam in ("cam1", "cam2"):
        best_r = best_s = best_i = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            o, r = camera_rays(cal, cam)
            t1 = time.perf_counter()
            out = triangulate_columns(o, r, cols, cal.projector, cal.T("projector", "cam1"),
                                      depth_range_mm=(300, 2000))
            t2 = time.perf_counter()
            u = np.where(out["status"] == 0, cols, np.nan)
            explained_by(u, out["projector_row"], amp, tol_u=tol_u,
                         tol_v=row_tolerance(out["projector_row"]), ratio=20,
                         projector_size=size, glow_px=glow_px(cal[cam], rig.processing.triangulate.indirect_glow_mrad))
            t3 = time.perf_counter()
            best_r, best_s = min(best_r, t1 - t0), min(best_s, t2 - t1)
            best_i = min(best_i, t3 - t2)
        ok = (out["status"] == 0).mean()
        print(f"triangulate {cam}: {cols.shape[1]} x {cols.shape[0]} x K={a.peaks}: rays "
              f"{best_r:.3f} s + solve {best_s:.3f} s + indirect test {best_i:.3f} s = "
              f"{best_r + best_s + best_i:.3f} s ({100 * ok:.0f} % solved, max residual "
              f"{np.nanmax(out['residual_px']):.1e} px)")


if __name__ == "__main__":
    main()
