"""HDF5 artifacts with provenance (DESIGN §6).

Layout:
  root attributes  kind, schema_version, tool_version, created (ISO-8601), complete
                   (written last: a reader refuses a file without complete = True)
  /provenance      attributes: stage, command, parameters (JSON), inputs (JSON list of
                   {path, bytes, blake3}), tool_version
  datasets         each with `units` and `doc` attributes; nested names ("cam1/frame")
                   become groups.

Large datasets are stored the standard way (chunked along the first axis, HDF5's
deflate filter, after its shuffle filter unless the writer was asked for none; readable
by any HDF5 tool), but the filters run in this module, on all cores: chunks are
(shuffled and) deflated by a thread pool and written with `write_direct_chunk`; reading
the same layout back inflates in parallel from `read_direct_chunk`. HDF5's own filter
pipeline runs on one core only and was most of a full-resolution stage's time.

Deflate is ISA-L's (`isal`, when installed; zlib otherwise): the same zlib stream, which
any inflater reads, made ~5x faster than zlib's level 1 at the same size on these data.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import re
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..errors import ArtifactError, InputError
from .atomic import atomic_path

try:  # ISA-L's deflate: a standard zlib stream, ~5x faster than zlib (see the docstring)
    from isal import isal_zlib as _deflate
except ImportError:  # pragma: no cover - isal is a dependency; zlib is the fallback
    _deflate = zlib

#: Known artifact kinds and their current schema versions.
SCHEMAS = {
    "decoded": 1,
    "ground_truth": 1,
    "components": 1,
    "peaks": 1,
    "points": 1,
    "crosscheck": 1,
    "evaluation": 1,
}


class ArtifactWriter:
    """Context manager that writes one HDF5 artifact atomically.

    >>> with ArtifactWriter(path, "peaks", provenance) as w:       # doctest: +SKIP
    ...     w.put("cam1/frame", frames, units="frame", doc="sub-frame peak position")
    """

    def __init__(self, path, kind, provenance: dict, attrs: dict | None = None,
                 shuffle: bool = True, keep: Kept | None = None, files=None):
        """`shuffle=False` leaves out HDF5's byte-shuffle filter: for per-pixel candidate
        planes that are mostly NaN it shrinks nothing (70.1 against 70.9 MB for the three
        candidate artifacts of a full-resolution capture) but costs as much as the
        deflate itself. Dense maps (depth, decoded codes) keep it.

        `keep`: once the artifact is complete, its `put` datasets are also left in `keep`,
        so that a next stage in the same process reads them from memory (`read_artifact`
        with the same `keep`) instead of inflating the file again.

        `files` (an `io.atomic.FileSet`): the artifact is one of a set of outputs, renamed
        into place with the others when the set commits, not when it closes."""
        if kind not in SCHEMAS:
            raise ValueError(f"unknown artifact kind {kind!r}")
        self.path = Path(path)
        target = self.path.resolve()
        for item in provenance.get("inputs", ()):  # a typo in -o must not replace an input
            if Path(item["path"]).resolve() == target:
                raise InputError(f"{path}: is an input of this {kind} artifact, and would be "
                                 f"replaced by it; write the output elsewhere (-o)")
        self.kind = kind
        self.provenance = provenance
        self.attrs = attrs or {}
        self.shuffle = bool(shuffle)
        if keep is not None and files is not None:
            raise ValueError("an artifact of a file set is not at its path when it closes: "
                             "it cannot be kept")
        self.keep = keep
        self.files = files
        self._arrays = {}
        self._ctx = None
        self._pool = None  # the deflate threads, started at the first put that needs them
        self.file = None

    def __enter__(self):
        if self.files is not None:  # renamed by the set (which removes it on failure)
            self._ctx = contextlib.nullcontext(self.files.path(self.path, suffix=".h5"))
        else:
            self._ctx = atomic_path(self.path, suffix=".h5")
        tmp = self._ctx.__enter__()
        try:
            self.file = h5py.File(tmp, "w")
            self._start()
        except BaseException as exc:
            if self.file is not None:
                self.file.close()
            self._ctx.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def _start(self):
        f = self.file
        f.attrs["kind"] = self.kind
        f.attrs["schema_version"] = SCHEMAS[self.kind]
        f.attrs["tool_version"] = __version__
        f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        f.attrs["complete"] = False
        for k, v in self.attrs.items():
            f.attrs[k] = _attr(v)
        g = f.create_group("provenance")
        for k, v in self.provenance.items():
            g.attrs[k] = v if isinstance(v, str) else json.dumps(v, default=_json_default)

    def put(self, name, data, *, units: str, doc: str, compress=True):
        data = np.asarray(data)
        with _named(self.path):
            if not (compress and data.size > 4096):
                ds = self.file.create_dataset(name, data=data)
            elif data.ndim >= 1 and data.dtype.isnative and data.dtype.kind in "biuf":
                if self._pool is None:
                    self._pool = _workers()
                ds = _put_deflated(self.file, name, data, self.shuffle, self._pool)
            else:  # other dtypes: HDF5's own (single-core) filters
                ds = self.file.create_dataset(name, data=data, compression="gzip",
                                              compression_opts=DEFLATE_LEVEL,
                                              shuffle=self.shuffle)
        ds.attrs["units"] = units
        ds.attrs["doc"] = doc
        if self.keep is not None:
            self._arrays[name] = data
        return ds

    def create(self, name, shape, dtype, *, units: str, doc: str, chunks=True, fill=None,
               compress=True):
        """An empty dataset to fill incrementally (streaming); lzf keeps it fast."""
        ds = self.file.create_dataset(name, shape=shape, dtype=dtype, chunks=chunks,
                                      fillvalue=fill, compression="lzf" if compress else None)
        ds.attrs["units"] = units
        ds.attrs["doc"] = doc
        return ds

    def set_attr(self, name, value, group="/"):
        self.file[group].attrs[name] = _attr(value)

    def __exit__(self, exc_type, exc, tb):
        if self._pool is not None:  # no thread outlives the artifact
            self._pool.shutdown(cancel_futures=exc_type is not None)
            self._pool = None
        try:
            with _named(self.path):
                if exc_type is None:
                    self.file.attrs["complete"] = True
                self.file.close()
        except BaseException as err:  # not written whole (a full disk found when HDF5
            self._ctx.__exit__(type(err), err, err.__traceback__)  # flushed): not renamed
            raise
        self._ctx.__exit__(exc_type, exc, tb)
        if exc_type is None and self.keep is not None:
            self.keep.add(self.path, self._arrays)
        return False


class Kept:
    """Datasets of artifacts written in this process, by path (`ArtifactWriter(keep=)`):
    the next `read_artifact(path, kind, keep)` takes them and returns each, once, instead
    of reading it from the file, as long as the file is the one written (same size, mtime
    and inode; else the file is read); a second read of a name reads the file. What that
    reader does not read is freed with it. The writer's caller must not change an array
    after `put` (it is kept, not copied)."""

    def __init__(self):
        self._by_path = {}

    @staticmethod
    def _key(path):
        st = Path(path).stat()
        return str(Path(path).resolve()), (st.st_size, st.st_mtime_ns, st.st_ino)

    def add(self, path, arrays):
        where, stamp = self._key(path)
        self._by_path[where] = (stamp, arrays)

    def take(self, path) -> dict:
        try:
            where, stamp = self._key(path)
        except OSError:
            return {}
        got = self._by_path.pop(where, None)
        return got[1] if got is not None and got[0] == stamp else {}


_ERRNO_IN_TEXT = re.compile(r"errno = (\d+)")


@contextlib.contextmanager
def _named(path):
    """An OSError of HDF5's (a full disk found on a write or when the file is closed) as
    the file system's own error, for the artifact's path: h5py's names the temporary and
    gives its errno only inside a paragraph of HDF5's text."""
    try:
        yield
    except (OSError, RuntimeError) as exc:  # (h5py raises RuntimeError for some, the
        code = getattr(exc, "errno", None)  # flush of a full disk among them)
        if code is None and (m := _ERRNO_IN_TEXT.search(str(exc))):
            code = int(m.group(1))
        if not code:
            raise
        raise OSError(code, os.strerror(code), str(path)) from exc


# --------------------------------------------------------------------------- filters

CHUNK_BYTES = 1 << 20  # ~1 MB chunks: many per dataset (parallel), few per call (overhead)
DEFLATE_LEVEL = 1  # the fastest deflate (isal has levels 0-3 only); data shrink anyway
_SHUFFLED = (h5py.h5z.FILTER_SHUFFLE, h5py.h5z.FILTER_DEFLATE)  # HDF5's order on write
_PLAIN = (h5py.h5z.FILTER_DEFLATE,)


def _workers():
    """A thread pool for one artifact being written (or one dataset read), shut down when
    it is done: no thread outlives the call (the simulator forks worker processes, and a
    fork must not copy a live pool). One per artifact, not per dataset: starting the
    threads anew for each of a capture's 56 datasets cost ~0.1 s of `process`."""
    return ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)),
                              thread_name_prefix="turbid3d-deflate")


def _chunk_rows(shape, itemsize):
    row = int(np.prod(shape[1:], dtype=np.int64)) * itemsize
    return int(max(1, min(shape[0], CHUNK_BYTES // max(row, 1))))


def _put_deflated(f, name, data, shuffle, pool):
    """`create_dataset(..., chunks, shuffle=shuffle, compression="gzip")`, the filters run
    on `pool`'s threads (a `_workers()` pool)."""
    rows = _chunk_rows(data.shape, data.itemsize)
    chunk = (rows,) + data.shape[1:]
    ds = f.create_dataset(name, shape=data.shape, dtype=data.dtype, chunks=chunk,
                          compression="gzip", compression_opts=DEFLATE_LEVEL,
                          shuffle=shuffle)
    size = data.itemsize

    def encode(start):  # numpy and deflate only: no h5py call leaves this thread
        block = data[start:start + rows]
        if block.shape[0] < rows:  # HDF5 stores edge chunks whole
            pad = np.zeros(chunk, data.dtype)
            pad[:block.shape[0]] = block
            block = pad
        block = np.ascontiguousarray(block)
        if shuffle:
            block = block.view(np.uint8).reshape(-1, size).T  # byte planes
        return _deflate.compress(block.tobytes(), DEFLATE_LEVEL)

    starts = range(0, data.shape[0], rows)
    zero = (0,) * (data.ndim - 1)
    for start, payload in zip(starts, pool.map(encode, starts)):
        ds.id.write_direct_chunk((start,) + zero, payload)
    return ds


def _our_layout(ds):
    """None, or whether the chunks are shuffled: chunked along axis 0 only, filters
    exactly [shuffle, deflate] or [deflate], a plain dtype."""
    chunks = ds.chunks
    if (chunks is None or tuple(chunks[1:]) != tuple(ds.shape[1:]) or not ds.dtype.isnative
            or ds.dtype.kind not in "biuf"):
        return None
    plist = ds.id.get_create_plist()
    filters = tuple(plist.get_filter(i)[0] for i in range(plist.get_nfilters()))
    n_chunks = -(-ds.shape[0] // chunks[0])
    if filters not in (_SHUFFLED, _PLAIN) or ds.id.get_num_chunks() != n_chunks:
        return None
    return filters == _SHUFFLED


def _read_deflated(ds):
    """The dataset inflated on all cores if it has `_put_deflated`'s layout, else None."""
    try:
        if ds.size * ds.dtype.itemsize < 4 * CHUNK_BYTES:
            return None
        shuffled = _our_layout(ds)
        if shuffled is None:
            return None
    except (AttributeError, TypeError, ValueError, RuntimeError):
        return None
    chunks = ds.chunks
    rows, dtype, height = chunks[0], ds.dtype, ds.shape[0]
    size = dtype.itemsize
    n_el = int(np.prod(chunks, dtype=np.int64))
    out = np.empty(ds.shape, dtype)
    zero = (0,) * (ds.ndim - 1)

    def decode(item):  # numpy and inflate only: no h5py call leaves the calling thread
        start, payload = item
        buf = np.frombuffer(_deflate.decompress(payload, bufsize=n_el * size), np.uint8)
        if shuffled:
            buf = buf.reshape(size, n_el).T.copy()
        block = buf.view(dtype).reshape(chunks)
        stop = min(height, start + rows)
        out[start:stop] = block[:stop - start]

    def raw():
        for start in range(0, height, rows):
            mask, payload = ds.id.read_direct_chunk((start,) + zero)
            if mask:  # a filter was skipped for this chunk: not our layout
                raise ValueError("filter mask")
            yield start, payload

    try:
        with _workers() as ex:
            for _ in ex.map(decode, raw()):  # map reads every chunk here, then waits
                pass
    except (ValueError, OSError, KeyError, RuntimeError, zlib.error, _deflate.error):
        return None
    return out


def _attr(v):
    if isinstance(v, (dict, list, tuple)) and not (
            isinstance(v, (list, tuple)) and all(isinstance(x, (int, float)) for x in v)):
        return json.dumps(v, default=_json_default)
    return v


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


class Artifact:
    """A validated, open HDF5 artifact. Datasets are read lazily: `art["cam1/frame"]`
    returns a numpy array, `art.dataset(name)` the h5py dataset for partial reads."""

    def __init__(self, path, kind, keep: Kept | None = None):
        self.path = Path(path)
        self._kept = keep.take(path) if keep is not None else {}
        if not self.path.is_file():
            raise ArtifactError(f"{self.path}: no such file")
        try:
            self.file = h5py.File(self.path, "r")
        except OSError:
            raise ArtifactError(f"{self.path}: not an HDF5 file") from None
        a = self.file.attrs
        got = a.get("kind")
        if got is None:
            self.close()
            raise ArtifactError(f"{self.path}: not a turbid3d artifact (no 'kind' attribute)")
        if got != kind:
            self.close()
            raise ArtifactError(f"{self.path}: is a {got!r} artifact, expected {kind!r}")
        version = int(a.get("schema_version", -1))
        if version != SCHEMAS[kind]:
            self.close()
            raise ArtifactError(f"{self.path}: {kind} schema version {version} is not known "
                                f"to this turbid3d (expects {SCHEMAS[kind]}); rerun the stage "
                                f"that made it")
        if not bool(a.get("complete", False)):
            self.close()
            raise ArtifactError(f"{self.path}: incomplete (the stage that wrote it did not "
                                f"finish); rerun it")
        self.kind = kind

    @property
    def attrs(self):
        return {k: _decode_attr(v) for k, v in self.file.attrs.items()}

    @property
    def provenance(self):
        return {k: _decode_attr(v) for k, v in self.file["provenance"].attrs.items()}

    def __contains__(self, name):
        return name in self.file

    def __getitem__(self, name):
        if name not in self.file:
            raise ArtifactError(f"{self.path}: has no dataset {name!r}")
        if name in self._kept:  # written by this process (`Kept`), once; as a read gives it
            a = np.asarray(self._kept.pop(name))
            return a[()] if a.ndim == 0 else np.ascontiguousarray(a)
        ds = self.file[name]
        out = _read_deflated(ds)
        return ds[()] if out is None else out

    def dataset(self, name):
        return self.file[name]

    def close(self):
        self._kept = {}
        try:
            self.file.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _decode_attr(v):
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except ValueError:
            return v
    if isinstance(v, np.generic):
        return v.item()
    return v


def read_artifact(path, kind, keep: Kept | None = None) -> Artifact:
    """The artifact at `path`, checked to be a complete `kind`; datasets this process
    wrote there with `ArtifactWriter(keep=keep)` come from memory."""
    return Artifact(path, kind, keep)
