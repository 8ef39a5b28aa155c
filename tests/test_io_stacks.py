"""Image stacks: ImageJ TIFF round trips, folders of numbered images, atomic writes."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
import tifffile

from turbid3d_cli.errors import InputError
from turbid3d_cli.io.stacks import StackReader, write_stack

H, W, N = 9, 11, 7


def make_frames(dtype, seed=0, n=N, bit_depth=None):
    rng = np.random.default_rng(seed)
    if np.dtype(dtype).kind == "f":
        return rng.standard_normal((n, H, W)).astype(dtype) * 100
    top = (1 << bit_depth) - 1 if bit_depth else np.iinfo(dtype).max
    return rng.integers(0, top + 1, size=(n, H, W)).astype(dtype)


CASES = [
    pytest.param(np.uint8, None, id="uint8"),
    pytest.param(np.uint16, 12, id="uint16-12bit"),
    pytest.param(np.float32, None, id="float32"),
]


@pytest.mark.parametrize("dtype, bits", CASES)
def test_round_trip(tmp_path, dtype, bits):
    data = make_frames(dtype, bit_depth=bits)
    path = tmp_path / "cam1.tif"
    write_stack(path, list(data), count=N, height=H, width=W, dtype=dtype, bit_depth=bits)
    # An independent reader sees the same numbers.
    np.testing.assert_array_equal(tifffile.imread(path), data)
    with StackReader(path) as r:
        assert len(r) == N
        assert r.shape == (N, H, W)
        assert r.frame_shape == (H, W)
        assert r.dtype == np.dtype(dtype)
        for i in (0, 3, N - 1):
            f = r.frame(i)
            assert f.dtype == np.dtype(dtype)
            np.testing.assert_array_equal(f, data[i])
        np.testing.assert_array_equal(r.batch(2, 5), data[2:5])
        starts, parts = zip(*r.batches(size=3))
        assert starts == (0, 3, 6)
        assert [len(p) for p in parts] == [3, 3, 1]
        np.testing.assert_array_equal(np.concatenate(parts), data)
        np.testing.assert_array_equal(np.stack(list(r)), data)


def test_12_bit_values_survive_and_are_not_rescaled(tmp_path):
    data = np.zeros((3, H, W), np.uint16)
    data[0] = 4095
    data[1, 0, 0] = 1
    path = tmp_path / "s.tif"
    write_stack(path, data, count=3, height=H, width=W, dtype=np.uint16, bit_depth=12)
    with StackReader(path) as r:
        assert r.frame(0).max() == 4095 and r.frame(1)[0, 0] == 1 and r.frame(2).max() == 0


@pytest.mark.parametrize("dtype, bits", CASES)
def test_opens_as_imagej(tmp_path, dtype, bits):
    path = tmp_path / "stack.tif"
    write_stack(path, make_frames(dtype, bit_depth=bits), count=N, height=H, width=W,
                dtype=dtype, bit_depth=bits)
    with tifffile.TiffFile(path) as tf:
        assert tf.is_imagej
        meta = tf.imagej_metadata
        assert meta["images"] == N
        assert meta["frames"] == N  # axes TYX: one time point per projector frame
        assert len(tf.pages) == N
        assert tf.series[0].shape == (N, H, W)
        if bits:
            assert (meta["min"], meta["max"]) == (0, (1 << bits) - 1)


def test_streaming_generator_input(tmp_path):
    data = make_frames(np.uint16, bit_depth=12, n=40)
    produced = []

    def frames():
        for i, f in enumerate(data):
            produced.append(i)
            yield f.astype(np.float64)  # converted to the stack's dtype on the way

    path = tmp_path / "gen.tif"
    write_stack(path, frames(), count=40, height=H, width=W, dtype=np.uint16)
    assert produced == list(range(40))
    with StackReader(path) as r:
        assert r.dtype == np.uint16
        np.testing.assert_array_equal(r.batch(0, 40), data)


def test_single_frame_stack(tmp_path):
    path = tmp_path / "one.tif"
    data = make_frames(np.uint8, n=1)
    write_stack(path, data, count=1, height=H, width=W, dtype=np.uint8)
    with StackReader(path) as r:
        assert r.shape == (1, H, W)
        np.testing.assert_array_equal(r.frame(0), data[0])


def test_frame_index_out_of_range(tmp_path):
    path = tmp_path / "s.tif"
    write_stack(path, make_frames(np.uint8), count=N, height=H, width=W, dtype=np.uint8)
    with StackReader(path) as r:
        for i in (N, -1):
            with pytest.raises(IndexError):
                r.frame(i)


# --------------------------------------------------------------------------- folders


def write_numbered(folder, numbers, *, dtype=np.uint16, shape=(H, W), prefix="img_"):
    folder.mkdir(parents=True, exist_ok=True)
    for n in numbers:
        img = np.full(shape, n * 100 % 65536, dtype=dtype)  # (a clock's ms wrap: fine)
        assert cv2.imwrite(str(folder / f"{prefix}{n}.png"), img)


def test_folder_of_pngs_is_read_in_numeric_order(tmp_path):
    folder = tmp_path / "cam1"
    numbers = [10, 2, 1, 3, 20, 11]
    write_numbered(folder, numbers)
    (folder / "notes.txt").write_text("not an image")
    # Lexicographic order would be img_1, img_10, img_11, img_2, img_20, img_3.
    with StackReader(folder) as r:
        assert len(r) == len(numbers)
        assert r.shape == (len(numbers), H, W)
        assert r.dtype == np.uint16
        values = [int(f[0, 0]) for f in r]
        assert values == [100 * n for n in sorted(numbers)]
        np.testing.assert_array_equal(r.batch(1, 3)[:, 0, 0], [200, 300])
        assert [s for s, _ in r.batches(size=4)] == [0, 4]


def test_folder_uses_the_last_number_in_the_name(tmp_path):
    folder = tmp_path / "cam2"
    folder.mkdir()
    for n in (3, 1, 2):
        cv2.imwrite(str(folder / f"pose01_frame{n:03d}.png"), np.full((H, W), n, np.uint8))
    with StackReader(folder) as r:
        assert [int(f[0, 0]) for f in r] == [1, 2, 3]
        assert r.dtype == np.uint8


def test_folder_with_mismatched_sizes_is_an_input_error(tmp_path):
    folder = tmp_path / "cam1"
    write_numbered(folder, [1, 2])
    write_numbered(folder, [3], shape=(H + 1, W))
    with StackReader(folder) as r:
        r.frame(0)
        with pytest.raises(InputError) as ei:
            list(r)
    msg = str(ei.value)
    assert "img_3.png" in msg and "one size" in msg and f"{W} x {H + 1}" in msg


def test_folder_with_another_pixel_type_is_an_input_error(tmp_path):
    """An 8-bit image among 16-bit ones (a frame re-exported): refused, not promoted."""
    folder = tmp_path / "cam1"
    write_numbered(folder, [1, 2])
    assert cv2.imwrite(str(folder / "img_3.png"), np.full((H, W), 200, np.uint8))
    with StackReader(folder) as r:
        with pytest.raises(InputError) as ei:
            list(r)
    msg = str(ei.value)
    assert "img_3.png" in msg and "uint8" in msg and "uint16" in msg


def test_a_value_above_the_bit_depth_is_an_input_error(tmp_path):
    """A 12-bit camera's frame holds at most 4095: 5000 says the frame (or the declared
    bit depth) is wrong."""
    folder = tmp_path / "cam1"
    write_numbered(folder, [1, 2, 50])  # 5000 in the last
    with StackReader(folder, max_value=4095) as r:
        r.frame(1)
        with pytest.raises(InputError) as ei:
            r.frame(2)
    assert "img_50.png" in str(ei.value) and "5000" in str(ei.value)
    assert "bit_depth" in str(ei.value)
    with StackReader(folder) as r:  # no bit depth given: not checked
        assert int(r.frame(2).max()) == 5000


def test_folder_with_duplicate_numbers_is_an_input_error(tmp_path):
    folder = tmp_path / "cam1"
    write_numbered(folder, [1, 2])
    write_numbered(folder, [2], prefix="img_0")  # img_02.png: number 2 again, same name
    with pytest.raises(InputError, match="img_02.png and img_2.png carry the same numbers"):
        StackReader(folder)


def test_folder_frames_are_the_files_named_alike(tmp_path):
    """Acquisition software's names: the frame number is the one number that changes
    (Micro-Manager's time index, not its constant channel, position and z); numbered
    files named otherwise (a Windows copy, a preview) and hidden ones (macOS's ._ files
    on exFAT cards) are not frames, and `strays` names the numbered ones."""
    folder = tmp_path / "cam1"
    folder.mkdir()
    for t in (2, 0, 1, 10):
        cv2.imwrite(str(folder / f"img_channel000_position000_time{t:09d}_z000.tif"),
                    np.full((H, W), t + 1, np.uint16))
    cv2.imwrite(str(folder / "img_channel000_position000_time000000001_z000 - Copy.tif"),
                np.full((H, W), 99, np.uint16))
    cv2.imwrite(str(folder / "preview_1.png"), np.full((H, W), 98, np.uint16))
    (folder / "._img_channel000_position000_time000000003_z000.tif").write_bytes(b"\0" * 4096)
    with StackReader(folder) as r:
        assert [int(f[0, 0]) for f in r] == [1, 2, 3, 11]
        assert sorted(p.name for p in r.strays) == [
            "img_channel000_position000_time000000001_z000 - Copy.tif", "preview_1.png"]


def test_a_folder_with_two_cameras_frames_is_refused(tmp_path):
    folder = tmp_path / "both"
    write_numbered(folder, [1, 2, 3], prefix="left_")
    write_numbered(folder, [1, 2, 3], prefix="right_")
    with pytest.raises(InputError, match="two sets of numbered images of the same size"):
        StackReader(folder)


def test_folder_without_numbered_images_is_an_input_error(tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    (folder / "readme.txt").write_text("1 2 3")
    with pytest.raises(InputError, match="no numbered"):
        StackReader(folder)


def test_colour_images_are_refused(tmp_path):
    folder = tmp_path / "rgb"
    folder.mkdir()
    for n in (1, 2):
        cv2.imwrite(str(folder / f"{n}.png"), np.zeros((H, W, 3), np.uint8))
    with StackReader(folder) as r:
        with pytest.raises(InputError, match="colour"):
            r.frame(0)


def test_missing_and_unreadable_stacks(tmp_path):
    with pytest.raises(InputError, match="no such image stack"):
        StackReader(tmp_path / "missing.tif")
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"this is not a tiff at all")
    with pytest.raises(InputError, match="not a readable TIFF"):
        StackReader(junk)


# --------------------------------------------------------------------------- atomicity


def test_failing_generator_leaves_nothing_behind(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    path = out / "cam1.tif"

    def frames():
        for i in range(N):
            if i == 4:
                raise RuntimeError("camera unplugged")
            yield np.zeros((H, W), np.uint16)

    with pytest.raises(RuntimeError, match="camera unplugged"):
        write_stack(path, frames(), count=N, height=H, width=W)
    assert not path.exists()
    assert os.listdir(out) == []


def test_failed_write_keeps_the_previous_file(tmp_path):
    path = tmp_path / "cam1.tif"
    old = make_frames(np.uint16, bit_depth=12)
    write_stack(path, old, count=N, height=H, width=W)
    before = path.read_bytes()

    def frames():
        yield np.zeros((H, W), np.uint16)
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        write_stack(path, frames(), count=N, height=H, width=W)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["cam1.tif"]


@pytest.mark.parametrize("given", [N - 2, N + 2])
def test_wrong_frame_count_raises_and_leaves_nothing(tmp_path, given):
    path = tmp_path / "cam1.tif"
    with pytest.raises(ValueError, match=f"got {given} frames, expected {N}"):
        write_stack(path, make_frames(np.uint16, n=given), count=N, height=H, width=W)
    assert os.listdir(tmp_path) == []


def test_wrong_frame_shape_raises_and_leaves_nothing(tmp_path):
    path = tmp_path / "cam1.tif"
    frames = list(make_frames(np.uint16))
    frames[2] = np.zeros((W, H), np.uint16)
    with pytest.raises(ValueError, match="frame 2 has shape"):
        write_stack(path, frames, count=N, height=H, width=W)
    assert os.listdir(tmp_path) == []


def test_a_big_endian_tiff_reads_as_native_frames(tmp_path):
    """ImageJ and Fiji write big-endian TIFFs; the compiled stages need native pixels, so
    such a stack is decoded page by page rather than mapped, with the same values."""
    frames = make_frames(np.uint16, seed=5, bit_depth=12)
    tifffile.imwrite(tmp_path / "be.tif", frames, byteorder=">")
    with StackReader(tmp_path / "be.tif") as reader:
        assert not reader.memory_mapped
        got = reader.batch(0, N)
    assert got.dtype.isnative and np.array_equal(got, frames)


def _same_frames(path, want, *, mapped):
    with StackReader(path) as r:
        assert r.shape == want.shape and r.dtype == want.dtype
        assert r.memory_mapped == mapped
        np.testing.assert_array_equal(r.batch(0, len(r)), want)
        np.testing.assert_array_equal(r.frame(len(r) - 1), want[-1])


@pytest.mark.parametrize("bigtiff, compression", [(False, None), (True, None),
                                                  (False, "zlib")])
def test_a_tiff_written_frame_by_frame_is_one_stack(tmp_path, bigtiff, compression):
    """tifffile's streaming pattern (`TiffWriter.write` per frame) stores one series per
    frame; the frames are all of them, mapped where uncompressed (it was read as a stack
    of 1 frame, "cut short")."""
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "cam1.tif"
    with tifffile.TiffWriter(path, bigtiff=bigtiff) as tw:
        for f in frames:
            tw.write(f, compression=compression)
    _same_frames(path, frames, mapped=compression is None)


def test_a_thumbnail_before_the_frames_is_not_a_frame(tmp_path):
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "cam1.tif"
    with tifffile.TiffWriter(path) as tw:
        tw.write(np.zeros((H // 2, W // 2), np.uint8))  # a preview of another size and type
        tw.write(frames)
    _same_frames(path, frames, mapped=True)


@pytest.mark.parametrize("shape", [(N, H, W, 1), (N, 1, H, W, 1)])
def test_axes_of_size_one_are_left_out(tmp_path, shape):
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "cam1.tif"
    tifffile.imwrite(path, frames.reshape(shape))
    _same_frames(path, frames, mapped=True)


@pytest.mark.parametrize("compression", ["lzw", "zstd"])
def test_compressed_stacks_and_frames_decode(tmp_path, compression):
    """LZW (OpenCV's default for a multi-page TIFF) and zstd need imagecodecs, which the
    install includes: they were refused as a damaged file."""
    frames = make_frames(np.uint16, bit_depth=12)
    tifffile.imwrite(tmp_path / "cam1.tif", frames, compression=compression)
    _same_frames(tmp_path / "cam1.tif", frames, mapped=False)
    folder = tmp_path / "cam2"
    folder.mkdir()
    for i, f in enumerate(frames):
        tifffile.imwrite(folder / f"frame_{i:04d}.tif", f, compression=compression)
    _same_frames(folder, frames, mapped=False)


def test_a_big_endian_imagej_stack_with_one_page_reads_whole(tmp_path):
    """Fiji writes a stack over 4 GB as one page with the other frames' pixels after it
    (no page of their own); big-endian, it cannot be handed out as mapped views, and its
    frames are read from the mapping byte-swapped (page 1 was asked for, and missing)."""
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "cam1.tif"
    tifffile.imwrite(path, frames, imagej=True, byteorder=">")
    with tifffile.TiffFile(path) as tif:  # the first page's pointer to the next: 0
        page = tif.pages[0]
        at = page.offset + 2 + 12 * len(page.tags)
    with open(path, "r+b") as fh:
        fh.seek(at)
        fh.write(b"\0\0\0\0")
    with tifffile.TiffFile(path) as tif:
        assert len(tif.pages) == 1 and tif.series[0].shape == frames.shape
    _same_frames(path, frames, mapped=False)


def test_a_damaged_compressed_page_is_an_input_error(tmp_path):
    rng = np.random.default_rng(2)
    frames = rng.integers(0, 4000, (5, 64, 80)).astype(np.uint16)  # incompressible pages
    path = tmp_path / "z.tif"
    tifffile.imwrite(path, frames, compression="zlib")
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2:len(raw) // 2 + 200] = b"x" * 200  # inside a page's data
    path.write_bytes(bytes(raw))
    with StackReader(path) as reader:
        with pytest.raises(InputError, match=r"\(page \d\): cannot be decoded .*damaged"):
            reader.batch(0, 5)


@pytest.mark.parametrize("numbers, note", [
    ([1, 2, 3, 4, 5], None),
    ([0, 2, 4, 6], None),  # a counter shared by two cameras: every second number
    ([1, 2, 3, 10, 11, 20], "3 is followed by 10 (step 1 elsewhere; 2 such jumps)"),
    ([5, 6, 8, 9], "6 is followed by 8 (step 1 elsewhere; 1 such jump)"),
    ([0, 2, 4, 6, 8, 9, 11, 13], "8 is followed by 9 (step 2 elsewhere; 1 such jump)"),
    # frames named by a clock (ms): its jitter and a digit rolling over are no jump ...
    ([103059917, 103059950, 103059984, 103100016, 103100050], None),
    # ... a frame missing from it is
    ([1000, 1033, 1100, 1133, 1167, 1200], "1033 is followed by 1100"),
])
def test_a_folders_uneven_frame_numbers_are_named(tmp_path, numbers, note):
    """Frames are read in number order whatever the numbers; a jump (a dropped frame?)
    is named for the stages' warning, an even step is not."""
    write_numbered(tmp_path / "cam1", numbers)
    with StackReader(tmp_path / "cam1") as r:
        assert len(r) == len(numbers)
        if note is None:
            assert r.numbering is None
        else:
            assert note in r.numbering
    write_stack(tmp_path / "c.tif", np.zeros((3, H, W), np.uint16), count=3, height=H,
                width=W)
    with StackReader(tmp_path / "c.tif") as r:
        assert r.numbering is None


def test_scan_warns_about_a_dropped_frame_in_a_folder(tmp_path):
    """`scan` of a folder whose numbers jump says so, naming the folder and the jump."""
    import io

    from turbid3d_cli.core.highpass import design_highpass
    from turbid3d_cli.stages.common import Reporter
    from turbid3d_cli.stages.scan import scan_camera

    n = 40
    write_numbered(tmp_path / "cam1", [i for i in range(n + 1) if i != 17])
    rep = Reporter(quiet=True, stream=io.StringIO())  # warnings only
    design = design_highpass(width_px=1.0, step_px=1.0, blur_px=0.5, footprint_px=0.8)
    with StackReader(tmp_path / "cam1") as reader:
        scan_camera(reader, design, nframes=n, peaks=1, threshold=50.0, threshold_sigma=6.0,
                    interpolator="gaussian", reporter=rep)
    seen = rep.stream.getvalue().splitlines()
    assert len(seen) == 1 and "cam1: the frame numbers do not step evenly: 16 is followed " \
                              "by 18" in seen[0]



def test_a_mapped_stack_does_not_list_its_pages(tmp_path):
    """Listing a 912-frame stack's pages parses every page's header: ~80 ms an open,
    and a capture is opened ~8 times per camera (a regression of `process` by ~0.3 s,
    seen in bench_end_to_end.py). A mapped stack never needs them."""
    frames = make_frames(np.uint16, bit_depth=12)
    write_stack(tmp_path / "s.tif", frames, count=N, height=H, width=W)
    with StackReader(tmp_path / "s.tif") as r:
        assert r.memory_mapped
        np.testing.assert_array_equal(r.frame(N - 1), frames[-1])
        assert r._pages is None


def _names_read(folder, names):
    folder.mkdir()
    for i, name in enumerate(names):
        cv2.imwrite(str(folder / name), np.full((H, W), i, np.uint16))
    with StackReader(folder) as r:
        return [int(f[0, 0]) for f in r], r.numbering


def test_folder_frames_follow_the_names_numbers_left_to_right(tmp_path):
    """A frame index with a timestamp after it (milliseconds of the second, or since the
    start): the index orders and counts them, so an uneven timestamp is no dropped frame;
    a time of day orders them across a second's boundary."""
    n = 40
    order, note = _names_read(tmp_path / "a", [f"frame{i:04d}_{(33 * i) % 1000:03d}.png"
                                               for i in range(n)])
    assert order == list(range(n)) and note is None
    stamps = np.cumsum(np.random.default_rng(1).integers(3, 9, n))
    order, note = _names_read(tmp_path / "b", [f"frame_{i:04d}_{t}.png"
                                               for i, t in enumerate(stamps)])
    assert order == list(range(n)) and note is None
    import datetime as dt

    start = dt.datetime(2026, 12, 14, 10, 59, 59, 700_000)  # across 11:00:00
    times = [start + dt.timedelta(milliseconds=33 * i) for i in range(n)]
    order, _ = _names_read(tmp_path / "c", [f"img_{t:%H-%M-%S}-{t.microsecond // 1000:03d}.png"
                                            for t in times])
    assert order == list(range(n))


def test_both_cameras_frames_under_one_name_are_refused(tmp_path):
    folder = tmp_path / "both"
    folder.mkdir()
    for cam in (1, 2):
        for i in range(5):
            cv2.imwrite(str(folder / f"cam{cam}_{i:04d}.png"), np.zeros((H, W), np.uint16))
    with pytest.raises(InputError, match="2 sets of frames with the same numbers"):
        StackReader(folder)


def test_a_big_endian_tiff_written_frame_by_frame_reads_its_values(tmp_path):
    """Its pages are evenly spaced, so they are mapped, in the file's byte order: a
    native-order view had read every pixel byte-swapped, without a word."""
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "be.tif"
    with tifffile.TiffWriter(path, byteorder=">") as tw:
        for f in frames:
            tw.write(f, contiguous=False)
    _same_frames(path, frames, mapped=False)


def test_series_written_in_batches_are_one_stack_and_an_odd_page_is_refused(tmp_path):
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "batches.tif"
    with tifffile.TiffWriter(path) as tw:
        tw.write(frames[:3], photometric="minisblack")
        tw.write(frames[3:], photometric="minisblack")
    _same_frames(path, frames, mapped=False)
    odd = tmp_path / "odd.tif"
    with tifffile.TiffWriter(odd) as tw:  # frame 2 of another pixel type: not left out
        for i, f in enumerate(frames):
            tw.write(f.astype(np.uint8) if i == 2 else f)
    with pytest.raises(InputError, match="series 2 .* lies between frames"):
        StackReader(odd)


@pytest.mark.parametrize("how", ["leading_axis", "trailing_axis", "thumbnail_first"])
def test_per_frame_tiffs_as_other_software_writes_them(tmp_path, how):
    frames = make_frames(np.uint16, bit_depth=12)
    folder = tmp_path / "cam1"
    folder.mkdir()
    for i, f in enumerate(frames):
        p = folder / f"frame_{i:04d}.tif"
        if how == "leading_axis":
            tifffile.imwrite(p, f[None], photometric="minisblack")
        elif how == "trailing_axis":
            tifffile.imwrite(p, f[..., None])
        else:
            with tifffile.TiffWriter(p) as tw:
                tw.write(np.zeros((2, 3), np.uint8))
                tw.write(f)
    _same_frames(folder, frames, mapped=False)


def test_a_truncated_compressed_stack_is_called_damaged(tmp_path):
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "cam1.tif"
    tifffile.imwrite(path, frames, imagej=True, compression="zlib")
    data = path.read_bytes()
    for cut in (3, 6, 9):  # (tenths kept: the pages' index or the pixels are cut)
        path.write_bytes(data[:len(data) * cut // 10])
        with pytest.raises(InputError, match="copy it again from the camera's disk"):
            with StackReader(path) as r:
                r.batch(0, len(r))


def test_an_uncompressed_imagej_stack_cut_short_says_so_not_one_frame(tmp_path):
    """An interrupted copy of an uncompressed ImageJ stack: tifffile falls back to the one
    page it can still read, and the stack was "1 frames, but the sequence has 256". Its
    header's frame count says what happened, and the file's size how many frames are left
    (it said "only 1 can be read", the pages tifffile could list)."""
    frames = make_frames(np.uint16, bit_depth=12)
    path = tmp_path / "cam1.tif"
    tifffile.imwrite(path, frames, imagej=True)
    data = path.read_bytes()
    frame_bytes = frames[0].nbytes
    with tifffile.TiffFile(path) as tif:  # the pixels run from here, contiguous
        start = int(tif.series[0].pages[0].dataoffsets[0])
    for keep in (len(frames) - 3, 5):  # how many whole frames the cut copy still holds
        path.write_bytes(data[:start + keep * frame_bytes + frame_bytes // 2])
        with pytest.raises(InputError, match=rf"ImageJ header says {len(frames)} frames, but "
                                             rf"the file holds only {keep} whole: it is cut "
                                             r"short"):
            StackReader(path)
    path.write_bytes(data)
    with StackReader(path) as r:
        assert len(r) == len(frames)
