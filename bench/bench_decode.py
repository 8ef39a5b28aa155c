"""Gray code decoding speed at 1440 x 1080 (the paper's cameras).

    python bench/bench_decode.py [--frames-from-disk]

Prints frames per second of decoding in memory, and through a multi-page TIFF stack
read from disk (the way decode-graycode reads a capture).
"""

from __future__ import annotations

from turbid3d_cli.runtime import small_pages_for_numpy

small_pages_for_numpy()  # numpy's memory as the command has it: set before numpy loads

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from turbid3d_cli.core.graycode import DecodeParams, decode_graycode
from turbid3d_cli.core.patterns import graycode_sequence
from turbid3d_cli.io.stacks import StackReader, write_stack

W, H = 1440, 1080


def synthetic_frames(seq, seed=0):
    """A tilted plane seen by the camera: each pixel sees a smoothly varying projector
    pixel; 12-bit values with shot-like noise."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    pu = np.clip(u * seq.projector_width / W * 0.9 + 20 + 0.00002 * u * v, 0,
                 seq.projector_width - 1).astype(np.int64)
    pv = np.clip(v * seq.projector_height / H * 0.9 + 15, 0,
                 seq.projector_height - 1).astype(np.int64)
    from turbid3d_cli.core.patterns import frame_profile_1d

    frames = []
    for i in range(len(seq)):
        axis, prof = frame_profile_1d(seq, i)
        if axis == "all":
            val = np.full((H, W), prof, np.float32)
        elif axis == "u":
            val = prof[pu].astype(np.float32)
        else:
            val = prof[pv].astype(np.float32)
        img = 30 + 3000 * val + rng.normal(0, 20, (H, W)).astype(np.float32)
        frames.append(np.clip(img, 0, 4095).astype(np.uint16))
    return frames


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    seq = graycode_sequence(912, 1140)  # the paper's projector (DMD native)
    frames = synthetic_frames(seq)
    n = len(seq)
    params = DecodeParams.for_bit_depth(12)
    best = np.inf
    for _ in range(args.repeat):
        t = time.perf_counter()
        m = decode_graycode(lambda i: frames[i], seq, params)
        best = min(best, time.perf_counter() - t)
    print(f"decode in memory : {W}x{H}, {n} frames, {best:.3f} s per capture, "
          f"{n / best:.0f} frames/s ({m.valid.mean():.1%} valid)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cam1.tif"
        write_stack(path, frames, count=n, height=H, width=W, bit_depth=12)
        best = np.inf
        for _ in range(args.repeat):
            t = time.perf_counter()
            with StackReader(path) as rd:
                decode_graycode(rd.frame, seq, params)
            best = min(best, time.perf_counter() - t)
        print(f"decode from TIFF : {best:.3f} s per capture, {n / best:.0f} frames/s")
        best = np.inf
        for _ in range(args.repeat):
            t = time.perf_counter()
            decode_graycode(lambda i: frames[i], seq,
                            DecodeParams.for_bit_depth(12, robust=True))
            best = min(best, time.perf_counter() - t)
        print(f"decode --robust  : {best:.3f} s per capture, {n / best:.0f} frames/s")


if __name__ == "__main__":
    main()
