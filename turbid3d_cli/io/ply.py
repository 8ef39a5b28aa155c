"""Binary little-endian PLY: x y z, optional red green blue, a `quality` and scalar fields.

What the viewers users open these in take from such a file (checked with each, 2026-12):

* positions and colours: every reader (Open3D, MeshLab, CloudCompare, plyfile, trimesh);
* scalar fields are written as `scalar_<name>`, CloudCompare's own naming, which it loads
  as scalar fields without asking (it loads other names only when assigned by hand in
  its open dialog, and not at all with -SILENT); Open3D's tensor API
  (`o3d.t.io.read_point_cloud`) and plyfile read them under that name;
* MeshLab loads one per-vertex scalar, `quality` (colourise, select by vertex quality),
  so a cloud can name one of its fields to be written as that too;
* property types are uchar, int, float and double only: Open3D's tensor reader skips
  char, short, ushort and uint (so smaller integers are written as int);
* a cloud of no points is valid PLY, but CloudCompare and Open3D's legacy reader refuse
  it: a stage that writes one says so (`EMPTY_CLOUD_NOTE`).
"""

from __future__ import annotations

import os

import numpy as np

from .atomic import write_bytes

#: what a stage says of a PLY that holds no points
EMPTY_CLOUD_NOTE = "CloudCompare and Open3D do not open a PLY without points"
#: the prefix of scalar fields' property names (CloudCompare loads these as fields)
SCALAR_PREFIX = "scalar_"

_WRITTEN = {np.dtype("float32"): "float", np.dtype("float64"): "double",
            np.dtype("uint8"): "uchar", np.dtype("int32"): "int"}
#: every PLY 1.0 type, for reading
_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4",
              "uint": "<u4", "float": "<f4", "double": "<f8",
              "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
              "int32": "<i4", "uint32": "<u4", "float32": "<f4", "float64": "<f8",
              # not PLY 1.0's, but written by some (trimesh's int64 attributes)
              "int64": "<i8", "uint64": "<u8", "float16": "<f2"}
_INT32 = np.iinfo(np.int32)


def write_ply(path, xyz, *, rgb=None, scalars=None, quality=None, comments=()):
    """Write points `xyz` (N, 3) with optional `rgb` (N, 3) uint8, `scalars` (name -> (N,)
    array, written as `scalar_<name>`) and `quality` ((N,) array written as MeshLab's
    float `quality` property), atomically."""
    write_bytes(path, encode_ply(xyz, rgb=rgb, scalars=scalars, quality=quality,
                                 comments=comments))


def encode_ply(xyz, *, rgb=None, scalars=None, quality=None, comments=()) -> list:
    """`write_ply`'s file as parts (header bytes, vertex records) to write in order."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    n = len(xyz)
    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    if rgb is not None:
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
        cols.update(red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
    if quality is not None:
        cols["quality"] = np.asarray(quality, dtype=np.float32)
    for name, arr in (scalars or {}).items():
        _check_name(name)
        cols[SCALAR_PREFIX + name] = _storable(np.asarray(arr))
    for name, arr in cols.items():
        if arr.shape != (n,):
            raise ValueError(f"{name!r} is of shape {arr.shape}, for {n} points: one value "
                             f"each, shape ({n},)")
    rec = np.empty(n, dtype=[(name, arr.dtype.newbyteorder("<")) for name, arr in cols.items()])
    for name, arr in cols.items():
        rec[name] = arr
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {_one_line(c)}" for c in comments]
    header.append(f"element vertex {n}")
    header += [f"property {_WRITTEN[arr.dtype]} {name}" for name, arr in cols.items()]
    header.append("end_header")
    return [("\n".join(header) + "\n").encode("ascii"), rec.view(np.uint8)]


def _storable(arr):
    """`arr` in a type every reader takes (uchar, int, float, double), its values exact:
    bool as 0/1, integers as int (double beyond int's range: exact to 2^53)."""
    if arr.dtype == np.bool_ or arr.dtype == np.uint8:
        return arr.astype(np.uint8, copy=False)
    if arr.dtype.kind in "iu":
        fits = arr.size == 0 or (int(arr.min()) >= _INT32.min and int(arr.max()) <= _INT32.max)
        return arr.astype(np.int32 if fits else np.float64)
    if arr.dtype.kind == "f" and arr.dtype.itemsize == 8:
        return arr.astype(np.float64, copy=False)
    return arr.astype(np.float32)


def _check_name(name):
    if not (isinstance(name, str) and name and name.isascii() and name.isprintable()
            and not any(c.isspace() for c in name)):
        raise ValueError(f"PLY property name {name!r}: one word of printable ASCII")


def _one_line(text):
    """A comment as one line of ASCII (a line break would end the header's line) without
    the word end_header (some readers end the header at any line that holds it)."""
    words = ["end-header" if w == "end_header" else w for w in str(text).split()]
    return " ".join(words).encode("ascii", "backslashreplace").decode("ascii")


_FORMATS = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}


def _header(fh, path):
    """(format, [(element name, count, [(type or 'list', property name)])]) of the PLY
    file open as `fh`, left at the first byte after its header. ValueError if it is no
    PLY file this can read."""
    if fh.read(3) != b"ply":
        raise ValueError(f"{path}: not a PLY file (it does not begin with 'ply')")
    fh.seek(0)
    lines = []
    while True:
        raw = fh.readline()
        if not raw or len(lines) > 10000:
            raise ValueError(f"{path}: not a PLY file (no end_header)")
        line = raw.decode("ascii", errors="replace").strip()
        lines.append(line)
        if line == "end_header":
            break
    fmt, elements = None, []  # [(name, count, [(type or ('list', ...), name)])]
    for line in lines[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info", "end_header"):
            continue
        if parts[0] == "format" and len(parts) >= 2:
            if parts[1] not in _FORMATS:
                raise ValueError(f"{path}: PLY format {parts[1]!r} is not one of "
                                 f"{', '.join(_FORMATS)}")
            fmt = parts[1]
        elif parts[0] == "element" and len(parts) == 3:
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property" and elements:
            kind = parts[1].lower() if len(parts) > 1 else ""
            if kind == "list":
                elements[-1][2].append(("list", parts[-1]))
            elif len(parts) == 3 and kind in _PLY_TYPES:
                elements[-1][2].append((kind, parts[2]))
            else:
                raise ValueError(f"{path}: PLY property line {line!r} is not understood")
    if fmt is None:
        raise ValueError(f"{path}: the PLY header has no format line")
    return fmt, elements


def ply_is_whole(path) -> bool:
    """Whether a binary PLY file holds every byte its header promises (a copy cut short
    does not); an ascii one, or one with list properties, is taken as whole. False for
    what is not a PLY file."""
    try:
        with open(path, "rb") as fh:
            fmt, elements = _header(fh, path)
            start = fh.tell()
    except (OSError, ValueError):
        return False
    if _FORMATS[fmt] is None or any(t == "list" for _, _, props in elements for t, _ in props):
        return True
    need = sum(count * sum(np.dtype(_PLY_TYPES[t]).itemsize for t, _ in props)
               for _, count, props in elements)
    return os.path.getsize(path) == start + need


def read_ply(path):
    """The vertex element of a PLY file (ascii, binary little- or big-endian; what other
    software writes as well as `write_ply`) -> {property name: array}. Elements before
    the vertices are passed over (faces, as some meshers write them first, in ascii or
    with fixed-size properties); those after are not read. ValueError where the file is
    not one this can read, saying why."""
    with open(path, "rb") as fh:
        fmt, elements = _header(fh, path)
        names = [e[0] for e in elements]
        if "vertex" not in names:
            raise ValueError(f"{path}: the PLY file has no vertex element")
        order = _FORMATS[fmt]
        for name, count, props in elements:
            if name == "vertex" and any(t == "list" for t, _ in props):
                raise ValueError(f"{path}: its vertices have list properties, which are "
                                 f"not read here")
            if name == "vertex":
                if order is None:
                    rows = [fh.readline().split()[:len(props)] for _ in range(count)]
                    try:
                        table = np.array(rows, dtype=np.float64).reshape(count, len(props))
                    except ValueError:
                        raise ValueError(f"{path}: a vertex line of the PLY file is not "
                                         f"{len(props)} numbers, or the file ends before "
                                         f"its last vertex") from None
                    with np.errstate(invalid="ignore"):  # (a NaN in an int column)
                        return {pname: table[:, i].astype(
                            np.dtype(_PLY_TYPES[t]).newbyteorder("="))
                            for i, (t, pname) in enumerate(props)}
                dtype = np.dtype([(pname, order + _PLY_TYPES[t].lstrip("<"))
                                  for t, pname in props])
                body = fh.read(count * dtype.itemsize)
                if len(body) < count * dtype.itemsize:
                    raise ValueError(f"{path}: the PLY file ends before its last vertex")
                data = np.frombuffer(body, dtype=dtype, count=count)
                return {pname: data[pname] for _, pname in props}
            if order is None:  # an element before the vertices: passed over
                for _ in range(count):
                    fh.readline()
            elif any(t == "list" for t, _ in props):
                raise ValueError(f"{path}: its {name} element (with list properties) comes "
                                 f"before the vertices, which is not read here")
            else:
                fh.seek(count * sum(np.dtype(_PLY_TYPES[t]).itemsize for t, _ in props), 1)
    raise AssertionError("unreachable")
