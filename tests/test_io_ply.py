"""PLY (DESIGN §6): binary little-endian, x y z float, red green blue, MeshLab's quality and
scalar fields named as CloudCompare loads them (scalar_<name>), in the types every reader
takes (uchar, int, float, double)."""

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
    """Header lines and body, as a PLY reader reads them: line by line up to the line that
    is `end_header` alone."""
    lines, at = [], 0
    while True:
        end = raw.index(b"\n", at) + 1
        lines.append(raw[at:end - 1].decode("ascii"))
        at = end
        if lines[-1] == "end_header":
            return lines, raw[at:]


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
    write_ply(path, xyz, rgb=rgb, scalars=scalars, quality=scalars["amplitude"],
              comments=["made by a test"])
    got = read_ply(path)
    assert list(got) == ["x", "y", "z", "red", "green", "blue", "quality",
                         "scalar_trust_class", "scalar_candidate", "scalar_amplitude",
                         "scalar_trusted"]
    np.testing.assert_array_equal(np.stack([got["x"], got["y"], got["z"]], axis=1), xyz)
    np.testing.assert_array_equal(np.stack([got["red"], got["green"], got["blue"]], axis=1),
                                  rgb)
    for name in ("trust_class", "candidate", "amplitude"):
        np.testing.assert_array_equal(got["scalar_" + name], scalars[name])
    np.testing.assert_array_equal(got["quality"], scalars["amplitude"])
    assert got["quality"].dtype == np.float32
    # bool is stored as uchar 0/1, int16 as int (Open3D's tensor reader skips short)
    assert got["scalar_trusted"].dtype == np.uint8
    np.testing.assert_array_equal(got["scalar_trusted"], scalars["trusted"].astype(np.uint8))
    assert got["scalar_candidate"].dtype == np.int32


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
                     ("uchar", "scalar_trust_class"), ("int", "scalar_candidate"),
                     ("float", "scalar_amplitude"), ("uchar", "scalar_trusted")]
    assert lines[-1] == "end_header"


def test_integers_are_written_exactly_in_types_every_reader_takes(tmp_path):
    n = 4
    big = np.array([0, 1, 2 ** 40 + 1, -(2 ** 35) - 3], np.int64)  # beyond int: double
    scalars = {"i8": np.array([-128, 0, 5, 127], np.int8),
               "u16": np.array([0, 1, 40000, 65535], np.uint16),
               "u32": np.array([0, 1, 2 ** 32 - 1, 7], np.uint32),
               "i64": np.array([-5, 0, 2 ** 31 - 1, -(2 ** 31)], np.int64),
               "big": big, "f64": np.array([0.1, 1e300, -2.5, np.pi])}
    path = tmp_path / "types.ply"
    write_ply(path, np.zeros((n, 3)), scalars=scalars)
    lines, _ = split_header(path.read_bytes())
    types = dict((name, t) for t, name in parse_header(lines)[1])
    assert set(types.values()) <= {"uchar", "int", "float", "double"}
    assert [types["scalar_" + k] for k in scalars] == ["int", "int", "double", "int",
                                                       "double", "double"]
    got = read_ply(path)
    for name, values in scalars.items():
        assert got["scalar_" + name].tolist() == values.tolist(), name


def test_names_must_be_one_word_and_comments_one_line(tmp_path):
    xyz = np.zeros((2, 3))
    for bad in ("sigma mm", "", "a\tb", "\u03c3"):
        with pytest.raises(ValueError, match="property name"):
            write_ply(tmp_path / "bad.ply", xyz, scalars={bad: np.zeros(2)})
    assert os.listdir(tmp_path) == []
    path = tmp_path / "ok.ply"
    write_ply(path, xyz, comments=["capture /data/dive 3\nend_header", "d\u00e9j\u00e0 vu"])
    lines, body = split_header(path.read_bytes())
    # (and not the word end_header: trimesh ends the header at any line that holds it)
    assert "comment capture /data/dive 3 end-header" in lines
    assert lines.count("end_header") == 1 and len(body) == 2 * 12
    assert any(line.startswith("comment d") and line.isascii() for line in lines)

def test_body_length_matches_the_header_and_decodes_independently(tmp_path):
    xyz, rgb, scalars = cloud(n=33)
    path = tmp_path / "points.ply"
    write_ply(path, xyz, rgb=rgb, scalars=scalars)
    lines, body = split_header(path.read_bytes())
    n, props = parse_header(lines)
    assert len(body) == n * sum(PLY_SIZES[t] for t, _ in props)
    rec = np.frombuffer(body, dtype=[(name, PLY_NUMPY[t]) for t, name in props])
    np.testing.assert_array_equal(rec["z"], xyz[:, 2])
    np.testing.assert_array_equal(rec["scalar_candidate"], scalars["candidate"])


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
    assert got["x"].shape == (0,) and got["scalar_trust_class"].dtype == np.uint8


def test_wrong_length_scalars_raise_and_leave_no_file(tmp_path):
    xyz, _, _ = cloud(n=10)
    path = tmp_path / "bad.ply"
    with pytest.raises(ValueError, match=r"'scalar_amplitude' is of shape \(9,\), for 10 points"):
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


def _header(fmt, elements):
    """A PLY header written by hand (the PLY 1.0 grammar), not by the code under test."""
    lines = ["ply", f"format {fmt} 1.0", "comment written by a test"]
    for name, count, props in elements:
        lines.append(f"element {name} {count}")
        lines += [f"property {p}" for p in props]
    return ("\n".join(lines + ["end_header"]) + "\n").encode("ascii")


XYZ = np.array([[1.5, -2.0, 700.25], [0.0, 3.25, 950.5], [-10.0, 4.0, 1200.0]])


def test_reads_the_wider_types_other_writers_use_and_any_case(tmp_path):
    # trimesh writes int64 attributes as "int64"; some writers spell types in capitals
    path = tmp_path / "wide.ply"
    head = _header("binary_little_endian", [("vertex", 2, ["FLOAT x", "Float y", "float z",
                                                            "int64 id", "uint64 n"])])
    rec = np.zeros(2, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("id", "<i8"),
                       ("n", "<u8")])
    rec["z"], rec["id"], rec["n"] = [700.0, 800.0], [-(2 ** 40), 3], [2 ** 63, 1]
    path.write_bytes(head + rec.tobytes())
    got = read_ply(path)
    assert got["z"].tolist() == [700.0, 800.0] and got["id"].tolist() == [-(2 ** 40), 3]
    assert got["n"].tolist() == [2 ** 63, 1]


def test_reads_ascii_ply_with_faces_before_and_after_the_vertices(tmp_path):
    path = tmp_path / "ascii.ply"
    head = _header("ascii", [("face", 2, ["list uchar int vertex_indices"]),
                             ("vertex", 3, ["float x", "float y", "float z", "uchar red"]),
                             ("edge", 1, ["int vertex1", "int vertex2"])])
    body = "3 0 1 2\n3 2 1 0\n" + "".join(f"{x} {y} {z} 7\n" for x, y, z in XYZ) + "0 1\n"
    path.write_bytes(head + body.encode("ascii"))
    got = read_ply(path)
    np.testing.assert_array_equal(np.stack([got["x"], got["y"], got["z"]], axis=1), XYZ)
    assert got["x"].dtype == np.float32 and got["red"].tolist() == [7, 7, 7]


@pytest.mark.parametrize("order, fmt", [(">", "binary_big_endian"),
                                        ("<", "binary_little_endian")])
def test_reads_binary_ply_of_either_byte_order_past_an_element_before_it(tmp_path, order,
                                                                         fmt):
    path = tmp_path / "bin.ply"
    head = _header(fmt, [("camera", 1, ["float view_px", "double scale"]),
                         ("vertex", 3, ["double x", "double y", "double z", "int id"])])
    rec = np.zeros(3, [("x", order + "f8"), ("y", order + "f8"), ("z", order + "f8"),
                       ("id", order + "i4")])
    rec["x"], rec["y"], rec["z"], rec["id"] = XYZ[:, 0], XYZ[:, 1], XYZ[:, 2], [5, 6, 70000]
    camera = np.zeros(1, [("v", order + "f4"), ("s", order + "f8")]).tobytes()
    path.write_bytes(head + camera + rec.tobytes())
    got = read_ply(path)
    np.testing.assert_array_equal(np.stack([got["x"], got["y"], got["z"]], axis=1), XYZ)
    assert got["id"].tolist() == [5, 6, 70000]


@pytest.mark.parametrize("elements, body, says", [
    ([("face", 1, ["list uchar int vertex_indices"]), ("vertex", 1, ["float x"])],
     b"\x03" + b"\x00" * 12 + b"\x00" * 4, "comes before the vertices"),
    ([("face", 1, ["list uchar int vertex_indices"])], b"", "no vertex element"),
    ([("vertex", 2, ["float x", "float y", "float z"])], b"\x00" * 12, "ends before"),
])
def test_a_ply_that_cannot_be_read_says_why(tmp_path, elements, body, says):
    path = tmp_path / "bad.ply"
    path.write_bytes(_header("binary_little_endian", elements) + body)
    with pytest.raises(ValueError, match=says):
        read_ply(path)


def test_a_ply_cut_short_is_told_from_a_whole_one(tmp_path):
    """`ply_is_whole`: every byte its header promises (binary), whatever it holds; a byte
    short or long, or no PLY at all, is not; an ascii PLY is taken as it is."""
    from turbid3d_cli.io.ply import ply_is_whole

    xyz = np.arange(30, dtype=np.float32).reshape(10, 3)
    path = tmp_path / "a.ply"
    write_ply(path, xyz, rgb=np.zeros((10, 3), np.uint8),
              scalars={"trust": np.ones(10, np.uint8), "sigma_mm": np.ones(10)})
    assert ply_is_whole(path)
    whole = path.read_bytes()
    for broken in (whole[:-1], whole + b"\0", whole[:40], b"not a ply"):
        path.write_bytes(broken)
        assert not ply_is_whole(path)
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                     b"end_header\n1.0\n")
    assert ply_is_whole(path)
    assert not ply_is_whole(tmp_path / "none.ply")
