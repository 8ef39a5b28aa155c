"""Gray code decoding against analytic truth: synthetic captures whose every pixel's
projector column and row are known by construction."""

from __future__ import annotations

import cv2


import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from turbid3d_cli.cli.main import cli
from turbid3d_cli.core.graycode import (INCONSISTENT, LOW_CONTRAST, OUT_OF_RANGE, SHADOW,
                                        VALID, DecodeParams, decode_graycode)
from turbid3d_cli.core.patterns import graycode_sequence, pattern_image
from turbid3d_cli.io.capture import write_capture
from turbid3d_cli.io.hdf5 import read_artifact
from turbid3d_cli.io.stacks import write_stack


def render(seq, u, v, *, albedo=0.8, full=4000, black=20, noise=0.0, glob=0.0, seed=0,
           blur_edges=False):
    """Camera frames of a scene where camera pixel (r, c) sees projector pixel
    (u[r, c], v[r, c]) (floats): irradiance = albedo x pattern, plus a uniform global
    term `glob` x (fraction of the projector that is lit) and Gaussian noise."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(len(seq)):
        pat = pattern_image(seq, i, bits=8).astype(np.float64) / 255.0
        if blur_edges:
            # A camera pixel covering [u - 0.5, u + 0.5]: area-weighted pattern value.
            lo = pat[np.clip(np.floor(v).astype(int), 0, seq.projector_height - 1),
                     np.clip(np.floor(u).astype(int), 0, seq.projector_width - 1)]
            hi = pat[np.clip(np.floor(v).astype(int), 0, seq.projector_height - 1),
                     np.clip(np.floor(u).astype(int) + 1, 0, seq.projector_width - 1)]
            w = u - np.floor(u)
            val = (1 - w) * lo + w * hi
        else:
            val = pat[np.clip(np.round(v).astype(int), 0, seq.projector_height - 1),
                      np.clip(np.round(u).astype(int), 0, seq.projector_width - 1)]
        img = black + full * albedo * val + full * glob * pat.mean()
        img = img + rng.normal(0, noise, img.shape) if noise else img
        frames.append(np.clip(np.round(img), 0, 65535).astype(np.uint16))
    return frames


def grid(seq, h=60, w=90, scale=1.0):
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return (u * scale) % seq.projector_width, (v * scale) % seq.projector_height


@pytest.mark.parametrize("size", [(100, 60), (128, 64), (1000, 700)])
def test_any_projector_size_decodes_exactly(size):
    seq = graycode_sequence(*size)
    u, v = grid(seq, scale=size[0] / 90)
    frames = render(seq, np.round(u), np.round(v), noise=10)
    m = decode_graycode(lambda i: frames[i], seq, DecodeParams.for_bit_depth(12))
    assert m.valid.all()
    assert np.array_equal(m.col, np.round(u).astype(int))
    assert np.array_equal(m.row, np.round(v).astype(int))


def test_8bit_images_decode():
    seq = graycode_sequence(64, 32)
    u, v = grid(seq, 30, 64)
    frames = [np.clip(f // 16, 0, 255).astype(np.uint8) for f in render(seq, u, v)]
    m = decode_graycode(lambda i: frames[i], seq, DecodeParams.for_bit_depth(8))
    assert m.valid.all() and np.array_equal(m.col, u.astype(int))


def test_columns_only_sequence():
    seq = graycode_sequence(200, 100, rows=False)
    u, v = grid(seq, 40, 80, scale=2.5)
    frames = render(seq, np.round(u), v)
    m = decode_graycode(lambda i: frames[i], seq)
    assert np.array_equal(m.col[m.valid], np.round(u).astype(int)[m.valid])
    assert m.valid.mean() == 1.0 and (m.row == -1).all()


def test_stripe_edge_pixels_are_within_one_projector_pixel():
    # Camera pixels straddling projector-pixel edges at every sub-pixel offset.
    seq = graycode_sequence(64, 64)
    v, u = np.mgrid[0:8, 0:400].astype(np.float64)
    u = 2 + u * 0.15
    v = v * 7 + 1
    frames = render(seq, u, v, noise=15, blur_edges=True)
    m = decode_graycode(lambda i: frames[i], seq, DecodeParams.for_bit_depth(12))
    assert m.valid.mean() > 0.99
    assert np.abs(m.col - u)[m.valid].max() <= 1.0
    # Away from the edges the decoded pixel is the one containing the pixel centre.
    # (projector pixel k covers [k - 0.5, k + 0.5], as OpenCV's pixel centres)
    centre = np.abs(u - np.round(u)) < 0.3
    assert np.array_equal(m.col[centre & m.valid], np.round(u[centre & m.valid]).astype(int))


def test_reasons_shadow_low_contrast_inconsistent_out_of_range():
    seq = graycode_sequence(100, 50)  # 7 column bits: codes 100..127 are not projected
    u, v = grid(seq, 40, 100, scale=1.0)
    u, v = np.round(u), np.round(v)
    frames = [f.astype(np.float64) for f in render(seq, u, v)]
    # rows 0-4: shadow (no projector light at all)
    for f in frames:
        f[0:5] = 20
    # rows 5-9: one coarse bit (not at an edge) with almost no contrast
    frames[2][5:10] = frames[3][5:10] = 0.5 * (frames[-2][5:10] + frames[-1][5:10])
    # rows 10-14: the unlit frame of a coarse bit lifted above mid-grey (stray light)
    for k in (0, 1):
        p, i = frames[2 * k], frames[2 * k + 1]
        lit = p > i
        off = np.where(lit, i, p)
        lifted = off + 0.6 * (frames[-2] - frames[-1])
        frames[2 * k][10:15] = np.where(lit, p, lifted)[10:15]
        frames[2 * k + 1][10:15] = np.where(lit, lifted, i)[10:15]
    # rows 15-19: a code of column 120 (outside the 100-column projector)
    code = 120 ^ (120 >> 1)
    for k in range(seq.column_bits):
        b = (code >> (seq.column_bits - 1 - k)) & 1
        frames[2 * k][15:20] = frames[-2][15:20] if b else frames[-1][15:20]
        frames[2 * k + 1][15:20] = frames[-1][15:20] if b else frames[-2][15:20]
    frames = [np.clip(f, 0, 65535).astype(np.uint16) for f in frames]
    m = decode_graycode(lambda i: frames[i], seq, DecodeParams.for_bit_depth(12))
    assert (m.reason[0:5] == SHADOW).all()
    # ... unless the pixel sits at that bit's stripe edge, where either reading is an
    # adjacent column (the Gray code property): then it stays valid.
    from turbid3d_cli.core.patterns import gray_code, gray_to_binary
    c = u[5:10].astype(int)
    flipped = gray_to_binary(gray_code(c) ^ (1 << (seq.column_bits - 2)))
    at_edge = np.abs(flipped - c) == 1
    assert at_edge.any() and not at_edge.all()
    assert (m.reason[5:10][~at_edge] == LOW_CONTRAST).all()
    assert (m.reason[5:10][at_edge] == VALID).all()
    assert (m.reason[10:15] == INCONSISTENT).all()
    assert (m.reason[15:20] == OUT_OF_RANGE).all()
    assert (m.reason[20:] == VALID).all()
    assert np.array_equal(m.col[20:], u[20:].astype(int))
    assert (m.col[~m.valid] == -1).all()


def test_uniform_global_light_is_tolerated_but_pattern_dependent_light_is_not():
    seq = graycode_sequence(64, 64)
    u, v = grid(seq, 32, 64)
    # Uniform global light (half the projector lit in every pattern frame): bits still
    # compare correctly, and every pixel is valid and exact.
    frames = render(seq, u, v, albedo=0.3, glob=0.4, noise=5)
    m = decode_graycode(lambda i: frames[i], seq, DecodeParams.for_bit_depth(12))
    assert m.valid.all() and np.array_equal(m.col, u.astype(int))
    mr = decode_graycode(lambda i: frames[i], seq,
                         DecodeParams.for_bit_depth(12, robust=True))
    assert mr.valid.mean() > 0.99 and np.array_equal(mr.col[mr.valid], u.astype(int)[mr.valid])


def test_robust_mode_rejects_bits_swamped_by_global_light():
    seq = graycode_sequence(64, 64)
    u, v = grid(seq, 32, 64)
    frames = [f.astype(np.float64) for f in render(seq, u, v, albedo=0.05, noise=3)]
    # Strong global light that follows the inverse of the MSB: flips it in half the image.
    for k in (0,):
        frames[2 * k + 1] = frames[2 * k + 1] + 600
    frames[-2] = frames[-2] + 300
    frames = [np.clip(f, 0, 65535).astype(np.uint16) for f in frames]
    m = decode_graycode(lambda i: frames[i], seq,
                        DecodeParams.for_bit_depth(12, robust=True, consistency=True))
    wrong = m.valid & (m.col != u.astype(int))
    assert wrong.sum() == 0
    assert (~m.valid).sum() > 0


def test_outlier_check_flags_an_isolated_wrong_value():
    seq = graycode_sequence(64, 64)
    u, v = grid(seq, 20, 30)
    frames = [f.copy() for f in render(seq, u, v)]
    # pixel (10, 10) shows the code of column 40 instead of 10
    code = 40 ^ (40 >> 1)
    for k in range(seq.column_bits):
        b = (code >> (seq.column_bits - 1 - k)) & 1
        frames[2 * k][10, 10] = frames[-2][10, 10] if b else frames[-1][10, 10]
        frames[2 * k + 1][10, 10] = frames[-1][10, 10] if b else frames[-2][10, 10]
    plain = decode_graycode(lambda i: frames[i], seq)
    assert plain.valid[10, 10] and plain.col[10, 10] == 40
    m = decode_graycode(lambda i: frames[i], seq, DecodeParams(outlier_px=2.0))
    assert not m.valid[10, 10] and m.reason[10, 10] == 5
    assert m.valid.sum() == m.valid.size - 1


# --------------------------------------------------------------------------- CLI


def _write_plain_folder(folder, frames, ext="png"):
    import cv2

    folder.mkdir(parents=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"img_{i:03d}.{ext}"), f)


def test_cli_plain_folder_with_projector_option(tmp_path):
    seq = graycode_sequence(100, 60)
    u, v = grid(seq, 40, 80, scale=1.2)
    frames = render(seq, np.round(u), np.round(v))
    _write_plain_folder(tmp_path / "shots", frames)
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["-q", "decode-graycode", str(tmp_path / "shots"), "-o",
                                   str(out), "--projector", "100x60", "--bit-depth", "12"])
    assert res.exit_code == 0, res.output
    assert "100.0% of pixels decoded" in res.output
    with read_artifact(out / "decoded.h5", "decoded") as art:
        assert np.array_equal(art["cam1/col"], np.round(u).astype(int))
        assert art["cam1/col"].shape == (40, 80)
        assert list(art.attrs["projector"]) == [100, 60]
        assert art.dataset("cam1/col").attrs["units"] == "projector px"
    for name in ("cam1_col.png", "cam1_row.png", "cam1_reason.png"):
        assert (out / "previews" / name).is_file()


def test_cli_capture_folder_two_cameras_tiff(tmp_path):
    seq = graycode_sequence(64, 48)
    u, v = grid(seq, 30, 40)
    cap = tmp_path / "cap"
    for k, cam in enumerate(("cam1", "cam2")):
        frames = render(seq, (u + 5 * k) % 64, v, seed=k)
        write_stack(cap / f"{cam}.tif", frames, count=len(seq), height=30, width=40,
                    bit_depth=12)
    write_capture(cap, seq, {"cam1": "cam1.tif", "cam2": "cam2.tif"},
                  {"cam1": 12, "cam2": 12})
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["-q", "decode-graycode", str(cap), "-o", str(out)])
    assert res.exit_code == 0, res.output
    with read_artifact(out / "decoded.h5", "decoded") as art:
        assert np.array_equal(art["cam2/col"], ((u + 5) % 64).astype(int))
        assert art.provenance["stage"] == "decode-graycode"


def test_cli_wrong_frame_count_is_one_clear_line(tmp_path):
    seq = graycode_sequence(100, 60)
    u, v = grid(seq, 10, 10)
    frames = render(seq, u, v)[:-3]
    _write_plain_folder(tmp_path / "shots", frames)
    res = CliRunner().invoke(cli, ["decode-graycode", str(tmp_path / "shots"), "-o",
                                   str(tmp_path / "o"), "--projector", "100x60"])
    assert res.exit_code == 2
    assert "turbid3d: error:" in res.output and "Traceback" not in res.output
    assert "25 images" in res.output and "has 28" in res.output


def test_cli_plain_folder_needs_projector(tmp_path):
    seq = graycode_sequence(16, 16)
    _write_plain_folder(tmp_path / "shots", render(seq, *grid(seq, 8, 8)))
    res = CliRunner().invoke(cli, ["decode-graycode", str(tmp_path / "shots"), "-o",
                                   str(tmp_path / "o")])
    assert res.exit_code == 2 and "--projector" in res.output


def test_cli_capture_yaml_frame_count_checked(tmp_path):
    seq = graycode_sequence(64, 48)
    u, v = grid(seq, 10, 12)
    frames = render(seq, u, v)[:-1]
    cap = tmp_path / "cap"
    write_stack(cap / "cam1.tif", frames, count=len(frames), height=10, width=12)
    write_capture(cap, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    res = CliRunner().invoke(cli, ["decode-graycode", str(cap), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "frames" in res.output
    # and the capture.yaml itself stays readable YAML
    assert yaml.safe_load((cap / "capture.yaml").read_text())["kind"] == "turbid3d-capture"


def test_a_capture_without_bit_depth_decodes_at_its_pixel_types_depth(tmp_path):
    """capture.yaml without cameras.cam1.bit_depth: the decoder's thresholds are those of
    the stack's pixel type (16 bits for uint16, as for a plain folder) or of --bit-depth,
    and the omission is warned about unless --bit-depth says it."""
    seq = graycode_sequence(64, 48)
    u, v = grid(seq, 10, 12)
    cap = tmp_path / "cap"
    write_stack(cap / "cam1.tif", render(seq, u, v), count=len(seq), height=10, width=12)
    write_capture(cap, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    data = yaml.safe_load((cap / "capture.yaml").read_text())
    del data["cameras"]["cam1"]["bit_depth"]
    (cap / "capture.yaml").write_text(yaml.safe_dump(data))
    for extra, bits, warned in (([], 16, True), (["--bit-depth", "12"], 12, False)):
        out = tmp_path / f"o{bits}"
        res = CliRunner().invoke(cli, ["decode-graycode", str(cap), "-o", str(out)] + extra)
        assert res.exit_code == 0, res.output
        assert ("no bit depth is given for cam1" in res.output) == warned
        attrs = read_artifact(out / "decoded.h5", "decoded").attrs
        assert attrs["bit_depth"] == {"cam1": bits}
        shadow = read_artifact(out / "decoded.h5", "decoded").provenance["parameters"][
            "decode"]["cam1"]["shadow_dn"]
        assert shadow == 4.0 * (1 << (bits - 8))


def test_decoding_one_camera_needs_only_its_stack_and_bit_depth_options_must_agree(tmp_path):
    """--camera cam1 of a capture whose cam2 stack is missing and whose capture.yaml
    gives no bit depths: cam1 alone is looked at (and warned about). --bit-depth that
    contradicts capture.yaml's is refused in one line."""
    seq = graycode_sequence(64, 48)
    u, v = grid(seq, 10, 12)
    cap = tmp_path / "cap"
    write_stack(cap / "cam1.tif", render(seq, u, v), count=len(seq), height=10, width=12)
    write_capture(cap, seq, {"cam1": "cam1.tif", "cam2": "cam2.tif"}, {"cam1": 12, "cam2": 12})
    data = yaml.safe_load((cap / "capture.yaml").read_text())
    for cam in ("cam1", "cam2"):
        del data["cameras"][cam]["bit_depth"]
    (cap / "capture.yaml").write_text(yaml.safe_dump(data))
    res = CliRunner().invoke(cli, ["decode-graycode", str(cap), "--camera", "cam1", "-o",
                                   str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "no bit depth is given for cam1" in res.output and "cam2" not in res.output
    data["cameras"]["cam1"]["bit_depth"] = 12
    (cap / "capture.yaml").write_text(yaml.safe_dump(data))
    res = CliRunner().invoke(cli, ["decode-graycode", str(cap), "--camera", "cam1",
                                   "--bit-depth", "8", "-o", str(tmp_path / "o2")])
    assert res.exit_code == 2
    assert "--bit-depth 8 disagrees with capture.yaml's 12 for cam1" in res.output


def test_plain_folders_take_the_rigs_bit_depth_and_the_option_checks_only_decoded_cameras(
        tmp_path):
    """A plain folder says no bit depth: with a rig (calibrate --rig) its 12 bits are
    used, not the 16 of the pixel type, and without one the warning comes once however
    many poses. --bit-depth is checked against the cameras decoded only."""
    import io

    from turbid3d_cli.errors import InputError
    from turbid3d_cli.stages.common import Reporter, resolve_bit_depth
    from turbid3d_cli.stages.decode_graycode import bit_depth_option, open_capture

    seq = graycode_sequence(64, 48)
    u, v = grid(seq, 10, 12)
    poses = []
    for k in range(2):
        folder = tmp_path / f"pose{k}"
        folder.mkdir()
        for i, f in enumerate(render(seq, u, v)):
            assert cv2.imwrite(str(folder / f"f{i:03d}.png"), f)
        poses.append(open_capture(folder, projector=(64, 48)))
    assert poses[0].bit_depth == {"cam1": None}
    _, bits, source = resolve_bit_depth(poses[0], 12, ["cam1"])
    assert bits == {"cam1": 12} and source == {"cam1": "rig sensor.bit_depth"}
    rep = Reporter(quiet=True, stream=io.StringIO())
    for cap in poses:
        _, bits, _ = resolve_bit_depth(cap, None, ["cam1"], rep.warnings_only())
        assert bits == {"cam1": 16}
    assert len(rep.stream.getvalue().splitlines()) == 1
    cap = tmp_path / "cap"
    write_stack(cap / "cam2.tif", render(seq, u, v), count=len(seq), height=10, width=12)
    write_capture(cap, seq, {"cam1": "cam1.tif", "cam2": "cam2.tif"}, {"cam1": 16, "cam2": 16})
    data = yaml.safe_load((cap / "capture.yaml").read_text())
    del data["cameras"]["cam2"]["bit_depth"]
    (cap / "capture.yaml").write_text(yaml.safe_dump(data))
    both = open_capture(cap)
    assert bit_depth_option(both, 12, ["cam2"]).bit_depth == {"cam1": 16, "cam2": 12}
    with pytest.raises(InputError, match="--bit-depth 12 disagrees with capture.yaml's 16"):
        bit_depth_option(both, 12, ["cam1", "cam2"])


def test_decoding_one_camera_again_removes_the_others_previews(tmp_path):
    """decode-graycode of both cameras, then of cam1 alone into the same folder: the
    decoded.h5 holds cam1 only, and so do the previews (cam2's would look current)."""
    seq = graycode_sequence(64, 48)
    u, v = grid(seq, 10, 12)
    cap = tmp_path / "cap"
    for k, cam in enumerate(("cam1", "cam2")):
        write_stack(cap / f"{cam}.tif", render(seq, (u + 5 * k) % 64, v, seed=k),
                    count=len(seq), height=10, width=12, bit_depth=12)
    write_capture(cap, seq, {"cam1": "cam1.tif", "cam2": "cam2.tif"}, {"cam1": 12, "cam2": 12})
    out = tmp_path / "o"
    assert CliRunner().invoke(cli, ["decode-graycode", str(cap), "-o", str(out)]).exit_code == 0
    assert {p.name.split("_")[0] for p in (out / "previews").iterdir()} == {"cam1", "cam2"}
    (out / "previews" / "mine.png").write_bytes(b"not a preview of ours")
    res = CliRunner().invoke(cli, ["decode-graycode", str(cap), "--camera", "cam1", "-o",
                                   str(out)])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (out / "previews").iterdir()) == [
        "cam1_col.png", "cam1_reason.png", "cam1_row.png", "mine.png"]
    assert read_artifact(out / "decoded.h5", "decoded").attrs["cameras"] == ["cam1"]


def test_a_mapped_stack_above_its_bit_depth_is_refused_when_decoded(tmp_path):
    """An uncompressed TIFF (memory-mapped) of 12-bit data in the high bits of 16,
    declared 12: decoding reads whole frames, so it refuses them in one line."""
    seq = graycode_sequence(64, 48)
    u, v = grid(seq, 10, 12)
    cap = tmp_path / "cap"
    frames = [f << 4 for f in render(seq, u, v)]
    write_stack(cap / "cam1.tif", frames, count=len(seq), height=10, width=12)
    write_capture(cap, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    res = CliRunner().invoke(cli, ["decode-graycode", str(cap), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "above the capture's bit depth (at most 4095)" in res.output
