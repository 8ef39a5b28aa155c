"""`process`: scan -> triangulate -> crosscheck of one or many captures in one process.

Writes exactly what the three stages write (each artifact with its own stage's
provenance, so any stage can still be rerun on its own from them); it saves the
interpreter start and numba's cache load of two processes (~0.8 s each at full
resolution), once per batch of captures, and re-reading the artifacts it has just written
(each stage's arrays pass to the next in memory, `io.hdf5.Kept`).

A capture's artifacts are one set: a run that fails part-way removes what it wrote and
what an earlier run left beside it (`OUTPUTS`), so no mix of new and old artifacts, and
no old set, looks like this run's result; a folder it created is removed again. A run
that is stopped (Ctrl-C, SIGTERM, SIGHUP) or that the machine stops (an OSError: a full
disk) says nothing against its inputs: it puts the earlier run's set back as it was. One
run at a time writes into a folder (`io.atomic.exclusive`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import time
from pathlib import Path

from .. import __version__
from ..config import load_rig
from ..errors import InputError, Terminated, Turbid3dError, stop_noted
from ..io.calibration import read_calibration
from ..io.atomic import exclusive, signals_held, write_text
from ..io.capture import read_capture
from ..io.hdf5 import Kept, read_artifact
from ..io.images import png_is_whole
from ..io.ply import ply_is_whole
from . import crosscheck, scan, triangulate
from .common import (CHECKSUM, CALIBRATION_ATTR, QUIET, Memo, Reporter,
                     check_sweep_geometry, checksum_file, describe_inputs,
                     recorded_parameters)

#: what `run` writes into a capture's output folder
OUTPUTS = ("peaks.h5", "points.h5") + tuple(
    f.name for f in crosscheck.output_files("crosscheck.h5").values())
#: the batch's one-row-per-capture summary in OUTDIR (rewritten after every capture)
SUMMARY = "process_summary.csv"
SUMMARY_FIELDS = ("capture", "output", "status", "error", "cam1_noise_dn", "cam1_peaks",
                  "cam1_clipped_peaks", "cam1_trusted1", "cam1_untrusted",
                  "cam1_trusted1_confirmed_pct", "seconds")


def run(rig_path, capture_path, calibration_path, outdir,
        options: crosscheck.CrosscheckOptions = crosscheck.CrosscheckOptions(),
        reporter: Reporter = QUIET, *, check=True, memo: Memo | None = None) -> dict:
    """scan -> triangulate -> crosscheck of one capture into `outdir` (`check=False`: the
    caller already ran `check_calibration`; `memo`: what follows from the calibration
    alone, kept across a batch's captures)."""
    capture = read_capture(capture_path)
    missing = [c for c in ("cam1", "cam2") if c not in capture.stacks]
    if missing:
        raise InputError(f"{capture.folder}: has no {' or '.join(missing)} stack; process "
                         f"cross-checks cam1 against cam2 (scan and triangulate one camera "
                         f"with the stage commands)")
    if check:
        check_calibration(rig_path, calibration_path, options)
    out = Path(outdir)
    created = [d for d in (out, *out.parents) if not d.exists()]  # deepest first
    out.mkdir(parents=True, exist_ok=True)
    try:
        with exclusive(out):  # another turbid3d writing here is refused, not mixed in
            summary = _run_stages(rig_path, capture_path, calibration_path, out, options,
                                  reporter, memo)
    except BaseException:
        _remove_created(created)
        raise
    return summary


def _run_stages(rig_path, capture_path, calibration_path, out, options, reporter, memo):
    seconds = {}
    keep = Kept()  # each stage's arrays pass to the next in memory, not re-read
    earlier = None
    try:
        with signals_held():  # a Ctrl-C half-way would hide part of the earlier set
            earlier = _set_aside(out)  # (which puts back what it had, if it fails)
    except (KeyboardInterrupt, Terminated):  # held, and raised once it was all aside
        if earlier is not None:
            with signals_held():
                _put_back(earlier)  # nothing replaced yet: every output as it was
        raise
    try:
        t0 = time.perf_counter()
        s_scan = scan.run(rig_path, capture_path, out / "peaks.h5", reporter=reporter,
                          calibration=calibration_path, keep=keep, memo=memo)
        t1 = time.perf_counter()
        s_tri = triangulate.run(rig_path, out / "peaks.h5", calibration_path,
                                out / "points.h5", reporter=reporter, keep=keep, memo=memo)
        t2 = time.perf_counter()
        s_cc = crosscheck.run(rig_path, out / "points.h5", calibration_path,
                              out / "crosscheck.h5", options, reporter=reporter, keep=keep)
        t3 = time.perf_counter()
    except (KeyboardInterrupt, Terminated, OSError):  # stopped, or the machine said no
        with signals_held():  # (a full disk): nothing against the capture, so the folder
            _discard(out, earlier)  # as it was found; a second Ctrl-C waits for it
        raise
    except BaseException as exc:  # bad input or a bug: leave no set that looks current
        stop = stop_noted()  # unless it is a stop that a library turned into its error
        with signals_held():
            if stop is not None:
                _discard(out, earlier)
            else:
                _discard(out)
                _drop(earlier)
        if stop is not None:
            raise stop from exc
        raise
    _drop(earlier)
    seconds.update(scan=t1 - t0, triangulate=t2 - t1, crosscheck=t3 - t2, total=t3 - t0)
    return {"scan": s_scan, "triangulate": s_tri, "crosscheck": s_cc, "seconds": seconds}


def up_to_date(rig_path, capture_path, calibration_path, outdir,
               options: crosscheck.CrosscheckOptions = crosscheck.CrosscheckOptions()):
    """The summary of an earlier `run` into `outdir` (counts only, no timings) if all its
    outputs are there, complete, and were made by this version of turbid3d from these
    very rig, capture and calibration files (by checksum, so a file moved or touched
    still counts, an edited one does not) with these cross-check settings; else None.
    Bad input is not judged here: `run` reports it."""
    out = Path(outdir)
    if not all((out / name).is_file() for name in OUTPUTS):
        return None
    for name in OUTPUTS:  # the clouds and the class map have no provenance of their own
        if ((name.endswith(".ply") and not ply_is_whole(out / name))  # (a copy cut short)
                or (name.endswith(".png") and not png_is_whole(out / name))):
            return None
    try:
        capture = read_capture(capture_path)
        rig = load_rig(rig_path)
        cal = read_calibration(calibration_path)
        want = recorded_parameters(crosscheck.parameters(rig, cal, calibration_path, options))
        rig_sum, cal_sum = checksum_file(rig_path), checksum_file(calibration_path)
        stacks = [capture.stacks[c] for c in ("cam1", "cam2") if c in capture.stacks]
        # the capture's files in order: a folder stack's frames renamed into another
        # order hold the same checksums, but are another sweep
        frames = [d[CHECKSUM] for d in describe_inputs([capture.folder / "capture.yaml"]
                                                         + stacks)]
        made_from = {  # artifact -> checksums its provenance must list among its inputs
            "peaks.h5": {rig_sum} | set(frames),
            "points.h5": {rig_sum, cal_sum, checksum_file(out / "peaks.h5")},
            "crosscheck.h5": {rig_sum, cal_sum, checksum_file(out / "points.h5")}}
        summary = {"seconds": {}, "up_to_date": True}
        for name, kind in (("peaks.h5", "peaks"), ("points.h5", "points"),
                           ("crosscheck.h5", "crosscheck")):
            with read_artifact(out / name, kind) as a:
                prov = a.provenance
                listed = [d.get(CHECKSUM) for d in prov.get("inputs", [])]
                if prov.get("tool_version") != __version__ or not made_from[name] <= set(listed):
                    return None
                if kind == "peaks":
                    if not _in_order(frames, listed):
                        return None
                    if a.attrs.get(CALIBRATION_ATTR, cal_sum) != cal_sum:
                        return None  # gated with another calibration
                    summary["scan"] = {cam: {
                        "noise_dn": float(a.file[cam].attrs.get("noise_dn", float("nan"))),
                        "peaks_found": int(a[f"{cam}/count"].sum()),
                        "saturated_peaks": a.file[cam].attrs.get("saturated_peaks", "")}
                        for cam in a.attrs["cameras"]}
                if kind == "crosscheck":
                    got = prov.get("parameters", {})
                    if ({k: v for k, v in got.items() if k != "calibration"}
                            != {k: v for k, v in want.items() if k != "calibration"}):
                        return None
                    summary["crosscheck"] = {"counts": a.attrs["class_counts"],
                                             "agreement": a.attrs["agreement"]}
    except (Turbid3dError, OSError, KeyError, TypeError, ValueError):
        if stop_noted() is not None:  # a stop that a library turned into its own error
            raise stop_noted() from None
        return None  # unreadable or of another layout: made again
    return summary


def _in_order(part, whole) -> bool:
    """`part` is a contiguous run of `whole`."""
    n = len(part)
    return any(whole[i:i + n] == part for i in range(len(whole) - n + 1))


def _set_aside(out) -> dict:
    """An earlier run's outputs in `out`, kept aside (a hard link beside each, or the file
    itself moved there where the file system has no hard links) so that a stopped run can
    put them back: {path: kept copy}."""
    kept = {}
    try:
        for name in OUTPUTS:
            path = out / name
            for stale in sorted(out.glob(f".{name}.earlier-*")):  # of a run killed
                if path.exists():  # outright (SIGKILL, power): no one else writes here
                    stale.unlink()
                else:  # moved aside where hard links are not to be had: put back
                    os.replace(stale, path)
            if not path.is_file():
                continue
            aside = out / f".{name}.earlier-{os.getpid()}"
            aside.unlink(missing_ok=True)
            try:
                os.link(path, aside)
            except OSError:  # no hard links here (exFAT, some network shares)
                os.replace(path, aside)
            kept[path] = aside
    except BaseException:  # part-way (the disk said no): what is aside goes back
        _put_back(kept)
        raise
    return kept


def _put_back(kept):
    """The outputs `_set_aside` kept, back at their paths (where a run replaced one, the
    earlier file replaces it again)."""
    for path, aside in kept.items():
        if path.exists() and os.path.samefile(path, aside):  # not replaced yet (rename
            aside.unlink()  # between two links of one file would leave both)
        else:
            os.replace(aside, path)


def _drop(kept):
    for aside in kept.values():
        aside.unlink(missing_ok=True)


def _discard(out, earlier=None):
    """Remove the outputs; with `earlier` (`_set_aside`), put the earlier run's outputs
    back instead."""
    earlier = earlier or {}
    for name in OUTPUTS:
        if out / name not in earlier:
            (out / name).unlink(missing_ok=True)
    _put_back(earlier)


def _remove_created(created):
    """Remove the folders made for a run (`created`, deepest first), unless something else
    is in one now."""
    for d in created:
        if any(d.iterdir()):
            break
        d.rmdir()


def check_calibration(rig_path, calibration_path, options):
    """What the cross-check will need of the calibration, checked before any scanning."""
    cal = read_calibration(calibration_path)
    missing = [c for c in ("cam1", "cam2") if c not in cal.devices]
    if missing or cal.projector is None:
        raise InputError(f"{calibration_path}: needs cam1, cam2 and the projector; it has "
                         f"{', '.join(sorted(cal.devices))}")
    rig = load_rig(rig_path)
    check_sweep_geometry(rig, cal, calibration_path)
    crosscheck.parameters(rig, cal, calibration_path, options)  # t_mm auto, or refused


def _folder_name(capture):
    """The capture's folder name as given (`.` and `..` made absolute, a symlink's own
    name kept: dive3/scan_0001 -> sim/scan_ntu0.3 goes to DIR/scan_0001)."""
    p = Path(os.path.abspath(capture))
    return (p if p.is_dir() else p.parent).name  # a folder, or its capture.yaml


def output_dirs(capture_paths, outdir, *, each=False):
    """Where each capture's artifacts go: OUTDIR itself for one capture (unless `each`),
    OUTDIR/<capture folder name> for several (names must then differ)."""
    out = Path(outdir)
    if len(capture_paths) == 1 and not each:
        return [out]
    seen = {}
    for c in capture_paths:
        name = _folder_name(c)
        if name in seen:
            same = Path(seen[name]).resolve() == Path(c).resolve()
            raise InputError(f"{c}: " + ("given twice" if same else
                             f"has the folder name {name!r} of {seen[name]} too, and each "
                             f"capture of a batch goes to {out}/<folder name>; rename one, or "
                             f"process them one at a time"))
        seen[name] = c
    return [out / name for name in seen]


def run_batch(rig_path, capture_paths, calibration_path, outdir,
              options: crosscheck.CrosscheckOptions = crosscheck.CrosscheckOptions(),
              reporter: Reporter = QUIET, on_done=None, each=True, resume=False):
    """`run` for every capture, in one process (numba's compiled kernels load once), each
    into OUTDIR/<folder name> (`output_dirs`). A capture that fails with an expected
    error (bad input) is reported and skipped; the others still run. A bug stops the
    batch, naming the capture. OUTDIR/process_summary.csv gets one row per capture
    (status, error, camera 1's noise, peaks, clipped peaks, Trusted1 and Untrusted
    counts, how many of its Trusted1 camera 2 confirms, seconds), rewritten after each, so
    an interrupted batch still has one. `on_done(capture, outdir, summary or None, error
    or None)` is called after each. With `resume`, a capture whose outputs are `up_to_date` is not
    processed again (its row says so); into a folder that cannot be written, `resume`
    only tells whether every capture is up to date (`_check_read_only`). Returns the list
    of (capture, error) that failed."""
    outs = output_dirs(capture_paths, outdir, each=each)
    check_calibration(rig_path, calibration_path, options)  # shared: fail once, up front
    if resume and Path(outdir).is_dir() and not os.access(outdir, os.W_OK):
        return _check_read_only(rig_path, capture_paths, calibration_path, outdir, outs,
                                options, on_done)
    Path(outdir).mkdir(parents=True, exist_ok=True)
    # the batch's folder (its summary) is this batch's; `run` holds each capture's own
    whole = contextlib.nullcontext() if Path(outdir) in outs else exclusive(outdir)
    with whole:
        return _batch(rig_path, capture_paths, calibration_path, outdir, outs, options,
                      reporter, on_done, resume)


def _check_read_only(rig_path, capture_paths, calibration_path, outdir, outs, options,
                     on_done):
    """--resume into a folder this process cannot write (a read-only mount of a night's
    results): nothing can be processed or written there (no lock, no summary), but whether
    every capture is up to date can be told. Each that is goes to `on_done` as up to
    date; InputError naming those that are not."""
    stale = []
    for cap, out in zip(capture_paths, outs):
        done = up_to_date(rig_path, cap, calibration_path, out, options)
        if done is None:
            stale.append(str(cap))
        elif on_done is not None:
            on_done(cap, out, done, None)
    if stale:
        raise InputError(f"{outdir}: cannot be written (read-only or not yours), and "
                         f"{len(stale)} of {len(outs)} captures are not up to date there: "
                         f"{', '.join(stale)}; process them into a folder you can write (-o)")
    return []


def _batch(rig_path, capture_paths, calibration_path, outdir, outs, options, reporter,
           on_done, resume):
    failed, rows = [], []
    memo = Memo()  # the cameras' rays and gate windows: one calibration for the whole batch
    for i, (cap, out) in enumerate(zip(capture_paths, outs)):
        if stop_noted() is not None:  # a stop a library swallowed in the capture before,
            _stopped_summary(outdir, rows, capture_paths, outs, i, None, started=False)
            raise stop_noted()  # which finished: the batch stops before the next one
        try:  # (hashing a capture for --resume takes a second or more: it can be stopped)
            done = (up_to_date(rig_path, cap, calibration_path, out, options) if resume
                    else None)
            if stop_noted() is not None:  # swallowed without an error (in a __del__)
                raise stop_noted()
        except (KeyboardInterrupt, Terminated):
            _stopped_summary(outdir, rows, capture_paths, outs, i, None)
            raise
        if done is not None:
            rows.append(_summary_row(cap, out, done, None))
            _write_summary(Path(outdir) / SUMMARY, rows)
            _tell(on_done, (cap, out, done, None), outdir, rows, capture_paths, outs, i)
            continue
        try:
            summary = run(rig_path, cap, calibration_path, out, options, reporter=reporter,
                          check=False, memo=memo)
        except Turbid3dError as exc:
            if stop_noted() is not None:  # a stop that surfaced as an input error
                _stopped_summary(outdir, rows, capture_paths, outs, i, None)
                raise stop_noted() from exc
            failed.append((cap, exc))
            rows.append(_summary_row(cap, out, None, exc))
            _write_summary(Path(outdir) / SUMMARY, rows)
            _tell(on_done, (cap, out, None, exc), outdir, rows, capture_paths, outs, i)
            continue
        except (OSError, KeyboardInterrupt, Terminated) as exc:  # the machine (a full
            # disk, permissions) or the user stops the batch, but the summary says where
            _stopped_summary(outdir, rows, capture_paths, outs, i,
                             exc if isinstance(exc, OSError) else None)
            raise
        except Exception as exc:  # a bug: stop, and say where the batch got to
            if stop_noted() is not None:  # a stop that surfaced as another error
                _stopped_summary(outdir, rows, capture_paths, outs, i, None)
                raise stop_noted() from exc
            raise RuntimeError(
                f"while processing {cap} (capture {i + 1} of {len(outs)}; "
                f"{i - len(failed)} done, {len(outs) - i - 1} not started): "
                f"{type(exc).__name__}: {exc}") from exc
        rows.append(_summary_row(cap, out, summary, None))
        _write_summary(Path(outdir) / SUMMARY, rows)
        _tell(on_done, (cap, out, summary, None), outdir, rows, capture_paths, outs, i)
    return failed


def _tell(on_done, args, outdir, rows, capture_paths, outs, i):
    """`on_done(*args)` for capture i, done and in the summary. If telling it stops the
    batch (stdout's reader left, `process ... | head -1`; a stop), the summary still lists
    the captures after it, as not started."""
    if on_done is None:
        return
    try:
        on_done(*args)
    except (OSError, KeyboardInterrupt, Terminated):
        _stopped_summary(outdir, rows, capture_paths, outs, i + 1, None, started=False)
        raise


def _stopped_summary(outdir, rows, capture_paths, outs, i, error, *, started=True):
    """The summary of a batch stopped at capture i: it failed (`error`, the machine's) or
    was stopped, and the rest did not start (`started=False`: nor did capture i)."""
    rows = rows + ([_summary_row(capture_paths[i], outs[i], None, error or "",
                                 status="failed" if error else "stopped")] if started else [])
    rows += [_summary_row(c, o, None, None, status="not started")
             for c, o in zip(capture_paths[i + int(started):], outs[i + int(started):])]
    with contextlib.suppress(OSError):  # (it may not fit on a full disk either)
        _write_summary(Path(outdir) / SUMMARY, rows)


def _summary_row(cap, out, s, error, status=None):
    if status is None:
        status = "failed" if error else "up to date" if s.get("up_to_date") else "ok"
    row = {"capture": str(cap), "output": str(out), "status": status,
           "error": str(error) if error else ""}
    if s is not None:
        counts = s["crosscheck"]["counts"]["cam1"]
        seen = s["crosscheck"]["agreement"].get("cam1_trusted1_seen_by_cam2_as", {})
        total = sum(seen.values())
        row.update(cam1_noise_dn=f"{s['scan']['cam1']['noise_dn']:.3f}",
                   cam1_peaks=s["scan"]["cam1"]["peaks_found"],
                   cam1_clipped_peaks=s["scan"]["cam1"].get("saturated_peaks", ""),
                   cam1_trusted1=counts["Trusted1"],
                   cam1_untrusted=sum(v for k, v in counts.items()
                                      if k.startswith("Untrusted")),
                   cam1_trusted1_confirmed_pct=(f"{100 * seen.get('Trusted1', 0) / total:.1f}"
                                                if total else ""),
                   seconds=(f"{s['seconds']['total']:.2f}" if "total" in s["seconds"]
                            else ""))
    return row


def _write_summary(path, rows):
    """The batch's rows, after the rows an earlier batch wrote there of captures this one
    does not list (a rerun of one capture into a night's folder keeps the night's)."""
    ours = {_output_key(r.get("output")) for r in rows}
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_FIELDS, restval="", lineterminator="\n")
    w.writeheader()
    w.writerows([r for r in _earlier_rows(path) if _output_key(r.get("output")) not in ours])
    w.writerows(rows)
    write_text(path, buf.getvalue())


def _earlier_rows(path):
    """The rows of an earlier summary at `path` (none where there is none, or it is not
    one: another header, unreadable)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            if tuple(reader.fieldnames or ()) != SUMMARY_FIELDS:
                return []
            return [{k: v for k, v in r.items() if k in SUMMARY_FIELDS} for r in reader]
    except (OSError, UnicodeDecodeError, csv.Error):
        return []


def _output_key(output):
    """A row's capture in the batch's folder: its output folder's name (a batch writes
    each capture into DIR/<capture folder name>, the names unique), whatever the working
    directory the path was written from."""
    return os.path.basename(os.path.normpath(str(output or "")))
