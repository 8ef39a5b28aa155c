"""calibration.yaml: one validated model for reading and writing (DESIGN §3).

A Kalibr-camchain-like file: one block per device (model, resolution, intrinsics,
distortion, `T_cam1_<device>` as a full 4x4), the quality figures, the water it was
made in, and the inputs. What `write_calibration` writes always passes
`read_calibration`.
"""

from __future__ import annotations

import datetime as _dt

import numpy as np
import yaml

from .. import __version__
from ..config import _Reader, load_yaml, refuse_other_kind
from ..models import Calibration, Device
from .atomic import write_text
from .yamlio import dump_yaml

KIND = "turbid3d-calibration"
SCHEMA_VERSION = 1
MODEL = "pinhole-radtan"  # OpenCV k1 k2 p1 p2 k3

HEADER = """\
# turbid3d calibration (units: mm, px). Frames follow OpenCV (x right, y down, z forward).
# T_cam1_<device> maps points from <device>'s frame into camera 1's frame (4x4).
# intrinsics: [fx, fy, cx, cy] (pixel-centre convention); distortion: [k1, k2, p1, p2, k3].
"""


def calibration_to_dict(cal: Calibration) -> dict:
    devices = {}
    for name, d in cal.devices.items():
        devices[name] = {
            "kind": d.kind,
            "model": MODEL,
            "resolution": [d.width, d.height],
            "intrinsics": [d.K[0, 0], d.K[1, 1], d.K[0, 2], d.K[1, 2]],
            "distortion": list(d.dist),
            f"T_cam1_{name}": d.T_cam1_dev.tolist(),
        }
        if d.serial:
            devices[name]["serial"] = d.serial
    return {
        "kind": KIND,
        "schema_version": SCHEMA_VERSION,
        "tool_version": __version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "source": cal.source,
        "reference": "cam1",
        "water": cal.water,
        "devices": devices,
        "quality": cal.quality,
        "inputs": cal.inputs,
    }


def write_calibration(path, cal: Calibration):
    write_text(path, encode_calibration(cal, path))


def encode_calibration(cal: Calibration, path="calibration.yaml") -> str:
    """The text of `cal`'s calibration.yaml (for a set of outputs written together),
    checked to read back (`path` names it in the error if not)."""
    data = calibration_to_dict(cal)
    parse_calibration(data, path)  # never write what we could not read back
    return dump_yaml(data, HEADER)


def as_stored(cal: Calibration) -> Calibration:
    """`cal` as its calibration.yaml reads back (the file's numbers are not all of the
    model's bits: poses come back within ~1e-9 mm), to compare with one read from a file."""
    return parse_calibration(yaml.safe_load(encode_calibration(cal)))


def parse_calibration(data, path="calibration.yaml") -> Calibration:
    refuse_other_kind(data, path, "a calibration", KIND)
    r = _Reader(path)
    top = r.section(data, "", {"kind", "schema_version", "tool_version", "created", "source",
                               "reference", "water", "devices", "quality", "inputs"})
    if data is None:
        r.fail("", "the file is empty")
    if top.get("kind") != KIND:
        r.fail("kind", f"expected {KIND!r}, got {top.get('kind')!r}: is this a turbid3d "
                       f"calibration file?")
    if top.get("schema_version", SCHEMA_VERSION) != SCHEMA_VERSION:
        r.fail("schema_version", f"expected {SCHEMA_VERSION}, got {top.get('schema_version')}")
    devs = top.get("devices")
    devices = {}
    if not isinstance(devs, dict) or not devs:
        r.fail("devices", "expected a mapping of device name to device block")
        devs = {}
    for name, block in devs.items():
        where = f"devices.{name}"
        tkey = f"T_cam1_{name}"
        b = r.section(block, where, {"kind", "model", "resolution", "intrinsics", "distortion",
                                     tkey, "serial"})
        serial = r.serial(b, "serial", where)
        kind = r.choice(b, "kind", where, ("camera", "projector"), "camera")
        model = b.get("model", MODEL)
        if model != MODEL:
            r.fail(f"{where}.model", f"only {MODEL!r} is supported, got {model!r}")
        w, h = r.vector(b, "resolution", where, 2, lo=1, integer=True)
        fx, fy, cx, cy = r.vector(b, "intrinsics", where, 4)
        if not (fx > 0 and fy > 0):
            r.fail(f"{where}.intrinsics", "focal lengths must be positive")
        dist = r.vector(b, "distortion", where, 5, default=(0, 0, 0, 0, 0))
        T = np.eye(4)
        if tkey not in b:
            r.fail(f"{where}.{tkey}", "required (4x4 transform into camera 1's frame)")
        else:
            try:
                T = np.asarray(b[tkey], dtype=np.float64)
                if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                    raise ValueError
                R = T[:3, :3]
                if (np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6
                        or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9):
                    r.fail(f"{where}.{tkey}", "is not a rigid transform (rotation must be "
                                              "orthonormal with det +1, last row 0 0 0 1)")
            except (TypeError, ValueError):
                r.fail(f"{where}.{tkey}", "expected a 4x4 list of finite numbers")
                T = np.eye(4)
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
        devices[name] = Device(name=name, width=w, height=h, K=K, dist=np.array(dist),
                               T_cam1_dev=T, kind=kind,
                               serial=serial or "")
    projectors = [n for n, d in devices.items() if d.kind == "projector"]
    if len(projectors) > 1:
        r.fail("devices", f"one projector is supported, found {len(projectors)} "
                          f"({', '.join(projectors)}): keep the one the scans were made with")
    if devs and "cam1" not in devices:
        r.fail("devices", "camera 'cam1' (the reference frame) is required")
    elif "cam1" in devices and np.abs(devices["cam1"].T_cam1_dev - np.eye(4)).max() > 1e-9:
        r.fail("devices.cam1.T_cam1_cam1", "must be the identity: cam1 is the reference frame")
    r.finish()
    return Calibration(devices=devices, water=top.get("water") or {},
                       quality=top.get("quality") or {}, inputs=top.get("inputs") or [],
                       source=top.get("source", ""))


def read_calibration(path) -> Calibration:
    return parse_calibration(load_yaml(path), path)
