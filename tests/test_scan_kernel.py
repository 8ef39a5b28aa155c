"""The compiled streaming scanner (`PeakScanner`) against the straightforward reference
(`scan_reference`: numpy filter of the whole cube, then per pixel local maxima, merging
and top-K): same peaks, same counts, positions within 1e-3 frames."""

import subprocess
import sys

import numpy as np
import pytest
from conftest import DEFAULT_SCENE, write_rig

from turbid3d_cli.core.highpass import HighPassDesign, design_highpass, highpass_reference
from turbid3d_cli.core.peaks import (LINE_SIGMA, TILE, estimate_noise, highpass_block,
                                     pixel_windows, scan_cube, scan_reference, tile_shape)


def _assert_same(got, ref):
    np.testing.assert_array_equal(got.count, ref.count)
    np.testing.assert_array_equal(got.frame, ref.frame)
    have = ref.frame >= 0
    np.testing.assert_array_equal(np.isfinite(got.position), have)
    np.testing.assert_allclose(got.position[have], ref.position[have], atol=1e-3, rtol=0)
    np.testing.assert_allclose(got.amplitude[have], ref.amplitude[have], rtol=1e-4,
                               atol=1e-3)
    np.testing.assert_allclose(got.width[have], ref.width[have], rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(got.samples[have], ref.samples[have], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(got.pedestal[have], ref.pedestal[have], rtol=1e-5, atol=1e-3)
    assert np.isnan(got.pedestal[~have]).all()


def test_pedestal_is_the_light_under_the_peak():
    """A line on a flat pedestal of known height (no row ring: the temporal ring's mean
    is the pedestal exactly, the guard keeps the line out of it), in both scanners."""
    n, h, w = 80, 3, 40
    t = np.arange(n, dtype=np.float64)[:, None, None]
    base = 50.0 + 10.0 * np.arange(w)[None, None, :]  # a different pedestal per column
    centre = 20 + 0.9 * np.arange(w)[None, None, :] + 0.3
    line = np.round(base + 800 * np.exp(-0.5 * ((t - centre) / 0.7) ** 2)).astype(np.uint16)
    cube = np.ascontiguousarray(np.broadcast_to(line, (n, h, w)))
    d = HighPassDesign(guard=3, half_window=11)
    for pk in (scan_reference(cube, d, peaks=1, threshold=50.0),
               scan_cube(cube, d, peaks=1, threshold=50.0, batch=17)):
        assert (pk.count == 1).all()
        np.testing.assert_allclose(pk.pedestal[0], np.broadcast_to(base[0], (h, w)),
                                   atol=0.6)  # the line's rounded tails in the ring


def _cube(seed=0, n=150, h=20, w=140):
    """A line sweeping the row (as in a scan), a weaker echo, a backscatter hump, a halo
    lighting the whole row now and then, and noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64)[:, None, None]
    cols = np.arange(w)[None, :]
    true = 12 + 0.9 * cols + 0.3 * np.arange(h)[:, None] + rng.uniform(-0.5, 0.5, (h, w))
    x = 300 + 500 * np.exp(-0.5 * ((t - n / 2) / 30) ** 2)
    x = x + 400 * np.exp(-0.5 * ((t - true) / 0.7) ** 2)
    x = x + 120 * np.exp(-0.5 * ((t - true - 17) / 0.7) ** 2)
    x = x + 60 * np.exp(-0.5 * ((t - 40) / 0.8) ** 2)
    x = x + rng.normal(0, 4, x.shape)
    return np.clip(np.round(x), 0, 4095).astype(np.uint16)


@pytest.mark.parametrize("peaks, threshold, interpolator, batch", [
    (2, 25.0, "gaussian", 64), (4, 8.0, "gaussian", 7), (1, 25.0, "parabolic", 1000),
    (3, 3.0, "centroid", 33)])
def test_kernel_equals_reference_on_a_synthetic_cube(peaks, threshold, interpolator, batch):
    cube = _cube()
    d = HighPassDesign(guard=2, half_window=10, cols_guard=3, cols_half=11)
    ref = scan_reference(cube, d, peaks=peaks, threshold=threshold,
                         interpolator=interpolator)
    got = scan_cube(cube, d, peaks=peaks, threshold=threshold, interpolator=interpolator,
                    batch=batch)
    assert (ref.count > 0).mean() > 0.9
    _assert_same(got, ref)


def _windows(shape, nframes, seed):
    """Random frame windows per tile: empty, the whole sweep, touching either end, and
    windows narrower than the filter's ring, so every edge case of the gated pass meets
    the sweep's ends and the block seams."""
    rng = np.random.default_rng(seed)
    tb, tc = tile_shape(shape)
    lo = rng.integers(0, nframes, (tb, tc))
    hi = lo + rng.integers(1, nframes, (tb, tc))
    kind = rng.integers(0, 6, (tb, tc))
    lo[kind == 0], hi[kind == 0] = 0, 0  # empty
    lo[kind == 1], hi[kind == 1] = 0, nframes  # the whole sweep
    lo[kind == 2] = 0
    hi[kind == 3] = nframes
    hi[kind == 4] = lo[kind == 4] + rng.integers(1, 6, (kind == 4).sum())  # short
    return np.stack([lo, np.minimum(hi, nframes)], -1).astype(np.int32)


@pytest.mark.parametrize("design, batch", [
    (HighPassDesign(guard=2, half_window=10, cols_guard=3, cols_half=11), 64),
    (HighPassDesign(guard=2, half_window=10, cols_guard=3, cols_half=11), 23),
    (HighPassDesign(guard=3, half_window=9, rows_half=1, cols_guard=2, cols_half=7), 40),
    (HighPassDesign(guard=2, half_window=10, cols_guard=3, cols_half=40), 64)])
def test_gated_kernel_equals_the_reference_inside_its_windows(design, batch):
    """Filtering each tile only in its frame window (the depth gate) gives exactly the
    peaks the full filter finds there: the reference filters the whole cube and only
    restricts where a peak may be. A row ring wider than a chunk reaches two chunks. (The
    threshold is off the integer data's grid of ring means: no ties at it.)"""
    cube = _cube(seed=5, n=150, h=3 * TILE[0] + 3, w=5 * TILE[1] + 7)
    win = _windows(cube.shape[1:], cube.shape[0], seed=1)
    ref = scan_reference(cube, design, peaks=3, threshold=8.2371, windows=win)
    got = scan_cube(cube, design, peaks=3, threshold=8.2371, batch=batch, windows=win)
    assert 0.3 < (ref.count > 0).mean() < 0.95  # windows both hide and keep peaks
    _assert_same(got, ref)


@pytest.mark.parametrize("design", [
    HighPassDesign(guard=2, half_window=10),  # temporal ring only
    HighPassDesign(guard=3, half_window=9, rows_half=1, cols_guard=2, cols_half=7),
    design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)])
def test_kernel_equals_reference_for_other_designs(design):
    """Other ring lengths (not the 8-sample doubling path), rows averaged, no row ring;
    a width that is not a multiple of the kernel's chunk."""
    cube = _cube(seed=3, n=90, h=9, w=75)
    ref = scan_reference(cube, design, peaks=2, threshold=20.0)
    got = scan_cube(cube, design, peaks=2, threshold=20.0, batch=16)
    _assert_same(got, ref)


def test_compiled_noise_filter_equals_the_reference():
    cube = _cube(seed=4, n=40, h=6, w=50)
    for d in (HighPassDesign(2, 10), HighPassDesign(2, 10, rows_half=1, cols_guard=3,
                                                     cols_half=11)):
        np.testing.assert_allclose(highpass_block(cube, d), highpass_reference(cube, d),
                                   atol=1e-9)
    d = HighPassDesign(2, 10, cols_guard=3, cols_half=11)
    full = highpass_reference(cube, d)
    y = full[10:-10]

    def mad(v):
        return 1.4826 * np.median(np.abs(v - np.median(v)))

    per_pixel = np.median(np.abs(np.diff(cube.astype(np.float64), axis=0)), axis=0)
    sigma_d = max(np.quantile(per_pixel, 0.1) / 0.6745 / np.sqrt(2), 0.5)
    lit = full.max(axis=0) - np.median(y, axis=0) > LINE_SIGMA * sigma_d  # holds a line
    assert 0 < lit.mean() < 0.9  # both kinds are there
    assert estimate_noise([cube], d, exclude_lines=True) == pytest.approx(mad(y[:, ~lit]),
                                                                          rel=1e-4)
    assert estimate_noise([cube], d) == pytest.approx(mad(y), rel=1e-4)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A small turbid simulated capture (half-resolution demo rig, NTU 3.3). The simulator
    forks workers: it runs in its own process (see test_pipeline.simulate)."""
    out = tmp_path_factory.mktemp("kernel")
    rig = write_rig(out / "rig.yaml", scale=0.5)
    cmd = [sys.executable, "-m", "turbid3d_cli.cli.main", "-q", "simulate", str(rig),
           str(DEFAULT_SCENE), "-o", str(out / "sim"), "--ntu", "3.3", "--poses", "0"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return rig, out / "sim" / "scan_ntu3.3"


def test_kernel_equals_reference_on_a_simulated_capture(capture):
    from turbid3d_cli.config import load_rig
    from turbid3d_cli.io.capture import read_capture
    from turbid3d_cli.stages.scan import camera_design

    rig_path, folder = capture
    rig = load_rig(rig_path)
    cap = read_capture(folder)
    for cam in ("cam1", "cam2"):
        design = camera_design(rig, cam, cap.sequence)
        with cap.open(cam) as reader:
            cube = np.array(reader.batch(0, len(reader)))
        thr = 4.0 * estimate_noise([cube[:, :40], cube[:, -40:]], design)  # many peaks
        ref = scan_reference(cube, design, peaks=2, threshold=thr)
        got = scan_cube(cube, design, peaks=2, threshold=thr, batch=40)
        assert (ref.count > 0).mean() > 0.15 and (ref.count == 2).sum() > 20
        _assert_same(got, ref)


def _kept(pk, win):
    """Per pixel, the sorted frames of `pk`'s peaks that lie in its tile's window."""
    lo, hi = pixel_windows(win, pk.frame.shape[1:])
    f = np.where((pk.frame >= lo) & (pk.frame < hi), pk.frame, 1 << 30)
    return np.sort(f, axis=0)


def _pairs_cube(guard, seed=7, n=150, h=2 * TILE[0] + 5, w=4 * TILE[1] + 9):
    """A line sweeping the row with a weaker echo `guard` frames after it (two local
    maxima the guard merges) and another 2 guard + 1 before it, on noise; and windows
    whose ends fall on those pairs: each tile's lo or hi a few frames after its first
    column's line."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64)[:, None, None]
    cols = np.arange(w)[None, :]
    true = 30 + 0.7 * cols + 0.2 * np.arange(h)[:, None] + rng.uniform(-0.3, 0.3, (h, w))
    x = 300 + 400 * np.exp(-0.5 * ((t - true) / 0.5) ** 2)
    x = x + 250 * np.exp(-0.5 * ((t - true - guard) / 0.5) ** 2)
    x = x + 200 * np.exp(-0.5 * ((t - true + 2 * guard + 1) / 0.5) ** 2)
    x = np.clip(np.round(x + rng.normal(0, 3, x.shape)), 0, 4095).astype(np.uint16)
    tb, tc = tile_shape((h, w))
    start = (30 + 0.7 * TILE[1] * np.arange(tc))[None, :] + np.zeros((tb, 1))
    k = rng.integers(-2 * guard - 1, guard + 2, (tb, tc))
    lo = np.where(np.arange(tc) % 2 == 0, start + k, 0)
    hi = np.where(np.arange(tc) % 2 == 1, start + TILE[1] * 0.7 + k, n)
    return x, np.stack([lo, hi], -1).astype(np.int32)


@pytest.mark.parametrize("guard", [2, 4])
def test_gated_scan_keeps_the_full_scans_peaks_inside_its_windows(guard):
    """Against the full (ungated) scan itself, with window ends among pairs of maxima the
    guard merges: inside each window the same peaks (frames, positions, amplitudes),
    nothing outside it. K = 4 is never filled here, so no slot frees up."""
    d = HighPassDesign(guard=guard, half_window=guard + 8, cols_guard=3, cols_half=11)
    cube, win = _pairs_cube(guard)
    full = scan_cube(cube, d, peaks=4, threshold=25.2371, batch=41)
    assert full.count.max() < 4
    got = scan_cube(cube, d, peaks=4, threshold=25.2371, batch=41, windows=win)
    lo, hi = pixel_windows(win, cube.shape[1:])
    have = got.frame >= 0
    assert np.all(~have | ((got.frame >= lo) & (got.frame < hi)))  # nothing outside
    np.testing.assert_array_equal(_kept(got, win), _kept(full, win))
    for field in ("position", "amplitude"):  # the same peaks, compared in frame order
        order_g = np.argsort(np.where(have, got.frame, 1 << 30), axis=0)
        inside = (full.frame >= lo) & (full.frame < hi)
        order_f = np.argsort(np.where(inside, full.frame, 1 << 30), axis=0)
        a = np.take_along_axis(getattr(got, field), order_g, 0)
        b = np.take_along_axis(np.where(inside, getattr(full, field), np.nan), order_f, 0)
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    # the windows do cut through merged pairs: a scan that merged only inside them would
    # keep the echo where the full scan kept the line
    y = highpass_reference(cube, d)
    line = np.argmax(y, axis=0)
    cut = (line < lo) & (line + guard >= lo) | (line < hi) & (line + guard >= hi)
    assert cut.sum() > 20


@pytest.mark.parametrize("maxima, window, kept", [
    *[(((29, 400), (31, 300), (33, 250)), (start, 80), [33]) for start in (30, 31, 32, 33)],
    (((40, 250), (42, 400)), (0, 41), []), (((40, 250), (42, 400)), (0, 42), []),
    (((40, 250), (42, 400)), (0, 43), [42])])
def test_merging_across_a_window_end_is_the_full_scans(maxima, window, kept):
    """Local maxima 2 frames apart (guard 2) merge as in the full scan across a window's
    ends. Maxima at 29 > 31 > 33: the full scan merges 31 into 29 and keeps 33, so a
    window starting at 30-33 keeps 33 alone (merging from the window's start, or from
    `guard` frames before it, would keep 31 or merge 33 away). Maxima at 40 < 42: the
    full scan merges 40 into 42, so a window ending at 41 or 42 keeps nothing (merging
    only up to its end would keep 40)."""
    t = np.arange(120.0)
    x = 100 + sum(a * np.exp(-0.5 * ((t - f) / 0.45) ** 2) for f, a in maxima)
    cube = np.round(np.broadcast_to(x[:, None, None], (120, 1, 1))).astype(np.uint16)
    d = HighPassDesign(guard=2, half_window=10)
    full = scan_cube(cube, d, peaks=4, threshold=20.0)
    f_full = sorted(full.frame[:, 0, 0][full.frame[:, 0, 0] >= 0])
    assert f_full == ([29, 33] if len(maxima) == 3 else [42])
    win = np.array([[window]], np.int32)
    got = scan_cube(cube, d, peaks=4, threshold=20.0, windows=win)
    assert list(got.frame[:, 0, 0][got.frame[:, 0, 0] >= 0]) == kept


def test_the_noise_of_integer_data_is_at_least_its_rounding_error():
    """Where the noise is below one count (an 8-bit camera's dark frames are one value)
    the MAD is 0; the estimate is then the rounding error of the data, 1 / sqrt(12) DN,
    and a noisier capture is measured as before."""
    from turbid3d_cli.core.highpass import design_highpass

    d = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    rng = np.random.default_rng(5)
    shape = (2 * d.half_window + 20, 16, 64)
    quiet = np.round(12.0 + rng.normal(0.0, 0.05, shape)).astype(np.uint8)
    assert np.ptp(quiet) == 0 or (quiet != 12).mean() < 1e-3  # one value, nearly
    assert estimate_noise([quiet], d) == pytest.approx(1.0 / np.sqrt(12.0))
    assert estimate_noise([quiet.astype(np.float32)], d) < 1e-3  # not integer: no floor
    noisy = np.round(100.0 + rng.normal(0.0, 3.0, shape)).astype(np.uint16)
    y = highpass_block(noisy, d)[d.half_window:-d.half_window]
    mad = 1.4826 * np.median(np.abs(y - np.median(y)))
    assert estimate_noise([noisy], d) == pytest.approx(mad, rel=1e-3) and mad > 2.0


def test_prefetch_emits_a_prefetch_and_changes_nothing():
    """The scanner's software prefetch (`core.prefetch`) is a real prefetch instruction
    in the compiled code (else the gated scan silently loses its speed) and a hint only:
    the sums it sits in are exact, and it may point past the data."""
    import platform

    import numba as nb

    from turbid3d_cli.core.prefetch import prefetch

    @nb.njit
    def total(a):
        s = 0
        for i in range(a.shape[0]):
            prefetch(a, i + 4, 0, 0)  # past the end for the last frames: never faults
            for j in range(a.shape[1]):
                for k in range(a.shape[2]):
                    s += a[i, j, k]
        return s

    a = np.arange(5 * 3 * 7, dtype=np.uint16).reshape(5, 3, 7)
    assert total(a) == int(a.sum())
    if platform.machine() in ("x86_64", "AMD64"):
        asm = next(iter(total.inspect_asm().values()))
        assert "prefetcht0" in asm


def test_a_scan_that_compiled_its_kernels_says_so(tmp_path):
    """The first scan after installation compiles the kernels (seconds): `compilations`
    counts that (numba's cache misses), so its frames/s can say why it is slow; with the
    compiled kernels in the cache, nothing is counted and nothing said."""
    import os
    import subprocess
    import sys

    from turbid3d_cli.stages.scan import compiling

    code = ("import numpy as np; from turbid3d_cli.core import peaks; "
            "from turbid3d_cli.core.highpass import HighPassDesign; "
            "b = peaks.compilations(); "
            "peaks.highpass_block(np.zeros((30, 4, 8), np.uint16), HighPassDesign(2, 10)); "
            "print(peaks.compilations() - b)")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    counts = [int(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                 text=True, check=True, timeout=300).stdout)
              for _ in range(2)]
    assert counts[0] >= 1 and counts[1] == 0
    assert "compiling" in compiling({"compiled": True})
    assert compiling({"compiled": False}) == "" and compiling({}) == ""
