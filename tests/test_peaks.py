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
@pytest.mark.parametrize("width, amp, noise, gain", [(0.6, 100.0, 2.0, 0.4),
                                                     (0.6, 400.0, 1.0, 0.39),
                                                     (0.9, 30.0, 1.2, 0.39)])
def test_position_sigma_predicts_the_interpolators_scatter(interpolator, width, amp, noise,
                                                           gain):
    """Monte Carlo: Gaussian pulses at random sub-frame phases, each sample with read
    noise and the shot noise of its own light (var = noise^2 + gain y). The errors of
    `refine_subframe` (less its deterministic bias, a smooth function of the phase),
    divided by the predicted sigma of each peak, have a standard deviation of 1 within
    12 %. Without the shot noise the prediction would be 2-7x low at these gains."""
    rng = np.random.default_rng(3)
    n = 60000
    mu = rng.uniform(-0.5, 0.5, n)
    y = amp * np.exp(-0.5 * ((np.arange(-1, 2)[None, :] - mu[:, None]) / width) ** 2)
    y = y + rng.normal(size=y.shape) * np.sqrt(noise ** 2 + gain * y)
    top = (y[:, 1] >= y[:, 0]) & (y[:, 1] >= y[:, 2])
    pos, a, w = refine_subframe(np.zeros(n, int), y[:, 0], y[:, 1], y[:, 2],
                                interpolator=interpolator)
    err = (pos - mu)[top]
    err = err - np.polyval(np.polyfit(mu[top], err, 9), mu[top])
    sig = position_sigma_frames(pos, a, w, noise_dn=noise, gain_dn_per_e=gain,
                                interpolator=interpolator)[top]
    assert np.std(err / sig) == pytest.approx(1.0, abs=0.12)
    dark = position_sigma_frames(pos, a, w, noise_dn=noise, gain_dn_per_e=0.0,
                                 interpolator=interpolator)[top]
    assert np.median(dark) < 0.6 * np.median(sig)  # the shot noise matters here


def test_position_sigma_keeps_the_shape_and_nan():
    pos = np.array([[10.2, np.nan], [3.0, 7.5]])
    s = position_sigma_frames(pos, np.full((2, 2), 50.0), np.full((2, 2), 0.7),
                              noise_dn=1.0, gain_dn_per_e=0.4)
    assert s.shape == (2, 2) and s.dtype == np.float32
    assert np.isnan(s[0, 1]) and np.isfinite(s[[0, 1, 1], [0, 0, 1]]).all()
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
