"""Speed and memory of `scan` (high-pass + top-K peaks) per camera.

    python bench/bench_scan.py [--frames 900] [--width 1440] [--height 1080] [--peaks 2]

1. from memory: an in-memory uint16 cube fed as overlapping views;
   ... and with the paper rig's depth gate (`scan --calibration`: each tile filtered and
   searched only in the frames that can triangulate inside 300-2000 mm);
2. end to end from an uncompressed multi-page TIFF (written first, so it is in the page
   cache), through the stage's own reader loop (noise estimate, refinement and the
   clipped-peak check of the 12-bit stack included, as `scan` runs it); and with the
   depth gate, as `scan --calibration` and `process` run it.

Other processes may share the machine: each figure is the best and the median of
repeated runs, plus a CPU-time figure (2 x frames / CPU seconds of this process) that
says what the 2 cores would give if they were ours alone.

The synthetic stack is a line sweeping across the image (every row has a peak in every
frame, as in a real scan) on a noisy backscatter-like hump. Memory: the scanner's state,
the tracemalloc peak of the scan, and the peak anonymous RSS (file-backed pages of the
memory-mapped TIFF are page cache, reported apart).

Like every bench here it runs with the command's small memory pages
(`turbid3d_cli.runtime`): the in-memory cube, 2.8 GB of numpy array, then reads ~5 %
slower than in huge pages (1,687 against 1,769 frames/s, 2026-12-14); a TIFF's pages are
the page cache's, which that setting does not touch.
"""

from __future__ import annotations

from turbid3d_cli.runtime import small_pages_for_numpy

small_pages_for_numpy()  # numpy's memory as the command has it: set before numpy loads

import argparse
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

import numba as nb
import numpy as np

from turbid3d_cli.config import load_rig
from turbid3d_cli.core.highpass import design_highpass
from turbid3d_cli.core.peaks import TILE, PeakScanner, block_plan, tile_shape
from turbid3d_cli.core.rig import nominal_calibration
from turbid3d_cli.core.triangulation import frame_windows
from turbid3d_cli.io.stacks import StackReader, write_stack
from turbid3d_cli.stages.scan import MAPPED_BATCH, scan_camera

ROOT = Path(__file__).resolve().parents[1]


def _status(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key):
            return int(line.split()[1]) * 1024
    return 0


class RssSampler:
    """Peak RssAnon / RssFile sampled every 5 ms in a thread."""

    def __init__(self):
        self.anon = self.file = 0
        self._stop = False

    def __enter__(self):
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        while not self._stop:
            self.anon = max(self.anon, _status("RssAnon"))
            self.file = max(self.file, _status("RssFile"))
            time.sleep(0.005)

    def __exit__(self, *exc):
        self._stop = True
        self._t.join()


def synthetic_frames(n, h, w, seed=0):
    rng = np.random.default_rng(seed)
    noise = rng.normal(0, 3, (8, h, w)).astype(np.float32)
    cols = np.arange(w, dtype=np.float32)
    for p in range(n):
        hump = 200 + 300 * np.exp(-0.5 * ((p - n / 2) / (n / 6)) ** 2)
        line = 600 * np.exp(-0.5 * ((cols - p * w / n) / 0.8) ** 2)
        yield np.clip(hump + line[None, :] + noise[p % 8], 0, 4095).astype(np.uint16)


def _fps(n, walls, cpus):
    """best / median frames per second, and the best CPU-time figure (frames per second
    if the 2 cores were ours alone: 2 x frames / CPU seconds)."""
    return (n / min(walls), n / float(np.median(walls)), 2 * n / min(cpus))


@nb.njit(parallel=True, cache=True)
def _one_pass(cube, out):
    """Read every sample once, in the scanner's order (bands of 8 rows, frame-major)."""
    n, h, w = cube.shape
    for band in nb.prange((h + 7) // 8):
        for p in range(n):
            for m in range(band * 8, min(h, band * 8 + 8)):
                for j in range(w):
                    out[m, j] += cube[p, m, j]


@nb.njit(parallel=True, cache=True)
def _ring_only(cube, out, half, guard):
    """The temporal ring's running sum alone (five reads per sample, no output)."""
    n, h, w = cube.shape
    for band in nb.prange((h + 7) // 8):
        for p in range(half + 1, n - half):
            for m in range(band * 8, min(h, band * 8 + 8)):
                for j in range(w):
                    enter = np.int32(cube[p + half, m, j]) - np.int32(cube[p - half - 1, m, j])
                    leave = np.int32(cube[p + guard, m, j]) - np.int32(cube[p - guard - 1, m, j])
                    out[m, j] += enter - leave + np.int32(cube[p, m, j])


def bench_floor(cube, design, reps=3):
    """frames/s of one read of the cube, and of the temporal ring alone: what this machine
    allows any scanner of this design."""
    out = np.zeros(cube.shape[1:], np.int32)
    _one_pass(cube[:4], out)
    _ring_only(cube[:30], out, design.half_window, design.guard)
    t1 = min(_timed(lambda: _one_pass(cube, out)) for _ in range(reps))
    t2 = min(_timed(lambda: _ring_only(cube, out, design.half_window, design.guard))
             for _ in range(reps))
    return cube.shape[0] / t1, cube.shape[0] / t2


def _timed(f):
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def gate_windows(shape, nframes):
    """The paper rig's depth gate (300-2000 mm) on its nominal calibration, as `scan
    --calibration` computes it for camera 1 (the synthetic sweep spans the projector)."""
    rig = load_rig(ROOT / "configs" / "rig_paper.yaml")
    cal = nominal_calibration(rig)
    tri = rig.processing.triangulate
    step = cal.projector.width / nframes
    win = frame_windows(cal["cam1"], cal.projector, start_px=0.0, step_px=step,
                        nframes=nframes, depth_range_mm=(tri.depth_min_mm, tri.depth_max_mm),
                        tile=TILE)
    assert win.shape[:2] == tile_shape(shape)
    return win


def bench_memory(cube, design, peaks, threshold, batch=MAPPED_BATCH, reps=5, windows=None):
    n, h, w = cube.shape
    s = PeakScanner((h, w), n, design, peaks=peaks, threshold=threshold, windows=windows)
    plan = block_plan(n, design, batch)
    s.feed(cube[plan[0][0]:plan[0][1]], plan[0][0])  # compile / warm up outside the timing
    walls, cpus = [], []
    for _ in range(reps):
        s = PeakScanner((h, w), n, design, peaks=peaks, threshold=threshold,
                        windows=windows)
        t0, c0 = time.perf_counter(), time.process_time()
        for lo, hi in plan:
            s.feed(cube[lo:hi], lo)
        s.result()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return _fps(n, walls, cpus), s.state_bytes, s.filtered_fraction


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--width", type=int, default=1440)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--peaks", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3, help="repetitions of the TIFF scan")
    a = ap.parse_args()
    n, h, w = a.frames, a.height, a.width
    # the paper rig's optics: 1 px line, 0.5 px blur, f_projector / f_camera = 1459 / 2318
    design = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5,
                             footprint_px=1459 / 2318)
    print(f"scan benchmark: {w} x {h}, {n} frames, K = {a.peaks}, filter {design.to_dict()}")
    cube = np.empty((n, h, w), np.uint16)
    for i, f in enumerate(synthetic_frames(n, h, w)):
        cube[i] = f
    one, ring = bench_floor(cube, design)
    print(f"  floor            : one read of the cube {one:8.0f} frames/s; the temporal ring's "
          f"five reads alone {ring:.0f} frames/s")
    (best, med, cpu), state, _ = bench_memory(cube, design, a.peaks, 30.0)
    print(f"  from memory      : {best:8.0f} frames/s best, {med:.0f} median "
          f"(CPU-time figure {cpu:.0f}; scanner state {state / 2**20:.0f} MB)")
    if (h, w) == (1080, 1440):
        (best, med, cpu), _, frac = bench_memory(cube, design, a.peaks, 30.0,
                                                 windows=gate_windows((h, w), n))
        print(f"  ... depth gate   : {best:8.0f} frames/s best, {med:.0f} median "
              f"(CPU-time figure {cpu:.0f}; {100 * frac:.0f} % of the sweep filtered: the "
              f"paper rig's 300-2000 mm on its nominal calibration)")

    with tempfile.TemporaryDirectory(dir="/tmp") as tmp:
        path = Path(tmp) / "cam1.tif"
        write_stack(path, iter(cube), count=n, height=h, width=w, bit_depth=12)
        del cube
        walls, cpus, anon, peaks_t = [], [], [], []
        with StackReader(path, max_value=4095) as reader:  # warm-up: loads the compiled code of the stage
            scan_camera(reader, design, nframes=n, peaks=a.peaks, threshold="auto",
                        threshold_sigma=6.0, interpolator="gaussian")
        base = _status("RssAnon")  # interpreter, numpy, numba runtime and compiled code
        for rep in range(a.reps):
            tracemalloc.start()
            with RssSampler() as rss, StackReader(path, max_value=4095) as reader:
                t0, c0 = time.perf_counter(), time.process_time()
                pk, info = scan_camera(reader, design, nframes=n, peaks=a.peaks,
                                       threshold="auto", threshold_sigma=6.0,
                                       interpolator="gaussian")
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            anon.append(rss.anon)
            peaks_t.append(peak)
            if rep < a.reps - 1:
                del pk
        best, med, cpu = _fps(n, walls, cpus)
        print(f"  from TIFF (total): {best:8.0f} frames/s best, {med:.0f} median "
              f"(CPU-time figure {cpu:.0f}; {min(walls):.2f} s incl. noise estimate and "
              f"refinement)")
        if (h, w) == (1080, 1440):  # as `scan --calibration` and `process` run it
            gwin = gate_windows((h, w), n)
            gwalls, gcpus = [], []
            for rep in range(a.reps + 1):  # the first: warm-up of the gated path
                with StackReader(path, max_value=4095) as reader:
                    t0, c0 = time.perf_counter(), time.process_time()
                    scan_camera(reader, design, nframes=n, peaks=a.peaks, threshold="auto",
                                threshold_sigma=6.0, interpolator="gaussian", windows=gwin)
                    if rep:
                        gwalls.append(time.perf_counter() - t0)
                        gcpus.append(time.process_time() - c0)
            best, med, cpu = _fps(n, gwalls, gcpus)
            print(f"  ... depth gate   : {best:8.0f} frames/s best, {med:.0f} median "
                  f"(CPU-time figure {cpu:.0f}; {min(gwalls):.2f} s)")
        print(f"  memory           : tracemalloc peak {max(peaks_t) / 2**20:.0f} MB; RssAnon "
              f"peak {max(anon) / 2**20:.0f} MB = {base / 2**20:.0f} MB before the scan "
              f"(runtime) + {(max(anon) - base) / 2**20:.0f} MB; page cache of the mapped "
              f"TIFF (RssFile) {rss.file / 2**20:.0f} MB")
        found = np.isfinite(pk.position[0]).mean()
        print(f"  sanity           : {100 * found:.1f} % of pixels with a peak, noise "
              f"{info['noise_dn']:.2f} DN, threshold {info['threshold_dn']:.1f} DN")


if __name__ == "__main__":
    main()
