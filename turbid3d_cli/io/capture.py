"""capture.yaml: what a capture folder holds and what was projected.

A capture is a folder with one image stack per camera (multi-page TIFF, or a folder
of numbered PNG/TIFF images) in projection order, and capture.yaml:

    kind: turbid3d-capture
    schema_version: 1
    sequence: {kind: line_sweep | graycode, projector: [w, h], ...}   # models.Sequence
    cameras: {cam1: {stack: cam1.tif, bit_depth: 12}, cam2: {...}}   # bit_depth optional
    # a camera that dropped frames: cam1: {stack: ..., missing_frames: [417]}, the indices
    # in the sequence of the frames its stack lacks (a folder whose numbers jump says so)
    water: {ntu: 1.4, ...}            # what is known of the water (optional)
    truth: truth.h5                   # simulator ground truth (optional)
"""

from __future__ import annotations

import datetime as _dt
import os
import unicodedata
from dataclasses import dataclass, field, replace
from pathlib import Path

from .. import __version__
from ..config import _Reader, load_yaml, refuse_other_kind
from ..errors import InputError
from ..models import Sequence
from .stacks import GappedReader, StackReader, missing_from_numbering
from .yamlio import write_yaml

KIND = "turbid3d-capture"
SCHEMA_VERSION = 1
CAPTURE_FILE = "capture.yaml"


@dataclass(frozen=True)
class Capture:
    folder: Path
    sequence: Sequence
    stacks: dict  # camera name -> Path
    bit_depth: dict  # camera name -> int, or None where capture.yaml does not say
    water: dict = field(default_factory=dict)
    truth: Path | None = None
    extra: dict = field(default_factory=dict)
    serials: dict = field(default_factory=dict)  # camera name -> serial number, where given
    #: camera name -> the sequence's frames its stack lacks (capture.yaml's missing_frames)
    missing: dict = field(default_factory=dict)

    @property
    def cameras(self):
        return list(self.stacks)

    def with_bit_depth(self, bits: dict) -> "Capture":
        """This capture with `bits[camera]` for each camera whose bit depth it does not say
        (a camera not in `bits` stays unsaid)."""
        return replace(self, bit_depth={c: self.bit_depth.get(c) or bits.get(c)
                                        for c in self.stacks})

    def open(self, camera, *, fill_missing=False):
        """Open one camera's stack, refusing a frame count that does not match the sequence.

        With `fill_missing` (a line sweep's scan), a stack the camera dropped frames from
        opens as the sweep that was projected (`io.stacks.GappedReader`, its `missing`
        frames filled in from their neighbours), where capture.yaml's `missing_frames`
        says which frames those are, or the numbers of a folder stack jump by exactly as
        many frames as it lacks (`missing_from_numbering`)."""
        if camera not in self.stacks:
            raise InputError(f"{self.folder}: capture has no camera {camera!r} "
                             f"(has {', '.join(self.stacks)})")
        bits = self.bit_depth.get(camera)
        reader = StackReader(self.stacks[camera],
                             max_value=(1 << int(bits)) - 1 if bits else None)
        n, want = len(reader), len(self.sequence)
        declared = self.missing.get(camera)
        where = f"{self.folder / CAPTURE_FILE}: cameras.{camera}.missing_frames"
        if declared is not None:
            problem = None
            if n + len(declared) != want:
                problem = (f"lists {len(declared)} frame(s), but {self.stacks[camera].name} "
                           f"holds {n} of the sequence's {want}")
            elif declared and declared[-1] >= want:
                problem = f"frame {declared[-1]} is beyond the sequence's {want} (0-{want - 1})"
            elif declared and not fill_missing:
                problem = (f"a {self.sequence.kind} sequence cannot do without a frame; "
                           f"capture it again")
            if problem:
                reader.close()
                raise InputError(f"{where}: {problem}")
            return (GappedReader(reader, declared, told_by="capture.yaml lists them")
                    if declared else reader)
        if n == want:
            return reader
        found = (missing_from_numbering(reader.numbers) if reader.numbers and n < want
                 else None)
        if fill_missing and found is not None and n + len(found) == want:
            return GappedReader(reader, found, told_by="the folder's frame numbers jump "
                                                         "there")
        reader.close()
        hint = (" (a stack cut short, e.g. by an interrupted copy?)" if n < want else "")
        if reader.numbering:  # a folder whose numbers jump: a frame was dropped there?
            hint += f"; {reader.numbering}"
        if n < want and fill_missing:
            hint += (f"; if the camera dropped frames, list them in capture.yaml "
                     f"(cameras.{camera}.missing_frames: their indices in the sequence)")
        raise InputError(f"{self.stacks[camera]}: {n} frames, but the "
                         f"{self.sequence.kind} sequence in {self.folder / CAPTURE_FILE} "
                         f"has {want}{hint}")


def _as_on_disk(folder, stack):
    """`folder / stack`, or where that does not exist, the same path in the Unicode form
    the disk holds: macOS writes names decomposed (NFD: u + combining diaeresis), while a
    capture.yaml typed elsewhere holds them composed (NFC), and the two print alike."""
    path = folder / stack
    if path.exists():
        return path
    for form in ("NFC", "NFD"):
        other = folder / unicodedata.normalize(form, stack)
        if other.exists():
            return other
    return path


def write_capture(folder, sequence: Sequence, stacks: dict, bit_depth: dict, *, water=None,
                  truth=None, extra=None, provenance=None, serials=None):
    folder = Path(folder)
    data = {
        "kind": KIND,
        "schema_version": SCHEMA_VERSION,
        "tool_version": __version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "sequence": sequence.to_dict(),
        "cameras": {c: {"stack": str(stacks[c]), "bit_depth": int(bit_depth[c]),
                        **({"serial": str(serials[c])} if (serials or {}).get(c) else {})}
                    for c in stacks},
        "water": water or {},
    }
    if truth:
        data["truth"] = str(truth)
    if extra:
        data["extra"] = extra
    if provenance:
        data["provenance"] = provenance
    write_yaml(folder / CAPTURE_FILE, data, "# turbid3d capture description")


_COMMON_KEYS = {"kind", "projector", "frames"}
#: the keys of `capture.yaml`'s sequence by kind (`models.Sequence.to_dict`); a typo in one
#: would silently take a default
SEQUENCE_KEYS = {
    "graycode": _COMMON_KEYS | {"column_bits", "row_bits", "order"},
    "line_sweep": _COMMON_KEYS | {"width_px", "step_px", "start_px", "count",
                                  "lines_per_frame", "spacing_px"},
}
SEQUENCE_KEYS[None] = set().union(*SEQUENCE_KEYS.values())


def read_capture(folder) -> Capture:
    folder = Path(folder)
    path = folder / CAPTURE_FILE if folder.is_dir() else folder
    if path.is_file() and path.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"{path}: a file, not a capture folder: point at the folder that "
                         f"holds {CAPTURE_FILE} (and the stacks)")
    folder = path.parent
    if not path.is_file():
        near = sorted(p.name for p in folder.glob("*") if p.is_file() and p.name.lower() in
                      ("capture.yaml", "capture.yml")) if folder.is_dir() else []
        hint = (f" ({', '.join(near)} is there: rename it {CAPTURE_FILE})" if near else "")
        raise InputError(f"{folder}: not a capture folder (no {CAPTURE_FILE}{hint}); point at "
                         f"the folder that simulate or your acquisition wrote")
    data = load_yaml(path)
    refuse_other_kind(data, path, "a capture description", KIND)
    r = _Reader(path)
    top = r.section(data, "", {"kind", "schema_version", "tool_version", "created", "sequence",
                               "cameras", "water", "truth", "extra", "provenance"})
    if top.get("kind") != KIND:
        r.fail("kind", f"expected {KIND!r}, got {top.get('kind')!r}")
    version = r.number(top, "schema_version", "", SCHEMA_VERSION, lo=1, integer=True)
    if isinstance(version, int) and version > SCHEMA_VERSION:
        r.fail("schema_version", f"{version} is newer than this turbid3d reads "
                                 f"({SCHEMA_VERSION}): update turbid3d")
    seq = None
    described = top.get("sequence")
    kind = described.get("kind") if isinstance(described, dict) else None
    r.section(described, "sequence", SEQUENCE_KEYS.get(kind, SEQUENCE_KEYS[None]))
    try:
        seq = Sequence.from_dict(top.get("sequence") or {})
    except KeyError as exc:
        r.fail(f"sequence.{exc.args[0]}", "required")
    except (TypeError, ValueError) as exc:
        hint = "; e.g. projector: [1920, 1080]" if "unpack" in str(exc) else ""
        r.fail("sequence", f"not a valid sequence description ({exc}{hint})")
    if seq is not None and seq.kind == "line_sweep" and seq.count > 0:
        ends = (seq.start_px, seq.start_px + (seq.count - 1) * seq.step_px)
        first, last = min(ends), max(ends)
        if first < -1.0 or last > seq.projector_width:  # the first line's own path
            r.fail("sequence", f"the sweep's line runs over columns {first:g}-{last:g}, "
                               f"beyond the projector's {seq.projector_width} (0-"
                               f"{seq.projector_width - 1}): its start_px, step_px or count "
                               f"does not describe this capture")
    cams = r.section(top.get("cameras"), "cameras", {"cam1", "cam2", "cam"})
    stacks, bits, serials, missing = {}, {}, {}, {}
    for name, block in cams.items():
        b = r.section(block, f"cameras.{name}", {"stack", "bit_depth", "serial",
                                                 "missing_frames"})
        if (serial := r.serial(b, "serial", f"cameras.{name}")) is not None:
            serials[name] = serial
        stack = r.text(b, "stack", f"cameras.{name}", default=None)
        if not (stack or "").strip():  # (an empty path would be the capture folder itself)
            r.fail(f"cameras.{name}.stack", "required: the stack's file or folder, relative "
                                            "to capture.yaml")
            continue
        if "\\" in stack and not (folder / stack).exists():
            r.fail(f"cameras.{name}.stack", f"{stack!r} holds backslashes: write paths with "
                                            f"forward slashes (stacks/cam1.tif), relative to "
                                            f"capture.yaml")
        stacks[name] = _as_on_disk(folder, stack)
        bits[name] = r.number(b, "bit_depth", f"cameras.{name}", None, lo=1, hi=16,
                              integer=True)
        if "missing_frames" in b:
            missing[name] = _frame_list(r, b["missing_frames"],
                                        f"cameras.{name}.missing_frames")
    if not stacks and not cams:
        r.fail("cameras", "at least one camera is required")
    same = {}
    for name, p in stacks.items():  # two cameras' names for one stack: a copy-paste slip
        other = same.setdefault(os.path.realpath(p), name)
        if other != name:
            r.fail(f"cameras.{name}.stack", f"is {other}'s stack too ({p.name}); each camera "
                                            f"has its own")
    water = top.get("water")
    if water is None:
        water = {}
    elif not isinstance(water, dict):
        r.fail("water", f"expected a mapping (ntu: 1.4, ...), got {type(water).__name__}")
        water = {}
    else:
        water = dict(water)
        if r.number(water, "ntu", "water", None, lo=0) is None:
            water.pop("ntu", None)  # null: not known, as if not given
    r.finish()
    truth = top.get("truth")
    return Capture(folder=folder, sequence=seq, stacks=stacks, bit_depth=bits,
                   water=water, truth=(folder / truth) if truth else None,
                   extra=top.get("extra") or {}, serials=serials, missing=missing)


def _frame_list(r, value, where) -> tuple:
    """capture.yaml's list of missing frames: whole numbers >= 0, none twice (sorted)."""
    if value is None:
        return ()
    if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, int)
                                          or v < 0 for v in value):
        r.fail(where, f"expected a list of frame indices (whole numbers from 0: [417, 418]), "
                      f"got {value!r}")
        return ()
    if len(set(value)) != len(value):
        r.fail(where, f"lists a frame twice ({value})")
    return tuple(sorted(set(value)))
