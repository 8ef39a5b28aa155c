"""Speed of `crosscheck` for the whole image at the paper rig's resolution.

    python bench/bench_crosscheck.py [--peaks 2] [--radius 1]

Both cameras see a plane at 1 m (candidate 0) plus a scatter candidate 50 mm in front
(candidate 1; 80 mm behind in camera 2); one direction (camera 1 -> camera 2) and both,
with the trust table. Then the surface check after them (`core.surface.surface_test`)
with every point's sigma at the detection limit (a quarter column: every Trusted1 point is
asked, the worst case) and at the column floor (a bright scene: none is). Then `--fuse`'s
fusion of camera 1's verified points (`core.crosscheck.fuse_points`): with a partner at
every projected pixel, and with camera 2's candidates on a checkerboard (half the
projected pixels empty: the partner is averaged from the search window).
"""

from __future__ import annotations

from turbid3d_cli.runtime import small_pages_for_numpy

small_pages_for_numpy()  # numpy's memory as the command has it: set before numpy loads

import argparse
import time
from pathlib import Path

import numpy as np

from turbid3d_cli.config import load_rig
from turbid3d_cli.core.crosscheck import TRUST_NAMES, crosscheck_camera, fuse_points
from turbid3d_cli.core.rig import nominal_calibration
from turbid3d_cli.core.surface import surface_test
from turbid3d_cli.core.triangulation import camera_rays, column_baseline_mm

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peaks", type=int, default=2)
    ap.add_argument("--radius", type=int, default=1)
    a = ap.parse_args()
    cal = nominal_calibration(load_rig(ROOT / "configs" / "rig_paper.yaml"))
    pts = {}
    for cam in ("cam1", "cam2"):
        o, r = camera_rays(cal, cam)
        s = (1000.0 - o[2]) / r[..., 2]
        p = np.full(r.shape[:2] + (a.peaks, 3), np.nan, np.float32)
        p[..., 0, :] = o + s[..., None] * r
        if a.peaks > 1:  # scatter: in front in camera 1, behind in camera 2 (mirrored)
            off = -50.0 if cam == "cam1" else 80.0
            p[..., 1, :] = o + (s + off)[..., None] * r
        pts[cam] = p
    kw = dict(t_mm=2.0, radius_px=a.radius)
    crosscheck_camera(pts["cam1"][:4, :4], pts["cam2"], cal["cam2"], cal.T("cam2", "cam1"),
                      **kw)
    best1 = best2 = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        r1 = crosscheck_camera(pts["cam1"], pts["cam2"], cal["cam2"], cal.T("cam2", "cam1"),
                               **kw)
        t1 = time.perf_counter()
        r2 = crosscheck_camera(pts["cam2"], pts["cam1"], cal["cam1"], cal.T("cam1", "cam1"),
                               **kw)
        t2 = time.perf_counter()
        best1, best2 = min(best1, t1 - t0), min(best2, t2 - t0)
    counts = np.bincount(r1["trust"].ravel(), minlength=5)
    h, w = pts["cam1"].shape[:2]
    print(f"crosscheck {w} x {h}, K={a.peaks}, radius {a.radius}: camera 1 -> 2 "
          f"{best1:.3f} s, both directions {best2:.3f} s")
    print("  classes (camera 1): " + ", ".join(f"{n} {c}" for n, c in zip(TRUST_NAMES,
                                                                        counts)))
    focal = float(cal.projector.K[0, 0])
    for label, share in (("at the detection limit (all asked)", 0.25),
                         ("at the column floor (none asked)", 0.05)):
        cams = {}
        for cam, r in (("cam1", r1), ("cam2", r2)):
            col = 1000.0 ** 2 / (focal * column_baseline_mm(cal, cam))  # one column at 1 m
            cams[cam] = {"trust": r["trust"], "chosen": r["chosen"], "points": pts[cam],
                         "sigma": np.full(pts[cam].shape[:3], share * col, np.float32),
                         "t_mm": r["t_mm"], "other_index": r["other_index"],
                         "T_cam1": cal[cam].T_dev_cam1,
                         "baseline_mm": column_baseline_mm(cal, cam)}
        surface_test(cams, focal_px=focal)  # (compiled or loaded once)
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            out = surface_test(cams, focal_px=focal)
            best = min(best, time.perf_counter() - t0)
        print(f"  surface check, sigma {label}: {best:.3f} s "
              f"({int(out['cam1']['off'].sum())} demoted in camera 1)")
    trusted = r1["trust"] == 1
    sig1 = np.ones(pts["cam1"].shape[:3], np.float32)
    sparse = pts["cam2"].copy()
    yy, xx = np.indices(sparse.shape[:2])
    sparse[(yy + xx) % 2 == 1] = np.nan
    for label, other in (("a partner at every projected pixel", pts["cam2"]),
                         ("half the projected pixels empty", sparse)):
        args = (r1["chosen_point"], other, r1["pixel"], r1["chosen"], 2.0)
        fkw = dict(sigma=sig1, other_sigma=np.ones(other.shape[:3], np.float32),
                   trusted=trusted, radius_px=a.radius, with_sigma=True)
        fuse_points(*args, **fkw)  # (compiled or loaded once)
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            fused, _ = fuse_points(*args, **fkw)
            best = min(best, time.perf_counter() - t0)
        moved = int((trusted & ~np.all(fused == r1["chosen_point"], axis=-1)).sum())
        print(f"  fusion (--fuse), {label}: {best:.3f} s ({moved} of {int(trusted.sum())} "
              f"Trusted1 points fused)")


if __name__ == "__main__":
    main()
