"""Binary little-endian PLY with x y z, optional red green blue, and scalar properties.

Readable by Open3D, MeshLab and CloudCompare.
"""

from __future__ import annotations

import numpy as np

from .atomic import write_bytes

_PLY_TYPES = {
    np.dtype("float32"): "float", np.dtype("float64"): "double",
    np.dtype("uint8"): "uchar", np.dtype("int8"): "char",
    np.dtype("uint16"): "ushort", np.dtype("int16"): "short",
    np.dtype("uint32"): "uint", np.dtype("int32"): "int",
}


def write_ply(path, xyz, *, rgb=None, scalars=None, comments=()):
    """Write points `xyz` (N, 3) with optional `rgb` (N, 3) uint8 and `scalars`
    (name -> (N,) array), atomically."""
    write_bytes(path, encode_ply(xyz, rgb=rgb, scalars=scalars, comments=comments))


def encode_ply(xyz, *, rgb=None, scalars=None, comments=()) -> list:
    """`write_ply`'s file as parts (header bytes, vertex records) to write in order."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    n = len(xyz)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    if rgb is not None:
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
        for i, c in enumerate(("red", "green", "blue")):
            fields.append((c, "u1"))
            cols[c] = rgb[:, i]
    for name, arr in (scalars or {}).items():
        arr = np.asarray(arr)
        if arr.dtype == np.bool_:
            arr = arr.astype(np.uint8)
        elif arr.dtype.kind in "iu" and arr.dtype.itemsize == 8:
            info = np.iinfo(np.int32)
            if arr.size == 0 or (arr.min() >= info.min and arr.max() <= info.max):
                arr = arr.astype(np.int32)
        if arr.dtype not in _PLY_TYPES:
            arr = arr.astype(np.float32)
        if len(arr) != n:
            raise ValueError(f"scalar {name!r} has {len(arr)} values for {n} points")
        fields.append((name, arr.dtype.newbyteorder("<").str))
        cols[name] = arr
    rec = np.empty(n, dtype=fields)
    for name, _ in fields:
        rec[name] = cols[name]
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {c}" for c in comments]
    header.append(f"element vertex {n}")
    for name, typ in fields:
        header.append(f"property {_PLY_TYPES[np.dtype(typ).newbyteorder('=')]} {name}")
    header.append("end_header")
    return [("\n".join(header) + "\n").encode("ascii"), rec.view(np.uint8)]


def read_ply(path):
    """Read a binary little-endian PLY written by `write_ply` -> dict of arrays."""
    with open(path, "rb") as fh:
        lines = []
        while True:
            raw = fh.readline()
            if not raw:
                raise ValueError(f"{path}: not a PLY file (no end_header)")
            line = raw.decode("ascii", errors="replace").strip()
            lines.append(line)
            if line == "end_header":
                break
        if lines[0] != "ply" or "format binary_little_endian 1.0" not in lines:
            raise ValueError(f"{path}: not a binary little-endian PLY file")
        n = 0
        fields = []
        rev = {v: k for k, v in _PLY_TYPES.items()}
        for line in lines:
            parts = line.split()
            if parts[:2] == ["element", "vertex"]:
                n = int(parts[2])
            elif parts and parts[0] == "property":
                fields.append((parts[2], rev[parts[1]].newbyteorder("<").str))
        data = np.frombuffer(fh.read(), dtype=fields, count=n)
    return {name: data[name] for name, _ in fields}
