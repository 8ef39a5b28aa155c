"""`process`: scan -> triangulate -> crosscheck of one capture in one process.

Writes exactly what the three stages write (each artifact with its own stage's
provenance, so any stage can still be rerun on its own from them); it only saves the
interpreter start and numba's cache load of two processes (~0.8 s each at full
resolution).
"""

from __future__ import annotations

import time
from pathlib import Path

from ..config import load_rig
from ..errors import InputError
from ..io.calibration import read_calibration
from ..io.capture import read_capture
from . import crosscheck, scan, triangulate
from .common import QUIET, Reporter


def run(rig_path, capture_path, calibration_path, outdir,
        options: crosscheck.CrosscheckOptions = crosscheck.CrosscheckOptions(),
        reporter: Reporter = QUIET) -> dict:
    capture = read_capture(capture_path)
    missing = [c for c in ("cam1", "cam2") if c not in capture.stacks]
    if missing:
        raise InputError(f"{capture.folder}: has no {' or '.join(missing)} stack; process "
                         f"cross-checks cam1 against cam2 (scan and triangulate one camera "
                         f"with the stage commands)")
    cal = read_calibration(calibration_path)
    missing = [c for c in ("cam1", "cam2") if c not in cal.devices]
    if missing or cal.projector is None:
        raise InputError(f"{calibration_path}: needs cam1, cam2 and the projector; it has "
                         f"{', '.join(sorted(cal.devices))}")
    rig = load_rig(rig_path)
    if (options.t_mode or rig.processing.crosscheck.t_mode) == "fixed":  # t_mm auto: now
        crosscheck.threshold_mm(rig, cal, calibration_path, t_mm=options.t_mm,
                                t_sigma=options.t_sigma)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    seconds = {}
    t0 = time.perf_counter()
    s_scan = scan.run(rig_path, capture_path, out / "peaks.h5", reporter=reporter)
    t1 = time.perf_counter()
    s_tri = triangulate.run(rig_path, out / "peaks.h5", calibration_path, out / "points.h5",
                            reporter=reporter)
    t2 = time.perf_counter()
    s_cc = crosscheck.run(rig_path, out / "points.h5", calibration_path,
                          out / "crosscheck.h5", options, reporter=reporter)
    t3 = time.perf_counter()
    seconds.update(scan=t1 - t0, triangulate=t2 - t1, crosscheck=t3 - t2, total=t3 - t0)
    return {"scan": s_scan, "triangulate": s_tri, "crosscheck": s_cc, "seconds": seconds}
