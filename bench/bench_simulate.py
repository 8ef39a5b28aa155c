"""Seconds per rendered frame (one camera) at the demo and the full resolution.

    python bench/bench_simulate.py [--ntu 1.6] [--frames 12] [--rig configs/rig_paper.yaml]

Prints set-up time (ray casting, kernels, backscatter geometry) and the per-frame time of
the line sweep and of Gray code frames, single process; `simulate -j N` runs frames in
N processes.
"""

from __future__ import annotations

from turbid3d_cli.runtime import small_pages_for_numpy

small_pages_for_numpy()  # numpy's memory as the command has it: set before numpy loads

import argparse
import resource
import time
from pathlib import Path

import numpy as np

from turbid3d_cli.config import load_rig, load_scene
from turbid3d_cli.core.render import (FrameRenderer, backscatter_geometry, camera_view,
                                      projector_view, reference_radiance, water_kernels)
from turbid3d_cli.core.scene import build_primitive
from turbid3d_cli.core.sensor import Sensor
from turbid3d_cli.core.water import iop_from_ntu
from turbid3d_cli.stages import simulate as S

ROOT = Path(__file__).resolve().parents[1]


def bench(rig_path, scene_path, ntu, frames):
    rig = load_rig(rig_path)
    scene = load_scene(scene_path)
    r = S._Rig(rig)
    objects = [build_primitive(o) for o in scene.objects]
    t0 = time.perf_counter()
    pv = projector_view(r.calibration["projector"], r.T_rig["projector"], objects,
                        rig.projector.line_blur_px)
    view = camera_view(r.calibration["cam1"], r.T_rig["cam1"], objects, pv,
                       supersample=scene.acquisition.supersample)
    t1 = time.perf_counter()
    iop = iop_from_ntu(ntu, scene.water)
    wk = water_kernels(iop, view, pv, range_bins=scene.acquisition.range_bins,
                           extent_mm=scene.water.extent_mm)
    bs = backscatter_geometry(view, pv, wk) if iop.b > 0 else None
    t2 = time.perf_counter()
    fr = FrameRenderer(view, pv, wk, bs)
    sensor = Sensor(rig.sensor, (view.height, view.width), seed=1,
                    reference_radiance=reference_radiance())
    rng = np.random.default_rng(1)
    out = {}
    for name, seq in (("line sweep", S.line_sweep_for(rig)), ("gray code", S.graycode_for(rig))):
        idx = np.linspace(0, len(seq) - 1, frames).astype(int)
        fr.render(seq, int(idx[0]))  # warm caches
        t = time.perf_counter()
        for i in idx:
            sensor.digitize(sensor.electrons(fr.render(seq, int(i)).total), rng)
        out[name] = ((time.perf_counter() - t) / frames, len(seq))
    print(f"{rig.name}: {view.width}x{view.height}, NTU {ntu:g}")
    print(f"  geometry set-up   {t1 - t0:7.2f} s (per scene and camera)")
    print(f"  water kernels     {t2 - t1:7.2f} s (per NTU and camera)")
    for name, (sec, n) in out.items():
        print(f"  {name:<12} {sec * 1e3:9.1f} ms/frame  -> {n} frames x 2 cameras: "
              f"{sec * n * 2:6.1f} s on one core")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"  peak RSS          {rss:7.0f} MB")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ntu", type=float, default=1.6)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--rig", action="append")
    ap.add_argument("--scene", default=str(ROOT / "configs/scene_default.yaml"))
    args = ap.parse_args()
    rigs = args.rig or [str(ROOT / "configs/rig_demo.yaml"), str(ROOT / "configs/rig_paper.yaml")]
    for rig in rigs:
        bench(rig, args.scene, args.ntu, args.frames)


if __name__ == "__main__":
    main()
