"""`scan` as a stage on small synthetic captures: what it tells the user."""

import io
from pathlib import Path

import numpy as np
import pytest

from turbid3d_cli.core.patterns import line_sweep_sequence
from turbid3d_cli.io.capture import write_capture
from turbid3d_cli.io.stacks import write_stack
from turbid3d_cli.stages import scan
from turbid3d_cli.stages.common import Reporter

DEMO_RIG = Path(__file__).resolve().parents[1] / "configs" / "rig_demo.yaml"


def _capture(folder, lit_pixels, n=80, h=40, w=100, seed=0):
    """12-bit noise (sigma 2 DN on 100 DN); a 400 DN line sweeping the first `lit_pixels`
    pixels (row-major), each at its own frame."""
    rng = np.random.default_rng(seed)
    cube = 100.0 + rng.normal(0.0, 2.0, (n, h, w))
    t = np.arange(n)[:, None]
    mu = 20.0 + 40.0 * np.arange(lit_pixels) / max(lit_pixels, 1)
    flat = cube.reshape(n, h * w)
    flat[:, :lit_pixels] += 400.0 * np.exp(-0.5 * ((t - mu[None]) / 0.7) ** 2)
    write_stack(folder / "cam1.tif", iter(np.rint(cube).astype(np.uint16)), count=n, height=h,
                width=w, bit_depth=12)
    write_capture(folder, line_sweep_sequence(n, 16), {"cam1": "cam1.tif"}, {"cam1": 12})
    return h * w


@pytest.mark.parametrize("lit, warned", [(0, True), (3, True), (8, False), (800, False)])
def test_a_capture_with_almost_no_peaks_is_warned_about(tmp_path, lit, warned):
    """Fewer than 1 in 1,000 pixels with a peak (nothing came back above the noise: too
    turbid, too far, too dark): one warning saying how many; 8 of 4,000 pixels is a small
    object in view, and is not."""
    pixels = _capture(tmp_path, lit)
    rep = Reporter(quiet=True, stream=io.StringIO())  # warnings only
    summary = scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5", reporter=rep)
    found = summary["cam1"]["pixels_with_peaks"]
    assert lit * 0.95 <= found <= lit
    lines = [x for x in rep.stream.getvalue().splitlines() if "hold a peak" in x]
    if warned:
        (line,) = lines
        assert f"cam1: only {found} of {pixels} pixels" in line and "too turbid" in line
    else:
        assert lines == []


@pytest.mark.parametrize("dtype, says", [(np.float32, "float32 pixels (floating point)"),
                                         (np.int16, "int16 pixels (signed)"),
                                         (np.uint32, "uint32 pixels;")])
def test_pixels_that_are_not_camera_counts_are_refused_in_one_line(tmp_path, dtype, says):
    """A float stack scaled to 0-1 was cast to 16 bits (all 0: no peaks, and a warning
    that blamed the water); signed or wider integers would wrap. Refused before any work,
    and nothing is written."""
    import tifffile

    from turbid3d_cli.errors import InputError

    _capture(tmp_path, 8)
    cube = tifffile.imread(tmp_path / "cam1.tif")
    scaled = cube / 4095.0 if np.dtype(dtype).kind == "f" else cube
    tifffile.imwrite(tmp_path / "cam1.tif", scaled.astype(dtype))
    with pytest.raises(InputError) as err:
        scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5")
    msg = str(err.value)
    assert says in msg and "uint8 or uint16" in msg and "cam1.tif" in msg and "\n" not in msg
    assert not (tmp_path / "peaks.h5").exists()


def test_big_endian_16_bit_counts_are_counts(tmp_path):
    """ImageJ and Fiji write big-endian stacks: unsigned 16-bit counts all the same."""
    import tifffile

    _capture(tmp_path, 8)
    cube = tifffile.imread(tmp_path / "cam1.tif")
    tifffile.imwrite(tmp_path / "cam1.tif", cube, byteorder=">")
    summary = scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5")
    assert 7 <= summary["cam1"]["pixels_with_peaks"] <= 8


def test_the_artifact_lists_each_input_with_the_blake3_of_its_bytes(tmp_path):
    """The stacks are hashed on a thread while the scan measures the noise: the record
    is still every input, in order, each with its size and the BLAKE3 of its bytes."""
    import blake3

    from turbid3d_cli.io.hdf5 import read_artifact

    _capture(tmp_path, 8)
    scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5")
    with read_artifact(tmp_path / "peaks.h5", "peaks") as art:
        listed = art.provenance["inputs"]
    files = [DEMO_RIG, tmp_path / "capture.yaml", tmp_path / "cam1.tif"]
    assert [Path(i["path"]).resolve() for i in listed] == [f.resolve() for f in files]
    for item, f in zip(listed, files):
        data = f.read_bytes()
        assert item["bytes"] == len(data)
        assert item["blake3"] == blake3.blake3(data).hexdigest()


@pytest.mark.parametrize("declared, warned", [(12, True), (10, False)])
def test_peaks_flat_at_a_lower_bit_depths_top_are_warned_about(tmp_path, declared, warned):
    """A camera run at 10 bits and declared 12 clips at 1023, where the 12-bit clipped-peak
    check does not look: many peaks sitting exactly at 1023, the highest sample of any, and
    a 10-bit camera's top, are warned about (declared 10, they are handled as clipped)."""
    n, h, w = 80, 40, 100
    rng = np.random.default_rng(3)
    cube = 100.0 + rng.normal(0.0, 2.0, (n, h, w))
    t = np.arange(n)[:, None]
    lit = 2000
    mu = 20.0 + 40.0 * np.arange(lit) / lit
    flat = cube.reshape(n, h * w)
    flat[:, :lit] += 3000.0 * np.exp(-0.5 * ((t - mu[None]) / 0.9) ** 2)
    data = np.minimum(np.rint(cube), 1023).astype(np.uint16)
    write_stack(tmp_path / "cam1.tif", iter(data), count=n, height=h, width=w)
    write_capture(tmp_path, line_sweep_sequence(n, 16), {"cam1": "cam1.tif"},
                  {"cam1": declared})
    rep = Reporter(quiet=True, stream=io.StringIO())
    summary = scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5", reporter=rep)
    lines = [x for x in rep.stream.getvalue().splitlines() if "sit flat at 1023 DN" in x]
    found, clipped = summary["cam1"]["peaks_found"], summary["cam1"]["saturated_peaks"]
    assert found > 500
    if warned:  # not seen as clipped
        (line,) = lines
        assert "a 10-bit camera's top" in line and "cameras.cam1.bit_depth: 10" in line
        assert clipped == 0
    else:
        assert lines == [] and clipped > 0.2 * found


def test_stacks_named_the_other_way_round_are_refused_by_their_serials(tmp_path):
    """cam1 and cam2 swapped in capture.yaml (other software names them left and right):
    a mirrored rig makes the swapped pair agree with itself, and every trusted point was
    at the wrong depth. With serial numbers in capture.yaml and in the calibration, `scan
    -c` and `triangulate` refuse it in one line; another camera is named as such."""
    from dataclasses import replace

    from turbid3d_cli.config import load_rig
    from turbid3d_cli.core.rig import nominal_calibration
    from turbid3d_cli.errors import InputError
    from turbid3d_cli.io.calibration import write_calibration
    from turbid3d_cli.stages import triangulate
    from turbid3d_cli.stages.common import check_camera_identity

    cal = nominal_calibration(load_rig(DEMO_RIG))
    assert (cal["cam1"].serial, cal["cam2"].serial) == ("DEMO-A", "DEMO-B")
    write_calibration(tmp_path / "cal.yaml", cal)
    check_camera_identity({"cam1": "DEMO-A", "cam2": "DEMO-B"}, "x", cal, "cal.yaml")
    check_camera_identity({}, "x", cal, "cal.yaml")  # nothing said: nothing to check
    bare = replace(cal, devices={k: replace(d, serial="") for k, d in cal.devices.items()})
    check_camera_identity({"cam1": "DEMO-B"}, "x", bare, "cal.yaml")
    with pytest.raises(InputError, match="which is cam2 in cal.yaml: cam1 and cam2 are "
                                         "named the other way round"):
        check_camera_identity({"cam1": "DEMO-B", "cam2": "DEMO-A"}, "x", cal, "cal.yaml")
    with pytest.raises(InputError, match="calibrated camera DEMO-B as cam2: another rig's"):
        check_camera_identity({"cam2": "40123"}, "x", cal, "cal.yaml")

    n, h, w = 40, 240, 320  # the demo rig's cameras, two stacks of noise
    rng = np.random.default_rng(0)
    for cam in ("cam1", "cam2"):
        write_stack(tmp_path / f"{cam}.tif", iter(rng.integers(90, 110, (n, h, w)).astype(
            np.uint16)), count=n, height=h, width=w)
    seq = line_sweep_sequence(256, 200, start_px=100.0, stop_px=100.0 + n - 1)
    write_capture(tmp_path, seq, {"cam1": "cam2.tif", "cam2": "cam1.tif"},
                  {"cam1": 12, "cam2": 12}, serials={"cam1": "DEMO-B", "cam2": "DEMO-A"})
    with pytest.raises(InputError, match="named the other way round") as err:
        scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5", calibration=tmp_path / "cal.yaml")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "peaks.h5").exists()
    scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5")  # no calibration: nothing to check
    with pytest.raises(InputError, match="named the other way round"):
        triangulate.run(DEMO_RIG, tmp_path / "peaks.h5", tmp_path / "cal.yaml",
                        tmp_path / "points.h5")
    assert not (tmp_path / "points.h5").exists()


@pytest.mark.parametrize("sigma, warned", [(0.7, False), (0.45, False), (0.22, True)])
def test_peaks_too_narrow_to_place_between_frames_are_warned_about(tmp_path, sigma, warned):
    """A line a quarter of a frame wide (sigma) leaves its flanks in the noise: the fit
    returns the sample frame, so the positions pile up at whole frames (a helper's rigs
    with a 1 px line swept 2 px a frame lost 5 % of their true points to it); one warning
    that says what to change. Lines of 0.45-0.7 frames are placed between frames."""
    from turbid3d_cli.core.peaks import whole_frame_share

    n, h, w = 90, 40, 100  # a vertical line crossing the columns at 0.7 frames a column,
    rng = np.random.default_rng(1)  # its true position at every phase (row offsets)
    cube = 100.0 + rng.normal(0.0, 2.0, (n, h, w))
    mu = 10.0 + 0.7 * np.arange(w)[None, :] + 0.0371 * np.arange(h)[:, None]
    cube += 400.0 * np.exp(-0.5 * ((np.arange(n)[:, None, None] - mu) / sigma) ** 2)
    write_stack(tmp_path / "cam1.tif", iter(np.rint(cube).astype(np.uint16)), count=n,
                height=h, width=w, bit_depth=12)
    write_capture(tmp_path, line_sweep_sequence(n, 16), {"cam1": "cam1.tif"}, {"cam1": 12})
    rep = Reporter(quiet=True, stream=io.StringIO())
    scan.run(DEMO_RIG, tmp_path, tmp_path / "peaks.h5", reporter=rep)
    lines = [x for x in rep.stream.getvalue().splitlines() if "whole frame" in x]
    assert len(lines) == int(warned), lines
    # the centroid locks to frames on any line (41 % at 1.2 frames in a review): not warned
    rep = Reporter(quiet=True, stream=io.StringIO())
    scan.run(DEMO_RIG, tmp_path, tmp_path / "centroid.h5", reporter=rep,
             options=scan.ScanOptions(interpolator="centroid"))
    assert "whole frame" not in rep.stream.getvalue()
    if warned:
        assert "cam1:" in lines[0] and "sweep in smaller steps or project a wider line" in lines[0]
    # the share itself, against the true positions' even spread
    from turbid3d_cli.io.hdf5 import read_artifact

    with read_artifact(tmp_path / "peaks.h5", "peaks") as p:
        share, n = whole_frame_share(p["cam1/position"][..., 0], p["cam1/frame"][..., 0],
                                     p["cam1/amplitude"][..., 0], 100.0)
    assert n > 2500  # (a 0.22-frame line at a half-frame phase peaks at ~30 DN twice)
    assert (share > 0.5) if warned else (0.12 < share < 0.3)


@pytest.mark.parametrize("name1, description1, refused", [
    ("DEMO-B_0001.tif", None, "the serial of camera DEMO-B (cam2) is in its file name"),
    ("cam1.tif", "acA1440-220um serial DEMO-B", "the serial of camera DEMO-B (cam2) is in its "
                                                "TIFF tag ImageDescription"),
    # what the acquisition software wrote outranks a name anyone may have changed
    ("DEMO-A_0001.tif", "serial DEMO-B", "the serial of camera DEMO-B (cam2) is in its "
                                         "TIFF tag ImageDescription"),
    ("DEMO-B_0001.tif", "serial DEMO-A", None),
    ("demo-b_0001.tif", None, "the serial of camera DEMO-B (cam2) is in its file name"),
    ("DEMO-BX.tif", "sn DEMO-B2", None),  # not the serial as a whole word
    ("cam1.tif", "ImageJ=1.11a\nimages=40\ncamera=DEMO-B", "the serial of camera DEMO-B "
                                                         "(cam2) is in its TIFF tag "
                                                         "ImageDescription"),
    ("cam1.tif", None, None)])  # nothing said: nothing to check
def test_stacks_swapped_on_disk_are_refused_by_the_serial_they_carry(tmp_path, name1,
                                                                      description1, refused):
    """Files swapped on disk under the names capture.yaml gives defeat the serials in
    capture.yaml (a mirrored rig then trusts points all at the wrong depth). Acquisition
    software often writes the camera's serial into the file name or a TIFF tag: a stack
    that names the other camera's serial and not its own is refused in one line, before
    any work; capture.yaml's serials suffice (no calibration needed)."""
    import tifffile

    from turbid3d_cli.errors import InputError

    n, h, w = 40, 24, 32
    rng = np.random.default_rng(0)
    names = {"cam1": name1, "cam2": "stack_0002.tif"}  # camera 2's: nothing said
    for cam, name in names.items():
        desc = description1 if cam == "cam1" else None
        tifffile.imwrite(tmp_path / name, rng.integers(90, 110, (n, h, w)).astype(np.uint16),
                         description=desc, metadata=None)
    seq = line_sweep_sequence(n, 16)
    write_capture(tmp_path, seq, names, {"cam1": 12, "cam2": 12},
                  serials={"cam1": "DEMO-A", "cam2": "DEMO-B"})
    out = tmp_path / "peaks.h5"
    if refused is None:
        scan.run(DEMO_RIG, tmp_path, out, reporter=Reporter(quiet=True, stream=io.StringIO()))
        assert out.exists()
        return
    with pytest.raises(InputError, match=refused.replace("(", r"\(").replace(")", r"\)")) as e:
        scan.run(DEMO_RIG, tmp_path, out)
    assert "swapped on disk" in str(e.value) and "\n" not in str(e.value)
    assert not out.exists()


@pytest.mark.parametrize("serials, folders, refused", [
    # the serial in every frame's name (acquisition software naming by camera)
    ({"cam1": "22801234", "cam2": "22805678"}, {"cam1": "22801234", "cam2": "22805678"}, None),
    ({"cam1": "22801234", "cam2": "22805678"}, {"cam1": "22805678", "cam2": "22801234"},
     "the serial of camera 22805678 (cam2) is in its frames' file names"),
    # frame numbers and timestamps change along the stack: not a serial, even if equal
    ({"cam1": "4711", "cam2": "0002"}, {"cam1": "frame", "cam2": "frame"}, None),
    # serials of 1-3 characters turn up anywhere (frame_2, ImageJ=1.11a): not looked for
    ({"cam1": "1", "cam2": "2"}, {"cam1": "frame_2", "cam2": "frame_1"}, None)])
def test_folder_stacks_are_checked_by_what_every_frame_name_says(tmp_path, serials, folders,
                                                                 refused):
    """A folder of PNGs per camera: the digits that change along the stack are its frame
    numbers, not a camera's serial; a serial shorter than 4 characters is not looked for
    (a helper's serials 1 and 2 refused frame_1.png and every ImageJ stack)."""
    import cv2

    from turbid3d_cli.errors import InputError

    n, h, w = 40, 24, 32
    rng = np.random.default_rng(0)
    stacks = {}
    for cam in ("cam1", "cam2"):
        folder = tmp_path / f"{cam}_frames"
        folder.mkdir()
        for i in range(n):
            assert cv2.imwrite(str(folder / f"{folders[cam]}_{i + 1:04d}.png"),
                               rng.integers(90, 110, (h, w)).astype(np.uint16))
        stacks[cam] = folder.name
    write_capture(tmp_path, line_sweep_sequence(n, 16), stacks, {"cam1": 12, "cam2": 12},
                  serials=serials)
    out = tmp_path / "peaks.h5"
    if refused is None:
        scan.run(DEMO_RIG, tmp_path, out, reporter=Reporter(quiet=True, stream=io.StringIO()))
        assert out.exists()
        return
    with pytest.raises(InputError, match=refused.replace("(", r"\(").replace(")", r"\)")):
        scan.run(DEMO_RIG, tmp_path, out)
    assert not out.exists()
