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
