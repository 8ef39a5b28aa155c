"""PLY (DESIGN §6): binary little-endian, x y z float, red green blue, scalar properties."""

from __future__ import annotations

import contextlib
import os
import signal

import numpy as np
import pytest

from turbid3d_cli.errors import Turbid3dError
from turbid3d_cli.io.ply import read_ply, write_ply

# Sizes of the PLY scalar types (PLY 1.0 specification), independent of the code under test.
PLY_SIZES = {"char": 1, "uchar": 1, "short": 2, "ushort": 2, "int": 4, "uint": 4,
             "float": 4, "double": 8}
PLY_NUMPY = {"char": "<i1", "uchar": "<u1", "short": "<i2", "ushort": "<u2", "int": "<i4",
             "uint": "<u4", "float": "<f4", "double": "<f8"}


def cloud(n=50, seed=3):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-500, 1500, size=(n, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    scalars = {
        "trust_class": rng.integers(0, 5, size=n).astype(np.uint8),
        "candidate": rng.integers(-3, 4, size=n).astype(np.int16),
        "amplitude": rng.uniform(0, 4095, size=n).astype(np.float32),
        "trusted": rng.random(n) > 0.5,
    }
    return xyz, rgb, scalars


def split_header(raw: bytes):
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    return raw[:end].decode("ascii").splitlines(), raw[end:]


def parse_header(lines):
    n, props = None, []
    for line in lines:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            n = int(parts[2])
        elif parts[:1] == ["property"]:
            props.append((parts[1], parts[2]))
    return n, props


def test_round_trip_with_rgb_and_scalars(tmp_path):
    xyz, rgb, scalars = cloud()
    path = tmp_path / "points.ply"
    write_ply(path, xyz, rgb=rgb, scalars=scalars, comments=["made by a test"])
    got = read_ply(path)
    assert list(got) == ["x", "y", "z", "red", "green", "blue", "trust_class", "candidate",
                         "amplitude", "trusted"]
    np.testing.assert_array_equal(np.stack([got["x"], got["y"], got["z"]], axis=1), xyz)
    np.testing.assert_array_equal(np.stack([got["red"], got["green"], got["blue"]], axis=1),
                                  rgb)
    for name in ("trust_class", "candidate", "amplitude"):
        assert got[name].dtype == scalars[name].dtype, name
        np.testing.assert_array_equal(got[name], scalars[name])
    # bool is stored as uchar 0/1
    assert got["trusted"].dtype == np.uint8
    np.testing.assert_array_equal(got["trusted"], scalars["trusted"].astype(np.uint8))


def test_header_is_binary_little_endian_with_standard_properties(tmp_path):
    xyz, rgb, scalars = cloud(n=17)
    path = tmp_path / "points.ply"
    write_ply(path, xyz.astype(np.float64), rgb=rgb, scalars=scalars,
              comments=["trust classes: 0..4"])
    lines, _ = split_header(path.read_bytes())
    assert lines[0] == "ply"
    assert lines[1] == "format binary_little_endian 1.0"
    assert "comment trust classes: 0..4" in lines
    n, props = parse_header(lines)
    assert n == 17
    assert props == [("float", "x"), ("float", "y"), ("float", "z"),
                     ("uchar", "red"), ("uchar", "green"), ("uchar", "blue"),
                     ("uchar", "trust_class"), ("short", "candidate"),
                     ("float", "amplitude"), ("uchar", "trusted")]
    assert lines[-1] == "end_header"


def test_body_length_matches_the_header_and_decodes_independently(tmp_path):
    xyz, rgb, scalars = cloud(n=33)
    path = tmp_path / "points.ply"
    write_ply(path, xyz, rgb=rgb, scalars=scalars)
    lines, body = split_header(path.read_bytes())
    n, props = parse_header(lines)
    assert len(body) == n * sum(PLY_SIZES[t] for t, _ in props)
    rec = np.frombuffer(body, dtype=[(name, PLY_NUMPY[t]) for t, name in props])
    np.testing.assert_array_equal(rec["z"], xyz[:, 2])
    np.testing.assert_array_equal(rec["candidate"], scalars["candidate"])


def test_points_only_and_empty_cloud(tmp_path):
    path = tmp_path / "xyz.ply"
    xyz = np.array([[1.5, -2.0, 700.25]])
    write_ply(path, xyz)
    lines, body = split_header(path.read_bytes())
    assert parse_header(lines) == (1, [("float", "x"), ("float", "y"), ("float", "z")])
    assert np.frombuffer(body, "<f4").tolist() == [1.5, -2.0, 700.25]

    empty = tmp_path / "empty.ply"
    write_ply(empty, np.zeros((0, 3)), scalars={"trust_class": np.zeros(0, np.uint8)})
    lines, body = split_header(empty.read_bytes())
    assert parse_header(lines)[0] == 0 and body == b""
    got = read_ply(empty)
    assert got["x"].shape == (0,) and got["trust_class"].dtype == np.uint8


def test_wrong_length_scalars_raise_and_leave_no_file(tmp_path):
    xyz, _, _ = cloud(n=10)
    path = tmp_path / "bad.ply"
    with pytest.raises(ValueError, match="'amplitude' has 9 values for 10 points"):
        write_ply(path, xyz, scalars={"amplitude": np.ones(9, np.float32)})
    assert os.listdir(tmp_path) == []


@contextlib.contextmanager
def deadline(seconds):
    """Raise TimeoutError in the main thread if the block runs longer than `seconds`."""

    def on_alarm(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def test_read_ply_refuses_a_file_that_is_not_ply(tmp_path):
    path = tmp_path / "junk.ply"
    path.write_bytes(b"solid cube\nfacet normal 0 0 1\n")
    with deadline(1.0):
        with pytest.raises((ValueError, Turbid3dError)):
            read_ply(path)
