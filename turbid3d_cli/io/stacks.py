"""Image stacks: multi-page TIFF (native) and folders of numbered PNG/TIFF files.

Reading streams frame by frame or in small batches, so memory does not grow with the
number of frames. Uncompressed TIFF stacks are memory-mapped (the page cache does the
buffering); anything else is decoded page by page.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import tifffile

from ..errors import InputError
from .atomic import atomic_path, current_umask
from .images import read_image

_NUMBER = re.compile(r"(\d+)(?!.*\d)")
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


def folder_frames(folder) -> list:
    """[(frame number, path)] of a folder stack's images in frame order: the PNG/TIFF
    files whose names carry a number (the last one counts); other files are not frames."""
    files = [p for p in Path(folder).iterdir()
             if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    return sorted((int(m.group(1)), p) for p in files if (m := _NUMBER.search(p.stem)))


def _numbering_note(nums):
    """None if the sorted frame numbers step evenly (1, 2, 3, ...; or every second
    number, as a counter shared by two cameras gives), else the first place where they
    do not take the most common step."""
    steps = np.diff(np.asarray(nums, np.int64))
    if steps.size == 0 or (steps == steps[0]).all():
        return None
    values, counts = np.unique(steps, return_counts=True)
    usual = int(values[np.argmax(counts)])
    i = int(np.argmax(steps != usual))
    odd = int((steps != usual).sum())
    return (f"the frame numbers do not step evenly: {nums[i]} is followed by {nums[i + 1]} "
            f"(step {usual} elsewhere; {odd} such jump{'s' if odd > 1 else ''}); frames are "
            f"taken in number order, so a dropped frame shifts every later one")


class StackReader:
    """Random and sequential access to the frames of one camera's stack.

    `path` is a multi-page TIFF or a folder of numbered PNG/TIFF files (sorted by the
    last number in the file name). Use as a context manager, or call close().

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
        self._files = None
        #: None, or what is irregular in a folder's frame numbers (for a warning)
        self.numbering = None
        if self.path.is_dir():
            numbered = folder_frames(self.path)
            if not numbered:
                raise InputError(f"{self.path}: no numbered PNG/TIFF images in the folder")
            nums = [n for n, _ in numbered]
            if len(set(nums)) != len(nums):
                raise InputError(f"{self.path}: two images carry the same frame number")
            self._files = [p for _, p in numbered]
            self.numbering = _numbering_note(nums)
            first = read_image(self._files[0])
            self.shape = (len(self._files),) + first.shape[:2]
            self.dtype = first.dtype
        elif self.path.is_file():
            try:
                self._tif = tifffile.TiffFile(self.path)
                series = self._tif.series[0]
            except Exception as exc:  # tifffile raises many types for broken files
                raise InputError(f"{self.path}: not a readable TIFF stack ({exc})") from None
            shape = series.shape
            if len(shape) == 2:
                shape = (1,) + shape
            if len(shape) != 3:
                raise InputError(f"{self.path}: expected a stack of grey frames, got shape "
                                 f"{series.shape}")
            self.shape = tuple(shape)
            self.dtype = series.dtype
            try:
                self._mm = tifffile.memmap(self.path, mode="r").reshape(self.shape)
            except Exception:  # compressed or tiled: decode page by page
                self._mm = None
            if self._mm is not None and not self._mm.dtype.isnative:
                self._mm = None  # big-endian (ImageJ, Fiji): decoded pages come native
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
            return self._checked(read_image(self._files[i]), self._files[i])
        where = f"{self.path} (page {i})"
        try:
            img = self._tif.pages[i].asarray()
        except Exception as exc:  # the codec's and tifffile's own error types
            raise InputError(f"{where}: cannot be decoded ({exc}); the file is damaged: copy "
                             f"it again from the camera's disk") from None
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

    def batches(self, size=32):
        for start in range(0, len(self), size):
            yield start, self.batch(start, min(start + size, len(self)))

    def __iter__(self):
        for i in range(len(self)):
            yield self.frame(i)

    def close(self):
        self._mm = None
        if self._tif is not None:
            self._tif.close()
            self._tif = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
