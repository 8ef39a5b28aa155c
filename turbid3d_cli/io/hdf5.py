"""HDF5 artifacts with provenance (DESIGN §6).

Layout:
  root attributes  kind, schema_version, tool_version, created (ISO-8601), complete
                   (written last: a reader refuses a file without complete = True)
  /provenance      attributes: stage, command, parameters (JSON), inputs (JSON list of
                   {path, sha256, bytes}), tool_version
  datasets         each with `units` and `doc` attributes; nested names ("cam1/frame")
                   become groups.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..errors import ArtifactError
from .atomic import atomic_path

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

    def __init__(self, path, kind, provenance: dict, attrs: dict | None = None):
        if kind not in SCHEMAS:
            raise ValueError(f"unknown artifact kind {kind!r}")
        self.path = Path(path)
        self.kind = kind
        self.provenance = provenance
        self.attrs = attrs or {}
        self._ctx = None
        self.file = None

    def __enter__(self):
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
        kw = {}
        if compress and data.size > 4096:
            kw = dict(compression="gzip", compression_opts=1, shuffle=True)
        ds = self.file.create_dataset(name, data=data, **kw)
        ds.attrs["units"] = units
        ds.attrs["doc"] = doc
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
        try:
            if exc_type is None:
                self.file.attrs["complete"] = True
            self.file.close()
        finally:
            self._ctx.__exit__(exc_type, exc, tb)
        return False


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

    def __init__(self, path, kind):
        self.path = Path(path)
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
        return self.file[name][()]

    def dataset(self, name):
        return self.file[name]

    def close(self):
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


def read_artifact(path, kind) -> Artifact:
    return Artifact(path, kind)
