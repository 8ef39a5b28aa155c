"""Clipped peaks: an over-exposed line saturates the sensor, its top is a plateau of equal
samples, and three-point interpolation puts it mid-plateau (x.5 for two frames; a long
plateau even holds two local maxima, each about a frame off). `scan` flags such peaks and
takes their positions from the unclipped shoulders, with the pulse's Gaussian sigma."""

import numpy as np
import pytest
import tifffile

from turbid3d_cli.core.highpass import design_highpass
from turbid3d_cli.core.peaks import SATURATION_REACH, clipped_at, refine_saturated
from turbid3d_cli.io.stacks import StackReader, write_folder, write_stack
from turbid3d_cli.stages.scan import scan_camera

LEVEL = 4095


def _pulse(mu, sigma, amplitude, background=60.0, n=2 * SATURATION_REACH + 1):
    t = np.arange(n) - n // 2
    return np.minimum(background + amplitude * np.exp(-0.5 * ((t - mu) / sigma) ** 2), LEVEL)


def test_clipped_at_reads_each_peaks_own_sample():
    """The compiled gather agrees with indexing the cube by hand: frame -1 is no peak, and a
    frame past the end wraps (a cyclic sweep's numbering)."""
    rng = np.random.default_rng(3)
    cube = rng.integers(4090, 4096, (12, 5, 7)).astype(np.uint16)  # 4095: 1 in 6
    frame = rng.integers(-1, 15, (2, 5, 7)).astype(np.int32)
    got, top = clipped_at(cube, frame, LEVEL)
    assert top == max(int(cube[f % 12, y, x]) for f, y, x in zip(
        frame.ravel(), np.tile(np.repeat(np.arange(5), 7), 2), np.tile(np.arange(7), 10))
        if f >= 0)
    m, n = np.meshgrid(np.arange(5), np.arange(7), indexing="ij")
    for k in range(2):
        want = (frame[k] >= 0) & (cube[frame[k] % 12, m, n] >= LEVEL)
        assert (got[k] == want).all()
    assert got.any() and not got.all()
    # an 8-bit stack under a 16-bit level (capture.yaml without bit_depth) never clips
    assert not clipped_at(np.full((4, 2, 2), 255, np.uint8), frame[:, :2, :2] % 4,
                          65535)[0].any()


@pytest.mark.parametrize("amplitude", [6000.0, 20000.0, 300000.0])
def test_shoulders_give_the_position_of_a_clipped_gaussian(amplitude):
    mus = np.linspace(-0.49, 0.49, 41)
    raw = np.stack([_pulse(mu, 0.62, amplitude) for mu in mus])
    hit, offset, plateau = refine_saturated(raw, 0.62, LEVEL)
    assert hit.all()
    np.testing.assert_allclose(offset, mus, atol=1e-9)
    assert (plateau[:, 0] <= 0).all() and (plateau[:, 1] >= 0).all()


def test_no_position_without_two_usable_shoulders():
    """Unclipped: not touched. A plateau running out of the window or the stack (NaN
    samples), or a shoulder in the noise: no position (the caller keeps its reading)."""
    edge = _pulse(-0.3, 0.62, 4e5)
    edge[:5] = np.nan  # the stack starts one frame before the plateau's left shoulder
    raw = np.stack([_pulse(0.2, 0.62, 3000.0),  # not clipped
                    np.r_[np.full(4, 100.0), np.full(9, float(LEVEL))],  # no right shoulder
                    edge,
                    _pulse(0.3, 0.62, 4e6)])  # shoulders ~1 DN above the background
    hit, offset, plateau = refine_saturated(raw, 0.62, LEVEL, min_shoulder=3.0)
    assert hit.tolist() == [False, True, True, True]
    assert np.isnan(offset).all()
    assert plateau[1].tolist() == [-2, 6]


@pytest.mark.parametrize("amplitude", [12000.0, 400000.0])  # 2-3 and ~5 clipped frames
def test_scan_flags_clipped_peaks_and_places_them_from_the_shoulders(tmp_path, amplitude):
    """A line sweeping a 12-bit stack, clipped: every pixel's peak is flagged, placed to
    within 0.02 frames of the truth (mid-plateau reading is off by up to 0.5), and a long
    plateau gives one peak, not two."""
    design = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    n, h, w = 80, 8, 40
    mu = 20.0 + np.arange(w) * 1.0 + np.linspace(0.0, 0.9, w)  # every sub-frame phase
    t = np.arange(n)[:, None, None]
    cube = 60.0 + amplitude * np.exp(-0.5 * ((t - mu[None, None, :]) / design.sigma_frames)
                                     ** 2) * np.ones((1, h, 1))
    cube = np.minimum(np.rint(cube), LEVEL).astype(np.uint16)
    write_stack(tmp_path / "cam1.tif", iter(cube), count=n, height=h, width=w, bit_depth=12)
    with StackReader(tmp_path / "cam1.tif", max_value=LEVEL) as reader:
        pk, info = scan_camera(reader, design, nframes=n, peaks=2, threshold=100.0,
                               threshold_sigma=6.0, interpolator="gaussian")
    sat = info["saturated"]
    assert sat[0].all() and info["saturated_peaks"] == h * w
    err = pk.position[0] - mu[None, :]
    assert np.abs(err).max() < 0.02, np.abs(err).max()
    assert (pk.frame[1] < 0).all()  # one peak per pixel, however long the plateau
    # without the flag (bit depth unknown) the positions are read off the plateau
    with StackReader(tmp_path / "cam1.tif") as reader:
        raw_pk, raw_info = scan_camera(reader, design, nframes=n, peaks=2, threshold=100.0,
                                       threshold_sigma=6.0, interpolator="gaussian")
    assert raw_info["saturated"] is None
    raw_err = np.nanmax(np.abs(raw_pk.position[0] - mu[None, :]))
    assert raw_err > 0.1 and raw_err > 8 * np.abs(err).max()


def _two_dim_rows(noise=0.0, n=80, h=6, w=40):
    """(design, mu, cube): a line sweeping a 12-bit stack, clipped in all rows but the
    first two, at every sub-frame phase; `noise` DN of Gaussian noise."""
    design = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    mu = 20.0 + np.arange(w) * 1.0 + np.linspace(0.0, 0.9, w)
    t = np.arange(n)[:, None, None]
    amp = np.full((1, h, 1), 12000.0)
    amp[:, :2] = 2000.0  # two rows stay below the clipping level
    cube = 60.0 + amp * np.exp(-0.5 * ((t - mu[None, None, :]) / design.sigma_frames) ** 2)
    cube = cube + np.random.default_rng(5).normal(0, noise, cube.shape) if noise else cube
    return design, mu, np.minimum(np.rint(cube), LEVEL).astype(np.uint16)


@pytest.mark.parametrize("kind", ["png folder", "compressed tiff"])
def test_decoded_stacks_flag_and_place_clipped_peaks_too(tmp_path, kind):
    """A PNG folder or a compressed TIFF is decoded, not mapped: the pixels that clip are
    noted while scanning and their samples read in a second pass, so the clipped peaks are
    flagged and placed from the shoulders as from a mapped TIFF; rows that never clip
    are left as they were, and a stack that never clips needs no second pass."""
    design, mu, cube = _two_dim_rows()
    n, h, w = cube.shape
    if kind == "png folder":
        path = tmp_path / "cam1"
        write_folder(path, iter(cube), count=n, height=h, width=w)
    else:
        path = tmp_path / "cam1.tif"
        tifffile.imwrite(path, cube, compression="zlib")
    with StackReader(path, max_value=LEVEL) as reader:
        assert not reader.memory_mapped
        pk, info = scan_camera(reader, design, nframes=n, peaks=2, threshold=100.0,
                               threshold_sigma=6.0, interpolator="gaussian")
    sat = info["saturated"]
    assert sat is not None and info["saturated_peaks"] == (h - 2) * w
    assert sat[0, 2:].all() and not sat[0, :2].any() and not sat[1:].any()
    assert np.abs(pk.position[0] - mu[None, :]).max() < 0.02
    assert (pk.frame[1] < 0).all()

    reads = []

    class Counting(StackReader):
        def batch(self, start, stop, **kw):
            reads.append(stop - start)
            return super().batch(start, stop, **kw)

    def frames_read(folder, max_value):
        reads.clear()
        with Counting(folder, max_value=max_value) as reader:
            _, info = scan_camera(reader, design, nframes=n, peaks=2, threshold=100.0,
                                  threshold_sigma=6.0, interpolator="gaussian")
        return sum(reads), info["saturated_peaks"]

    dim = np.minimum(cube, 3000).astype(np.uint16)  # never reaches the level
    write_folder(tmp_path / "dim", iter(dim), count=n, height=h, width=w)
    write_folder(tmp_path / "bright", iter(cube), count=n, height=h, width=w)
    plain, _ = frames_read(tmp_path / "dim", None)  # the scan's own reading
    assert frames_read(tmp_path / "dim", LEVEL) == (plain, 0)  # no second pass
    bright, clipped = frames_read(tmp_path / "bright", LEVEL)
    assert clipped == (h - 2) * w and plain < bright <= plain + n  # one more pass, at most


def test_two_peaks_on_one_plateau_become_one(tmp_path):
    """Noise can leave two local maxima on a long plateau, each at one end; the weaker goes,
    the stronger is placed from the shoulders, and a real second peak elsewhere stays."""
    from turbid3d_cli.core.peaks import Peaks
    from turbid3d_cli.stages.scan import _saturated

    design = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    n, mu = 60, 30.3
    t = np.arange(n)
    trace = np.minimum(60 + 4e5 * np.exp(-0.5 * ((t - mu) / design.sigma_frames) ** 2)
                       + 2000 * np.exp(-0.5 * ((t - 45.0) / design.sigma_frames) ** 2), LEVEL)
    clipped = np.flatnonzero(trace >= LEVEL)
    assert len(clipped) >= 4
    cube = np.rint(trace).astype(np.uint16)[:, None, None] * np.ones((1, 1, 2), np.uint16)
    write_stack(tmp_path / "c.tif", iter(cube), count=n, height=1, width=2, bit_depth=12)
    f = np.array([[[clipped[0], clipped[0]]], [[clipped[-1], 45]], [[-1, -1]]], np.int32)
    pos = np.where(f >= 0, f, np.nan).astype(np.float32)
    pk = Peaks(position=pos.copy(), amplitude=np.where(f >= 0, 3000.0, np.nan).astype(
        np.float32), width=np.full(f.shape, np.nan, np.float32), frame=f.copy(),
        samples=np.zeros(f.shape + (3,), np.float32))
    with StackReader(tmp_path / "c.tif", max_value=LEVEL) as reader:
        sat = _saturated(pk, reader, design, n, False)
    # pixel 0: the plateau's two ends -> one peak; pixel 1: the plateau and the real peak
    assert pk.frame[:, 0, 0].tolist() == [clipped[0], -1, -1]
    assert abs(pk.position[0, 0, 0] - mu) < 0.02
    assert pk.frame[:, 0, 1].tolist() == [clipped[0], 45, -1]
    assert sat[:, 0, 0].tolist() == [True, False, False]
    assert sat[:, 0, 1].tolist() == [True, False, False]
    assert abs(pk.position[1, 0, 1] - 45.0) < 1e-6  # unclipped: left as it was


def _sweep(tmp_path, mu, amplitude, n, h=8, unclipped_rows=0):
    design = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    t = np.arange(n)[:, None, None]
    amp = np.full((1, h, 1), amplitude)
    amp[:, :unclipped_rows] = 2000.0  # rows whose peaks stay below the clipping level
    cube = 60.0 + amp * np.exp(-0.5 * ((t - mu[None, None, :]) / design.sigma_frames) ** 2)
    cube = np.minimum(np.rint(cube), LEVEL).astype(np.uint16)
    write_stack(tmp_path / "c.tif", iter(cube), count=n, height=h, width=len(mu),
                bit_depth=12)
    return design


def _scan(tmp_path, design, n, interpolator="gaussian", max_value=LEVEL):
    with StackReader(tmp_path / "c.tif", max_value=max_value) as reader:
        return scan_camera(reader, design, nframes=n, peaks=2, threshold=100.0,
                           threshold_sigma=6.0, interpolator=interpolator)


def test_a_clipped_peak_at_the_stacks_end_keeps_its_reading(tmp_path):
    """Near frame 0 or n - 1 one shoulder is outside the stack: the peak is flagged but
    its position is the plain reading, never a column the sweep did not light."""
    n = 40
    mu = np.array([1.24, 1.68, 20.3, 37.76, 38.2])
    design = _sweep(tmp_path, mu, 4e5, n)
    pk, info = _scan(tmp_path, design, n)
    raw_pk, _ = _scan(tmp_path, design, n, max_value=None)
    assert info["saturated"][0].all()
    pos, raw = pk.position[0, 0], raw_pk.position[0, 0]
    assert (pos >= 0).all() and (pos <= n - 1).all()
    np.testing.assert_allclose(pos[[0, 1, 3, 4]], raw[[0, 1, 3, 4]])
    assert abs(pos[2] - 20.3) < 0.02


@pytest.mark.parametrize("interpolator", ["parabolic", "centroid"])
def test_other_interpolators_do_not_lend_the_shoulders_their_widths(tmp_path, interpolator):
    """Their width is not a Gaussian sigma; the shoulders use the design's then."""
    n, w = 80, 40
    mu = 20.0 + np.arange(w) + np.linspace(0.0, 0.9, w)
    design = _sweep(tmp_path, mu, 4e5, n, unclipped_rows=4)  # 160 unclipped peaks
    pk, info = _scan(tmp_path, design, n, interpolator=interpolator)
    assert info["saturated"][0, 4:].all() and not info["saturated"][0, :4].any()
    assert np.abs(pk.position[0, 4:] - mu[None, :]).max() < 0.02


def test_two_peaks_on_one_plateau_across_a_cyclic_seam_become_one(tmp_path):
    from turbid3d_cli.core.peaks import Peaks
    from turbid3d_cli.stages.scan import _saturated

    design = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    n, mu = 30, 29.6
    t = np.arange(n)
    d = np.minimum(np.abs(t - mu), n - np.abs(t - mu))  # distance around the cycle
    trace = np.minimum(60 + 4e5 * np.exp(-0.5 * (d / design.sigma_frames) ** 2), LEVEL)
    cube = np.rint(trace).astype(np.uint16)[:, None, None] * np.ones((1, 1, 2), np.uint16)
    write_stack(tmp_path / "c.tif", iter(cube), count=n, height=1, width=2, bit_depth=12)
    f = np.array([[[28, -1]], [[1, -1]]], np.int32)
    pk = Peaks(position=np.where(f >= 0, f, np.nan).astype(np.float32),
               amplitude=np.full(f.shape, 3000.0, np.float32),
               width=np.full(f.shape, np.nan, np.float32), frame=f.copy(),
               samples=np.zeros(f.shape + (3,), np.float32))
    with StackReader(tmp_path / "c.tif", max_value=LEVEL) as reader:
        sat = _saturated(pk, reader, design, n, True)
    assert pk.frame[:, 0, 0].tolist() == [28, -1] and sat[:, 0, 0].tolist() == [True, False]
    assert abs(pk.position[0, 0, 0] - mu) < 0.02


def test_a_mapped_stack_above_its_bit_depth_is_refused(tmp_path):
    """A 12-bit stack declared 10-bit: a decoded stack refuses it frame by frame, a mapped
    one when the peaks' samples are read (its clipped-peak check would take the tops of
    every line for plateaus)."""
    from turbid3d_cli.errors import InputError

    n = 40
    design = _sweep(tmp_path, np.array([10.3, 20.6, 30.1]), 12000.0, n)
    with pytest.raises(InputError, match=r"c\.tif: a peak's pixel of 4095, above the "
                                         r"capture's bit depth \(at most 1023\)"):
        _scan(tmp_path, design, n, max_value=1023)


def _clipped_capture(folder, declared, png8=False):
    """A capture of 12-bit data (`png8`: 8-bit, a folder of PNGs) with every pixel's line
    clipped; capture.yaml declares `declared` bits for cam1 (None: no bit_depth key)."""
    import yaml

    from turbid3d_cli.core.patterns import line_sweep_sequence
    from turbid3d_cli.io.capture import CAPTURE_FILE, write_capture

    n, h, w = 60, 8, 24
    seq = line_sweep_sequence(n, 16)
    t = np.arange(n)[:, None, None]
    mu = 15.0 + np.arange(w) * 1.3
    cube = 60.0 + 20000.0 * np.exp(-0.5 * ((t - mu) / 0.6) ** 2) * np.ones((1, h, 1))
    cube = np.minimum(np.rint(cube), LEVEL).astype(np.uint16)
    stack = "cam1"
    if png8:  # a weaker line, as an 8-bit camera's (clipped over a frame or two)
        cube8 = 10.0 + 400.0 * np.exp(-0.5 * ((t - mu) / 0.6) ** 2) * np.ones((1, h, 1))
        write_folder(folder / stack, iter(np.minimum(np.rint(cube8), 255).astype(np.uint8)),
                     count=n, height=h, width=w, dtype=np.uint8)
    else:
        stack += ".tif"
        write_stack(folder / stack, iter(cube), count=n, height=h, width=w)
    write_capture(folder, seq, {"cam1": stack}, {"cam1": declared or 12})
    data = yaml.safe_load((folder / CAPTURE_FILE).read_text())
    if declared is None:
        del data["cameras"]["cam1"]["bit_depth"]
    (folder / CAPTURE_FILE).write_text(yaml.safe_dump(data))
    return h * w


@pytest.mark.parametrize("declared", [None, 12])
def test_8_bit_images_without_bit_depth_clip_at_255(tmp_path, declared):
    """A folder of 8-bit PNGs and no bit_depth in capture.yaml (or 12, more than they
    hold): the rig's or the declared 12 bits cannot be reached, the images' 8 can: the
    clipped peaks are found at 255 (a declaration above the images' depth is warned
    about)."""
    import io
    from pathlib import Path

    from turbid3d_cli.io.hdf5 import read_artifact
    from turbid3d_cli.stages import scan
    from turbid3d_cli.stages.common import Reporter

    pixels = _clipped_capture(tmp_path, declared, png8=True)
    rig = Path(__file__).resolve().parents[1] / "configs" / "rig_demo.yaml"
    rep = Reporter(quiet=True, stream=io.StringIO())
    summary = scan.run(rig, tmp_path, tmp_path / "peaks.h5", reporter=rep)
    assert summary["cam1"]["saturated_peaks"] == pixels
    assert summary["cam1"]["clip_level_dn"] == 255
    params = read_artifact(tmp_path / "peaks.h5", "peaks").provenance["parameters"]
    assert params["bit_depth"] == {"cam1": 8}
    assert params["bit_depth_from"] == {"cam1": "capture.yaml" if declared else
                                        "the 8-bit images (the rig's sensor has 12)"}
    warned = [w for w in rep.stream.getvalue().splitlines() if "bit_depth" in w]
    assert warned == ([] if declared is None else [
        f"turbid3d: warning: {tmp_path}: capture.yaml says cam1 is 12-bit, but its images "
        f"are 8-bit: they clip at 255; set cameras.cam1.bit_depth: 8"])


@pytest.mark.parametrize("declared", [None, 12, 16])
def test_scan_takes_the_rigs_bit_depth_where_capture_yaml_gives_none(tmp_path, declared):
    """No bit_depth in capture.yaml: the rig's sensor.bit_depth (12 on the demo rig) is the
    clipping level, so the clipped peaks are found, silently. Declared 16 on 12-bit data:
    the declaration is followed (nothing reaches 65535) and a warning names both depths."""
    import io
    from pathlib import Path

    from turbid3d_cli.io.hdf5 import read_artifact
    from turbid3d_cli.stages import scan
    from turbid3d_cli.stages.common import Reporter

    pixels = _clipped_capture(tmp_path, declared)
    rig = Path(__file__).resolve().parents[1] / "configs" / "rig_demo.yaml"
    rep = Reporter(quiet=True, stream=io.StringIO())  # warnings only
    summary = scan.run(rig, tmp_path, tmp_path / "peaks.h5", reporter=rep)
    warned = rep.stream.getvalue()
    clipped = summary["cam1"]["saturated_peaks"]
    params = read_artifact(tmp_path / "peaks.h5", "peaks").provenance["parameters"]
    if declared == 16:
        assert clipped == 0
        assert "capture.yaml says cam1 is 16-bit, the rig's sensor.bit_depth 12" in warned
        assert params["bit_depth_from"] == {"cam1": "capture.yaml"}
    else:
        assert clipped == pixels
        assert "bit_depth" not in warned
        assert params["bit_depth"] == {"cam1": 12}
        assert params["bit_depth_from"] == {"cam1": "capture.yaml" if declared else
                                             "rig sensor.bit_depth"}


@pytest.mark.parametrize("kind", ["mapped tiff", "png folder"])
def test_12_bit_data_in_the_high_bits_of_16_clips_at_65520(tmp_path, kind):
    """12-bit samples stored shifted into the high bits of 16 (declared 16-bit, as such a
    camera's files are): they clip at 4095 x 16 = 65520, never at 65535. The scan finds
    that step in its noise samples and flags and places the clipped peaks exactly as it
    does for the same data stored in the low bits."""
    from turbid3d_cli.stages.scan import clip_level

    assert clip_level(65535, 0b1010000) == 65520 and clip_level(4095, 0b1011) == 4095
    assert clip_level(65535, 256) == 65280 and clip_level(65535, 0) == 65535
    assert clip_level(None, 16) is None
    design, mu, cube = _two_dim_rows(noise=2.0)
    n, h, w = cube.shape
    got = {}
    for name, data, top, thr in (("low", cube, LEVEL, 100.0),
                                 ("high", cube << 4, 65535, 1600.0)):
        path = tmp_path / name
        if kind == "png folder":
            write_folder(path, iter(data), count=n, height=h, width=w)
        else:
            path = path.with_suffix(".tif")
            write_stack(path, iter(data), count=n, height=h, width=w)
        with StackReader(path, max_value=top) as reader:
            got[name] = scan_camera(reader, design, nframes=n, peaks=2, threshold=thr,
                                    threshold_sigma=6.0, interpolator="gaussian")
    (lo_pk, lo), (hi_pk, hi) = got["low"], got["high"]
    assert lo["clip_level_dn"] == LEVEL and hi["clip_level_dn"] == 65520
    assert hi["saturated_peaks"] == lo["saturated_peaks"] == (h - 2) * w
    np.testing.assert_array_equal(hi["saturated"], lo["saturated"])
    np.testing.assert_allclose(hi_pk.position, lo_pk.position, atol=1e-3, equal_nan=True)
    assert np.abs(hi_pk.position[0] - mu[None, :]).max() < 0.05


def test_a_constant_stack_says_nothing_about_a_step_in_its_samples(tmp_path):
    """Open water in the dark: every sample at the black level 4 (or at 4 and 8) is a
    multiple of 4, which is no sign of 6-bit data in the high bits of 8: the clip level
    stays 255. Samples over 8 levels of 4 are (6-bit data shifted up by 2)."""
    design, _, cube = _two_dim_rows(noise=2.0)
    n, h, w = cube.shape
    rng = np.random.default_rng(3)
    for name, data, level in (
            ("flat", np.full((n, h, w), 4, np.uint8), 255),
            ("two", rng.choice(np.array([4, 8], np.uint8), (n, h, w)), 255),
            ("shifted", (rng.integers(1, 12, (n, h, w)) * 4).astype(np.uint8), 252)):
        path = tmp_path / f"{name}.tif"
        write_stack(path, iter(data), count=n, height=h, width=w, dtype=np.uint8)
        with StackReader(path, max_value=255) as reader:
            _, info = scan_camera(reader, design, nframes=n, peaks=2, threshold=200.0,
                                  threshold_sigma=6.0, interpolator="gaussian")
        assert info["clip_level_dn"] == level, name


def test_a_declared_bit_depth_is_judged_against_the_rig_and_the_data():
    """A declared depth other than the rig sensor's is warned about, unless the data show
    the sensor's bits stored in the high bits of the declared ones."""
    from turbid3d_cli.stages.common import bit_depth_warning

    assert bit_depth_warning("cam1", 12, 12, 4095) is None
    assert bit_depth_warning("cam1", 16, 12, 65520) is None  # 12 bits in the high bits
    assert bit_depth_warning("cam1", 16, 10, 65472) is None  # 10 bits in the high bits
    assert "looked for at 65535 DN" in bit_depth_warning("cam1", 16, 12, 65535)
    assert "cam2 is 10-bit, the rig's sensor.bit_depth 12" in bit_depth_warning(
        "cam2", 10, 12, 1023)
    assert bit_depth_warning("cam1", 16, 12, 65504) is not None  # 11 bits: not the rig's
    assert bit_depth_warning("cam1", 8, 12, 255, holds=8) is None  # an 8-bit export
    assert bit_depth_warning("cam1", 10, 12, 1023, holds=16) is not None
