"""Projector sequences: Gray code (any size) and line sweeps, and `turbid3d patterns`."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from turbid3d_cli.cli.main import cli
from turbid3d_cli.core.patterns import (
    frame_profile_1d,
    graycode_sequence,
    gray_code,
    gray_to_binary,
    line_sweep_sequence,
    pattern_image,
)
from turbid3d_cli.models import Sequence

DEMO_RIG = Path(__file__).resolve().parents[1] / "configs" / "rig_demo.yaml"


def bits_needed(n: int) -> int:
    """ceil(log2(n)) with integer arithmetic (at least 1)."""
    return max(1, (n - 1).bit_length())


def reference_gray_to_binary(g):
    """Independent inverse Gray code: binary bit i = XOR of Gray bits i and above."""
    g = np.asarray(g, dtype=np.int64)
    b = g.copy()
    shifted = g >> 1
    while np.any(shifted):
        b ^= shifted
        shifted >>= 1
    return b


def decode_axis(images, nbits):
    """Minimal decoder: bit = pattern > inverse, MSB first, then Gray -> binary."""
    gray = np.zeros(images[0].shape, np.int64)
    for b in range(nbits):
        bit = images[2 * b] > images[2 * b + 1]
        gray = (gray << 1) | bit
    return reference_gray_to_binary(gray)


# --------------------------------------------------------------------------- Gray code


def test_gray_code_is_a_one_bit_step_bijection_and_inverts():
    n = np.arange(5000)
    g = gray_code(n)
    np.testing.assert_array_equal(gray_to_binary(g), n)
    np.testing.assert_array_equal(reference_gray_to_binary(g), n)
    assert len(np.unique(g)) == len(n)
    # Neighbouring positions differ in exactly one bit: the point of a Gray code.
    flips = np.array([bin(int(x)).count("1") for x in g[1:] ^ g[:-1]])
    assert np.all(flips == 1)
    # Known values of the reflected binary code.
    assert gray_code(np.arange(8)).tolist() == [0, 1, 3, 2, 6, 7, 5, 4]


@pytest.mark.parametrize("w, h", [(912, 1140), (1000, 700), (256, 200), (1024, 768),
                                  (1025, 3), (2, 1)])
def test_graycode_sequence_bits_for_any_size(w, h):
    seq = graycode_sequence(w, h)
    assert seq.column_bits == bits_needed(w)
    assert seq.row_bits == bits_needed(h)
    assert len(seq) == 2 * (bits_needed(w) + bits_needed(h)) + 2
    assert 2 ** seq.column_bits >= w and 2 ** (seq.column_bits - 1) < max(w, 2)


def test_graycode_columns_or_rows_only():
    assert graycode_sequence(912, 1140, rows=False).row_bits == 0
    assert len(graycode_sequence(912, 1140, rows=False)) == 2 * 10 + 2
    assert len(graycode_sequence(912, 1140, columns=False)) == 2 * 11 + 2


@pytest.mark.parametrize("w, h", [(912, 1140), (1000, 700), (37, 19)])
def test_generated_graycode_images_decode_to_every_column_and_row(w, h):
    seq = graycode_sequence(w, h)
    cb, rb = seq.column_bits, seq.row_bits
    images = [pattern_image(seq, i) for i in range(len(seq))]
    assert all(im.shape == (h, w) and im.dtype == np.uint8 for im in images)
    cols = decode_axis(images[:2 * cb], cb)
    rows = decode_axis(images[2 * cb:2 * cb + 2 * rb], rb)
    np.testing.assert_array_equal(cols, np.broadcast_to(np.arange(w)[None, :], (h, w)))
    np.testing.assert_array_equal(rows, np.broadcast_to(np.arange(h)[:, None], (h, w)))
    # Every pattern is binary and each inverse is the exact complement.
    for i in range(0, 2 * (cb + rb), 2):
        assert set(np.unique(images[i])) <= {0, 255}
        np.testing.assert_array_equal(images[i].astype(int) + images[i + 1], 255)
    assert np.all(images[-2] == 255) and np.all(images[-1] == 0)


def test_graycode_sequence_order():
    seq = graycode_sequence(256, 200)
    cb, rb = seq.column_bits, seq.row_bits
    expected = []
    for kind, nbits in (("gray_col", cb), ("gray_row", rb)):
        for b in range(nbits):
            expected += [(kind, b, False), (kind, b, True)]
    expected += [("white", -1, False), ("black", -1, False)]
    assert [(f.kind, f.bit, f.inverse) for f in seq.frames()] == expected
    with pytest.raises(IndexError):
        seq.frame(len(seq))
    # The first frame is the column MSB: for 256 columns it lights columns 128..255
    # (the Gray MSB equals the binary MSB); frame 1 is its inverse.
    x = np.arange(256)
    np.testing.assert_array_equal(pattern_image(seq, 0)[0], np.where(x >= 128, 255, 0))
    np.testing.assert_array_equal(pattern_image(seq, 1)[0], np.where(x >= 128, 0, 255))
    # The column LSB pattern is 0,1,1,0 repeating (Gray codes 0,1,3,2,...).
    np.testing.assert_array_equal(pattern_image(seq, 2 * (cb - 1))[0, :8] // 255,
                                  [0, 1, 1, 0, 0, 1, 1, 0])
    # The first row frame is the row MSB: 200 rows need 8 bits, MSB lights rows 128..199.
    y = np.arange(200)
    np.testing.assert_array_equal(pattern_image(seq, 2 * cb)[:, 0], np.where(y >= 128, 255, 0))


def test_pattern_image_bit_depths():
    seq = graycode_sequence(40, 30)
    white16 = pattern_image(seq, len(seq) - 2, bits=16)
    assert white16.dtype == np.uint16 and np.all(white16 == 65535)
    assert np.all(pattern_image(seq, len(seq) - 2, bits=8) == 255)
    p16 = pattern_image(seq, 0, bits=16)
    assert set(np.unique(p16)) == {0, 65535}


# --------------------------------------------------------------------------- line sweep


def test_line_sweep_frame_lights_exactly_its_column():
    seq = line_sweep_sequence(64, 8)
    assert len(seq) == 64
    for i in range(len(seq)):
        img = pattern_image(seq, i)
        assert img.shape == (8, 64)
        lit = np.flatnonzero(img[0])
        assert lit.tolist() == [i]
        assert img[0, i] == 255
        assert np.all(img == img[0])  # vertical line: every row the same


@pytest.mark.parametrize("start, step, width", [(0.0, 1.0, 3.0), (5.0, 2.0, 1.0),
                                                (10.0, 4.0, 5.0)])
def test_line_sweep_integer_positions_and_widths(start, step, width):
    seq = line_sweep_sequence(128, 4, width_px=width, step_px=step, start_px=start)
    assert len(seq) == int((127 - start) // step) + 1
    half = int(width // 2)
    for i in range(len(seq)):
        c = int(start + i * step)
        _, prof = frame_profile_1d(seq, i)
        expected = np.zeros(128)
        expected[max(0, c - half):c + half + 1] = 1.0
        np.testing.assert_allclose(prof, expected, atol=1e-12)


@pytest.mark.parametrize("width", [0.5, 1.0, 1.7, 3.0])
def test_line_sweep_fractional_positions_cover_by_area(width):
    seq = line_sweep_sequence(80, 4, width_px=width, step_px=0.37, start_px=10.2, stop_px=60.0)
    assert len(seq) == int(np.floor((60.0 - 10.2) / 0.37)) + 1
    cols = np.arange(80)
    sub = cols[:, None] - 0.5 + (np.arange(2000) + 0.5)[None, :] / 2000  # 2000 per pixel
    for i in range(len(seq)):
        centre = 10.2 + i * 0.37
        assert seq.frame(i).lines == pytest.approx((centre,))
        _, prof = frame_profile_1d(seq, i)
        assert prof.sum() == pytest.approx(width, abs=1e-9)  # area coverage sums to w
        # Independent truth: the lit fraction of each pixel [k - 1/2, k + 1/2], by
        # brute-force sampling of the line's box.
        inside = np.abs(sub - centre) <= width / 2
        np.testing.assert_allclose(prof, inside.mean(axis=1), atol=2e-3)
        if width == int(width):
            # An integer-width box sampled by area has its centroid at the line centre.
            assert (prof * cols).sum() / prof.sum() == pytest.approx(centre, abs=1e-9)
        assert prof.max() <= 1.0 and prof.min() >= 0.0
        # Nothing is lit farther than w/2 + 1/2 from the centre.
        assert np.all(prof[np.abs(cols - centre) >= width / 2 + 0.5] == 0)
    # The 16-bit image carries the same coverage up to quantisation.
    img = pattern_image(seq, 7, bits=16)
    assert img[0].sum() / 65535 == pytest.approx(width, abs=80 / 65535)


def test_line_sweep_stop_is_inclusive():
    seq = line_sweep_sequence(100, 4, start_px=10, stop_px=20, step_px=2)
    assert [seq.frame(i).lines[0] for i in range(len(seq))] == [10, 12, 14, 16, 18, 20]
    np.testing.assert_allclose(seq.frame_to_column([0, 2.5, 5]), [10, 15, 20])


def test_several_lines_per_frame_are_spacing_apart():
    seq = line_sweep_sequence(64, 4, lines_per_frame=3, spacing_px=16.0)
    for i in range(len(seq)):
        assert seq.frame(i).lines == (i, i + 16, i + 32)
        lit = np.flatnonzero(pattern_image(seq, i)[0])
        assert lit.tolist() == [c for c in (i, i + 16, i + 32) if c < 64]


def test_several_lines_per_frame_light_every_column_once():
    seq = line_sweep_sequence(256, 4, lines_per_frame=8, spacing_px=32.0)
    lit = sum(frame_profile_1d(seq, i)[1] for i in range(len(seq)))
    np.testing.assert_array_equal(lit, np.ones(256))


# --------------------------------------------------------------------------- the command


def test_patterns_command_writes_the_demo_sequences(tmp_path):
    out = tmp_path / "OUT"
    result = CliRunner().invoke(cli, ["-q", "patterns", str(DEMO_RIG), "-o", str(out)])
    assert result.exit_code == 0, result.output
    # The demo projector: 256 x 200 -> 8 + 8 Gray bits; a 1 px sweep over 256 columns.
    expected = {"graycode": 2 * (8 + 8) + 2, "line_sweep": 256}
    for name, n in expected.items():
        folder = out / name
        pngs = sorted(folder.glob("*.png"))
        assert [p.name for p in pngs] == [f"{i:04d}.png" for i in range(n)]
        desc = yaml.safe_load((folder / "sequence.yaml").read_text(encoding="utf-8"))
        seq = Sequence.from_dict(desc["sequence"])
        assert len(seq) == n == desc["sequence"]["frames"]
        assert (seq.projector_width, seq.projector_height) == (256, 200)
        assert desc["bit_depth"] == 8
        assert desc["provenance"]["stage"] == "patterns"
        assert f"{name}: {n} frames" in result.stdout
        for p in (pngs[0], pngs[-1]):
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            assert img.shape == (200, 256) and img.dtype == np.uint8
    # The PNGs on disk decode to every projector column and row.
    gray = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            for p in sorted((out / "graycode").glob("*.png"))]
    np.testing.assert_array_equal(decode_axis(gray[:16], 8)[0], np.arange(256))
    np.testing.assert_array_equal(decode_axis(gray[16:32], 8)[:, 0], np.arange(200))
    assert np.all(gray[32] == 255) and np.all(gray[33] == 0)
    # Line sweep PNG i lights column i.
    for i in (0, 100, 255):
        img = cv2.imread(str(out / "line_sweep" / f"{i:04d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.flatnonzero(img[0]).tolist() == [i]


def test_patterns_command_16_bit_and_one_sequence(tmp_path):
    out = tmp_path / "OUT"
    result = CliRunner().invoke(cli, ["-q", "patterns", str(DEMO_RIG), "-o", str(out),
                                      "--sequence", "graycode", "--bits", "16"])
    assert result.exit_code == 0, result.output
    assert not (out / "line_sweep").exists()
    white = cv2.imread(str(out / "graycode" / "0032.png"), cv2.IMREAD_UNCHANGED)
    assert white.dtype == np.uint16 and np.all(white == 65535)
    desc = yaml.safe_load((out / "graycode" / "sequence.yaml").read_text(encoding="utf-8"))
    assert desc["bit_depth"] == 16


def test_a_multi_line_sweep_over_one_spacing_is_cyclic():
    from turbid3d_cli.core.patterns import line_sweep_sequence

    seq = line_sweep_sequence(256, 200, lines_per_frame=8, spacing_px=32.0)
    assert len(seq) == 32 and seq.cyclic
    # the frame after the last lights what frame 0 lit, one line on
    nxt = [c + seq.step_px for c in seq.line_columns(len(seq) - 1)]
    assert nxt[:-1] == list(seq.line_columns(0)[1:])
    assert not line_sweep_sequence(256, 200).cyclic  # one line: the sweep has two ends
    assert not line_sweep_sequence(256, 200, lines_per_frame=8, spacing_px=31.5).cyclic


def test_localisable_columns_of_a_line_sweep():
    """A peak needs a sample on each side in time: not the sweep's first or last frame."""
    from turbid3d_cli.models import Sequence

    seq = Sequence("line_sweep", 256, 200, start_px=40.0, step_px=1.0, count=161)
    u = np.array([10.0, 40.0, 40.4, 40.6, 120.0, 199.4, 199.6, 200.0, np.nan])
    np.testing.assert_array_equal(seq.localisable(u),
                                  [False, False, False, True, True, True, False, False,
                                   False])
    # two lines 128 apart, 64 frames of step 1 from 0: [0.5, 62.5) and [128.5, 190.5)
    two = Sequence("line_sweep", 256, 200, start_px=0.0, step_px=1.0, count=64,
                   lines_per_frame=2, spacing_px=128.0)
    np.testing.assert_array_equal(two.localisable([0.2, 1.0, 62.0, 63.0, 129.0, 191.0]),
                                  [False, True, True, False, True, False])
    # cyclic (count x step = spacing): it wraps, so every covered column, 0 included
    cyc = Sequence("line_sweep", 256, 200, start_px=0.0, step_px=1.0, count=32,
                   lines_per_frame=8, spacing_px=32.0)
    assert cyc.cyclic
    assert cyc.localisable([0.0, 31.0, 32.0, 255.0]).all()
    assert not cyc.localisable([-0.6, 255.6]).any()
    gray = Sequence("graycode", 256, 200, column_bits=8, row_bits=8)
    assert not gray.localisable([10.0]).any()


@pytest.mark.parametrize("kw", [dict(), dict(step_px=0.37, start_px=10.2, stop_px=60.0),
                                dict(lines_per_frame=3, spacing_px=16.0),
                                dict(lines_per_frame=4, spacing_px=20.0, step_px=2.0)])
def test_a_reversed_sweep_lights_the_same_frames_in_the_opposite_order(kw):
    """`reverse`: frame i lights what frame count - 1 - i of the forward sweep lit, and
    the columns it can localise (`localisable`, cyclic or not) and its wrap-around are
    the same; peak position p maps to the column that count - 1 - p mapped to."""
    fwd = line_sweep_sequence(80, 4, **kw)
    rev = line_sweep_sequence(80, 4, reverse=True, **kw)
    n = len(fwd)
    assert len(rev) == n and rev.step_px < 0 and rev.cyclic == fwd.cyclic
    for i in range(n):
        assert rev.frame(i).lines == pytest.approx(fwd.frame(n - 1 - i).lines)
        a, b = (pattern_image(s, j).astype(int) for s, j in ((rev, i), (fwd, n - 1 - i)))
        assert np.abs(a - b).max() <= 1  # (a fractional centre one rounding apart)
    p = np.linspace(-0.5, n - 0.5, 97)
    np.testing.assert_allclose(rev.frame_to_column(p), fwd.frame_to_column(n - 1 - p))
    u = np.linspace(-3.0, 83.0, 3441) + 1e-3 * np.pi  # (not on a half-frame boundary,
    np.testing.assert_array_equal(rev.localisable(u), fwd.localisable(u))  # where the
    assert fwd.localisable(u).mean() > 0.5  # nearest frame is a tie either way)
    back = Sequence.from_dict(rev.to_dict())
    assert back == rev


def test_a_sweep_that_does_not_move_is_refused():
    seq = line_sweep_sequence(80, 4).to_dict()
    seq["step_px"] = 0.0
    with pytest.raises(ValueError, match="step_px is 0"):
        Sequence.from_dict(seq)


def test_the_rig_config_can_ask_for_a_sweep_from_right_to_left(tmp_path):
    from turbid3d_cli.config import load_rig
    from turbid3d_cli.stages.sequences import line_sweep_for

    rig = tmp_path / "rig.yaml"
    rig.write_text(DEMO_RIG.read_text().replace("reverse: false", "reverse: true"))
    fwd, rev = line_sweep_for(load_rig(DEMO_RIG)), line_sweep_for(load_rig(rig))
    assert fwd.step_px > 0 and rev.step_px == -fwd.step_px
    assert rev.frame(0).lines == fwd.frame(len(fwd) - 1).lines
