"""The compiled per-frame kernels agree with the plain numpy formulas they replace."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import DEFAULT_SCENE, write_rig
from turbid3d_cli.config import load_rig, load_scene
from turbid3d_cli.core.mathutil import box_blur_profile
from turbid3d_cli.core.render import (FrameRenderer, camera_view, projector_view,
                                      sheet_backscatter, water_kernels)
from turbid3d_cli.core.scene import build_primitive
from turbid3d_cli.core.water import iop_from_ntu
from turbid3d_cli.stages.simulate import _Rig


@pytest.fixture(scope="module")
def renderer(tmp_path_factory):
    rig = load_rig(write_rig(tmp_path_factory.mktemp("k") / "rig.yaml", scale=0.5))
    scene = load_scene(DEFAULT_SCENE)
    r = _Rig(rig)
    objects = [build_primitive(o) for o in scene.objects]
    pv = projector_view(r.calibration["projector"], r.T_rig["projector"], objects, 0.5)
    view = camera_view(r.calibration["cam2"], r.T_rig["cam2"], objects, pv, supersample=1)
    iop = iop_from_ntu(3.3, scene.water)
    wk = water_kernels(iop, view, pv)
    return FrameRenderer(view, pv, wk, None), view, pv, iop


@pytest.mark.parametrize("column", [3.0, 40.0, 64.5, 110.25])
def test_sheet_kernel_matches_numpy(renderer, column):
    fr, view, pv, iop = renderer
    ref = sheet_backscatter(view, pv, iop, column, 1.0)
    got = fr._sheet(column, 1.0)
    assert (ref > 0).sum() > 100
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-6 * ref.max())


@pytest.mark.parametrize("columns", [(20.0,), (64.3,), (30.0, 90.0)])
def test_line_kernel_matches_numpy(renderer, columns):
    fr, view, pv, iop = renderer
    bal, sca = fr._illumination_line(columns, 1.0)
    ref = np.zeros_like(bal)
    for c in columns:
        ref += np.where(view.lit, box_blur_profile(view.u_s - c, 1.0, pv.blur_px), 0)
    assert ref.max() > 0.5
    np.testing.assert_allclose(bal, ref, atol=1e-5)
    assert np.all(sca[view.lit] > 0) and np.all(sca[~view.lit] == 0)


def test_line_scatter_conserves_energy(renderer):
    """Summed over every line position, a pixel receives the whole scattered weight of its
    projector path, exp(-G r) - exp(-c r) (up to the tails beyond the projector's field)."""
    from turbid3d_cli.core.kernels import scattered_weight

    fr, view, pv, iop = renderer
    total = np.zeros(view.u_s.shape)
    W = pv.device.width
    for c in range(-W // 2, W + W // 2):
        total += fr._illumination_line((float(c),), 1.0)[1]
    centre = view.lit & (np.abs(view.u_s - W / 2) < W / 8)
    expect = scattered_weight(iop, view.r_p_mm[centre] * 1e-3)
    ratio = total[centre] / expect
    assert centre.sum() > 50
    assert np.all(np.abs(ratio - 1) < 0.05), (ratio.min(), ratio.max())


@pytest.fixture(scope="module")
def open_water(tmp_path_factory):
    from turbid3d_cli.core.render import backscatter_geometry

    rig = load_rig(write_rig(tmp_path_factory.mktemp("w") / "rig.yaml", scale=0.5))
    scene = load_scene(DEFAULT_SCENE)
    r = _Rig(rig)
    pv = projector_view(r.calibration["projector"], r.T_rig["projector"], [], 0.5)
    view = camera_view(r.calibration["cam1"], r.T_rig["cam1"], [], pv, supersample=1)
    iop = iop_from_ntu(3.3, scene.water)
    wk = water_kernels(iop, view, pv)
    return FrameRenderer(view, pv, wk, backscatter_geometry(view, pv, wk)), rig


def test_line_backscatter_is_a_smooth_hump(open_water):
    """No spikes in time from the quadrature samples: the backscatter trace of open water
    departs from its own 5-frame running mean by a small fraction of the hump."""
    from turbid3d_cli.stages.sequences import line_sweep_for

    fr, rig = open_water
    seq = line_sweep_for(rig)
    back = np.stack([fr.render(seq, i).back for i in range(len(seq))])
    traces = back[:, ::7, ::7].reshape(len(seq), -1)
    traces = traces[:, traces.max(axis=0) > 0]
    k = np.ones(5) / 5
    smooth = np.stack([np.convolve(t, k, mode="same") for t in traces.T], axis=1)
    resid = np.abs(traces - smooth)[3:-3]
    assert np.median(resid.max(axis=0) / traces.max(axis=0)) < 0.05


def test_white_frame_backscatter_is_the_sum_of_all_lines(open_water):
    """Area-pattern and line backscatter are the same physics: a white frame's
    backscatter equals the sum over lines covering every projector column."""
    from turbid3d_cli.core.patterns import graycode_sequence, line_sweep_sequence

    fr, rig = open_water
    p = rig.projector
    lines = line_sweep_sequence(p.width, p.height)
    total = sum(fr.render(lines, i).back for i in range(len(lines)))
    gray = graycode_sequence(p.width, p.height)
    white = fr.render(gray, len(gray) - 2).back
    m = white > 0.2 * white.max()
    ratio = total[m] / white[m]
    assert m.sum() > 100
    assert 0.85 < np.median(ratio) < 1.15


def test_split_psf_path_keeps_the_scattered_energy(tmp_path):
    """Above 640 px the camera PSF is a full-resolution core plus a low-resolution tail:
    a point of light still spreads exactly the scattered weight exp(-G s) - exp(-c s),
    centred on itself."""
    from turbid3d_cli.core.kernels import scattered_weight

    rig = load_rig(write_rig(tmp_path / "rig.yaml", scale=2.2))  # 704 x 528
    scene = load_scene(DEFAULT_SCENE)
    r = _Rig(rig)
    objects = [build_primitive(o) for o in scene.objects if o.name == "backdrop"]
    pv = projector_view(r.calibration["projector"], r.T_rig["projector"], objects, 0.5)
    view = camera_view(r.calibration["cam1"], r.T_rig["cam1"], objects, pv, supersample=1)
    iop = iop_from_ntu(1.6, scene.water)
    wk = water_kernels(iop, view, pv)
    assert wk.tail_factor > 1
    fr = FrameRenderer(view, pv, wk, None)
    ys, xs = np.nonzero(view.surface)
    y, x = int(np.median(ys)), int(np.median(xs))
    img = np.zeros(view.u_s.shape, np.float32)
    img[y, x] = 1.0
    out = fr._camera_scatter(img)
    expect = scattered_weight(iop, view.s_mm[y, x] * 1e-3)
    assert out.sum() == pytest.approx(expect, rel=0.06)
    yy, xx = np.mgrid[0:out.shape[0], 0:out.shape[1]]
    near = (np.abs(yy - y) < 60) & (np.abs(xx - x) < 60)
    cy = (out * yy)[near].sum() / out[near].sum()
    cx = (out * xx)[near].sum() / out[near].sum()
    assert abs(cy - y) < 1.0 and abs(cx - x) < 1.0
