"""Image stacks: multi-page TIFF (native) and folders of numbered PNG/TIFF files.

Reading streams frame by frame or in small batches, so memory does not grow with the
number of frames. Uncompressed TIFF stacks are memory-mapped (the page cache does the
buffering); anything else is decoded page by page.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import tifffile

from ..errors import InputError
from .atomic import atomic_path, current_umask
from .images import read_image

_DIGITS = re.compile(r"\d+")
IMAGE_SUFFIXES = (".png", ".tif", ".tiff")
#: what to check when samples exceed the bit depth a stack was opened with
BIT_DEPTH_HINT = ("check cameras.*.bit_depth in capture.yaml, or the rig's sensor.bit_depth "
                  "where capture.yaml gives none (12-bit data stored in the high bits of 16 "
                  "reach 65520: declare 16)")


def write_stack(path, frames, *, count, height, width, dtype=np.uint16, bit_depth=None):
    """Stream `count` frames (an iterable of HxW arrays) into an ImageJ-compatible TIFF.

    The file appears at `path` only after the last frame is written.
    """
    dtype = np.dtype(dtype)

    def checked():
        n = 0
        for frame in frames:
            frame = np.asarray(frame)
            if frame.shape != (height, width):
                raise ValueError(f"frame {n} has shape {frame.shape}, expected {(height, width)}")
            n += 1
            yield frame.astype(dtype, copy=False)
        if n != count:
            raise ValueError(f"stack got {n} frames, expected {count}")

    meta = {"axes": "TYX"}
    if bit_depth and dtype.kind == "u":
        meta.update(min=0, max=(1 << bit_depth) - 1)
    with atomic_path(path, suffix=".tif") as tmp:
        with tifffile.TiffWriter(tmp, imagej=True) as tw:
            tw.write(checked(), shape=(count, height, width), dtype=dtype, metadata=meta)


def write_folder(path, frames, *, count, height, width, dtype=np.uint16, suffix=".png"):
    """Stream `count` frames into a folder of numbered images (0000.png, 0001.png, ...),
    as acquisition software writes them. The folder appears complete or not at all."""
    import shutil
    import tempfile

    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        width_digits = max(4, len(str(count - 1)))
        n = 0
        for frame in frames:
            frame = np.asarray(frame)
            if frame.shape != (height, width):
                raise ValueError(f"frame {n} has shape {frame.shape}, expected {(height, width)}")
            if not cv2.imwrite(str(tmp / f"{n:0{width_digits}d}{suffix}"),
                               frame.astype(dtype, copy=False)):
                raise OSError(f"{path}: could not write frame {n}")
            n += 1
        if n != count:
            raise ValueError(f"stack got {n} frames, expected {count}")
        os.chmod(tmp, 0o777 & ~current_umask())
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


_MADV_POPULATE_READ = 22  # Linux >= 5.14
_LIBC = None


def populate_pages(view) -> bool:
    """Pre-fault the pages under a memory-mapped array (madvise MADV_POPULATE_READ).

    Touching a fresh mapping page by page costs a fault per 4 KiB page (several times
    the cost of reading the data in a virtual machine); this maps them in one call.
    Returns False (and does nothing) where the system does not support it."""
    global _LIBC
    if view.nbytes == 0:
        return True
    try:
        import ctypes

        if _LIBC is None:
            _LIBC = ctypes.CDLL(None, use_errno=True)
            _LIBC.madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
        page = os.sysconf("SC_PAGE_SIZE")
        addr = view.ctypes.data
        lo = addr - addr % page
        return _LIBC.madvise(lo, addr + view.nbytes - lo, _MADV_POPULATE_READ) == 0
    except (OSError, AttributeError, ValueError):
        return False


def _grey_dims(shape):
    """(frames, rows, cols) of an array shape: as it is in 2 or 3 dimensions; in more, once
    its axes of size 1 are left out ((frames, rows, cols, 1) from software that writes a
    sample axis for grey), or None where more than three remain (colour samples, channels
    and time, z and time)."""
    shape = tuple(int(d) for d in shape)
    if len(shape) == 2:
        return (1,) + shape
    if len(shape) == 3:
        return shape
    dims = tuple(d for d in shape if d != 1)
    if len(dims) == 2:
        return (1,) + dims
    return dims if len(dims) == 3 else None


def _grey_shape(shape):
    """(rows, cols) of the frames of an array of `shape` (`_grey_dims`), or None."""
    dims = _grey_dims(shape)
    return None if dims is None else dims[1:]


def _series_frame_shape(series):
    """`_grey_shape` of a TIFF series, None for a colour one: three dimensions whose pages
    hold several samples (RGB in separate planes: (3, rows, cols) is no three frames)."""
    if len(series.shape) == 3:
        page = series.keyframe
        if page is not None and page.samplesperpixel > 1:
            return None
    return _grey_shape(series.shape)


def _grey_frames(series) -> int:
    dims = _grey_dims(series.shape)
    return 1 if dims is None else dims[0]


def _frame_series(tif, path):
    """([series], (rows, cols)): the file's frames. Usually its one series; a file written
    a frame (or a batch) at a time (tifffile's `TiffWriter.write` in a loop, `append=True`)
    holds a series per write, and one may open or end with a thumbnail. The frames are the
    series from the first to the last of the largest frame size (reduced-resolution pages,
    and smaller ones before or after those, are not frames); a series between them of
    another size or pixel type is refused (leaving it out would shift every later frame).
    None where no series is grey frames."""
    grey = [(s, _series_frame_shape(s)) for s in tif.series
            if not getattr(s, "is_reduced", False)]
    if not any(fs is not None for _, fs in grey):
        return None
    largest = max(fs[0] * fs[1] for _, fs in grey if fs is not None)
    at = [i for i, (_, fs) in enumerate(grey) if fs is not None and fs[0] * fs[1] == largest]
    shape, dtype = grey[at[0]][1], grey[at[0]][0].dtype
    for i in range(at[0], at[-1] + 1):
        s, fs = grey[i]
        if fs != shape or s.dtype != dtype:
            got = f"{fs[1]} x {fs[0]}" if fs is not None else f"shape {s.shape}"
            raise InputError(f"{path}: series {i} ({got}, {s.dtype}) lies between frames of "
                             f"{shape[1]} x {shape[0]} {dtype}; every frame of a stack must "
                             f"have one size and pixel type")
    return [grey[i][0] for i in range(at[0], at[-1] + 1)], shape


def _pages_of(series):
    """The TIFF page of every frame, in order, or None where a series stores its frames
    without a page each (an ImageJ file over 4 GB: one page, the rest raw after it)."""
    pages = []
    for s in series:
        got = [p for p in s.pages if p is not None]
        if len(got) != _grey_frames(s):
            return None
        pages += got
    return pages


def _mapped(tif, series, shape):
    """The frames as one (frames, rows, cols) view of the memory-mapped file (in the file's
    byte order), or None where they are compressed, tiled or not evenly spaced."""
    if len(series) == 1:
        try:
            index = tif.series.index(series[0])
            return tifffile.memmap(tif.filehandle.path, series=index, mode="r").reshape(shape)
        except Exception:  # compressed or tiled: decoded page by page
            return None
    pages = _pages_of(series)  # one page a frame: mapped if every page is one run of
    if pages is None:  # pixels, the runs evenly spaced (a frame-by-frame writer's file)
        return None
    dtype = np.dtype(series[0].dtype).newbyteorder(tif.byteorder)  # the file's, not the
    size = int(np.prod(shape[1:])) * dtype.itemsize  # decoded arrays' native order
    starts = []
    for p in pages:
        run = p.is_contiguous
        if not run or p.compression != 1:
            return None
        starts.append(p.dataoffsets[0])
    steps = np.diff(np.asarray(starts, np.int64))
    if steps.size and (steps != steps[0]).any() or steps.size and steps[0] < size:
        return None
    try:
        mm = np.memmap(tif.filehandle.path, dtype=np.uint8, mode="r")
    except (OSError, ValueError):
        return None
    step = int(steps[0]) if steps.size else size
    if starts[0] + step * (len(pages) - 1) + size > mm.size:
        return None
    return np.ndarray(shape, dtype=dtype, buffer=mm, offset=starts[0],
                      strides=(step, shape[2] * dtype.itemsize, dtype.itemsize))


def _decode_problem(exc) -> str:
    """Why a TIFF page could not be decoded, and what to do."""
    text = str(exc)
    if "imagecodecs" in text:
        return (f"cannot be decoded here ({text}): install the imagecodecs package "
                f"(pip install imagecodecs), which turbid3d's install includes")
    return (f"cannot be decoded ({text}); the file is damaged: copy it again from the "
            f"camera's disk")


def read_frame_file(path):
    """One frame of a folder stack: a TIFF with tifffile (exact values, any compression
    imagecodecs decodes), anything else with OpenCV (`read_image`)."""
    if Path(path).suffix.lower() in (".tif", ".tiff"):
        try:
            with tifffile.TiffFile(path) as tif:
                chosen = _frame_series(tif, path)  # (a thumbnail first is not the frame)
                (series, *more) = chosen[0] if chosen else (tif.series[0],)
                dims = [d for d in series.shape if d != 1]  # (1, H, W), (H, W, 1): grey
                if more or len(dims) != 2:
                    raise InputError(f"{path}: expected one grey image, got shape "
                                     f"{series.shape} (colour, or several frames)")
                return series.asarray().reshape(dims)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{path}: {_decode_problem(exc)}") from None
    return read_image(path)


def folder_frames(folder) -> list:
    """[(frame number, path)] of a folder stack's images in frame order.

    The frames are the PNG/TIFF files named alike: the same name once every run of digits
    is read as a number (frame_0001.png, frame_0002.tif: "frame_#"; the extension does not
    count). Where the folder holds several such sets, the largest is the stack, and the
    others (a preview_1.png, a Windows "frame_0005 - Copy.png") are not frames; two largest
    sets of the same size (left_0001.png, right_0001.png) are refused, and so is one set
    whose first changing number splits it into groups of the same numbers (cam1_0001.png,
    cam2_0001.png: both cameras' frames in one folder). The order is that of the names'
    numbers, read left to right (img_10-59-59-990.png before img_11-00-00-020.png;
    Micro-Manager's img_channel000_position000_time000000001_z000.tif by its time). The
    frame number is the first of those numbers that counts the frames evenly (frame_0007
    of frame_0007_1234567.png, its timestamp after it), else the first that grows, else the
    frame's place. Files without a number and hidden ones (macOS writes
    `._frame_0001.png` beside each file it copies to an exFAT card) are not frames."""
    sets = {}
    for p in Path(folder).iterdir():
        if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file():
            runs = _DIGITS.findall(p.stem)
            if runs:
                sets.setdefault(_DIGITS.sub("#", p.stem), []).append(
                    (tuple(int(r) for r in runs), p))
    if not sets:
        return []
    sizes = sorted((len(v) for v in sets.values()), reverse=True)
    if len(sizes) > 1 and sizes[0] == sizes[1] and sizes[0] > 1:
        names = ", ".join(f"{k}: {len(v)}" for k, v in sets.items() if len(v) == sizes[0])
        raise InputError(f"{folder}: two sets of numbered images of the same size ({names}; "
                         f"# a number): give each camera's frames a folder of their own")
    files = sorted(max(sets.values(), key=len), key=lambda vp: (vp[0], vp[1].name))
    for (a, pa), (b, pb) in zip(files, files[1:]):
        if a == b:  # img_2.png and img_02.png
            raise InputError(f"{folder}: {pa.name} and {pb.name} carry the same numbers: move "
                             f"copies out of the folder, or rename the frames so that each "
                             f"name is its own")
    values = [v for v, _ in files]
    changing = [k for k in range(len(values[0])) if len({v[k] for v in values}) > 1]
    if len(changing) > 1:  # several cameras' (or channels') frames under one name
        groups = {}
        for v in values:
            groups.setdefault(v[changing[0]], set()).add(tuple(v[k] for k in changing[1:]))
        sets_of = list(groups.values())
        if len(sets_of) > 1 and len(sets_of[0]) > 1 and all(g == sets_of[0] for g in sets_of):
            raise InputError(f"{folder}: {files[0][1].name} and {files[-1][1].name} belong "
                             f"to {len(sets_of)} sets of frames with the same numbers (both "
                             f"cameras' frames in one folder?): give each camera's frames a "
                             f"folder of their own")

    def counts(k, even):
        steps = np.diff([v[k] for v in values])
        return steps.size == 0 or (steps > 0).all() and (not even or (steps == steps[0]).all())

    k = next((k for k in changing if counts(k, True)), None)
    if k is None:
        k = next((k for k in changing if counts(k, False)), None)
    return [(v[k] if k is not None else i, p) for i, (v, p) in enumerate(files)]


def stray_images(folder, frames) -> list:
    """The numbered PNG/TIFF files of `folder` that are not among its `frames`."""
    chosen = {p for _, p in frames}
    return sorted(p for p in Path(folder).iterdir()
                  if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
                  and p.is_file() and _DIGITS.search(p.stem) and p not in chosen)


#: a typical step of at least this many is a clock (frames named by a timestamp in ms or
#: us), not a frame counter: its steps jitter, and its digits roll over (59.983 s ->
#: 1:00.016 is a jump of 40,033 in HHMMSSmmm)
CLOCK_STEP = 10


def _numbering_note(nums):
    """None if the sorted frame numbers step evenly (1, 2, 3, ...; or every second
    number, as a counter shared by two cameras gives), else the first place where they
    do not take the most common step. Numbers that are a clock (a median step of
    CLOCK_STEP or more) are uneven only where a step is 1.5-100 times the median: a
    dropped frame; less is the camera's jitter, more a digit of the clock rolling over."""
    steps = np.diff(np.asarray(nums, np.int64))
    if steps.size == 0 or (steps == steps[0]).all():
        return None
    values, counts = np.unique(steps, return_counts=True)
    usual = int(values[np.argmax(counts)])
    median = float(np.median(steps))
    odd_steps = steps != usual
    if median >= CLOCK_STEP:
        odd_steps = (steps > 1.5 * median) & (steps < 100 * median)
        if not odd_steps.any():
            return None
        usual = int(round(median))
    i = int(np.argmax(odd_steps))
    odd = int(odd_steps.sum())
    return (f"the frame numbers do not step evenly: {nums[i]} is followed by {nums[i + 1]} "
            f"(step {usual} elsewhere; {odd} such jump{'s' if odd > 1 else ''}); frames are "
            f"taken in number order, so a dropped frame shifts every later one")


#: a clock's jump counts as k frames when it is within this many median steps of k
CLOCK_SLACK = 0.25


def missing_from_numbering(nums):
    """The frames a camera dropped, from its folder's sorted frame numbers: their indices in
    the sweep as it was meant to be (files and missing frames in order), or None where the
    numbers do not say (they step evenly, or a jump is no whole number of steps).

    A counter (a typical step below CLOCK_STEP) misses k - 1 frames where it steps k times
    its usual step; a clock where it steps k medians (within CLOCK_SLACK; its jitter below
    1.5 medians and the roll-over of a digit, 100 or more, miss none)."""
    steps = np.diff(np.asarray(nums, np.int64))
    if steps.size == 0 or (steps == steps[0]).all() or (steps <= 0).any():
        return None
    if float(np.median(steps)) >= CLOCK_STEP:
        unit = float(np.median(steps))
        ratio = steps / unit
        odd = (ratio > 1.5) & (ratio < 100)
        k = np.where(odd, np.rint(ratio), 1).astype(np.int64)
        if (odd & (np.abs(ratio - k) > CLOCK_SLACK)).any():
            return None
    else:
        values, counts = np.unique(steps, return_counts=True)
        unit = int(values[np.argmax(counts)])
        if unit <= 0 or (steps % unit).any():
            return None
        k = steps // unit
    if (k <= 1).all():
        return None
    out, index = [], 0
    for i, gap in enumerate(k):
        index += 1  # file i + 1's place, after the frames missing before it
        for _ in range(int(gap) - 1):
            out.append(index)
            index += 1
    return out


def _whole_frames_held(tif, series, frame_shape, pages):
    """How many whole frames a cut-short ImageJ stack holds: ImageJ writes one directory
    and the frames after it, contiguous, so what the file's size holds past the first
    frame's offset (at least the `pages` tifffile could read; those where that is not
    known)."""
    try:
        offset = int(series[0].pages[0].dataoffsets[0])
        frame_bytes = int(np.prod(frame_shape)) * np.dtype(series[0].dtype).itemsize
        size = os.fstat(tif.filehandle.fileno()).st_size
        return max(pages, (size - offset) // max(frame_bytes, 1))
    except Exception:  # (tifffile's layout not as expected: what it read)
        return pages


class _Frames:
    """What a stack reader with `frame(i)`, `batch(start, stop)`, `__len__` and `close`
    also offers: batches, iteration and use as a context manager."""

    def batches(self, size=32):
        for start in range(0, len(self), size):
            yield start, self.batch(start, min(start + size, len(self)))

    def __iter__(self):
        for i in range(len(self)):
            yield self.frame(i)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class GappedReader(_Frames):
    """A stack the camera dropped frames from, read as the sweep that was projected: the
    frames at `missing` (sorted indices of the sweep, none repeated) are there, and the
    others are the stack's in order. A missing frame is the darker, pixel by pixel, of the
    nearest frames the stack holds before and after it (the one there is, at its ends):
    the pixel's background, which is what the high-pass filter's ring takes from it, as
    long as its line is not in both (its peak within a frame of the missing one: `scan`
    drops those peaks). An average of the two would carry a line from either into the ring
    of the frames around it (0.1-0.2 frames on a sharp peak two frames away). Never
    memory-mapped (`batch` copies); the rest is `reader`'s. `told_by` says where the
    missing frames were learnt (for messages)."""

    memory_mapped = False

    def __init__(self, reader, missing, *, told_by=""):
        self._reader = reader
        self.told_by = told_by
        self.missing = tuple(int(i) for i in missing)
        n = len(reader) + len(self.missing)
        if (sorted(set(self.missing)) != list(self.missing) or not self.missing
                or self.missing[0] < 0 or self.missing[-1] >= n or len(reader) == 0):
            raise ValueError(f"missing frames {list(self.missing)} do not fit a stack of "
                             f"{len(reader)}")
        self._real = np.full(n, -1, np.int64)  # each frame's index in the stack, or -1
        self._real[np.setdiff1d(np.arange(n), self.missing)] = np.arange(len(reader))
        self.shape = (n,) + tuple(reader.frame_shape)

    def __getattr__(self, name):  # path, dtype, max_value, numbering, identity_text, ...
        if name == "_reader":  # (not set yet: a copy being made)
            raise AttributeError(name)
        return getattr(self._reader, name)

    def __len__(self):
        return self.shape[0]

    @property
    def frame_shape(self):
        return self.shape[1:]

    def frame(self, i) -> np.ndarray:
        if not 0 <= i < len(self):
            raise IndexError(i)
        return self.batch(i, i + 1)[0]

    def batch(self, start, stop, *, populate=False) -> np.ndarray:
        """Frames [start, stop) as one (n, H, W) array (a copy)."""
        real = self._real[start:stop]
        out = np.empty((len(real),) + self.frame_shape, self.dtype)
        here = np.flatnonzero(real >= 0)
        if here.size:  # the stack's frames in runs of consecutive ones
            cuts = np.flatnonzero((np.diff(here) != 1) | (np.diff(real[here]) != 1)) + 1
            for run in np.split(here, cuts):
                out[run[0]:run[-1] + 1] = self._reader.batch(int(real[run[0]]),
                                                             int(real[run[-1]]) + 1)
        for j in np.flatnonzero(real < 0):
            out[j] = self._filled(start + int(j))
        return out

    def _filled(self, i):
        held = np.flatnonzero(self._real >= 0)
        before, after = held[held < i], held[held > i]
        ends = [int(self._real[j[k]]) for j, k in ((before, -1), (after, 0)) if j.size]
        if len(ends) == 1:
            return self._reader.frame(ends[0])
        return np.minimum(self._reader.frame(ends[0]), self._reader.frame(ends[1]))

    def close(self):
        self._reader.close()


#: how much of a TIFF tag's text `identity_text` looks at (an OME description holds an XML
#: document of ~1 KB a plane: 4 MB covers a few thousand frames)
TAG_TEXT_CHARS = 1 << 22


def _imagej_images(tif):
    """The frame count an ImageJ TIFF's header declares (None: not ImageJ, or not said)."""
    try:
        if not tif.is_imagej:
            return None
        n = (tif.imagej_metadata or {}).get("images")
        return int(n) if n is not None else None
    except Exception:  # a header tifffile cannot parse says nothing
        return None


#: TIFF tags that say when, not which camera
_NOT_IDENTITY_TAGS = {"DateTime", "DateTimeOriginal", "DateTimeDigitized"}
#: the keys of ImageJ's description that describe the array (its own, not the camera's)
_IMAGEJ_ARRAY_KEYS = {"imagej", "images", "channels", "slices", "frames", "hyperstack",
                      "mode", "loop", "min", "max", "spacing", "unit", "finterval", "fps",
                      "xorigin", "yorigin", "zorigin"}


def _text_tags(tif) -> list:
    """[(tag name, text)] of the first page's text tags that may name the camera: ASCII
    tags, and those tifffile parses into mappings (ImageJ's Info and Micro-Manager's
    metadata), as text; ImageJ's and tifffile's own descriptions of the array (frame
    counts, shape, display range) left out, the keys a user's script added kept."""
    out = []
    try:
        tags = tif.pages[0].tags.values()
    except Exception:
        return out
    for tag in tags:
        if tag.name in _NOT_IDENTITY_TAGS:
            continue
        try:
            value = tag.value
        except Exception:  # a tag tifffile cannot read says nothing
            continue
        if isinstance(value, bytes):
            value = value.decode("latin-1", "replace")
        elif isinstance(value, dict):
            value = json.dumps(value, default=str)
        if not isinstance(value, str) or not value.strip():
            continue
        if tag.name == "ImageDescription":
            value = _without_array_description(value)
        out.append((f"TIFF tag {tag.name}", value[:TAG_TEXT_CHARS]))
    return out


def _without_array_description(text) -> str:
    """An ImageDescription less what ImageJ or tifffile write about the array."""
    head = text.lstrip()
    if head.startswith("ImageJ="):
        return "\n".join(ln for ln in text.splitlines()
                         if ln.split("=", 1)[0].strip().lower() not in _IMAGEJ_ARRAY_KEYS)
    if head.startswith("{"):
        try:
            meta = json.loads(text)
        except ValueError:
            return text
        if isinstance(meta, dict):
            meta.pop("shape", None)
            return json.dumps(meta, default=str)
    return text


def _constant_part(first, last) -> str:
    """A folder's first frame's name with the digit runs that change along the stack (frame
    numbers, timestamps) blanked: what every frame's name says, as a serial would be."""
    a, b = _DIGITS.findall(first), _DIGITS.findall(last)
    if len(a) != len(b):
        return _DIGITS.sub("#", first)
    keep = iter([x if x == y else "#" for x, y in zip(a, b)])
    return _DIGITS.sub(lambda m: next(keep), first)


class StackReader(_Frames):
    """Random and sequential access to the frames of one camera's stack.

    `path` is a multi-page TIFF or a folder of numbered PNG/TIFF files (in frame-number
    order, `folder_frames`). Use as a context manager, or call close().

    Every decoded frame (a folder's images, a compressed TIFF's pages) is checked against
    the first: the same size and pixel type, and, with `max_value` (the capture's bit
    depth), no value above it, and so is a memory-mapped TIFF's frame read with `frame`
    (decoding a Gray code, a calibration's white frame). Its `batch` views are not (that
    would be a second pass over the data): `scan` refuses a peak's sample above
    `max_value` when it reads them for the clipped-peak check.
    """

    def __init__(self, path, *, max_value=None):
        self.path = Path(path)
        self.max_value = max_value
        self._tif = None
        self._mm = None
        self._raw = None  # a mapped stack of another byte order
        self._series = None  # the TIFF series that hold the frames
        self._pages = None  # their pages, once a frame is decoded from one
        self._files = None
        #: None, or what is irregular in a folder's frame numbers (for a warning)
        self.numbering = None
        #: a folder's frame numbers (sorted), None for a TIFF stack
        self.numbers = None
        #: a folder's numbered images that are not its frames (named otherwise)
        self.strays = []
        if self.path.is_dir():
            numbered = folder_frames(self.path)
            if not numbered:
                raise InputError(f"{self.path}: no numbered PNG/TIFF images in the folder")
            nums = [n for n, _ in numbered]
            self._files = [p for _, p in numbered]
            self.numbering = _numbering_note(nums)
            self.numbers = nums
            self.strays = stray_images(self.path, numbered)
            first = read_frame_file(self._files[0])
            self.shape = (len(self._files),) + first.shape[:2]
            self.dtype = first.dtype
        elif self.path.is_file():
            try:
                self._tif = tifffile.TiffFile(self.path)
                chosen = _frame_series(self._tif, self.path)
            except InputError:
                self._tif.close()
                raise
            except Exception as exc:  # tifffile raises many types for broken files
                if self._tif is not None:
                    self._tif.close()
                raise InputError(f"{self.path}: not a readable TIFF stack ({exc}); if it is "
                                 f"one, it is damaged or cut short: copy it again from the "
                                 f"camera's disk") from None
            if chosen is None:
                if not self._tif.series:  # a header and nothing after it
                    self._tif.close()
                    raise InputError(f"{self.path}: a TIFF header without images: the file "
                                     f"is cut short (an interrupted copy?); copy it again "
                                     f"from the camera's disk")
                shape = self._tif.series[0].shape
                self._tif.close()
                raise InputError(f"{self.path}: expected a stack of grey frames, got shape "
                                 f"{shape} (colour, or more than frames x rows x columns)")
            picked, frame_shape = chosen
            frames = sum(_grey_frames(s) for s in picked)
            declared = _imagej_images(self._tif)
            if declared is not None and declared > frames:  # tifffile fell back to the pages
                held = _whole_frames_held(self._tif, picked, frame_shape, frames)
                self._tif.close()  # it could read: a file cut short at its end
                what = (f"the file holds only {held} whole" if held < declared else
                        f"only {frames} can be read")
                raise InputError(f"{self.path}: its ImageJ header says {declared} frames, but "
                                 f"{what}: it is cut short (an interrupted copy?); copy it "
                                 f"again from the camera's disk")
            self.shape = (frames,) + frame_shape
            self.dtype = np.dtype(picked[0].dtype).newbyteorder("=")
            self._series = picked  # (their pages are listed only if decoded: a page each
            raw = _mapped(self._tif, picked, self.shape)  # of a long stack costs ~80 ms)
            if raw is not None and raw.dtype.isnative:
                self._mm = raw
            else:  # big-endian (ImageJ, Fiji): frames byte-swapped as they are read
                self._raw = raw
        else:
            raise InputError(f"{self.path}: no such image stack (a .tif file or a folder)")

    def __len__(self):
        return self.shape[0]

    @property
    def frame_shape(self):
        return self.shape[1:]

    @property
    def container_bits(self) -> int:
        """The bit depth its pixel type holds: 8 for 8-bit images, else 16."""
        return 8 if np.dtype(self.dtype).itemsize == 1 else 16

    def identity_text(self) -> list:
        """[(where, text)]: what may name the camera that wrote the stack (its serial, as
        acquisition software writes it): the file's or folder's name, what every frame's
        name of a folder says (`_constant_part`), and the text tags of a TIFF's first page
        (ImageDescription, Make, Model, CameraSerialNumber, ...; not ImageJ's or
        tifffile's description of the array, nor the date). No pixels are read."""
        out = [("folder name" if self._files is not None else "file name", self.path.name)]
        if self._files is not None:
            out.append(("frames' file names", _constant_part(self._files[0].stem,
                                                             self._files[-1].stem)))
            first = self._files[0]
            if first.suffix.lower() in (".tif", ".tiff"):
                try:
                    with tifffile.TiffFile(first) as tif:
                        out += _text_tags(tif)
                except Exception:  # unreadable tags say nothing; the pixels are checked
                    pass
        elif self._tif is not None:
            out += _text_tags(self._tif)
        return out

    @property
    def memory_mapped(self) -> bool:
        """True when `batch` returns views of the memory-mapped file (no copies, so a
        long batch costs no memory)."""
        return self._mm is not None

    def frame(self, i) -> np.ndarray:
        if not 0 <= i < len(self):
            raise IndexError(i)
        if self._mm is not None:  # one frame: its values are checked too (no second pass)
            return self._checked(np.asarray(self._mm[i]), f"{self.path} (page {i})")
        if self._files is not None:
            return self._checked(read_frame_file(self._files[i]), self._files[i])
        where = f"{self.path} (page {i})"
        if self._raw is not None:
            return self._checked(self._raw[i].astype(self.dtype), where)
        if self._pages is None:
            self._pages = _pages_of(self._series)
        if self._pages is None:  # (a stack whose pages are not all there, and not mapped)
            raise InputError(f"{self.path}: the file holds fewer pages than its stack's "
                             f"{len(self)} frames: it is cut short or damaged (an interrupted "
                             f"copy?); copy it again from the camera's disk")
        try:
            img = self._pages[i].asarray().reshape(self.frame_shape)
        except Exception as exc:  # the codec's and tifffile's own error types
            raise InputError(f"{where}: {_decode_problem(exc)}") from None
        return self._checked(img, where)

    def _checked(self, img, where):
        if img.ndim == 3:
            raise InputError(f"{where}: expected a grey image, got colour")
        if img.ndim != 2:
            raise InputError(f"{where}: not an image of rows and columns (shape {img.shape}); "
                             f"the file may be damaged: copy it again from the camera's disk")
        if img.shape != self.frame_shape:
            (h, w), (fh, fw) = img.shape, self.frame_shape
            raise InputError(f"{where}: {w} x {h} pixels, but the stack's first frame is "
                             f"{fw} x {fh}; every frame of a stack must have one size")
        if img.dtype != self.dtype:
            raise InputError(f"{where}: {img.dtype} pixels, but the stack's first frame has "
                             f"{self.dtype}; every frame of a stack must have one pixel type "
                             f"(one bit depth)")
        if (self.max_value is not None and img.dtype.kind in "ui" and img.size
                and int(img.max()) > self.max_value):
            raise InputError(f"{where}: a pixel of {int(img.max())}, above the capture's bit "
                             f"depth (at most {self.max_value}); {BIT_DEPTH_HINT}")
        return img

    def batch(self, start, stop, *, populate=False) -> np.ndarray:
        """Frames [start, stop) as one (n, H, W) array.

        For a memory-mapped stack this is a view; ``populate=True`` maps its pages in one
        system call first (`populate_pages`), much cheaper than a page fault per page on
        the first pass over a freshly written or freshly mapped file."""
        if self._mm is not None:
            view = np.asarray(self._mm[start:stop])
            if populate:
                populate_pages(view)
            return view
        return np.stack([self.frame(i) for i in range(start, stop)])

    def close(self):
        self._mm = self._raw = self._pages = self._series = None
        if self._tif is not None:
            self._tif.close()
            self._tif = None

