"""The spatiotemporal high-pass filter on synthetic cubes with analytic content."""

import numpy as np
import pytest

from turbid3d_cli.core.highpass import (HighPassDesign, design_highpass, highpass_reference,
                                        line_sigma_cols, peak_sigma_frames)
from turbid3d_cli.core.peaks import scan_cube

T = np.arange(120, dtype=np.float64)[:, None, None]


def _gauss(t0, sigma, amp):
    return amp * np.exp(-0.5 * ((T - t0) / sigma) ** 2)


def test_design_follows_the_line_and_the_optics():
    d = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    # sigma_t^2 = 1/12 + 0.25 + 0.64/12 -> 0.622 frames -> guard ceil(1.87) = 2
    assert d.sigma_frames == pytest.approx(np.sqrt(1 / 12 + 0.25 + 0.64 / 12))
    assert (d.guard, d.half_window) == (2, 10)
    # a coarser step shortens the peak in frames; a wider line lengthens it
    assert design_highpass(width_px=1, step_px=2, blur_px=0.5, footprint_px=0.8).guard == 1
    assert design_highpass(width_px=4, step_px=1, blur_px=0.5, footprint_px=0.8).guard == 4
    assert line_sigma_cols(width_px=1, blur_px=0.5, footprint_px=0.8) == pytest.approx(
        np.sqrt((1 / 12 + 0.25) / 0.64 + 1 / 12))
    assert peak_sigma_frames(width_px=1, step_px=1, blur_px=0, footprint_px=0) == \
        pytest.approx(np.sqrt(1 / 12))
    with pytest.raises(ValueError):
        HighPassDesign(guard=3, half_window=3)


def test_linear_envelope_is_removed_exactly():
    d = HighPassDesign(guard=2, half_window=10)
    cube = np.broadcast_to(500 + 3.0 * T, (120, 4, 6))
    y = highpass_reference(cube, d)
    np.testing.assert_allclose(y[10:-10], 0, atol=1e-9)


def test_sharp_peak_is_kept_and_broad_hump_removed():
    """Temporal ring alone: > 97 % of a sharp peak kept, a broad hump reduced to its
    curvature residual f'' (W^2 + W g + g^2) / 6."""
    d = HighPassDesign(guard=2, half_window=10)
    hump = _gauss(60, 25, 400)  # backscatter-like
    peak = _gauss(47.3, 0.7, 100)
    y_peak = highpass_reference(np.broadcast_to(hump + peak, (120, 1, 1)), d)[:, 0, 0]
    y_hump = highpass_reference(np.broadcast_to(hump, (120, 1, 1)), d)[:, 0, 0]
    assert y_peak[47] - y_hump[47] == pytest.approx(peak[47, 0, 0], rel=0.03)
    curvature = 400 / 25 ** 2
    assert np.abs(y_hump[10:-10]).max() < 1.3 * curvature * (100 + 20 + 4) / 6


def _row_cube(envelope, peak_amp=80.0):
    """A hump smooth along the row (backscatter) and one line pixel per row."""
    cube = np.broadcast_to(envelope, (120, 2, 60)).copy()
    cube[:, :, 30] += _gauss(50.2, 0.7, peak_amp)[:, :, 0]
    return cube


def test_spatiotemporal_filter_leaves_no_positive_residual_of_a_strong_hump():
    """What the temporal ring leaves of a strong hump (its curvature) is smooth along the
    row: the row ring removes every positive part of it, so it cannot raise peaks."""
    d = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    cube = _row_cube(_gauss(60, 25, 2000), 0.0)
    u = highpass_reference(cube, HighPassDesign(guard=d.guard, half_window=d.half_window))
    assert u[10:-10].max() > 10  # temporal alone leaves a positive residual
    y = highpass_reference(cube, d)
    assert y[10:-10, :, 15:45].max() < 0.5


def test_row_ring_removes_glow_and_never_creates_peaks():
    """A halo lighting a whole row in one frame is removed; a bright line leaves no
    positive side lobes beside it (the positive-part rule)."""
    d = HighPassDesign(guard=2, half_window=10, cols_guard=3, cols_half=11)
    cube = np.zeros((120, 3, 80))
    cube += _gauss(40, 0.7, 50)  # frame-40 glow everywhere in the row
    cube[:, :, 30] += _gauss(70, 0.7, 3000)[:, :, 0]  # one bright line pixel
    y = highpass_reference(cube, d)
    assert np.abs(y[40, 1, 20:60]).max() < 0.05 * 50
    assert y[70, 1, 30] == pytest.approx(3000, rel=0.02)
    beside = np.delete(y[:, 1, :], 30, axis=1)
    assert beside.max() < 0.05 * 50
    d0 = HighPassDesign(guard=2, half_window=10)
    assert highpass_reference(cube, d0)[40, 1, 20:60].min() > 0.9 * 50  # temporal only


@pytest.mark.parametrize("batch", [1, 7, 64, 500])
def test_streaming_kernel_equals_the_reference(batch):
    rng = np.random.default_rng(1)
    cube = (200 + _gauss(60, 20, 300) + rng.normal(0, 20, (120, 9, 40))).astype(np.uint16)
    d = HighPassDesign(guard=2, half_window=10, cols_guard=3, cols_half=11)
    pk = scan_cube(cube, d, peaks=4, threshold=1.0, batch=batch)
    y = highpass_reference(cube, d)
    f = pk.frame
    k, m, n = np.indices(f.shape)
    ok = f >= 0
    assert ok.sum() > 1000
    for j, off in enumerate((-1, 0, 1)):
        np.testing.assert_allclose(pk.samples[..., j][ok], y[(f + off)[ok], m[ok], n[ok]],
                                   atol=1e-3)


def test_filter_gain_does_not_depend_on_the_envelope_level():
    """The retained peak is the same on a weak and on a strong (turbid) envelope."""
    d = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    got = []
    for level in (0.0, 200.0, 2000.0):
        y = highpass_reference(_row_cube(300 + _gauss(55, 30, level)), d)
        got.append(y[50, 0, 30])
    assert np.ptp(got) < 0.02 * 80
    assert got[0] > 0.9 * 80
