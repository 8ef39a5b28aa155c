"""calibration.yaml: round trip, strict validation, and the T_a_b frame convention."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest
import yaml

from turbid3d_cli.errors import ConfigError
from turbid3d_cli.io.calibration import (
    KIND,
    calibration_to_dict,
    parse_calibration,
    read_calibration,
    write_calibration,
)
from turbid3d_cli.io.yamlio import dump_yaml
from turbid3d_cli.models import Calibration, Device, make_transform, rotation_xyz_deg

NAMES = ("cam1", "cam2", "projector")


def random_rigid(rng, max_deg=20.0, max_mm=200.0):
    angles = rng.uniform(-max_deg, max_deg, size=3)
    return make_transform(rotation_xyz_deg(*angles), rng.uniform(-max_mm, max_mm, size=3))


def intrinsics(rng, w, h):
    fx, fy = rng.uniform(400, 2000, size=2)
    cx, cy = (w - 1) / 2 + rng.uniform(-20, 20), (h - 1) / 2 + rng.uniform(-20, 20)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def make_calibration(seed=7) -> Calibration:
    rng = np.random.default_rng(seed)
    devices = {
        "cam1": Device("cam1", 1440, 1080, intrinsics(rng, 1440, 1080),
                       rng.uniform(-0.3, 0.3, 5), np.eye(4), kind="camera"),
        "cam2": Device("cam2", 1440, 1080, intrinsics(rng, 1440, 1080),
                       rng.uniform(-0.3, 0.3, 5), random_rigid(rng), kind="camera"),
        "projector": Device("projector", 912, 1140, intrinsics(rng, 912, 1140),
                            rng.uniform(-0.3, 0.3, 5), random_rigid(rng), kind="projector"),
    }
    return Calibration(devices=devices,
                       water={"ntu": 0.3, "salinity_psu": 35.0, "temperature_c": 12.5},
                       quality={"rms_px": 0.213, "per_view_px": [0.2, 0.25, 0.19],
                                "loop_closure_mm": 0.04},
                       inputs=["calib/pose00", "calib/pose01"],
                       source="simulator-truth")


def good_dict() -> dict:
    """What write_calibration puts in a file, as a reader sees it."""
    return yaml.safe_load(dump_yaml(calibration_to_dict(make_calibration())))


def problems_at(problems, key_path):
    return [p for p in problems if p.startswith(f"{key_path}:")]


# --------------------------------------------------------------------------- helpers


def test_rotation_xyz_deg_matches_rodrigues():
    # Independent truth: each elementary rotation is Rodrigues' formula about its axis,
    # and the documented order is R = Rz @ Ry @ Rx.
    rx, ry, rz = 12.0, -33.0, 71.0
    Rx = cv2.Rodrigues(np.array([math.radians(rx), 0, 0]))[0]
    Ry = cv2.Rodrigues(np.array([0, math.radians(ry), 0]))[0]
    Rz = cv2.Rodrigues(np.array([0, 0, math.radians(rz)]))[0]
    np.testing.assert_allclose(rotation_xyz_deg(rx, ry, rz), Rz @ Ry @ Rx, atol=1e-12)
    # 90 deg about x takes the y axis onto z (right-handed).
    np.testing.assert_allclose(rotation_xyz_deg(90, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_make_transform_maps_points():
    R = rotation_xyz_deg(0, 0, 90)
    T = make_transform(R, [10, 20, 30])
    p = np.array([1.0, 0, 0, 1])
    np.testing.assert_allclose(T @ p, [10, 21, 30, 1], atol=1e-12)


# --------------------------------------------------------------------------- round trip


def test_write_read_round_trip(tmp_path):
    cal = make_calibration()
    path = tmp_path / "calibration.yaml"
    write_calibration(path, cal)
    back = read_calibration(path)
    assert list(back.devices) == list(NAMES)
    for name in NAMES:
        a, b = cal[name], back[name]
        assert (b.width, b.height, b.kind) == (a.width, a.height, a.kind)
        # The YAML keeps 12 significant digits: far below any calibration's uncertainty.
        np.testing.assert_allclose(b.K, a.K, rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(b.dist, a.dist, rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(b.T_cam1_dev, a.T_cam1_dev, rtol=1e-11, atol=1e-9)
    np.testing.assert_array_equal(back["cam1"].T_cam1_dev, np.eye(4))
    assert back.water == cal.water
    assert back.quality == cal.quality
    assert back.inputs == cal.inputs
    assert back.source == "simulator-truth"
    assert back.projector.name == "projector"
    assert [c.name for c in back.cameras] == ["cam1", "cam2"]
    # A file read back and written again reads back the same.
    path2 = tmp_path / "again.yaml"
    write_calibration(path2, back)
    again = read_calibration(path2)
    for name in NAMES:
        np.testing.assert_array_equal(again[name].T_cam1_dev, back[name].T_cam1_dev)


def test_a_cameras_serial_number_round_trips(tmp_path):
    from dataclasses import replace

    cal = make_calibration()
    cal = replace(cal, devices={**cal.devices, "cam2": replace(cal["cam2"], serial="40123")})
    write_calibration(tmp_path / "c.yaml", cal)
    back = read_calibration(tmp_path / "c.yaml")
    assert (back["cam1"].serial, back["cam2"].serial) == ("", "40123")
    text = (tmp_path / "c.yaml").read_text()
    assert text.count("serial") == 1


def test_file_layout_is_a_readable_camchain(tmp_path):
    cal = make_calibration()
    path = tmp_path / "calibration.yaml"
    write_calibration(path, cal)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("#")  # a header that explains units and frames
    data = yaml.safe_load(text)
    assert data["kind"] == KIND
    assert data["reference"] == "cam1"
    block = data["devices"]["cam2"]
    assert block["resolution"] == [1440, 1080]
    K = cal["cam2"].K
    np.testing.assert_allclose(block["intrinsics"], [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
                               rtol=1e-11)
    T = block["T_cam1_cam2"]
    assert len(T) == 4 and all(len(row) == 4 for row in T)  # a full 4x4 nested list
    np.testing.assert_allclose(T, cal["cam2"].T_cam1_dev, rtol=1e-11, atol=1e-9)
    assert data["devices"]["projector"]["kind"] == "projector"
    assert len(data["devices"]["projector"]["distortion"]) == 5


def test_writer_refuses_a_calibration_it_could_not_read_back(tmp_path):
    cal = make_calibration()
    devices = dict(cal.devices)
    c1 = devices["cam1"]
    devices["cam1"] = Device("cam1", c1.width, c1.height, c1.K, c1.dist,
                             make_transform(np.eye(3), [1, 0, 0]))
    path = tmp_path / "calibration.yaml"
    with pytest.raises(ConfigError, match="identity"):
        write_calibration(path, Calibration(devices=devices))
    assert not path.exists()


# --------------------------------------------------------------------------- refusals


def test_parse_reports_all_problems_at_once():
    data = good_dict()
    data["kind"] = "kalibr-camchain"
    data["devices"]["cam1"]["T_cam1_cam1"][0][3] = 5.0  # cam1 not the identity
    T = np.array(data["devices"]["cam2"]["T_cam1_cam2"])
    T[:3, :3] *= 1.01  # a scaled rotation: not rigid
    data["devices"]["cam2"]["T_cam1_cam2"] = T.tolist()
    data["devices"]["projector"]["intrinsics"] = [-900.0, 900.0, 455.5]  # wrong length
    data["devices"]["projector"]["distortion"] = [0.1, "k2", 0, 0, 0]
    with pytest.raises(ConfigError) as ei:
        parse_calibration(data, "cal.yaml")
    problems = ei.value.problems
    assert problems_at(problems, "kind")
    assert "kalibr-camchain" in problems_at(problems, "kind")[0]
    assert problems_at(problems, "devices.cam1.T_cam1_cam1")
    assert "rigid" in problems_at(problems, "devices.cam2.T_cam1_cam2")[0]
    assert "list of 4" in problems_at(problems, "devices.projector.intrinsics")[0]
    assert problems_at(problems, "devices.projector.distortion[1]")
    assert str(ei.value).startswith(f"cal.yaml: {len(problems)} problem(s): ")


def _shear(T):
    T = np.array(T)
    T[0, 1] += 0.05
    return T.tolist()


def _reflect(T):
    T = np.array(T)
    T[:3, 0] *= -1
    return T.tolist()


def _last_row(T):
    T = np.array(T)
    T[3] = [0, 0, 1, 1]
    return T.tolist()


def _three_by_four(T):
    return np.array(T)[:3].tolist()


def _nan(T):
    T = np.array(T)
    T[1, 3] = np.nan
    return T.tolist()


@pytest.mark.parametrize("edit, fragment", [
    (_shear, "not a rigid transform"),
    (_reflect, "not a rigid transform"),
    (_last_row, "not a rigid transform"),
    (_three_by_four, "4x4"),
    (_nan, "4x4 list of finite numbers"),
    (lambda T: "identity", "4x4"),
])
def test_parse_refuses_non_rigid_transforms(edit, fragment):
    data = good_dict()
    block = data["devices"]["cam2"]
    block["T_cam1_cam2"] = edit(block["T_cam1_cam2"])
    with pytest.raises(ConfigError) as ei:
        parse_calibration(data)
    (p,) = ei.value.problems
    assert p.startswith("devices.cam2.T_cam1_cam2:") and fragment in p, p


def test_parse_refuses_cam1_not_identity():
    data = good_dict()
    data["devices"]["cam1"]["T_cam1_cam1"] = make_transform(rotation_xyz_deg(0, 5, 0),
                                                            [0, 0, 0]).tolist()
    with pytest.raises(ConfigError) as ei:
        parse_calibration(data)
    assert ei.value.problems == ["devices.cam1.T_cam1_cam1: must be the identity: cam1 is "
                                 "the reference frame"]


def test_parse_refuses_missing_cam1():
    data = good_dict()
    del data["devices"]["cam1"]
    with pytest.raises(ConfigError) as ei:
        parse_calibration(data)
    (p,) = ei.value.problems
    assert p.startswith("devices:") and "cam1" in p


@pytest.mark.parametrize("edit, path, fragment", [
    (lambda d: d.update(kind="turbid3d-capture"), "kind", "turbid3d-calibration"),
    (lambda d: d.pop("kind"), "kind", "None"),
    (lambda d: d.update(schema_version=2), "schema_version", "expected 1"),
    (lambda d: d.update(devices={}), "devices", "mapping"),
    (lambda d: d.update(colour="blue"), "colour", "unknown key"),
    (lambda d: d["devices"]["cam2"].update(intrinsics=[0.0, 900.0, 700, 500]),
     "devices.cam2.intrinsics", "positive"),
    (lambda d: d["devices"]["cam2"].update(intrinsics=[900.0, -900.0, 700, 500]),
     "devices.cam2.intrinsics", "positive"),
    (lambda d: d["devices"]["cam2"].update(intrinsics=[900.0, "fy", 700, 500]),
     "devices.cam2.intrinsics[1]", "number"),
    (lambda d: d["devices"]["cam2"].pop("intrinsics"), "devices.cam2.intrinsics", "required"),
    (lambda d: d["devices"]["cam2"].update(distortion=[0, 0, 0, 0]), "devices.cam2.distortion",
     "list of 5"),
    (lambda d: d["devices"]["cam2"].update(resolution=[0, 1080]),
     "devices.cam2.resolution[0]", ">= 1"),
    (lambda d: d["devices"]["cam2"].update(model="fisheye-kb4"), "devices.cam2.model",
     "pinhole-radtan"),
    (lambda d: d["devices"]["cam2"].update(kind="lidar"), "devices.cam2.kind", "projector"),
    (lambda d: d["devices"]["cam2"].update(kind="projector"), "devices", "one projector"),
    (lambda d: d["devices"]["cam2"].pop("T_cam1_cam2"), "devices.cam2.T_cam1_cam2",
     "required"),
    (lambda d: d["devices"]["cam2"].update(T_cam2_cam1=np.eye(4).tolist()),
     "devices.cam2.T_cam2_cam1", "unknown key"),
])
def test_parse_refusals(edit, path, fragment):
    data = good_dict()
    edit(data)
    with pytest.raises(ConfigError) as ei:
        parse_calibration(data)
    hits = problems_at(ei.value.problems, path)
    assert hits and fragment in hits[0], ei.value.problems


def test_read_refuses_empty_and_missing_files(tmp_path):
    empty = tmp_path / "empty.yaml"
    empty.write_text("", encoding="utf-8")
    with pytest.raises(ConfigError, match="the file is empty"):
        read_calibration(empty)
    with pytest.raises(ConfigError, match="file not found"):
        read_calibration(tmp_path / "missing.yaml")


# --------------------------------------------------------------------------- T_a_b


def test_T_inverse_and_composition():
    cal = make_calibration(seed=11)
    T_cam1_cam2 = cal["cam2"].T_cam1_dev
    np.testing.assert_allclose(cal.T("cam1", "cam2"), T_cam1_cam2, atol=1e-12)
    np.testing.assert_allclose(cal.T("cam2", "cam1"), np.linalg.inv(T_cam1_cam2), atol=1e-12)
    for a in NAMES:
        np.testing.assert_allclose(cal.T(a, a), np.eye(4), atol=1e-12)
    for a, b, c in itertools.product(NAMES, repeat=3):
        np.testing.assert_allclose(cal.T(a, b) @ cal.T(b, c), cal.T(a, c), atol=1e-9)
    # Meaning of T_a_b: a point given in cam2's frame, taken into the projector's frame
    # directly, equals going through cam1 with the stored transforms.
    p_cam2 = np.array([12.0, -40.0, 800.0, 1.0])
    via_cam1 = np.linalg.inv(cal["projector"].T_cam1_dev) @ (T_cam1_cam2 @ p_cam2)
    np.testing.assert_allclose(cal.T("projector", "cam2") @ p_cam2, via_cam1, atol=1e-9)
    np.testing.assert_allclose(cal["cam2"].centre_cam1, T_cam1_cam2[:3, 3])
