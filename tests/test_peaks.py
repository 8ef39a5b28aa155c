"""Peak finding and sub-frame refinement on synthetic time cubes with analytic truth."""

import numpy as np
import pytest

from turbid3d_cli.core.highpass import HighPassDesign
from turbid3d_cli.core.peaks import (PeakScanner, block_plan, position_sigma_frames,
                                     refine_subframe, scan_cube)

D = HighPassDesign(guard=2, half_window=10, cols_guard=3, cols_half=11)


def _cube(seed=0, n=160, h=24, w=60, sigma=0.7, noise=2.0, second=True):
    """Per pixel: a true peak (amp 400) and a weaker one (amp 150) >= 15 frames away, on a
    backscatter hump, with Gaussian noise. Peak times vary smoothly along the row (a
    surface) so the row ring sees a thin line."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.float64)[:, None, None]
    rows = np.arange(h)[:, None]
    cols = np.arange(w)[None, :]
    true = 30 + 0.9 * cols + 0.1 * rows + rng.uniform(-0.5, 0.5, (h, w))
    fs = true + np.where(cols % 2, 25.0, -20.0)
    x = 300 + 500 * np.exp(-0.5 * ((t - n / 2) / 30) ** 2)
    x = x + 400 * np.exp(-0.5 * ((t - true) / sigma) ** 2)
    if second:
        x = x + 150 * np.exp(-0.5 * ((t - fs) / sigma) ** 2)
    x = x + rng.normal(0, noise, x.shape)
    return np.clip(np.round(x), 0, 4095).astype(np.uint16), true, fs


def test_finds_the_true_and_the_second_peak_in_order():
    cube, true, fs = _cube()
    pk = scan_cube(cube, D, peaks=2, threshold=30.0)
    ok = (fs > 3) & (fs < 156)
    err = pk.position[0] - true
    assert np.sqrt(np.mean(err ** 2)) < 0.08
    assert np.abs(pk.position[1] - fs)[ok].max() < 0.3
    assert (pk.amplitude[0] > pk.amplitude[1])[ok].all()
    assert pk.amplitude[0].mean() == pytest.approx(400, rel=0.05)
    assert np.all(pk.width[0] > 0.5) and np.all(pk.width[0] < 1.0)


def test_threshold_and_k():
    cube, true, _ = _cube()
    pk = scan_cube(cube, D, peaks=1, threshold=200.0)
    assert pk.position.shape[0] == 1
    np.testing.assert_allclose(pk.position[0], true, atol=0.3)
    none = scan_cube(cube, D, peaks=2, threshold=1000.0)
    assert np.isnan(none.position).all() and (none.frame == -1).all()
    assert (none.count == 0).all()


def test_nearby_maxima_are_one_peak():
    """Two maxima 2 frames apart (within the guard) give one peak, the larger."""
    t = np.arange(80, dtype=np.float64)[:, None, None]
    x = 100 + 300 * np.exp(-0.5 * ((t - 40) / 0.5) ** 2) + 200 * np.exp(
        -0.5 * ((t - 42) / 0.5) ** 2)
    cube = np.broadcast_to(x, (80, 2, 30)).astype(np.uint16)
    pk = scan_cube(cube, HighPassDesign(guard=2, half_window=10), peaks=2, threshold=20.0)
    assert np.all(np.abs(pk.position[0] - 40) < 0.3)
    assert np.isnan(pk.position[1]).all()


@pytest.mark.parametrize("batch", [1, 13, 1000])
def test_streaming_is_batch_independent_and_memory_is_fixed(batch):
    cube, _, _ = _cube(seed=2)
    ref = scan_cube(cube, D, peaks=2, threshold=30.0, batch=160)
    got = scan_cube(cube, D, peaks=2, threshold=30.0, batch=batch)
    np.testing.assert_array_equal(got.frame, ref.frame)
    np.testing.assert_allclose(got.position, ref.position, atol=1e-5)
    a = PeakScanner((24, 60), 100, D, peaks=2, threshold=1.0)
    b = PeakScanner((24, 60), 10000, D, peaks=2, threshold=1.0)
    assert a.state_bytes == b.state_bytes


def test_block_plan_covers_every_frame_with_history():
    for n in (3, 21, 22, 100, 901):
        plan = block_plan(n, D, 16)
        assert plan[0][0] == 0 and plan[-1][1] == n
        for (lo0, hi0), (lo1, hi1) in zip(plan, plan[1:]):
            assert lo1 <= hi0 - D.half_window - 1 and hi1 > hi0


def test_feeding_out_of_order_is_refused():
    s = PeakScanner((4, 5), 60, D, peaks=2, threshold=5.0)
    with pytest.raises(ValueError, match="needs frame"):
        s.feed(np.zeros((30, 4, 5), np.uint16), 10)
    with pytest.raises(ValueError):
        PeakScanner((4, 5), 60, D, peaks=5, threshold=5.0)
    with pytest.raises(ValueError):
        PeakScanner((4, 5), 60, D, peaks=2, threshold=0.0)


def test_interpolators_on_exact_shapes():
    d = np.linspace(-0.5, 0.5, 11)
    s = 0.8
    a, b, c = (np.exp(-0.5 * ((k - d) / s) ** 2) for k in (-1, 0, 1))
    f = np.full(d.shape, 10)
    pos, amp, wid = refine_subframe(f, a, b, c, interpolator="gaussian")
    np.testing.assert_allclose(pos, 10 + d, atol=1e-5)
    np.testing.assert_allclose(amp, 1.0, atol=1e-5)
    np.testing.assert_allclose(wid, s, atol=1e-5)
    a, b, c = (1 - (k - d) ** 2 for k in (-1, 0, 1))
    pos, amp, _ = refine_subframe(f, a, b, c, interpolator="parabolic")
    np.testing.assert_allclose(pos, 10 + d, atol=1e-5)
    np.testing.assert_allclose(amp, 1.0, atol=1e-5)
    pos, _, _ = refine_subframe(np.array([-1]), [1.0], [2.0], [1.0])
    assert np.isnan(pos[0])
    with pytest.raises(ValueError, match="interpolator"):
        refine_subframe(f, a, b, c, interpolator="spline")


@pytest.mark.parametrize("interpolator", ["gaussian", "parabolic", "centroid"])
@pytest.mark.parametrize("width, amp, noise, gain, pedestal", [(0.6, 100.0, 2.0, 0.4, 0.0),
                                                               (0.6, 400.0, 1.0, 0.39, 0.0),
                                                               (0.9, 200.0, 1.2, 0.39, 0.0),
                                                               (0.75, 400.0, 1.2, 0.39, 400.0)])
def test_position_sigma_predicts_the_interpolators_scatter(interpolator, width, amp, noise,
                                                           gain, pedestal):
    """Monte Carlo, as `scan` sees peaks: Gaussian pulses at random sub-frame positions,
    five samples each with read noise and the shot noise of its own light (var = noise^2
    + gain y), the three around the largest of the middle three. Each error of
    `refine_subframe` is taken against its reading of the same frame's noise-free
    samples (so the interpolator's bias, a function of the phase, is not counted), over
    the predicted sigma of that peak: a standard deviation within 15 % of 1 in each half
    of the phase (|d| < 1/4 and >= 1/4). Without the shot noise the prediction would be
    2-7x low at these gains. With a pedestal (turbid water: backscatter and glow that the
    filter removes, but not their shot noise, var = noise^2 + gain (y + pedestal)) the
    prediction needs it too: without it, it is low by more than 30 %."""
    rng = np.random.default_rng(3)
    n = 60000
    mu = rng.uniform(-0.5, 0.5, n)
    clean = amp * np.exp(-0.5 * ((np.arange(-2, 3)[None, :] - mu[:, None]) / width) ** 2)
    y = clean + rng.normal(size=clean.shape) * np.sqrt(noise ** 2 + gain * (clean + pedestal))
    rows = np.arange(n)
    m = 1 + np.argmax(y[:, 1:4], axis=1)
    top = (y[rows, m] >= y[rows, m - 1]) & (y[rows, m] >= y[rows, m + 1])
    frame = m + 8  # sample m of 0..4 is frame m + 8 (-1 would be no peak)
    pos, a, w = refine_subframe(frame, y[rows, m - 1], y[rows, m], y[rows, m + 1],
                                interpolator=interpolator)
    exact, _, _ = refine_subframe(frame, clean[rows, m - 1], clean[rows, m],
                                  clean[rows, m + 1], interpolator=interpolator)
    sig = position_sigma_frames(pos, a, w, noise_dn=noise, gain_dn_per_e=gain,
                                interpolator=interpolator, pedestal_dn=np.full(n, pedestal))
    z = ((pos - exact) / sig)[top]
    phase = np.abs(pos - np.rint(pos))[top]
    for half in (phase < 0.25, phase >= 0.25):
        assert half.sum() > 5000
        assert np.std(z[half]) == pytest.approx(1.0, abs=0.15)
    dark = position_sigma_frames(pos, a, w, noise_dn=noise, gain_dn_per_e=0.0,
                                 interpolator=interpolator)[top]
    assert np.median(dark) < 0.6 * np.median(sig[top])  # the shot noise matters here
    if pedestal:
        bare = position_sigma_frames(pos, a, w, noise_dn=noise, gain_dn_per_e=gain,
                                     interpolator=interpolator)[top]
        assert np.std(((pos - exact)[top] / bare)) > 1.3


def test_position_sigma_keeps_the_shape_nan_and_its_bound():
    pos = np.array([[10.2, np.nan], [3.0, 7.5]])
    s = position_sigma_frames(pos, np.full((2, 2), 50.0), np.full((2, 2), 0.7),
                              noise_dn=1.0, gain_dn_per_e=0.4)
    assert s.shape == (2, 2) and s.dtype == np.float32
    assert np.isnan(s[0, 1]) and np.isfinite(s[[0, 1, 1], [0, 0, 1]]).all()
    assert position_sigma_frames(4.3, 50.0, 0.7, noise_dn=1, gain_dn_per_e=0).shape == ()
    # a peak the model cannot describe (no amplitude, no width; for the Gaussian and the
    # centroid, flanks far below the noise) is known to its sample frame: a uniform
    # error of +-1/2, 1 / sqrt(12)
    bound = 1 / np.sqrt(12)
    for it in ("gaussian", "parabolic", "centroid"):
        odd = position_sigma_frames([4.3, 4.3, 4.3, 4.0], [8.0, -5.0, 50.0, 0.0],
                                    [0.3, 0.7, np.nan, 0.7], noise_dn=1.0,
                                    gain_dn_per_e=0.4, interpolator=it)
        np.testing.assert_allclose(odd[1:], bound, rtol=1e-6)
        assert odd[0] == pytest.approx(bound) or it == "parabolic"
        assert odd[0] <= bound * (1 + 1e-6)
    with pytest.raises(ValueError, match="interpolator"):
        position_sigma_frames(pos, 1.0, 1.0, noise_dn=1, gain_dn_per_e=0, interpolator="x")


def test_gaussian_interpolator_is_the_most_accurate_on_a_blurred_line():
    """A box line (1 column) blurred by 0.5 columns and sampled per frame, with noise:
    the interpolator the rig config defaults to must beat the other two."""
    rng = np.random.default_rng(5)
    from turbid3d_cli.core.mathutil import box_blur_profile

    d = rng.uniform(-0.5, 0.5, 20000)
    y = [box_blur_profile(k - d, 1.0, 0.6) * 300 + rng.normal(0, 2, d.shape) for k in
         (-1, 0, 1)]
    f = np.zeros(d.shape, int)
    errs = {}
    for name in ("gaussian", "parabolic", "centroid"):
        pos, _, _ = refine_subframe(f, *y, interpolator=name)
        errs[name] = np.sqrt(np.nanmean((pos - d) ** 2))
    assert errs["gaussian"] < errs["parabolic"] and errs["gaussian"] < errs["centroid"]
