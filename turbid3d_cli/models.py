"""Plain data models shared by `core`, `io` and `stages`: devices, calibrations, sequences.

They hold numbers and know how to become plain dicts and back; they do no I/O and
no algorithms, so both `core` and `io` may use them without importing each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

DISTORTION_TERMS = ("k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class Device:
    """A pinhole device with OpenCV's 5-term radial/tangential distortion.

    `T_cam1_dev` (4x4) maps points from this device's frame into camera 1's frame.
    A projector is a device too (an inverse camera): its (u, v) are projector pixels.
    """

    name: str
    width: int
    height: int
    K: np.ndarray  # 3x3
    dist: np.ndarray  # (5,) k1 k2 p1 p2 k3
    T_cam1_dev: np.ndarray  # 4x4
    kind: str = "camera"  # "camera" | "projector"
    serial: str = ""  # the camera's serial number where its captures gave one

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=np.float64).reshape(5))
        object.__setattr__(self, "T_cam1_dev",
                           np.asarray(self.T_cam1_dev, dtype=np.float64).reshape(4, 4))

    @property
    def size(self) -> tuple:
        return (self.width, self.height)

    @property
    def T_dev_cam1(self) -> np.ndarray:
        return invert_transform(self.T_cam1_dev)

    @property
    def centre_cam1(self) -> np.ndarray:
        """Optical centre in camera 1's frame (mm)."""
        return self.T_cam1_dev[:3, 3].copy()


@dataclass(frozen=True)
class Calibration:
    """A calibrated rig: devices by name, quality figures and provenance of the solve."""

    devices: dict  # name -> Device; "cam1" always present
    water: dict = field(default_factory=dict)  # what it was calibrated in
    quality: dict = field(default_factory=dict)
    inputs: list = field(default_factory=list)
    source: str = ""  # "estimated" | "simulator-truth"

    def __getitem__(self, name) -> Device:
        return self.devices[name]

    @property
    def cameras(self) -> list:
        return [d for d in self.devices.values() if d.kind == "camera"]

    @property
    def projector(self) -> Device | None:
        for d in self.devices.values():
            if d.kind == "projector":
                return d
        return None

    def T(self, a: str, b: str) -> np.ndarray:
        """`T_a_b`: maps points from device b's frame into device a's frame."""
        return self.devices[a].T_dev_cam1 @ self.devices[b].T_cam1_dev

    def with_quality(self, quality) -> "Calibration":
        return replace(self, quality=dict(quality))


def invert_transform(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def make_transform(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def rotation_xyz_deg(rx, ry, rz) -> np.ndarray:
    """R = Rz @ Ry @ Rx, angles in degrees (device axes expressed in the parent frame)."""
    ax, ay, az = (math.radians(v) for v in (rx, ry, rz))
    Rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    Ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    Rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


# --------------------------------------------------------------------------- sequences

FRAME_KINDS = ("white", "black", "gray_col", "gray_row", "line")


@dataclass(frozen=True)
class Frame:
    """What the projector shows in one frame."""

    kind: str  # one of FRAME_KINDS
    bit: int = -1  # Gray code bit, 0 = most significant
    inverse: bool = False
    lines: tuple = ()  # line sweep: centre columns (projector px) of the lines in this frame


@dataclass(frozen=True)
class Sequence:
    """A projected sequence: the contract between `patterns`, `simulate`, `decode-graycode`
    and `scan`.

    graycode:   column bits (MSB first, each followed by its inverse), then row bits the same
                way, then all-white and all-black (OpenCV's GrayCodePattern order).
    line_sweep: frame i lights the column(s) start + i*step + j*spacing, j < lines_per_frame,
                each `width_px` wide (pixel-centre columns as OpenCV); a negative step
                sweeps from right to left.
    """

    kind: str  # "graycode" | "line_sweep"
    projector_width: int
    projector_height: int
    column_bits: int = 0
    row_bits: int = 0
    width_px: float = 1.0
    step_px: float = 1.0
    start_px: float = 0.0
    count: int = 0
    lines_per_frame: int = 1
    spacing_px: float = 0.0

    def __len__(self) -> int:
        if self.kind == "graycode":
            return 2 * (self.column_bits + self.row_bits) + 2
        return self.count

    def frame(self, i: int) -> Frame:
        n = len(self)
        if not 0 <= i < n:
            raise IndexError(f"frame {i} outside a sequence of {n}")
        if self.kind == "line_sweep":
            return Frame("line", lines=self.line_columns(i))
        nc = 2 * self.column_bits
        if i < nc:
            return Frame("gray_col", bit=i // 2, inverse=bool(i % 2))
        i -= nc
        nr = 2 * self.row_bits
        if i < nr:
            return Frame("gray_row", bit=i // 2, inverse=bool(i % 2))
        return Frame("white") if i == nr else Frame("black")

    def frames(self):
        return [self.frame(i) for i in range(len(self))]

    def line_columns(self, i: int) -> tuple:
        base = self.start_px + i * self.step_px
        return tuple(base + j * self.spacing_px for j in range(self.lines_per_frame))

    @property
    def cyclic(self) -> bool:
        """A multi-line sweep that covers exactly one spacing: the frame after the last
        lights what frame 0 lit, shifted by one line, so the sweep wraps around and a
        column lit in its first or last frame has neighbours on both sides in time."""
        return (self.kind == "line_sweep" and self.lines_per_frame > 1 and self.count > 2
                and abs(self.count * abs(self.step_px) - self.spacing_px)
                <= 1e-6 * self.spacing_px)

    def localisable(self, columns):
        """Bool array: a surface point of projector column u gives a peak this line sweep
        can localise, a sample with a neighbour on each side in time. That is a line j
        whose frame nearest u is neither the first nor the last, (u - start - j spacing) /
        step in [0.5, count - 1.5); a cyclic sweep wraps around, so any column it covers.
        A column the sweep never lights, or lights only in its first or last frame, is not
        (its peak cannot be refined, nor told from the sweep's edge)."""
        u = np.asarray(columns, dtype=np.float64)
        if self.kind != "line_sweep" or self.count < 1:
            return np.zeros(u.shape, bool)
        with np.errstate(invalid="ignore"):
            if self.cyclic:  # the lines cover N spacings from the lowest column lit
                low = self.start_px + min(0.0, (self.count - 1) * self.step_px)
                f = (u - low) / abs(self.step_px)
                return (f >= -0.5) & (f < self.lines_per_frame * self.count - 0.5)
            ok = np.zeros(u.shape, bool)
            for j in range(self.lines_per_frame):
                f = (u - self.start_px - j * self.spacing_px) / self.step_px
                ok |= (f >= 0.5) & (f < self.count - 1.5)
        return ok

    def frame_to_column(self, frame_pos):
        """Sub-frame position(s) -> projector column of the first line (line sweep only)."""
        return self.start_px + np.asarray(frame_pos) * self.step_px

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "projector": [self.projector_width, self.projector_height],
             "frames": len(self)}
        if self.kind == "graycode":
            d.update(column_bits=self.column_bits, row_bits=self.row_bits,
                     order="column bits MSB first (pattern, inverse), row bits likewise, "
                           "white, black")
        else:
            d.update(width_px=self.width_px, step_px=self.step_px, start_px=self.start_px,
                     count=self.count, lines_per_frame=self.lines_per_frame,
                     spacing_px=self.spacing_px)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Sequence":
        """The sequence `to_dict` wrote; a `frames` that contradicts what the rest implies
        (the count, or the Gray code bits) is refused rather than ignored."""
        pw, ph = (int(v) for v in d["projector"])
        if d["kind"] == "graycode":
            seq = cls("graycode", pw, ph, column_bits=int(d["column_bits"]),
                      row_bits=int(d["row_bits"]))
            implied = "its column and row bits give"
        elif d["kind"] == "line_sweep":
            seq = cls("line_sweep", pw, ph, width_px=float(d["width_px"]),
                      step_px=float(d["step_px"]), start_px=float(d["start_px"]),
                      count=int(d["count"]), lines_per_frame=int(d.get("lines_per_frame", 1)),
                      spacing_px=float(d.get("spacing_px", 0.0)))
            implied = "its count gives"
            if not seq.step_px:
                raise ValueError("step_px is 0: every frame would light the same column")
        else:
            raise ValueError(f"unknown sequence kind {d['kind']!r}")
        if "frames" in d and int(d["frames"]) != len(seq):
            raise ValueError(f"frames is {d['frames']} but {implied} {len(seq)}; correct "
                             f"the one that is wrong")
        return seq


def gray_bits_for(n: int) -> int:
    """Bits needed to code n distinct positions (any n, not only powers of two)."""
    return max(1, int(math.ceil(math.log2(max(n, 2)))))
