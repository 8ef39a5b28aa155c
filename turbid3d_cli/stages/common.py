"""What every stage shares: provenance records, checksums, progress reporting, and the
check that an artifact fits the calibration."""

from __future__ import annotations

import datetime as _dt
import json
import mmap
import os
import re
import sys
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import blake3
import numpy as np

from .. import __version__
from ..config import to_plain
from ..core.rig import nominal_calibration
from ..core.triangulation import sweep_geometry_problem
from ..errors import InputError
from ..io.atomic import refuse_special
from ..io.stacks import StackReader, folder_frames

#: the checksum of every input in provenance, and its key there: BLAKE3 (hex), a
#: cryptographic hash that runs at ~4.8 GB/s on one core here (a mapped file) against
#: SHA-256's 1.3 GB/s, so a fresh full-resolution capture (two 2.8 GB stacks) is hashed in
#: ~0.6 s on two cores, not ~4-6 s;
#: `b3sum` (or Python's blake3 package) verifies a recorded value
CHECKSUM = "blake3"
#: the attribute with the checksum of the calibration an artifact was made with (peaks: the
#: one the scan was gated with; points: the one they were triangulated with)
CALIBRATION_ATTR = f"calibration_{CHECKSUM}"
#: the attribute with the `geometry_digest` of that calibration: what its numbers say,
#: whatever its comments, layout or metadata
CALIBRATION_GEOMETRY_ATTR = f"calibration_geometry_{CHECKSUM}"
_CHUNK = 8 << 20
_MAP_MIN_BYTES = 1 << 20
_MAP_PART = 256 << 20  # a mapped file's parts: a stop waits for one (~30 ms)


class HashingStopped(Exception):
    """`describe_ahead`'s hashing was stopped (`Ahead.stop`): its stage failed."""


def checksum_file(path, stop: threading.Event | None = None) -> str:
    """BLAKE3 (hex) of a file, remembered per (path, size, mtime, ctime, inode) in a small
    cache, so that a rerun or the next stage does not hash a multi-gigabyte stack again.
    The ctime changes with any write or metadata change and cannot be set back, so an
    edit whose mtime was restored (`touch -r`, `rsync -t`) is hashed again too."""
    path = Path(path)
    st = path.stat()
    key = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{st.st_ctime_ns}|{st.st_ino}"
    cache = _checksum_cache()
    if key in cache:
        return cache[key]
    digest = _blake3_of(path, st.st_size, stop)
    if st.st_size >= _CACHE_MIN_BYTES:
        with _CACHE_LOCK:
            cache[key] = digest
            _remember(key, digest)
    return digest


def _blake3_of(path, size, stop=None) -> str:
    """BLAKE3 of a file: mapped, in parts of _MAP_PART bytes hashed on all cores (no copy;
    `stop` is looked at between parts), or where it cannot be mapped, read in blocks."""
    if size >= _MAP_MIN_BYTES:
        try:
            with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) \
                    as mm:
                h = blake3.blake3(max_threads=blake3.blake3.AUTO)
                view = memoryview(mm)
                try:
                    for a in range(0, len(mm), _MAP_PART):
                        if stop is not None and stop.is_set():
                            raise HashingStopped(path)
                        with view[a:a + _MAP_PART] as part:  # (released before the unmap)
                            h.update(part)
                finally:
                    view.release()
                return h.hexdigest()
        except (OSError, ValueError):  # a file system that cannot map it: read it
            pass
    h = blake3.blake3()
    buf = bytearray(min(_CHUNK, max(size, 1)))
    view = memoryview(buf)
    with open(path, "rb", buffering=0) as fh:  # into one buffer: no copy per block
        while n := fh.readinto(buf):
            if stop is not None and stop.is_set():
                raise HashingStopped(path)
            h.update(view[:n])
    return h.hexdigest()


def geometry_digest(cal) -> str:
    """BLAKE3 (hex) of what the pipeline takes from a calibration: the size, intrinsics,
    distortion and pose of cam1, cam2 and the projector (other devices, the water and
    the quality figures change no point). Two files that differ only in comments, layout,
    those or provenance (a copy edited by hand, or written again) have the same digest."""
    h = blake3.blake3()
    used = [n for n in ("cam1", "cam2") if n in cal.devices]
    if cal.projector is not None:
        used.append(cal.projector.name)
    for name in used:
        d = cal.devices[name]
        h.update(f"{name}|{d.kind}|{d.width}|{d.height}|".encode())
        for a in (d.K, d.dist, d.T_cam1_dev):  # (+ 0.0: -0.0 and 0.0 are one number)
            h.update((np.ascontiguousarray(a, np.float64) + 0.0).tobytes())
    return h.hexdigest()


_CACHE_MIN_BYTES = 16 << 20  # small files are hashed faster than looked up
_CACHE = None
_CACHE_LOCK = threading.Lock()


def _cache_file() -> Path:
    root = os.environ.get("TURBID3D_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "turbid3d")
    return Path(root) / f"{CHECKSUM}.jsonl"


def _checksum_cache() -> dict:
    global _CACHE
    with _CACHE_LOCK:
        if _CACHE is None:
            _CACHE = {}
            try:
                with open(_cache_file(), encoding="utf-8") as fh:
                    for line in fh:
                        try:
                            rec = json.loads(line)
                            _CACHE[rec["key"]] = rec[CHECKSUM]
                        except (ValueError, KeyError, TypeError):
                            continue  # a torn line from a killed run: ignore it
            except OSError:
                pass
        return _CACHE


def _remember(key, digest):
    try:
        f = _cache_file()
        f.parent.mkdir(parents=True, exist_ok=True)
        with open(f, "a", encoding="utf-8") as fh:  # one short append per entry
            fh.write(json.dumps({"key": key, CHECKSUM: digest}) + "\n")
    except OSError:
        pass  # the cache is an optimisation; a read-only home must not fail a stage


def describe_inputs(paths, stop: threading.Event | None = None) -> list:
    """[{path, bytes, blake3}] for files, by absolute path (a symlink's own: the path
    given, made absolute, as a relative one would not say later where the file was); a
    folder is a stack, listed frame by frame (the images `io.stacks.StackReader` reads:
    notes, thumbnails or a subfolder beside them are not inputs, so adding one does not
    make `process --resume` redo the capture). The
    files are hashed two at a time (a capture's two stacks at once: reading and hashing
    release the GIL); the pool is gone when this returns."""
    files = []
    for p in paths:
        p = Path(p)
        files += [q for _, q in folder_frames(p)] if p.is_dir() else [p]
    if len(files) > 1:
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="turbid3d-hash") as ex:
            digests = list(ex.map(lambda q: checksum_file(q, stop), files))
    else:
        digests = [checksum_file(q, stop) for q in files]
    return [{"path": os.path.abspath(q), "bytes": q.stat().st_size, CHECKSUM: d}
            for q, d in zip(files, digests)]


def recorded_parameters(parameters) -> dict:
    """`parameters` as provenance records them (plain JSON values)."""
    return json.loads(json.dumps(to_plain(parameters), default=str))


class Ahead:
    """`describe_inputs(paths)` on a thread of its own (`describe_ahead`): `result()` waits
    for the list; `stop()` ends the hashing at its next part of a file (a stage that
    failed: a batch's next capture must not scan beside a dead one's hashing)."""

    def __init__(self, paths):
        self._stop = threading.Event()
        self._done = Future()
        threading.Thread(target=self._work, args=(list(paths),), name="turbid3d-hash-ahead",
                         daemon=True).start()

    def _work(self, paths):
        try:
            self._done.set_result(describe_inputs(paths, self._stop))
        except BaseException as exc:  # (the caller raises it when it asks)
            self._done.set_exception(exc)

    def result(self, timeout=None) -> list:
        return self._done.result(timeout)

    def stop(self):
        self._stop.set()


def describe_ahead(paths) -> Ahead:
    """The inputs hashed while a stage does its single-core work (its depth gate, its
    noise estimate); it calls `stop()` if that work fails (module `Ahead`)."""
    return Ahead(paths)


def provenance(stage: str, parameters, inputs, *, described=None) -> dict:
    """The record every artifact carries: what made it, with what, from what.
    `described`: `inputs` already hashed (`describe_inputs`, `describe_ahead`)."""
    return {
        "stage": stage,
        "tool": "turbid3d",
        "tool_version": __version__,
        "command": " ".join(sys.argv),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "parameters": recorded_parameters(parameters),
        "inputs": describe_inputs(inputs) if described is None else described,
    }


def check_camera_identity(serials: dict, where, cal, cal_path, cameras=("cam1", "cam2")):
    """InputError where a capture's cameras, by the serial numbers its capture.yaml gives
    (`serials`: camera name -> serial), are not the calibration's (the serials its poses
    gave `calibrate`): cam1 and cam2 named the other way round (other software names them
    left and right), another rig's calibration, or a replaced camera. A mirrored rig makes
    swapped stacks agree with each other, so the cross-check would trust points that are
    all at the wrong depth. Nothing to check where either side gives no serial."""
    known = {c: d.serial for c, d in cal.devices.items() if d.serial}
    for cam in cameras:
        got, want = serials.get(cam), known.get(cam)
        if not got or not want or got == want:
            continue
        other = next((c for c, s in known.items() if s == got), None)
        if other is not None:
            raise InputError(f"{where}: {cam}'s stack is from camera {got}, which is {other} "
                             f"in {cal_path}: cam1 and cam2 are named the other way round; "
                             f"swap their stacks (and serials) in capture.yaml")
        raise InputError(f"{where}: {cam}'s stack is from camera {got}, but {cal_path} "
                         f"calibrated camera {want} as {cam}: another rig's calibration, or a "
                         f"camera replaced since; calibrate again with this rig's poses")


#: the shortest serial number `check_stack_identity` looks for in names and tags
MIN_SERIAL_CHARS = 4


def check_stack_identity(capture, readers: dict, known: dict | None = None):
    """InputError where a stack names the other camera's serial (in its file name or a
    TIFF tag: acquisition software often writes it there) and not its own: the files
    swapped on disk, under the names capture.yaml gives. capture.yaml's serials (or,
    where it gives none, `known`: camera name -> serial, e.g. the calibration's) are the
    cameras'; `readers`: camera name -> open StackReader. A mirrored rig makes a swapped
    pair agree with itself (README, "Serial numbers"), so this is the only guard there is
    against files renamed the wrong way round. Nothing to check without both serials."""
    serials = dict(known or {})
    serials.update({c: s for c, s in capture.serials.items() if s})
    # a serial of 1-3 characters ("1", "A2") turns up in frame numbers and version strings
    serials = {c: str(s) for c, s in serials.items() if len(str(s)) >= MIN_SERIAL_CHARS}
    for cam, reader in readers.items():
        own = serials.get(cam)
        others = {c: s for c, s in serials.items() if c != cam and s and s != own}
        if not own or not others:
            continue
        texts = reader.identity_text()
        try:  # the folders of its path in capture.yaml (stack: DEMO-B/frames.tif)
            rel = Path(reader.path).resolve().relative_to(Path(capture.folder).resolve())
            texts += [("path in capture.yaml", part) for part in rel.parts[:-1]]
        except ValueError:  # a stack outside the capture's folder
            pass
        # what the acquisition software wrote into the file outranks the file's name,
        # which anyone may have changed since
        tags = [t for t in texts if t[0].startswith("TIFF tag")]
        names = [t for t in texts if not t[0].startswith("TIFF tag")]
        for tier in (tags, names):
            if any(_names(own, text) for _, text in tier):
                break
            for other, serial in others.items():
                hit = next((where for where, text in tier if _names(serial, text)), None)
                if hit is not None:
                    raise InputError(
                        f"{reader.path}: the serial of camera {serial} ({other}) is in its "
                        f"{hit}, but capture.yaml reads it as {cam} (camera {own}): the "
                        f"stacks look swapped on disk; make cameras.{cam}.stack in "
                        f"capture.yaml name {cam}'s own file")


def _names(serial, text) -> bool:
    """Whether `text` holds `serial` as a whole word, in any case (12345 is not in
    123456; demo-b is DEMO-B)."""
    return re.search(rf"(?<![0-9A-Za-z]){re.escape(str(serial))}(?![0-9A-Za-z])", text,
                     re.IGNORECASE) is not None


def require_camera_counts(path, dtype):
    """InputError unless a line sweep's pixels are a camera's counts, unsigned 8- or
    16-bit integers. Anything else would be cast to 16 bits by the scanner without a word:
    floats scaled to 0-1 all become 0 (a stack with no peaks, blamed on the water), signed
    or wider integers wrap."""
    dtype = np.dtype(dtype)
    if not (dtype.kind == "u" and dtype.itemsize in (1, 2)):  # either byte order (ImageJ)
        kind = {"f": " (floating point)", "i": " (signed)"}.get(dtype.kind, "")
        raise InputError(f"{path}: {dtype} pixels{kind}; a line sweep is scanned as a "
                         f"camera's counts, unsigned 8- or 16-bit integers: export the stack "
                         f"as uint8 or uint16, unscaled")


def check_outputs(outputs, inputs):
    """Refuse, before any work, an output path that is one of the stage's inputs (it would
    be replaced: `--ply peaks.h5`) or that two outputs share (one would replace the other:
    `-o points.h5 --ply points.h5`). None in `outputs` is an output not asked for."""
    given = {Path(p).resolve(): p for p in inputs if p is not None}
    seen = {}
    for out in outputs:
        if out is None:
            continue
        where = Path(out).resolve()
        if where in given:
            raise InputError(f"{out}: is an input of this stage, and would be replaced by its "
                             f"output; write the output elsewhere")
        if where in seen:
            raise InputError(f"{out}: is given for two outputs, and one would replace the "
                             f"other; give each its own path")
        refuse_special(out)  # before the work, not only when the output is written
        seen[where] = out


#: how far an estimated baseline may be from the rig's nominal one (a share of it) before
#: the board's scale is suspected: a wrong square size scales every length (and depth) by
#: the same factor without raising any reprojection error
BASELINE_REL_TOLERANCE = 0.1
#: how far a calibrated focal length may be from the rig's nominal one (a share of it)
#: before the calibration is taken for another rig's (or another lens's, or one made in
#: air for a rig in water: refraction at a flat port scales it by ~1.33)
FOCAL_REL_TOLERANCE = 0.15


def focal_mismatch(name, focal, nominal) -> str | None:
    """Where a focal length (fx or fy, px) is more than FOCAL_REL_TOLERANCE from the rig's
    nominal one, a line that says so (the first axis only: fy follows fx in most such
    mistakes); else None."""
    for axis, f, f0 in zip(("fx", "fy"), map(float, focal), map(float, nominal)):
        if abs(f - f0) > FOCAL_REL_TOLERANCE * f0:
            return (f"{name}'s focal length {axis} is {f:.0f} px, the rig's {f0:.0f} px "
                    f"({100 * (f / f0 - 1):+.0f} %)")
    return None


def calibration_rig_mismatch(rig, cal) -> list:
    """Where a calibration is far from the rig config's nominal devices: a baseline (its
    distance from camera 1) off by more than BASELINE_REL_TOLERANCE, or a focal length
    (fx or fy) off by more than FOCAL_REL_TOLERANCE. Nominal placements are design values,
    so small differences are expected; these are another rig's."""
    nominal = nominal_calibration(rig)
    out = []
    for name, dev in cal.devices.items():
        if name not in nominal.devices:
            continue
        nom = nominal[name]
        far = focal_mismatch(name, (dev.K[0, 0], dev.K[1, 1]), (nom.K[0, 0], nom.K[1, 1]))
        if far:
            out.append(far)
        if name == "cam1" or "cam1" not in cal.devices:
            continue
        b = float(np.linalg.norm(dev.centre_cam1 - cal["cam1"].centre_cam1))
        b0 = float(np.linalg.norm(nom.centre_cam1 - nominal["cam1"].centre_cam1))
        if b0 > 0 and abs(b - b0) > BASELINE_REL_TOLERANCE * b0:
            out.append(f"{name} is {b:.1f} mm from cam1, the rig places it {b0:.1f} mm away "
                       f"({100 * (b / b0 - 1):+.0f} %)")
    return out


def warn_about_calibration(cal, calibration_path, reporter, rig=None):
    """Warn (once per reporter and calibration) when `calibrate` judged this calibration
    POOR, or when it does not fit the rig config (`calibration_rig_mismatch`): every depth
    made with it may be off by what its problems say."""
    quality = cal.quality or {}
    verdict = quality.get("verdict")
    if verdict is not None and verdict != "good":
        problems = (quality.get("problems") or ["see its summary"])
        reporter.warn_once(("calibration verdict", str(calibration_path)),
                           f"{calibration_path}: calibrate judged this calibration "
                           f"{verdict.upper()} ({problems[0]}"
                           f"{'; ...' if len(problems) > 1 else ''}): depths made with it "
                           f"may be wrong; see its summary.txt, or calibrate again")
    if rig is None:
        return
    far = calibration_rig_mismatch(rig, cal)
    if far:
        reporter.warn_once(("calibration of another rig", str(calibration_path)),
                           f"{calibration_path}: does not fit the rig {rig.name!r} "
                           f"({'; '.join(far)}): is it this rig's calibration? The scan's "
                           f"filter, depth gate and t follow the rig config; give the "
                           f"calibration and the rig config of the rig that captured the "
                           f"data")


def check_sweep_geometry(rig, cal, calibration_path):
    """InputError when the calibration's cameras cannot measure depth from the projector's
    column sweep (`core.triangulation.sweep_geometry_problem`: a camera above or below the
    projector, not beside it). Every point would be noise. (`rig`: for the stages' common
    call; the judgement is the calibration's geometry alone.)"""
    if cal.projector is None:
        return
    problem = sweep_geometry_problem(cal)
    if problem:
        raise InputError(f"{calibration_path}: {problem}")


def check_projector_size(seq, where, cal, calibration_path):
    """InputError unless the sweep `seq` (of the capture or artifact `where`) was made for
    the calibrated projector's size: its columns are that projector's pixels, and another
    size (another rig, or the projector run at another resolution) gives wrong depths."""
    p = cal.projector
    if p is None or (seq.projector_width, seq.projector_height) == (p.width, p.height):
        return
    raise InputError(f"{where}: its sweep is for a {seq.projector_width} x "
                     f"{seq.projector_height} projector, but the projector of "
                     f"{calibration_path} is {p.width} x {p.height}; use the calibration of "
                     f"the rig and projector mode the capture was made with")


def check_image_size(path, camera, what, shape, cal, calibration_path):
    """InputError unless per-pixel arrays of `shape` (H, W, ...) fit the calibrated camera:
    an artifact made with another rig or calibration."""
    dev = cal[camera]
    if tuple(shape[:2]) != (dev.height, dev.width):
        raise InputError(f"{path}: {camera} {what} are {tuple(shape[:2])} but the calibrated "
                         f"camera in {calibration_path} is {(dev.height, dev.width)}; use the "
                         f"calibration of the rig that captured them")


def container_bits(stack) -> int:
    """The bit depth a stack's pixel type holds (`StackReader.container_bits`)."""
    with StackReader(stack) as reader:
        return reader.container_bits


def resolve_bit_depth(capture, sensor_bits, cameras=None, reporter=None):
    """(capture, {camera: bits}, {camera: where they come from}) for `cameras`: each
    one's bit depth as capture.yaml declares it, else the rig's `sensor_bits`, else
    (no rig) its images' pixel type's, 8 or 16 bits, with a warning; never more than the
    pixel type holds (8-bit PNGs clip at 255, whatever the sensor's or a declared depth;
    a declared one above it is warned about). The clipping level of `scan` and the
    decoder's thresholds follow from it; `bit_depth_warning` judges a declared one."""
    cams = list(cameras or capture.cameras)
    rep = reporter if reporter is not None else QUIET
    bits, source = {}, {}
    for cam in cams:
        if cam not in capture.stacks:
            continue
        holds = container_bits(capture.stacks[cam])
        declared = capture.bit_depth.get(cam)
        if declared is not None:
            bits[cam], source[cam] = min(declared, holds), "capture.yaml"
            if declared > holds:
                rep.warn(f"{capture.folder}: capture.yaml says {cam} is {declared}-bit, but "
                         f"its images are {holds}-bit: they clip at {(1 << holds) - 1}; "
                         f"set cameras.{cam}.bit_depth: {holds}")
        elif sensor_bits is not None:
            bits[cam] = min(int(sensor_bits), holds)
            source[cam] = ("rig sensor.bit_depth" if bits[cam] == int(sensor_bits) else
                           f"the {holds}-bit images (the rig's sensor has {sensor_bits})")
        else:
            bits[cam], source[cam] = holds, f"the {holds}-bit images"
            rep.warn_once(("bit depth", cam), f"{capture.folder}: no bit depth is given for "
                          f"{cam} (capture.yaml's cameras.{cam}.bit_depth); the decoder's "
                          f"thresholds assume {holds} bits (declare it, or give the rig "
                          f"to calibrate, --rig, or decode-graycode --bit-depth)")
    capture = replace(capture, bit_depth={**capture.bit_depth, **bits})
    return capture, {c: capture.bit_depth.get(c) for c in cams}, source


def bit_depth_warning(camera, declared, sensor_bits, clip_level, holds=16):
    """None, or why a bit depth capture.yaml declares does not fit the rig's sensor: it
    differs and the data do not explain it (`sensor_bits` stored in the high bits of
    `declared` clip at the sensor's largest value shifted up, e.g. 12 in 16 at 65520;
    images of `holds` bits, fewer than the sensor's, are an export at their own depth).
    12-bit data declared 16 would hide every clipped peak."""
    if declared == sensor_bits or declared == holds < sensor_bits or (
            declared > sensor_bits and clip_level is not None
            and clip_level == ((1 << sensor_bits) - 1) << (declared - sensor_bits)):
        return None
    return (f"capture.yaml says {camera} is {declared}-bit, the rig's sensor.bit_depth "
            f"{sensor_bits}; clipped peaks are looked for at {clip_level} DN: correct "
            f"whichever is wrong")


def warn_numbering(reader, reporter):
    """Warn about a folder stack whose frame numbers jump (`StackReader.numbering`), and
    about numbered images in it that are not its frames (`StackReader.strays`)."""
    note = getattr(reader, "numbering", None)
    if note and not getattr(reader, "missing", ()):  # (a gap filled in: `scan` says so)
        reporter.warn(f"{reader.path}: {note}; check the folder for a missing frame")
    strays = getattr(reader, "strays", [])
    if strays:
        reporter.warn(f"{reader.path}: {len(strays)} numbered image(s) named unlike the "
                      f"frames are not taken for frames ({', '.join(p.name for p in strays[:3])}"
                      f"{', ...' if len(strays) > 3 else ''})")


class Memo:
    """Arrays that follow from the calibration alone (a camera's rays, the depth gate's
    frame windows), made once for all the captures of a batch (`process` over a dive):
    `get(key, make)` returns `make()`'s result, made at the first call with that key.
    Keys name the calibration by its checksum, so another calibration makes its own. The
    arrays are shared: callers must not change them."""

    def __init__(self):
        self._made = {}

    def get(self, key, make):
        if key not in self._made:
            self._made[key] = make()
        return self._made[key]


def memo_get(memo, key, make):
    """`memo.get(key, make)`, or `make()` without a memo."""
    return make() if memo is None else memo.get(key, make)


class Reporter:
    """Progress on stderr (silenced by quiet), summaries on stdout."""

    def __init__(self, quiet=False, verbose=False, stream=None):
        self.quiet = quiet
        self.verbose = verbose
        self.stream = stream or sys.stderr
        self._once = set()

    def progress(self, iterable, length=None, label=""):
        if self.quiet:
            yield from iterable
            return
        import click

        with click.progressbar(iterable, length=length, label=label, file=self.stream,
                               show_pos=True, show_eta=True) as bar:
            yield from bar

    def warnings_only(self) -> "Reporter":
        """This reporter without its progress bars and notes (warnings still show, and
        `warn_once` keys are shared with it)."""
        other = Reporter(quiet=True, verbose=self.verbose, stream=self.stream)
        other._once = self._once
        return other

    def warn_once(self, key, msg):
        """`warn`, the first time `key` is seen by this reporter (and those made from it):
        one line for a whole batch of poses, not one a pose."""
        if key not in self._once:
            self._once.add(key)
            self.warn(msg)

    def info(self, msg):
        if not self.quiet:
            print(msg, file=self.stream)

    def warn(self, msg):
        """A warning: on stderr even with -q (it is not progress)."""
        print(f"turbid3d: warning: {msg}", file=self.stream)

    def debug(self, msg):
        if self.verbose:
            print(msg, file=self.stream)

    def result(self, msg):
        print(msg)


QUIET = Reporter(quiet=True)
