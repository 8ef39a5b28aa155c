"""`decode-graycode`: a Gray code capture -> per-camera projector column/row maps.

Reads a capture folder (capture.yaml + one stack per camera), or a plain folder of
numbered PNG/TIFF images from real acquisition software together with the projector
size (the bit counts then follow from the projector size, or from the frame count).
Writes ``decoded.h5`` (kind 'decoded') and PNG previews:

    OUT/decoded.h5
    OUT/previews/<camera>_col.png, <camera>_row.png   colour-mapped maps, black = invalid
    OUT/previews/<camera>_reason.png                  why pixels are invalid (legend in docs)
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from ..core.graycode import (REASON_COLOURS_BGR, REASONS, DecodedMaps, DecodeParams,
                             colour_map, decode_graycode, reason_image)
from ..errors import InputError
from ..io.capture import CAPTURE_FILE, Capture, read_capture
from ..io.hdf5 import ArtifactWriter, read_artifact
from ..io.atomic import FileSet, atomic_files
from ..io.images import encode_png
from ..io.stacks import StackReader
from ..models import Sequence, gray_bits_for
from .common import QUIET, Reporter, provenance, resolve_bit_depth, warn_numbering

DECODED_FILE = "decoded.h5"


def open_capture(path, *, projector=None, column_bits=None, row_bits=None,
                 camera="cam1") -> Capture:
    """A capture folder, or a plain folder of numbered images of one camera.

    A folder with capture.yaml is read as it is (the options must then be left unset
    or agree with it). A plain folder needs `projector` (width, height); the column and
    row bit counts default to ceil(log2) of the projector size, and when the frame count
    says otherwise they are inferred from it (e.g. columns only). A camera whose bit
    depth capture.yaml does not give (a plain folder's) stays None: `bit_depth_option`
    and `resolve_bit_depth` fill it.
    """
    path = Path(path)
    if (path / CAPTURE_FILE).is_file() or path.name == CAPTURE_FILE:
        cap = read_capture(path)
        if cap.sequence.kind != "graycode":
            raise InputError(f"{cap.folder}: holds a {cap.sequence.kind} sequence, not Gray "
                             f"code")
        if projector is not None and tuple(projector) != (cap.sequence.projector_width,
                                                          cap.sequence.projector_height):
            raise InputError(f"{cap.folder}: --projector {projector[0]}x{projector[1]} "
                             f"disagrees with capture.yaml's "
                             f"{cap.sequence.projector_width}x{cap.sequence.projector_height}")
        return cap
    if not path.is_dir():
        raise InputError(f"{path}: no such capture folder")
    if projector is None:
        raise InputError(f"{path}: no {CAPTURE_FILE} here; for a plain folder of numbered "
                         f"images give the projector size, e.g. --projector 1024x768")
    pw, ph = (int(v) for v in projector)
    with StackReader(path) as reader:
        n = len(reader)
    cb = gray_bits_for(pw) if column_bits is None else int(column_bits)
    rb = gray_bits_for(ph) if row_bits is None else int(row_bits)
    if 2 * (cb + rb) + 2 != n and column_bits is None and row_bits is None:
        # Columns only or rows only?
        if 2 * cb + 2 == n:
            rb = 0
        elif 2 * rb + 2 == n:
            cb = 0
    seq = Sequence("graycode", pw, ph, column_bits=cb, row_bits=rb)
    if len(seq) != n:
        raise InputError(f"{path}: {n} images, but a Gray code of a {pw}x{ph} projector with "
                         f"{cb} column and {rb} row bits has {len(seq)} (2 per bit + white + "
                         f"black); check --projector or give --column-bits/--row-bits")
    return Capture(folder=path, sequence=seq, stacks={camera: path}, bit_depth={camera: None})


def bit_depth_option(cap: Capture, bit_depth, cameras) -> Capture:
    """`cap` with `--bit-depth` for each of `cameras` whose depth it does not say; one it
    says otherwise is refused (the option must agree with capture.yaml)."""
    if not bit_depth:
        return cap
    for cam in cameras:
        declared = cap.bit_depth.get(cam)
        if declared is not None and declared != int(bit_depth):
            raise InputError(f"{cap.folder}: --bit-depth {bit_depth} disagrees with "
                             f"{CAPTURE_FILE}'s {declared} for {cam}; leave the option out, "
                             f"or correct {CAPTURE_FILE}")
    return cap.with_bit_depth({c: int(bit_depth) for c in cameras})


def decode_capture(cap: Capture, *, cameras=None, overrides=None, sensor_bits=None,
                   reporter: Reporter = QUIET, label="") -> tuple[dict, dict]:
    """Decode every (or the chosen) camera of a capture.

    `overrides` holds DecodeParams fields; unset thresholds scale with each camera's
    bit depth (`resolve_bit_depth`, with the rig's `sensor_bits` where known). Returns
    ({camera: DecodedMaps}, {camera: DecodeParams used}).
    """
    cams = list(cameras or cap.cameras)
    for c in cams:
        if c not in cap.stacks:
            raise InputError(f"{cap.folder}: capture has no camera {c!r} (has "
                             f"{', '.join(cap.cameras)})")
    cap, _, _ = resolve_bit_depth(cap, sensor_bits, cams, reporter)
    maps, used = {}, {}
    for cam in cams:
        params = DecodeParams.for_bit_depth(cap.bit_depth[cam], **(overrides or {}))
        with cap.open(cam) as reader:
            warn_numbering(reader, reporter)

            def progress(it, n, _cam=cam):
                return reporter.progress(it, length=n, label=f"{label}{_cam:<5}")
            try:
                maps[cam] = decode_graycode(reader.frame, cap.sequence, params,
                                            progress=progress)
            except ValueError as exc:
                raise InputError(f"{cap.stacks[cam]}: {exc}") from None
        used[cam] = params
    return maps, used


def write_decoded(path, cap: Capture, maps: dict, used: dict, prov: dict, files=None):
    seq = cap.sequence
    attrs = {"projector": [seq.projector_width, seq.projector_height],
             "column_bits": seq.column_bits, "row_bits": seq.row_bits,
             "cameras": list(maps), "reasons": {str(k): v for k, v in REASONS.items()},
             "sequence": seq.to_dict(), "water": cap.water,
             "bit_depth": {c: cap.bit_depth[c] for c in maps},
             "serials": {c: cap.serials[c] for c in maps if c in cap.serials}}
    with ArtifactWriter(path, "decoded", prov, attrs=attrs, files=files) as w:
        for cam, m in maps.items():
            w.put(f"{cam}/col", m.col, units="projector px",
                  doc="projector column seen by the camera pixel (pixel-centre), -1 invalid")
            w.put(f"{cam}/row", m.row, units="projector px",
                  doc="projector row seen by the camera pixel (pixel-centre), -1 invalid")
            w.put(f"{cam}/valid", m.valid, units="1", doc="pixel decoded and trusted")
            w.put(f"{cam}/reason", m.reason, units="code",
                  doc="0 valid, 1 shadow, 2 low_contrast, 3 inconsistent, 4 out_of_range, "
                      "5 outlier (see root attribute 'reasons')")
            w.put(f"{cam}/contrast", m.contrast, units="DN",
                  doc="smallest |pattern - inverse| over all bits")
            w.put(f"{cam}/contrast_ratio", m.contrast_ratio, units="1",
                  doc="smallest |pattern - inverse| over all bits / (white - black)")
            w.put(f"{cam}/dynamic", m.dynamic, units="DN", doc="white - black")
            w.put(f"{cam}/white", m.white, units="DN", doc="the all-white frame as captured")
            w.put(f"{cam}/black", m.black, units="DN", doc="the all-black frame as captured")
            w.set_attr("params", asdict(used[cam]), group=cam)
            w.set_attr("counts", m.reason_counts(), group=cam)


def read_decoded(path) -> tuple[dict, dict]:
    """decoded.h5 -> ({camera: DecodedMaps}, root attributes)."""
    with read_artifact(path, "decoded") as art:
        attrs = art.attrs
        maps = {}
        for cam in attrs["cameras"]:
            maps[cam] = DecodedMaps(**{k: art[f"{cam}/{k}"] for k in (
                "col", "row", "valid", "reason", "contrast", "contrast_ratio", "dynamic",
                "white", "black")})
    return maps, attrs


PREVIEWS = ("col", "row", "reason")  # previews/<camera>_<name>.png


def write_previews(folder, seq: Sequence, maps: dict, files: FileSet):
    """The preview PNGs of `maps` into `files`; an earlier decode's previews that these
    maps do not replace (another camera, a code without rows) are removed with them."""
    folder = Path(folder)
    images = {}
    for cam, m in maps.items():
        if seq.column_bits:
            images[f"{cam}_col.png"] = colour_map(m.col, m.valid, seq.projector_width)
        if seq.row_bits:
            images[f"{cam}_row.png"] = colour_map(m.row, m.valid, seq.projector_height)
        images[f"{cam}_reason.png"] = reason_image(m.reason)
    for name, img in images.items():
        files.put(folder / name, encode_png(img))
    stale_previews(folder, files, keep=images)


def stale_previews(folder, files: FileSet, keep=()):
    """Remove with `files` the previews in `folder` whose names are not in `keep`."""
    if Path(folder).is_dir():
        for p in Path(folder).glob("*_*.png"):
            if p.stem.rsplit("_", 1)[-1] in PREVIEWS and p.name not in keep:
                files.remove(p)


def run(capture_path, output, *, cameras=None, projector=None, column_bits=None,
        row_bits=None, bit_depth=None, overrides=None, previews=True,
        reporter: Reporter = QUIET) -> dict:
    """Decode a capture into OUT/decoded.h5 (+ previews). Returns a summary per camera:
    {camera: {"valid_fraction": f, "counts": {reason: n}}}."""
    cap = open_capture(capture_path, projector=projector, column_bits=column_bits,
                       row_bits=row_bits)
    cams = list(cameras or cap.cameras)
    cap = bit_depth_option(cap, bit_depth, [c for c in cams if c in cap.stacks])
    cap, _, _ = resolve_bit_depth(cap, None, cams, reporter)
    maps, used = decode_capture(cap, cameras=cameras, overrides=overrides, reporter=reporter)
    out = Path(output)
    params = {"capture": str(cap.folder), "sequence": cap.sequence.to_dict(),
              "decode": {c: asdict(p) for c, p in used.items()}}
    prov = provenance("decode-graycode", params, [cap.stacks[c] for c in maps]
                      + ([cap.folder / CAPTURE_FILE] if (cap.folder / CAPTURE_FILE).is_file()
                         else []))
    with atomic_files() as files:  # the artifact and its previews: all or none
        write_decoded(out / DECODED_FILE, cap, maps, used, prov, files=files)
        if previews:
            write_previews(out / "previews", cap.sequence, maps, files)
        else:  # an earlier decode's previews would not be this one's
            stale_previews(out / "previews", files)
    return {c: {"valid_fraction": float(m.valid.mean()), "counts": m.reason_counts(),
                "shape": list(m.valid.shape)} for c, m in maps.items()}


LEGEND = {REASONS[k]: REASON_COLOURS_BGR[k][::-1] for k in REASONS}  # RGB, for the docs
