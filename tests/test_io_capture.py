"""capture.yaml and capture folders: round trip, frame-count check, clear refusals."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from turbid3d_cli.core.patterns import graycode_sequence, line_sweep_sequence
from turbid3d_cli.errors import ConfigError, InputError
from turbid3d_cli.io.capture import CAPTURE_FILE, read_capture, write_capture
from turbid3d_cli.io.stacks import write_stack
from turbid3d_cli.models import Sequence

H, W = 6, 5

SEQUENCES = [
    pytest.param(line_sweep_sequence(16, 8, width_px=1.5, step_px=0.5, start_px=2.0),
                 id="line_sweep"),
    pytest.param(graycode_sequence(20, 12), id="graycode"),
]


def write_cam(path, n, seed):
    data = np.random.default_rng(seed).integers(0, 4096, size=(n, H, W)).astype(np.uint16)
    write_stack(path, data, count=n, height=H, width=W, dtype=np.uint16, bit_depth=12)
    return data


def test_sequence_lengths_are_what_the_contract_says():
    ls = line_sweep_sequence(16, 8, width_px=1.5, step_px=0.5, start_px=2.0)
    assert len(ls) == 27  # centres 2.0, 2.5, ..., 15.0 (the last column)
    gc = graycode_sequence(20, 12)
    assert (gc.column_bits, gc.row_bits) == (5, 4)
    assert len(gc) == 2 * (5 + 4) + 2


@pytest.mark.parametrize("seq", SEQUENCES)
def test_sequence_dict_round_trip(seq):
    assert Sequence.from_dict(yaml.safe_load(yaml.safe_dump(seq.to_dict()))) == seq
    assert seq.to_dict()["frames"] == len(seq)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_write_read_round_trip(tmp_path, seq):
    n = len(seq)
    data = {"cam1": write_cam(tmp_path / "cam1.tif", n, 1),
            "cam2": write_cam(tmp_path / "cam2.tif", n, 2)}
    write_capture(tmp_path, seq, {"cam1": "cam1.tif", "cam2": "cam2.tif"},
                  {"cam1": 12, "cam2": 10}, water={"ntu": 1.4, "salinity_psu": 35.0},
                  truth="truth.h5", extra={"pose": 3}, provenance={"stage": "test"})
    assert (tmp_path / CAPTURE_FILE).is_file()
    for where in (tmp_path, tmp_path / CAPTURE_FILE):  # the folder or its capture.yaml
        cap = read_capture(where)
        assert cap.folder == tmp_path
        assert cap.sequence == seq
        assert len(cap.sequence) == n
        assert cap.cameras == ["cam1", "cam2"]
        assert cap.stacks == {"cam1": tmp_path / "cam1.tif", "cam2": tmp_path / "cam2.tif"}
        assert cap.bit_depth == {"cam1": 12, "cam2": 10}
        assert cap.water == {"ntu": 1.4, "salinity_psu": 35.0}
        assert cap.truth == tmp_path / "truth.h5"
        assert cap.extra == {"pose": 3}
        for cam in ("cam1", "cam2"):
            with cap.open(cam) as r:
                assert len(r) == n
                np.testing.assert_array_equal(r.batch(0, n), data[cam])


def test_capture_yaml_says_what_was_projected(tmp_path):
    seq = graycode_sequence(20, 12)
    write_cam(tmp_path / "cam1.tif", len(seq), 1)
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    data = yaml.safe_load((tmp_path / CAPTURE_FILE).read_text(encoding="utf-8"))
    assert data["kind"] == "turbid3d-capture"
    assert data["sequence"]["kind"] == "graycode"
    assert data["sequence"]["projector"] == [20, 12]
    assert data["sequence"]["frames"] == 20
    assert data["cameras"] == {"cam1": {"stack": "cam1.tif", "bit_depth": 12}}


def test_a_folder_of_pngs_is_a_camera_stack(tmp_path):
    seq = line_sweep_sequence(4, 4)
    folder = tmp_path / "cam1"
    folder.mkdir()
    for i in range(len(seq)):
        cv2.imwrite(str(folder / f"frame_{i + 1}.png"), np.full((H, W), i, np.uint16))
    write_capture(tmp_path, seq, {"cam1": "cam1"}, {"cam1": 12})
    cap = read_capture(tmp_path)
    with cap.open("cam1") as r:
        assert [int(f[0, 0]) for f in r] == list(range(len(seq)))


@pytest.mark.parametrize("delta", [-1, 1])
def test_open_refuses_a_stack_whose_frame_count_differs(tmp_path, delta):
    seq = line_sweep_sequence(16, 8)
    write_cam(tmp_path / "cam1.tif", len(seq) + delta, 1)
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    cap = read_capture(tmp_path)
    with pytest.raises(InputError) as ei:
        cap.open("cam1")
    msg = str(ei.value)
    assert f"{len(seq) + delta} frames" in msg and f"has {len(seq)}" in msg
    assert "cam1.tif" in msg


def test_open_refuses_an_unknown_camera(tmp_path):
    seq = line_sweep_sequence(16, 8)
    write_cam(tmp_path / "cam1.tif", len(seq), 1)
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    with pytest.raises(InputError, match="no camera 'cam2'"):
        read_capture(tmp_path).open("cam2")


def test_folder_without_capture_yaml_is_an_input_error(tmp_path):
    write_cam(tmp_path / "cam1.tif", 3, 1)
    with pytest.raises(InputError) as ei:
        read_capture(tmp_path)
    assert CAPTURE_FILE in str(ei.value)
    with pytest.raises(InputError):
        read_capture(tmp_path / "does-not-exist")


@pytest.mark.parametrize("edit, path", [
    (lambda d: d.update(kind="turbid3d-calibration"), "kind"),
    (lambda d: d["sequence"].update(kind="sinusoid"), "sequence"),
    (lambda d: d["sequence"].pop("projector"), "sequence.projector"),
    (lambda d: d.update(cameras={}), "cameras"),
    (lambda d: d["cameras"]["cam1"].update(bit_depth=24), "cameras.cam1.bit_depth"),
    (lambda d: d["cameras"]["cam1"].update(exposure=3), "cameras.cam1.exposure"),
    (lambda d: d.update(notes="x"), "notes"),
    (lambda d: d["sequence"].update(framez=16), "sequence.framez"),  # a typo'd key
    (lambda d: d["sequence"].update(column_bits=4), "sequence.column_bits"),  # another kind's
    # step 2 over 16 frames reaches column 30 of a 16-column projector: not this capture
    (lambda d: d["sequence"].update(step_px=2.0), "sequence"),
    (lambda d: d["sequence"].update(start_px=-4.0), "sequence"),
    (lambda d: d["sequence"].pop("count"), "sequence.count"),  # (was a bare KeyError name)
    (lambda d: d.update(schema_version=2), "schema_version"),  # a newer turbid3d's file
    (lambda d: d.update(water={"ntu": "1.4 NTU"}), "water.ntu"),  # (an internal error)
    (lambda d: d.update(water=[1.4]), "water"),
    (lambda d: d["cameras"]["cam1"].update(stack=""), "cameras.cam1.stack"),  # (the folder
    (lambda d: d["cameras"]["cam1"].update(stack=None), "cameras.cam1.stack"),  # itself)
    (lambda d: d["cameras"]["cam1"].update(stack="stacks\\cam1.tif"), "cameras.cam1.stack"),
    (lambda d: d["cameras"].update(cam2={"stack": "cam1.tif"}), "cameras.cam2.stack"),
])
def test_bad_capture_yaml_is_a_config_error(tmp_path, edit, path):
    seq = line_sweep_sequence(16, 8)
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    data = yaml.safe_load((tmp_path / CAPTURE_FILE).read_text(encoding="utf-8"))
    edit(data)
    (tmp_path / CAPTURE_FILE).write_text(yaml.safe_dump(data), encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        read_capture(tmp_path)
    assert any(p.startswith(f"{path}:") for p in ei.value.problems), ei.value.problems


def test_an_unknown_ntu_is_no_ntu(tmp_path):
    seq = line_sweep_sequence(16, 8)
    write_cam(tmp_path / "cam1.tif", len(seq), 1)
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12}, water={"ntu": None})
    assert "ntu" not in read_capture(tmp_path).water


@pytest.mark.parametrize("seq", SEQUENCES)
def test_a_frames_entry_that_contradicts_the_sequence_is_refused(tmp_path, seq):
    """capture.yaml says `frames: N`; where the count (or the Gray code bits) imply
    another number, the file is refused in one line, not read with one of them."""
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12})
    data = yaml.safe_load((tmp_path / CAPTURE_FILE).read_text())
    assert data["sequence"]["frames"] == len(seq)
    data["sequence"]["frames"] = len(seq) - 1
    (tmp_path / CAPTURE_FILE).write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as ei:
        read_capture(tmp_path)
    msg = str(ei.value)
    assert f"frames is {len(seq) - 1}" in msg and str(len(seq)) in msg
    assert "\n" not in msg


def test_a_folder_short_of_a_frame_says_where_its_numbers_jump(tmp_path):
    """A dropped frame makes the folder one short: the refusal names the gap."""
    seq = line_sweep_sequence(8, 4)
    folder = tmp_path / "cam1"
    folder.mkdir()
    for i in range(len(seq)):
        if i != 5:
            cv2.imwrite(str(folder / f"frame_{i}.png"), np.full((H, W), i, np.uint16))
    write_capture(tmp_path, seq, {"cam1": "cam1"}, {"cam1": 12})
    with pytest.raises(InputError, match=r"cut short.*4 is followed by 6 \(step 1"):
        read_capture(tmp_path).open("cam1")


def test_a_cameras_serial_number_round_trips_and_must_be_text(tmp_path):
    seq = line_sweep_sequence(16, 8)
    write_cam(tmp_path / "cam1.tif", len(seq), 1)
    write_capture(tmp_path, seq, {"cam1": "cam1.tif"}, {"cam1": 12}, serials={"cam1": "A17"})
    assert read_capture(tmp_path).serials == {"cam1": "A17"}
    data = yaml.safe_load((tmp_path / CAPTURE_FILE).read_text())
    data["cameras"]["cam1"]["serial"] = 40123  # a number is its digits
    (tmp_path / CAPTURE_FILE).write_text(yaml.safe_dump(data))
    assert read_capture(tmp_path).serials == {"cam1": "40123"}
    data["cameras"]["cam1"]["serial"] = ["A", "B"]
    (tmp_path / CAPTURE_FILE).write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as ei:
        read_capture(tmp_path)
    assert any(p.startswith("cameras.cam1.serial:") for p in ei.value.problems)


def test_a_stack_name_in_another_unicode_form_is_found(tmp_path):
    """macOS stores names decomposed (NFD); capture.yaml typed elsewhere holds them composed
    (NFC), and the two print alike: 'no such image stack' was all the user saw."""
    import unicodedata

    seq = line_sweep_sequence(16, 8)
    composed = "Tauchgang_\u00fc.tif"
    on_disk = unicodedata.normalize("NFD", composed)
    assert on_disk != composed
    write_cam(tmp_path / on_disk, len(seq), 1)
    write_capture(tmp_path, seq, {"cam1": composed}, {"cam1": 12})
    cap = read_capture(tmp_path)
    assert cap.stacks["cam1"].name == on_disk
    with cap.open("cam1") as reader:
        assert len(reader) == len(seq)
