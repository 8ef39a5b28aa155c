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

With --cold-batch, it times instead what a night of dive data meets: `process` of a batch
of two unseen captures (the capture and a copy of it, made once beside it: 5.7 GB more
disk for the paper rig's) whose stacks are not in the page cache (dropped with
posix_fadvise before each run; Linux), as the batch's wall time and each capture's
seconds: the disk then sets the pace. This VM's disk is cached by its host at times (a
file read lately comes at 1-2 GB/s, one not read for hours at ~0.4 GB/s); --read-mbps N
caps the reads of `process` at N MB/s (a blkio cgroup; Linux, root, cgroup v1) to time a
disk of that speed.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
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


def _drop_from_page_cache(paths):
    for p in paths:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)  # (a fresh copy's dirty pages cannot be dropped)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def _throttled(path, mbps):
    """A preexec_fn that puts the child in a blkio cgroup reading at most `mbps` MB/s from
    the disk that holds `path` (None: no cap)."""
    if not mbps:
        return None
    dev = os.stat(path).st_dev
    block = Path(f"/sys/dev/block/{os.major(dev)}:{os.minor(dev)}")
    if (block / "partition").exists():  # the cap is the whole disk's
        block = block.resolve().parent
    root = Path("/sys/fs/cgroup/blkio")
    if not (block / "dev").is_file() or not root.is_dir():
        sys.exit(f"--read-mbps needs a block device under {path} (not {block}) and cgroup "
                 f"v1's blkio controller at {root}")
    disk = (block / "dev").read_text().strip()
    group = root / "turbid3d_bench"
    group.mkdir(exist_ok=True)
    (group / "blkio.throttle.read_bps_device").write_text(f"{disk} {int(mbps * 1e6)}")
    tasks = group / "tasks"
    return lambda: tasks.write_text(str(os.getpid()))


def _cold_batch(rig, cap, cal, reps, mbps=None):
    copy = Path(cap).parent / (Path(cap).name + "_copy")
    if not (copy / "capture.yaml").is_file():
        print(f"copying {cap} to {copy} (once) ...", flush=True)
        part = copy.with_name(copy.name + ".part")  # (a copy cut short is not taken)
        shutil.rmtree(part, ignore_errors=True)
        shutil.copytree(cap, part)
        os.replace(part, copy)
    stacks = sorted(Path(cap).glob("cam*.tif")) + sorted(copy.glob("cam*.tif"))
    walls, each = [], [[], []]
    for _ in range(reps):
        with tempfile.TemporaryDirectory(dir="/tmp") as tmp:
            _drop_from_page_cache(stacks)
            out, empty = Path(tmp) / "dive", Path(tmp) / "cache"
            empty.mkdir()
            walls.append(_timed(["process", rig, cap, copy, cal, "-o", out],
                                env=dict(os.environ, TURBID3D_CACHE=str(empty)),
                                preexec_fn=_throttled(cap, mbps)))
            with open(out / "process_summary.csv", newline="") as f:
                for i, row in enumerate(csv.DictReader(f)):
                    each[i].append(float(row["seconds"]))
    cap_text = f", reads capped at {mbps:g} MB/s" if mbps else ""
    print(f"cold batch of 2 unseen captures ({cap} and its copy{cap_text}), {reps} runs: "
          f"wall median "
          f"{statistics.median(walls):.2f} s (best {min(walls):.2f}, worst {max(walls):.2f});"
          f" per capture, median: first {statistics.median(each[0]):.2f} s, second "
          f"{statistics.median(each[1]):.2f} s")


def _timed(args, env=None, preexec_fn=None):
    t0 = time.perf_counter()
    subprocess.run(T3D + [str(a) for a in args], check=True, stdout=subprocess.DEVNULL,
                   env=env, preexec_fn=preexec_fn)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, help="a line-sweep capture folder")
    ap.add_argument("--calibration", type=Path, help="its calibration.yaml")
    ap.add_argument("--rig", type=Path, default=RIG)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--cold-batch", action="store_true",
                    help="time a batch of two unseen captures read from disk (Linux)")
    ap.add_argument("--read-mbps", type=float,
                    help="with --cold-batch: cap the reads at this many MB/s (root)")
    a = ap.parse_args()
    if a.read_mbps and not a.cold_batch:
        ap.error("--read-mbps caps the reads of --cold-batch; give both")
    if a.capture:
        cap, cal = a.capture, a.calibration
    else:
        cap, cal = _capture()
    if a.cold_batch:
        _cold_batch(a.rig, cap, cal, a.reps, a.read_mbps)
        return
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
