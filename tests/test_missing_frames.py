"""A camera that dropped frames: `scan` reads the stack as the sweep that was projected
(the missing frames filled in, the peaks that would use them dropped), where capture.yaml
lists them or a folder's frame numbers jump by exactly as many frames as it lacks."""

import io
import json
import re

import numpy as np
import pytest
import tifffile
import yaml

from turbid3d_cli.core.patterns import line_sweep_sequence
from turbid3d_cli.errors import ConfigError, InputError
from turbid3d_cli.io.capture import read_capture, write_capture
from turbid3d_cli.io.hdf5 import read_artifact
from turbid3d_cli.io.stacks import GappedReader, StackReader, missing_from_numbering, write_stack
from turbid3d_cli.stages import scan
from turbid3d_cli.stages.common import Reporter

from conftest import DEMO_RIG

N, H, W, GONE = 90, 40, 100, 40


@pytest.mark.parametrize("nums, missing", [
    ([1, 2, 3, 4], None),  # even: nothing missing
    ([1, 2, 4, 5], [2]),  # frame 3 of the camera's counter
    ([1, 2, 5, 6, 8], [2, 3, 6]),  # two after 2, one after 6
    ([2, 4, 6, 10], [3]),  # a counter shared by two cameras: steps of 2
    ([1, 2, 4, 7], [2, 4, 5]),
    ([1, 2, 3, 5, 6, 7, 9, 10, 13], [3, 7, 10, 11]),
    ([1, 3, 4, 5], [1]),
    ([0, 33, 66, 133, 166], [3]),  # a clock in ms: a step of two medians
    ([0, 33, 66, 131, 164], [3]),  # ... a little under two: still two
    ([0, 33, 66, 99, 40000], None),  # a digit of the clock rolling over
    ([0, 33, 67, 99, 131], None),  # its jitter
    ([0, 33, 66, 120, 150], None),  # 1.6 medians: no whole number of frames, not said
    ([1, 2, 3, 4, 6, 7, 7], None),  # a step of 0: no counter
])
def test_the_frames_missing_where_a_folders_numbers_jump(nums, missing):
    assert missing_from_numbering(nums) == missing


def _cube(height=400.0):
    """A vertical line crossing the columns at 0.7 frames a column (every phase between
    frames, rows offset), sigma 0.7 frames, `height` DN on 100 DN with 2 DN of noise,
    clipped at 12 bits: the true position of each pixel's peak is `mu`."""
    rng = np.random.default_rng(3)
    mu = 10.0 + 0.7 * np.arange(W)[None, :] + 0.0371 * np.arange(H)[:, None]
    cube = 100.0 + rng.normal(0.0, 2.0, (N, H, W))
    cube += height * np.exp(-0.5 * ((np.arange(N)[:, None, None] - mu) / 0.7) ** 2)
    return np.rint(np.minimum(cube, 4095)).astype(np.uint16), mu


def _write(folder, cube, *, as_folder, missing_frames=None, gone=(GONE,), frames_said=N):
    folder.mkdir()
    frames = [f for i, f in enumerate(cube) if i not in gone]
    if as_folder:  # numbered by the camera's frame counter: GONE's number is not there
        (folder / "cam1").mkdir()
        for i, f in enumerate(cube):
            if i not in gone:
                tifffile.imwrite(folder / "cam1" / f"img_{i + 1:05d}.tif", f)
        stack = "cam1"
    else:
        write_stack(folder / "cam1.tif", iter(frames), count=len(frames), height=H, width=W,
                    bit_depth=12)
        stack = "cam1.tif"
    write_capture(folder, line_sweep_sequence(frames_said, 16), {"cam1": stack}, {"cam1": 12})
    if missing_frames is not None:
        path = folder / "capture.yaml"
        data = yaml.safe_load(path.read_text())
        data["cameras"]["cam1"]["missing_frames"] = missing_frames
        path.write_text(yaml.safe_dump(data))


def _scan(folder):
    rep = Reporter(quiet=True, stream=io.StringIO())
    scan.run(DEMO_RIG, folder, folder / "peaks.h5", reporter=rep)
    with read_artifact(folder / "peaks.h5", "peaks") as p:
        pos, frame = p["cam1/position"][()], p["cam1/frame"][()]
        attrs = dict(p.file["cam1"].attrs)
    return pos, frame, attrs, rep.stream.getvalue()


def test_a_dropped_frame_costs_its_own_peaks_only(tmp_path):
    """The stack lacks frame 40, and its folder's numbers jump there. Against the true
    positions: every pixel whose peak is more than a frame from 40 is found where the full
    stack finds it (its error against truth no larger than there, to 0.01 frames at the
    99th percentile), and none is reported within a frame of 40, where the full stack
    has ~170; one warning says which frame and what it costs."""
    cube, mu = _cube()
    write_stack(tmp_path / "full.tif", iter(cube), count=N, height=H, width=W, bit_depth=12)
    (tmp_path / "full").mkdir()
    (tmp_path / "full.tif").rename(tmp_path / "full" / "cam1.tif")
    write_capture(tmp_path / "full", line_sweep_sequence(N, 16), {"cam1": "cam1.tif"},
                  {"cam1": 12})
    _write(tmp_path / "gap", cube, as_folder=True)
    fpos, fframe, _, _ = _scan(tmp_path / "full")
    gpos, gframe, attrs, said = _scan(tmp_path / "gap")
    assert attrs["missing_frames"] == "[40]"
    near_full = (np.abs(fframe[..., 0] - GONE) <= 1) & (fframe[..., 0] >= 0)
    assert near_full.sum() > 150
    assert not ((np.abs(gframe - GONE) <= 1) & (gframe >= 0)).any()
    assert attrs["dropped_at_missing"] >= near_full.sum()
    away = ~near_full & (fframe[..., 0] >= 0) & (np.abs(mu - GONE) > 1.5)
    assert (gframe[..., 0][away] >= 0).all()  # found, and at the full stack's frame
    assert (gframe[..., 0][away] == fframe[..., 0][away]).all()
    err_full = np.abs(fpos[..., 0][away] - mu[away])
    err_gap = np.abs(gpos[..., 0][away] - mu[away])
    assert np.percentile(err_gap, 99) <= np.percentile(err_full, 99) + 0.01
    assert np.median(np.abs(gpos[..., 0][away] - fpos[..., 0][away])) < 1e-3
    lines = [x for x in said.splitlines() if "missing" in x]
    assert len(lines) == 1 and "frame 40: the folder's frame numbers jump there" in lines[0]


def test_capture_yaml_says_which_frames_a_tiff_stack_lacks(tmp_path):
    """A multi-page TIFF cannot say where its frame went: capture.yaml's missing_frames
    does, and the scan is the folder's (the same peaks, to the bit). Without it the stack
    is refused in one line that names the key; a list that does not account for the
    frames the stack lacks is refused too."""
    cube, _ = _cube()
    _write(tmp_path / "folder", cube, as_folder=True)
    _write(tmp_path / "listed", cube, as_folder=False, missing_frames=[GONE])
    a, b = _scan(tmp_path / "folder"), _scan(tmp_path / "listed")
    assert np.array_equal(a[0], b[0], equal_nan=True) and np.array_equal(a[1], b[1])
    assert "capture.yaml lists them" in b[3]
    _write(tmp_path / "unsaid", cube, as_folder=False)
    with pytest.raises(InputError) as err:
        scan.run(DEMO_RIG, tmp_path / "unsaid", tmp_path / "unsaid" / "peaks.h5")
    assert "89 frames, but the line_sweep sequence" in str(err.value)
    assert "cameras.cam1.missing_frames" in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "unsaid" / "peaks.h5").exists()
    for wrong, says in (([GONE, GONE + 1], "lists 2 frame(s), but cam1.tif holds 89 of the "
                                           "sequence's 90"),
                        ([95], "frame 95 is beyond the sequence's 90")):
        d = tmp_path / f"wrong{wrong[-1]}"
        _write(d, cube, as_folder=False, missing_frames=wrong)
        with pytest.raises(InputError, match=re.escape(says)):
            scan.run(DEMO_RIG, d, d / "peaks.h5")


@pytest.mark.parametrize("value, says", [
    ("40", "expected a list of frame indices"), ([-1], "expected a list of frame indices"),
    ([3, 3], "lists a frame twice"), ([True], "expected a list of frame indices")])
def test_a_bad_missing_frames_list_is_one_line(tmp_path, value, says):
    cube, _ = _cube()
    _write(tmp_path / "c", cube, as_folder=False, missing_frames=value)
    with pytest.raises(ConfigError, match=says):
        read_capture(tmp_path / "c")


def test_a_stack_without_missing_frames_opens_as_it_is(tmp_path):
    """Only the scan of a line sweep fills frames in: any other reader of a capture
    (decoding a Gray code) is refused a stack that lacks one."""
    cube, _ = _cube()
    _write(tmp_path / "c", cube, as_folder=False, missing_frames=[GONE])
    cap = read_capture(tmp_path / "c")
    with pytest.raises(InputError, match="cannot do without a frame"):
        cap.open("cam1")
    with cap.open("cam1", fill_missing=True) as r:
        assert len(r) == N and r.missing == (GONE,)


def test_a_missing_frame_is_the_darker_of_its_neighbours(tmp_path):
    """Frame by frame and in batches across the gaps: the stack's own frames where it has
    them, and at a missing one the pixel-wise minimum of the nearest frames held before
    and after it (the only one there is, at an end)."""
    rng = np.random.default_rng(0)
    held = rng.integers(0, 4096, (6, 3, 4)).astype(np.uint16)
    write_stack(tmp_path / "s.tif", iter(held), count=6, height=3, width=4, bit_depth=12)
    with GappedReader(StackReader(tmp_path / "s.tif"), [0, 3, 4, 8]) as r:
        assert len(r) == 10 and r.frame_shape == (3, 4) and r.dtype == np.uint16
        gap = np.minimum(held[1], held[2])  # frames 3 and 4, between the stack's 1 and 2
        want = [held[0], held[0], held[1], gap, gap, held[2], held[3], held[4],
                np.minimum(held[4], held[5]), held[5]]
        want = np.stack(want)
        assert np.array_equal(np.stack([r.frame(i) for i in range(10)]), want)
        for lo, hi in ((0, 10), (2, 7), (3, 5), (8, 9), (5, 6)):
            assert np.array_equal(r.batch(lo, hi), want[lo:hi])
        assert not r.memory_mapped
    with StackReader(tmp_path / "s.tif") as sr, pytest.raises(ValueError):
        GappedReader(sr, [3, 3])


def test_frames_missing_at_the_ends_and_in_a_row_cost_only_their_peaks(tmp_path):
    """The first frame, three in a row and the last, listed in capture.yaml: scanned, no
    peak within a frame of any of them, and the pixels whose line passed far from them
    found where the full stack finds them."""
    cube, mu = _cube()
    gone = (0, 40, 41, 42, N - 1)
    _write(tmp_path / "full", cube, as_folder=False, gone=())
    _write(tmp_path / "gap", cube, as_folder=False, gone=gone, missing_frames=list(gone))
    fpos, fframe, _, _ = _scan(tmp_path / "full")
    gpos, gframe, attrs, said = _scan(tmp_path / "gap")
    assert json.loads(attrs["missing_frames"]) == list(gone)
    for m in gone:
        assert not ((np.abs(gframe - m) <= 1) & (gframe >= 0)).any(), m
    far = (np.min([np.abs(mu - m) for m in gone], axis=0) > 12) & (fframe[..., 0] >= 0)
    assert far.sum() > 1000
    assert (gframe[..., 0][far] == fframe[..., 0][far]).all()
    assert np.abs(gpos[..., 0][far] - fpos[..., 0][far]).max() < 1e-3
    assert "5 frame(s) of the sweep missing (frame 0, 40, 41, 42, 89: capture.yaml" in said


def test_a_clipped_peak_is_dropped_where_a_missing_frame_is_among_its_shoulders(tmp_path):
    """A line 50 times the clipping level's height clips for 2-3 frames: such a peak is
    placed from the shoulders beyond its plateau, and a shoulder that is a filled-in frame
    placed it 0.25-0.56 frames off (a review). Those are dropped; the clipped peaks far
    from the missing frame are placed as from the full stack."""
    cube, mu = _cube(height=20000.0)
    _write(tmp_path / "full", cube, as_folder=False, gone=())
    _write(tmp_path / "gap", cube, as_folder=True)
    fpos, fframe, _, _ = _scan(tmp_path / "full")
    gpos, gframe, attrs, _ = _scan(tmp_path / "gap")
    with read_artifact(tmp_path / "gap" / "peaks.h5", "peaks") as p:
        sat = p["cam1/saturated"][()].astype(bool)
    assert sat.sum() > 1000  # (the effect is there to be tested)
    from turbid3d_cli.core.peaks import SATURATION_REACH
    assert not (sat & (np.abs(gframe - GONE) <= SATURATION_REACH)).any()
    ok = (gframe[..., 0] >= 0) & sat[..., 0]
    err_gap = np.abs(gpos[..., 0][ok] - mu[ok])
    assert np.percentile(err_gap, 99) < 0.1  # (0.56 at the worst before)


def test_numbers_that_jump_by_other_than_the_frames_lacking_are_refused(tmp_path):
    """A folder lacking frame 40 (its numbers jump there) under a capture.yaml that says
    91 frames: the jump accounts for one of the two it lacks, so nothing says where the
    other went: refused, as before."""
    cube, _ = _cube()
    _write(tmp_path / "c", cube, as_folder=True, frames_said=N + 1)
    with pytest.raises(InputError, match="89 frames, but the line_sweep sequence"):
        scan.run(DEMO_RIG, tmp_path / "c", tmp_path / "c" / "peaks.h5")
