"""Rig and scene YAML -> validated, frozen dataclasses.

Every problem in a file is collected and reported at once, each naming the key
path and what is expected. Unknown keys are errors (a typo must not silently
fall back to a default). Values are range-checked.

Frames: the rig frame has the projector's centre at its origin (x right,
y down, z forward, as OpenCV). Device placements in rig.yaml and scene
geometry in scene.yaml are given in the rig frame; every artifact that later
stages write is in camera 1's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError

# libyaml's parser where PyYAML was built with it (the wheels are): the same documents and
# errors, ~5x faster (a rig file: 8 -> 1.6 ms; each stage reads its YAML inputs again)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

_MISSING = object()


class _Reader:
    """Walks a nested mapping, collecting every problem with its key path."""

    def __init__(self, path):
        self.path = str(path)
        self.problems: list[str] = []

    def fail(self, where: str, msg: str):
        self.problems.append(f"{where}: {msg}" if where else msg)

    def section(self, data, where, allowed) -> dict:
        """Return `data` as a dict; report keys outside `allowed`."""
        if data is None:
            return {}
        if not isinstance(data, dict):
            self.fail(where, f"expected a mapping, got {type(data).__name__}")
            return {}
        for key in data:
            if key not in allowed:
                hint = ", ".join(sorted(allowed))
                self.fail(_join(where, str(key)), f"unknown key (allowed: {hint})")
        return data

    def number(self, data, key, where, default=_MISSING, *, lo=None, hi=None,
               lo_open=False, integer=False):
        path = _join(where, key)
        value = data.get(key, default)
        if value is _MISSING:
            self.fail(path, "required")
            return math.nan if not integer else 0
        if value is None and default is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(path, f"expected a number, got {value!r}")
            return math.nan if not integer else 0
        if not math.isfinite(value):
            self.fail(path, f"expected a finite number, got {value!r}")
            return 0 if integer else value
        if integer and int(value) != value:
            self.fail(path, f"expected a whole number, got {value!r}")
            return int(value)
        if lo is not None and (value < lo or (lo_open and value == lo)):
            self.fail(path, f"must be {'>' if lo_open else '>='} {lo}, got {value}")
        if hi is not None and value > hi:
            self.fail(path, f"must be <= {hi}, got {value}")
        return int(value) if integer else float(value)

    def number_or_auto(self, data, key, where, unit, hi=None):
        """A positive number, or the string "auto" (also when the key is absent)."""
        value = data.get(key, "auto")
        if value == "auto":
            return "auto"
        if isinstance(value, str):
            self.fail(_join(where, key), f"expected a number ({unit}) or auto, got {value!r}")
            return "auto"
        return self.number(data, key, where, lo=0, lo_open=True, hi=hi)

    def vector(self, data, key, where, n, default=_MISSING, *, lo=None, hi=None,
               lo_open=False, integer=False):
        path = _join(where, key)
        value = data.get(key, default)
        if value is _MISSING:
            self.fail(path, "required")
            return tuple([0] * n)
        if not isinstance(value, (list, tuple)) or len(value) != n:
            self.fail(path, f"expected a list of {n} numbers, got {value!r}")
            return tuple([0] * n)
        tmp = {str(i): v for i, v in enumerate(value)}
        before = len(self.problems)
        out = tuple(self.number(tmp, str(i), path, lo=lo, hi=hi, lo_open=lo_open,
                                integer=integer) for i in range(n))
        # Re-word "key.0: ..." as "key[0]: ..." for readability.
        for j in range(before, len(self.problems)):
            p = self.problems[j]
            for i in range(n):
                p = p.replace(f"{path}.{i}:", f"{path}[{i}]:")
            self.problems[j] = p
        return out

    def choice(self, data, key, where, options, default=_MISSING):
        path = _join(where, key)
        value = data.get(key, default)
        if value is _MISSING:
            self.fail(path, f"required (one of: {', '.join(map(str, options))})")
            return options[0]
        if value not in options:
            self.fail(path, f"expected one of {', '.join(map(str, options))}, got {value!r}")
            return options[0]
        return value

    def flag(self, data, key, where, default):
        path = _join(where, key)
        value = data.get(key, default)
        if not isinstance(value, bool):
            self.fail(path, f"expected true or false, got {value!r}")
            return default
        return value

    def text(self, data, key, where, default=_MISSING):
        path = _join(where, key)
        value = data.get(key, default)
        if value is _MISSING:
            self.fail(path, "required")
            return ""
        if value is not None and not isinstance(value, str):
            self.fail(path, f"expected text, got {value!r}")
            return str(value)
        return value

    def serial(self, data, key, where):
        """A serial number as text (a whole number is its digits), or None where absent.
        (Unquoted YAML reads 0123 as octal: serials with a leading zero need quotes.)"""
        value = data.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (str, int)) \
                or not str(value).strip():
            self.fail(_join(where, key), f"expected the serial number as text, got "
                                         f"{value!r}")
            return None
        return str(value).strip()

    def finish(self):
        if self.problems:
            raise ConfigError(self.path, self.problems)


def _join(where, key):
    return f"{where}.{key}" if where else key


#: what each kind of turbid3d YAML file is (rig and scene configs carry no `kind`)
RIG_KIND, SCENE_KIND = "rig config", "scene config"  # kindless: told by their keys
FILE_KINDS = {"turbid3d-capture": "a capture description (capture.yaml)",
              "turbid3d-calibration": "a calibration",
              RIG_KIND: "a rig config", SCENE_KIND: "a scene config"}


def _kind_of(data):
    """A file's kind: its `kind` key, or for the configs people write by hand (which have
    none) what their top-level keys say: a rig has cameras and a projector, a scene
    objects."""
    if not isinstance(data, dict):
        return None
    if isinstance(data.get("kind"), str):
        return data["kind"]
    if {"cameras", "projector"} <= set(data):
        return RIG_KIND
    if "objects" in data:
        return SCENE_KIND
    return None


def refuse_other_kind(data, path, expected: str, kind):
    """ConfigError with this one problem if `data` is a turbid3d file of another kind than
    `kind`: a file given in the wrong place would otherwise get a line of every key that
    does not fit."""
    found = _kind_of(data)
    if found in FILE_KINDS and found != kind:
        how = f"kind: {found!r}" if found == data.get("kind") else "its keys"
        want = f" ({kind!r})" if kind not in (RIG_KIND, SCENE_KIND) else ""
        raise ConfigError(path, [f"{how}: this is {FILE_KINDS[found]}, not "
                                 f"{expected}{want}"])


#: the first bytes of the binary files a turbid3d user has around, and what they are
_MAGIC = ((b"\x89HDF\r\n\x1a\n", "an HDF5 file (a turbid3d artifact: peaks, points, "
                                      "crosscheck, ...)"),
          (b"II*\x00", "a TIFF image (a camera stack?)"), (b"MM\x00*", "a TIFF image (a camera "
                                                                      "stack?)"),
          (b"II+\x00", "a BigTIFF image (a camera stack?)"),
          (b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"ply\n", "a PLY point cloud"),
          (b"ply\r\n", "a PLY point cloud"))


def _binary_kind(path) -> str | None:
    """What a binary file given for a YAML one is, by its first bytes (None: unknown)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError:
        return None
    return next((what for magic, what in _MAGIC if head.startswith(magic)), None)


def load_yaml(path) -> Any:
    """Parse a YAML file; a syntax error becomes a one-line ConfigError."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, ["file not found"])
    binary = _binary_kind(path)  # (an empty PLY is ASCII, a TIFF may parse as YAML text)
    if binary:
        raise ConfigError(path, [f"this is {binary}, not a YAML text file: a file given in "
                                 f"another's place? (check the order of the arguments)"])
    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.load(fh, Loader=_LOADER)
    except UnicodeDecodeError as exc:
        raise ConfigError(path, [f"not UTF-8 text ({exc.reason} at byte {exc.start})"]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "?"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(path, [f"not valid YAML at {where}: {problem}"]) from None


# --------------------------------------------------------------------------- rig


@dataclass(frozen=True)
class DeviceConfig:
    """A pinhole device (camera or projector) with OpenCV's 5-term distortion.

    `position_mm` and `rotation_deg` place the device in the rig frame;
    rotation is R = Rz(rz) @ Ry(ry) @ Rx(rx) (device axes expressed in the rig frame).
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple  # k1, k2, p1, p2, k3
    position_mm: tuple
    rotation_deg: tuple
    serial: str = ""  # a camera's serial number (simulate writes it into its captures)


@dataclass(frozen=True)
class ProjectorConfig(DeviceConfig):
    line_blur_px: float = 0.5  # optics blur, Gaussian sigma in projector pixels


@dataclass(frozen=True)
class SensorConfig:
    bit_depth: int
    full_well_e: float
    read_noise_e: float
    prnu: float
    dsnu_e: float
    black_level_dn: float
    white_level_e: float  # electrons from a fully lit white Lambertian plane at 1 m, clear water

    @property
    def max_dn(self) -> int:
        return (1 << self.bit_depth) - 1

    @property
    def gain_dn_per_e(self) -> float:
        return self.max_dn / self.full_well_e


@dataclass(frozen=True)
class BoardConfig:
    kind: str  # "marked_checkerboard" | "checkerboard"
    inner_cols: int
    inner_rows: int
    square_mm: float
    marker_square: tuple  # (col, row) of the partly filled square (marked board only)
    marker_fill: float  # fraction of the marker square filled black
    white_albedo: float
    black_albedo: float


@dataclass(frozen=True)
class GrayCodeConfig:
    columns: bool
    rows: bool


@dataclass(frozen=True)
class LineSweepConfig:
    width_px: float
    step_px: float
    start_px: float
    stop_px: float | None  # None: to the last projector column
    lines_per_frame: int
    spacing_px: float
    reverse: bool = False  # lit from stop_px down to start_px (right to left)


@dataclass(frozen=True)
class ScanConfig:
    peaks: int
    threshold: str | float  # "auto" (from measured noise) or a number in DN after filtering
    threshold_sigma: float  # with "auto": multiples of the measured noise
    interpolator: str


@dataclass(frozen=True)
class TriangulateConfig:
    depth_min_mm: float
    depth_max_mm: float
    indirect_ratio: float  # core.indirect: the explaining candidate's amplitude ratio; 0 off
    indirect_min_px: float  # core.indirect: camera pixels closer than this never explain
    indirect_glow_mrad: float = 15.0  # core.indirect: the glow's reach in the image; 0 off

    @property
    def depth_range_mm(self) -> tuple:
        """(depth_min_mm, depth_max_mm): the depth gate."""
        return (float(self.depth_min_mm), float(self.depth_max_mm))


@dataclass(frozen=True)
class CrosscheckConfig:
    t_mm: float | str  # "auto" (from the calibration, see core.crosscheck) or mm
    t_mode: str  # "fixed" | "scaled" | "depth"
    t_sigma: float  # with "depth": multiples of the predicted depth uncertainty
    neighbourhood_px: int
    surface_check: bool = True  # demote Trusted1 points a column off their own surface


@dataclass(frozen=True)
class ProcessingConfig:
    scan: ScanConfig
    triangulate: TriangulateConfig
    crosscheck: CrosscheckConfig


@dataclass(frozen=True)
class RigConfig:
    name: str
    cameras: tuple  # (DeviceConfig cam1, DeviceConfig cam2)
    projector: ProjectorConfig
    sensor: SensorConfig
    board: BoardConfig
    graycode: GrayCodeConfig
    line_sweep: LineSweepConfig
    processing: ProcessingConfig
    source: str = ""

    def camera(self, name: str) -> DeviceConfig:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(name)


_DEVICE_KEYS = {"resolution", "focal_px", "principal_px", "distortion", "position_mm",
                "rotation_deg"}


def _device(r: _Reader, data, where, name, cls=DeviceConfig, extra=None, keys=()):
    allowed = set(_DEVICE_KEYS) | set(extra or {}) | set(keys)
    d = r.section(data, where, allowed)
    if data is None:
        r.fail(where, "required")
    w, h = r.vector(d, "resolution", where, 2, lo=8, hi=20000, integer=True)
    fx, fy = r.vector(d, "focal_px", where, 2, lo=1, lo_open=True)
    cx, cy = r.vector(d, "principal_px", where, 2, default=((w - 1) / 2, (h - 1) / 2))
    dist = r.vector(d, "distortion", where, 5, default=(0, 0, 0, 0, 0), lo=-10, hi=10)
    pos = r.vector(d, "position_mm", where, 3, lo=-5000, hi=5000)
    rot = r.vector(d, "rotation_deg", where, 3, default=(0, 0, 0), lo=-180, hi=180)
    kwargs = {}
    if extra:
        for key, spec in extra.items():
            kwargs[key] = r.number(d, key, where, spec["default"], lo=spec.get("lo"),
                                   hi=spec.get("hi"))
    if "serial" in allowed and (serial := r.serial(d, "serial", where)) is not None:
        kwargs["serial"] = serial
    return cls(name=name, width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy,
               distortion=tuple(dist), position_mm=tuple(pos), rotation_deg=tuple(rot),
               **kwargs)


def parse_rig(data, path="rig.yaml") -> RigConfig:
    refuse_other_kind(data, path, "a rig config", RIG_KIND)
    r = _Reader(path)
    top = r.section(data, "", {"name", "cameras", "projector", "sensor", "board",
                               "sequences", "processing"})
    if data is None:
        r.fail("", "the file is empty")
    name = r.text(top, "name", "", default="rig") or "rig"
    cams_data = r.section(top.get("cameras"), "cameras", {"cam1", "cam2"})
    cams = []
    for cam in ("cam1", "cam2"):
        if cam not in cams_data:
            r.fail(f"cameras.{cam}", "required")
        cams.append(_device(r, cams_data.get(cam, {}), f"cameras.{cam}", cam,
                            keys=("serial",)))
    proj = _device(r, top.get("projector"), "projector", "projector", ProjectorConfig,
                   extra={"line_blur_px": {"default": 0.5, "lo": 0.0, "hi": 10.0}})

    s = r.section(top.get("sensor"), "sensor", {"bit_depth", "full_well_e", "read_noise_e",
                                                "prnu", "dsnu_e", "black_level_dn",
                                                "white_level_e"})
    said = len(r.problems)
    bits = r.number(s, "bit_depth", "sensor", 12, integer=True)
    if len(r.problems) == said and bits not in (8, 10, 12, 14, 16):  # (not twice)
        r.fail("sensor.bit_depth", f"expected one of 8, 10, 12, 14, 16, got {bits}")
    full_well = r.number(s, "full_well_e", "sensor", 10500, lo=100, hi=1e7)
    sensor = SensorConfig(
        bit_depth=bits, full_well_e=full_well,
        read_noise_e=r.number(s, "read_noise_e", "sensor", 2.2, lo=0, hi=1000),
        prnu=r.number(s, "prnu", "sensor", 0.007, lo=0, hi=0.2),
        dsnu_e=r.number(s, "dsnu_e", "sensor", 1.0, lo=0, hi=1000),
        black_level_dn=r.number(s, "black_level_dn", "sensor", 4, lo=0, hi=1000),
        white_level_e=r.number(s, "white_level_e", "sensor", 8000, lo=1, hi=1e7),
    )

    b = r.section(top.get("board"), "board", {"kind", "inner_corners", "square_mm",
                                              "marker_square", "marker_fill", "white_albedo",
                                              "black_albedo"})
    inner = r.vector(b, "inner_corners", "board", 2, default=(9, 6), lo=2, hi=100, integer=True)
    board = BoardConfig(
        kind=r.choice(b, "kind", "board", ("marked_checkerboard", "checkerboard"),
                      "marked_checkerboard"),
        inner_cols=inner[0], inner_rows=inner[1],
        square_mm=r.number(b, "square_mm", "board", 30.0, lo=1, lo_open=True, hi=1000),
        marker_square=r.vector(b, "marker_square", "board", 2, default=(3, 2), lo=0,
                               integer=True),
        marker_fill=r.number(b, "marker_fill", "board", 0.5, lo=0.1, hi=0.9),
        white_albedo=r.number(b, "white_albedo", "board", 0.85, lo=0, hi=1),
        black_albedo=r.number(b, "black_albedo", "board", 0.05, lo=0, hi=1),
    )
    mc, mr = board.marker_square
    if mc > inner[0] or mr > inner[1]:
        r.fail("board.marker_square", f"square ({mc}, {mr}) is outside the board of "
               f"{inner[0] + 1} x {inner[1] + 1} squares")

    seq = r.section(top.get("sequences"), "sequences", {"graycode", "line_sweep"})
    g = r.section(seq.get("graycode"), "sequences.graycode", {"columns", "rows"})
    graycode = GrayCodeConfig(columns=r.flag(g, "columns", "sequences.graycode", True),
                              rows=r.flag(g, "rows", "sequences.graycode", True))
    ls_where = "sequences.line_sweep"
    ls = r.section(seq.get("line_sweep"), ls_where, {"width_px", "step_px", "start_px",
                                                     "stop_px", "lines_per_frame",
                                                     "spacing_px", "reverse"})
    line = LineSweepConfig(
        width_px=r.number(ls, "width_px", ls_where, 1.0, lo=0.5, hi=64),
        step_px=r.number(ls, "step_px", ls_where, 1.0, lo=0.05, hi=64),
        start_px=r.number(ls, "start_px", ls_where, 0.0, lo=0),
        stop_px=r.number(ls, "stop_px", ls_where, None, lo=0),
        lines_per_frame=r.number(ls, "lines_per_frame", ls_where, 1, lo=1, hi=64,
                                 integer=True),
        spacing_px=r.number(ls, "spacing_px", ls_where, 0.0, lo=0),
        reverse=r.flag(ls, "reverse", ls_where, False),
    )
    if line.lines_per_frame > 1 and line.spacing_px < 4 * line.width_px:
        r.fail(f"{ls_where}.spacing_px", "with lines_per_frame > 1, spacing_px must be at "
               "least 4 x width_px so that the lines stay apart")
    if line.stop_px is not None and line.stop_px <= line.start_px:
        r.fail(f"{ls_where}.stop_px", "must be greater than start_px")
    last = getattr(proj, "width", 0) - 1  # (0: the projector's own problem is reported)
    for key in ("start_px", "stop_px"):
        v = getattr(line, key)
        if last > 0 and isinstance(v, (int, float)) and v > last:
            r.fail(f"{ls_where}.{key}", f"{v:g} is beyond the projector's last column "
                                        f"({last}: projector.resolution is {last + 1} wide)")
    end = line.stop_px if line.stop_px is not None else last
    if (line.lines_per_frame == 1 and last > 0 and line.step_px > 0
            and line.start_px <= end <= last):  # (the frames `patterns` will make)
        frames = int(math.floor((end - line.start_px) / line.step_px + 1e-9)) + 1
        if frames < 3:
            r.fail(ls_where, f"sweeps {frames} frame(s) (start_px {line.start_px:g} to "
                             f"{end:g} by step_px {line.step_px:g}); a peak needs a frame "
                             f"on either side, so scan needs at least 3")

    p = r.section(top.get("processing"), "processing", {"scan", "triangulate", "crosscheck"})
    sc = r.section(p.get("scan"), "processing.scan", {"peaks", "threshold", "threshold_sigma",
                                                      "interpolator"})
    thr = r.number_or_auto(sc, "threshold", "processing.scan", "DN")
    scan = ScanConfig(
        peaks=r.number(sc, "peaks", "processing.scan", 2, lo=1, hi=4, integer=True),
        threshold=thr,
        threshold_sigma=r.number(sc, "threshold_sigma", "processing.scan", 6.0, lo=1, hi=100),
        interpolator=r.choice(sc, "interpolator", "processing.scan",
                              ("gaussian", "parabolic", "centroid"), "gaussian"),
    )
    tr = r.section(p.get("triangulate"), "processing.triangulate",
                   {"depth_min_mm", "depth_max_mm", "indirect_ratio", "indirect_min_px",
                    "indirect_glow_mrad"})
    tri = TriangulateConfig(
        depth_min_mm=r.number(tr, "depth_min_mm", "processing.triangulate", 300, lo=1),
        depth_max_mm=r.number(tr, "depth_max_mm", "processing.triangulate", 2000, lo=1),
        indirect_ratio=r.number(tr, "indirect_ratio", "processing.triangulate", 20.0, lo=0,
                                hi=1e6),
        indirect_min_px=r.number(tr, "indirect_min_px", "processing.triangulate", 3.0, lo=0,
                                 hi=1000),
        indirect_glow_mrad=r.number(tr, "indirect_glow_mrad", "processing.triangulate", 15.0,
                                    lo=0, hi=50),
    )
    if 0 < tri.indirect_ratio < 1:
        r.fail("processing.triangulate.indirect_ratio", "must be 0 (off) or at least 1")
    if tri.depth_max_mm <= tri.depth_min_mm:
        r.fail("processing.triangulate.depth_max_mm", "must be greater than depth_min_mm")
    cc = r.section(p.get("crosscheck"), "processing.crosscheck",
                   {"t_mm", "t_mode", "t_sigma", "neighbourhood_px", "surface_check"})
    t_mm = r.number_or_auto(cc, "t_mm", "processing.crosscheck", "mm", hi=1000)
    cross = CrosscheckConfig(
        t_mm=t_mm,
        t_mode=r.choice(cc, "t_mode", "processing.crosscheck", ("fixed", "scaled", "depth"),
                        "fixed"),
        t_sigma=r.number(cc, "t_sigma", "processing.crosscheck", 6.0, lo=0.5, hi=100),
        neighbourhood_px=r.number(cc, "neighbourhood_px", "processing.crosscheck", 1, lo=0,
                                  hi=3, integer=True),
        surface_check=r.flag(cc, "surface_check", "processing.crosscheck", True),
    )
    r.finish()
    return RigConfig(name=name, cameras=tuple(cams), projector=proj, sensor=sensor,
                     board=board, graycode=graycode, line_sweep=line,
                     processing=ProcessingConfig(scan=scan, triangulate=tri, crosscheck=cross),
                     source=str(path))


def load_rig(path) -> RigConfig:
    return parse_rig(load_yaml(path), path)


# --------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class TextureConfig:
    kind: str  # "none" | "checker" | "stripes"
    period_mm: float
    contrast: float  # albedo varies as albedo * (1 +- contrast)


@dataclass(frozen=True)
class ObjectConfig:
    """One analytic primitive, in the rig frame (mm).

    plane:    `center_mm`, `normal`, optional `size_mm` [w, h] (infinite if absent) and
              `up` (in-plane direction of the h side);
    sphere:   `center_mm`, `radius_mm`;
    cylinder: `center_mm`, `axis`, `radius_mm`, `length_mm` (capped);
    box:      `center_mm`, `size_mm` [x, y, z], `rotation_deg`.
    """

    name: str
    type: str
    center_mm: tuple
    albedo: float
    material: str  # "lambert" | "metal"
    roughness: float
    specular: float
    texture: TextureConfig
    normal: tuple = (0.0, 0.0, -1.0)
    up: tuple = (0.0, 1.0, 0.0)
    size_mm: tuple | None = None
    radius_mm: float = 0.0
    axis: tuple = (0.0, 1.0, 0.0)
    length_mm: float = 0.0
    rotation_deg: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class WaterConfig:
    """Inherent optical properties from NTU (research/optics.md §1, §2).

    method "kirk":        b = k_b * NTU
    method "side_scatter": b = NTU * beta90_per_ntu / p(90 deg) of the chosen phase function
    a = a_w + f_a * b;  c = a + b.  Explicit `b_per_m` / `a_per_m` override both.
    """

    method: str
    k_b_per_ntu: float
    beta90_per_ntu: float
    absorption_water_per_m: float
    particle_absorption_fraction: float
    backscatter_fraction: float  # Fournier-Forand B = b_b / b
    small_angle_cutoff_deg: float
    b_per_m: float | None
    a_per_m: float | None
    extent_mm: float  # open water ends here along every ray (tank wall / far field)
    refractive_index: float
    salinity_psu: float
    temperature_c: float


@dataclass(frozen=True)
class MarineSnowConfig:
    density_per_m3: float
    diameter_mm: tuple  # min, max of a power-law size distribution
    albedo: float


@dataclass(frozen=True)
class CalibrationPosesConfig:
    poses: int  # poses every device sees whole
    corner_poses: int  # and poses one camera sees whole, towards its image corners
    distance_mm: tuple  # min, max board distance from the rig
    max_tilt_deg: float
    ntu: float
    max_board_fraction: float  # the board must fill at most this fraction of the image width


@dataclass(frozen=True)
class AcquisitionConfig:
    seed: int
    ntu: tuple
    exposure: float  # relative to the sensor's reference exposure
    supersample: int
    range_bins: int
    calibration: CalibrationPosesConfig
    marine_snow: MarineSnowConfig


@dataclass(frozen=True)
class SceneConfig:
    name: str
    objects: tuple
    water: WaterConfig
    acquisition: AcquisitionConfig
    source: str = ""


_OBJ_KEYS = {
    "plane": {"center_mm", "normal", "size_mm", "up"},
    "sphere": {"center_mm", "radius_mm"},
    "cylinder": {"center_mm", "axis", "radius_mm", "length_mm"},
    "box": {"center_mm", "size_mm", "rotation_deg"},
}
_OBJ_COMMON = {"name", "type", "albedo", "material", "roughness", "specular", "texture"}


def _unit(r, vec, where):
    n = math.sqrt(sum(v * v for v in vec))
    if n < 1e-9:
        r.fail(where, "must not be the zero vector")
        return (0.0, 0.0, 1.0)
    return tuple(v / n for v in vec)


def _object(r: _Reader, data, where) -> ObjectConfig:
    if not isinstance(data, dict):
        r.fail(where, "expected a mapping")
        data = {}
    typ = data.get("type")
    if not isinstance(typ, str) or typ not in _OBJ_KEYS:
        r.fail(f"{where}.type", f"expected one of {', '.join(_OBJ_KEYS)}, got {typ!r}")
        return None
    d = r.section(data, where, _OBJ_COMMON | _OBJ_KEYS[typ])
    tex = r.section(d.get("texture"), f"{where}.texture", {"kind", "period_mm", "contrast"})
    texture = TextureConfig(
        kind=r.choice(tex, "kind", f"{where}.texture", ("none", "checker", "stripes"), "none"),
        period_mm=r.number(tex, "period_mm", f"{where}.texture", 20.0, lo=0.1, lo_open=True),
        contrast=r.number(tex, "contrast", f"{where}.texture", 0.5, lo=0, hi=1),
    )
    kw = dict(
        name=str(d.get("name", f"{typ}")), type=typ,
        center_mm=r.vector(d, "center_mm", where, 3, lo=-1e5, hi=1e5),
        albedo=r.number(d, "albedo", where, 0.5, lo=0, hi=1),
        material=r.choice(d, "material", where, ("lambert", "metal"), "lambert"),
        roughness=r.number(d, "roughness", where, 0.3, lo=0.02, hi=1),
        specular=r.number(d, "specular", where, 0.0 if d.get("material") != "metal" else 0.5,
                          lo=0, hi=1),
        texture=texture,
    )
    if typ == "plane":
        kw["normal"] = _unit(r, r.vector(d, "normal", where, 3, default=(0, 0, -1)),
                             f"{where}.normal")
        kw["up"] = _unit(r, r.vector(d, "up", where, 3, default=(0, 1, 0)), f"{where}.up")
        if "size_mm" in d:
            kw["size_mm"] = r.vector(d, "size_mm", where, 2, lo=0, lo_open=True)
    elif typ == "sphere":
        kw["radius_mm"] = r.number(d, "radius_mm", where, lo=0, lo_open=True)
    elif typ == "cylinder":
        kw["axis"] = _unit(r, r.vector(d, "axis", where, 3, default=(0, 1, 0)), f"{where}.axis")
        kw["radius_mm"] = r.number(d, "radius_mm", where, lo=0, lo_open=True)
        kw["length_mm"] = r.number(d, "length_mm", where, lo=0, lo_open=True)
    elif typ == "box":
        kw["size_mm"] = r.vector(d, "size_mm", where, 3, lo=0, lo_open=True)
        kw["rotation_deg"] = r.vector(d, "rotation_deg", where, 3, default=(0, 0, 0),
                                      lo=-360, hi=360)
    return ObjectConfig(**kw)


def parse_scene(data, path="scene.yaml") -> SceneConfig:
    refuse_other_kind(data, path, "a scene config", SCENE_KIND)
    r = _Reader(path)
    top = r.section(data, "", {"name", "objects", "water", "acquisition"})
    if data is None:
        r.fail("", "the file is empty")
    objs_data = top.get("objects", [])
    objects = []
    if not isinstance(objs_data, list):
        r.fail("objects", "expected a list of objects")
        objs_data = []
    for i, od in enumerate(objs_data):
        obj = _object(r, od, f"objects[{i}]")
        if obj is not None:
            objects.append(obj)
    names = [o.name for o in objects]
    for n in sorted(set(names)):
        if names.count(n) > 1:
            r.fail("objects", f"name {n!r} is used {names.count(n)} times; names must be unique")

    w = r.section(top.get("water"), "water", {
        "method", "k_b_per_ntu", "beta90_per_ntu", "absorption_water_per_m",
        "particle_absorption_fraction", "backscatter_fraction", "small_angle_cutoff_deg",
        "b_per_m", "a_per_m", "extent_mm", "refractive_index", "salinity_psu",
        "temperature_c"})
    water = WaterConfig(
        method=r.choice(w, "method", "water", ("kirk", "side_scatter"), "kirk"),
        k_b_per_ntu=r.number(w, "k_b_per_ntu", "water", 1.0, lo=0.1, hi=10),
        beta90_per_ntu=r.number(w, "beta90_per_ntu", "water", 0.0042, lo=1e-5, hi=1),
        absorption_water_per_m=r.number(w, "absorption_water_per_m", "water", 0.045, lo=0,
                                        hi=10),
        particle_absorption_fraction=r.number(w, "particle_absorption_fraction", "water", 0.03,
                                              lo=0, hi=1),
        backscatter_fraction=r.number(w, "backscatter_fraction", "water", 0.0183, lo=0.005,
                                      hi=0.1),
        small_angle_cutoff_deg=r.number(w, "small_angle_cutoff_deg", "water", 20.0, lo=5,
                                        hi=45),
        b_per_m=r.number(w, "b_per_m", "water", None, lo=0, hi=100),
        a_per_m=r.number(w, "a_per_m", "water", None, lo=0, hi=100),
        extent_mm=r.number(w, "extent_mm", "water", 3000.0, lo=100, hi=1e5),
        refractive_index=r.number(w, "refractive_index", "water", 1.333, lo=1.0, hi=1.5),
        salinity_psu=r.number(w, "salinity_psu", "water", 0.0, lo=0, hi=45),
        temperature_c=r.number(w, "temperature_c", "water", 20.0, lo=-2, hi=40),
    )

    a = r.section(top.get("acquisition"), "acquisition", {
        "seed", "ntu", "exposure", "supersample", "range_bins",
        "calibration", "marine_snow"})
    ntu = a.get("ntu", [0.3, 1.4, 3.3, 6.0, 8.0])
    if not isinstance(ntu, list) or not ntu:
        r.fail("acquisition.ntu", f"expected a non-empty list of NTU values, got {ntu!r}")
        ntu = [0.0]
    ntu = r.vector({"ntu": ntu}, "ntu", "acquisition", len(ntu), lo=0, hi=50)
    cal = r.section(a.get("calibration"), "acquisition.calibration",
                    {"poses", "corner_poses", "distance_mm", "max_tilt_deg", "ntu",
                     "max_board_fraction"})
    cw = "acquisition.calibration"
    calib = CalibrationPosesConfig(
        poses=r.number(cal, "poses", cw, 12, lo=1, hi=200, integer=True),
        corner_poses=r.number(cal, "corner_poses", cw, 8, lo=0, hi=200, integer=True),
        distance_mm=r.vector(cal, "distance_mm", cw, 2, default=(600, 1000), lo=50, hi=1e5),
        max_tilt_deg=r.number(cal, "max_tilt_deg", cw, 35.0, lo=0, hi=70),
        ntu=r.number(cal, "ntu", cw, 0.0, lo=0, hi=50),
        max_board_fraction=r.number(cal, "max_board_fraction", cw, 0.8, lo=0.1, hi=1.0),
    )
    if calib.distance_mm[1] < calib.distance_mm[0]:
        r.fail(f"{cw}.distance_mm", "expected [min, max] with min <= max")
    ms = r.section(a.get("marine_snow"), "acquisition.marine_snow",
                   {"density_per_m3", "diameter_mm", "albedo"})
    mw = "acquisition.marine_snow"
    snow = MarineSnowConfig(
        density_per_m3=r.number(ms, "density_per_m3", mw, 0.0, lo=0, hi=1e5),
        diameter_mm=r.vector(ms, "diameter_mm", mw, 2, default=(0.1, 2.0), lo=0.01, hi=50),
        albedo=r.number(ms, "albedo", mw, 0.6, lo=0, hi=1),
    )
    acq = AcquisitionConfig(
        seed=r.number(a, "seed", "acquisition", 1, lo=0, integer=True),
        ntu=tuple(ntu),
        exposure=r.number(a, "exposure", "acquisition", 1.0, lo=0, lo_open=True, hi=1000),
        supersample=r.number(a, "supersample", "acquisition", 2, lo=1, hi=8, integer=True),
        range_bins=r.number(a, "range_bins", "acquisition", 6, lo=2, hi=32, integer=True),
        calibration=calib,
        marine_snow=snow,
    )
    r.finish()
    return SceneConfig(name=str(top.get("name", "scene")), objects=tuple(objects),
                       water=water, acquisition=acq, source=str(path))


def load_scene(path) -> SceneConfig:
    return parse_scene(load_yaml(path), path)


def to_plain(obj):
    """A dataclass tree as plain Python (for provenance JSON)."""
    from dataclasses import asdict, is_dataclass

    if is_dataclass(obj):
        return {k: to_plain(v) for k, v in asdict(obj).items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    return obj
