"""Rig and scene config: the example files load, and every problem of a broken file is
reported at once, with its key path, as one ConfigError (and one line on the CLI)."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from turbid3d_cli.cli.main import cli
from turbid3d_cli.config import (
    RigConfig,
    SceneConfig,
    load_rig,
    load_scene,
    load_yaml,
    parse_rig,
    parse_scene,
)
from turbid3d_cli.errors import ConfigError, Turbid3dError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
DEMO_RIG = CONFIGS / "rig_demo.yaml"
PAPER_RIG = CONFIGS / "rig_paper.yaml"
DEFAULT_SCENE = CONFIGS / "scene_default.yaml"


def demo_rig_data() -> dict:
    return yaml.safe_load(DEMO_RIG.read_text(encoding="utf-8"))


def scene_data() -> dict:
    return yaml.safe_load(DEFAULT_SCENE.read_text(encoding="utf-8"))


def set_key(data: dict, dotted: str, value):
    node = data
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return data


def problems_of(exc_info) -> list:
    return exc_info.value.problems


def problems_at(problems, key_path) -> list:
    """The problems that name exactly `key_path` (followed by ':')."""
    return [p for p in problems if p.startswith(f"{key_path}:")]


# --------------------------------------------------------------------------- examples


def test_demo_rig_loads_with_its_documented_values():
    rig = load_rig(DEMO_RIG)
    assert isinstance(rig, RigConfig)
    cam1, cam2 = rig.cameras
    assert (cam1.name, cam2.name) == ("cam1", "cam2")
    assert (cam1.width, cam1.height) == (320, 240)
    assert (cam1.fx, cam1.fy) == (515.0, 515.0)
    assert cam1.position_mm == (-75.0, 0.0, 0.0)
    assert cam2.position_mm == (75.0, 0.0, 0.0)
    assert cam2.rotation_deg == (0.0, -4.8, 0.0)
    assert (rig.projector.width, rig.projector.height) == (256, 200)
    assert rig.projector.line_blur_px == 0.5
    assert rig.sensor.bit_depth == 12
    assert rig.sensor.max_dn == 4095
    assert rig.board.inner_cols == 9 and rig.board.inner_rows == 6
    assert rig.processing.scan.threshold == "auto"
    assert rig.processing.crosscheck.t_mm == "auto"
    assert rig.line_sweep.stop_px is None
    assert rig.camera("cam2") is cam2
    with pytest.raises(KeyError):
        rig.camera("cam3")


def test_paper_rig_loads_at_full_resolution():
    rig = load_rig(PAPER_RIG)
    assert [(c.width, c.height) for c in rig.cameras] == [(1440, 1080), (1440, 1080)]
    assert (rig.projector.width, rig.projector.height) == (912, 1140)
    # The paper's rig: cameras 75 mm either side of the projector.
    assert rig.cameras[0].position_mm[0] == pytest.approx(-75.0)
    assert rig.cameras[1].position_mm[0] == pytest.approx(75.0)


def test_default_scene_loads():
    scene = load_scene(DEFAULT_SCENE)
    assert isinstance(scene, SceneConfig)
    names = [o.name for o in scene.objects]
    assert len(names) == len(set(names)) > 0
    assert {"backdrop", "rod_left", "rod_centre", "rod_right", "dark_box"} <= set(names)
    rods = [o for o in scene.objects if o.name.startswith("rod_")]
    assert all(o.type == "cylinder" and o.material == "metal" for o in rods)
    assert all(o.radius_mm == 10.0 for o in rods)
    for o in scene.objects:  # direction vectors come out unit length
        for vec in (o.normal, o.up, o.axis):
            assert math.isclose(math.sqrt(sum(v * v for v in vec)), 1.0, rel_tol=1e-12)
    assert len(scene.acquisition.ntu) >= 1


def test_configs_are_frozen():
    rig = load_rig(DEMO_RIG)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rig.name = "other"
    with pytest.raises(dataclasses.FrozenInstanceError):
        rig.sensor.bit_depth = 8


def test_defaults_fill_omitted_sections():
    data = demo_rig_data()
    for key in ("sensor", "board", "sequences", "processing"):
        del data[key]
    del data["cameras"]["cam1"]["principal_px"]
    rig = parse_rig(data)
    # Documented default: the principal point is the image centre, pixel-centre based.
    assert (rig.cameras[0].cx, rig.cameras[0].cy) == (159.5, 119.5)
    assert rig.sensor.bit_depth == 12
    assert rig.processing.scan.peaks == 2
    assert rig.graycode.columns and rig.graycode.rows
    assert rig.processing.crosscheck.surface_check  # on for rig files without the key
    off = set_key(demo_rig_data(), "processing.crosscheck.surface_check", False)
    assert not parse_rig(off).processing.crosscheck.surface_check


# --------------------------------------------------------------------------- broken rig


def test_broken_rig_reports_every_problem_with_its_key_path():
    data = demo_rig_data()
    data["cameras"]["cam1"]["focal_length_mm"] = 6.0  # unknown key
    data["cameras"]["cam2"]["focal_px"] = [-515.0, 515.0]  # negative focal length
    data["projector"]["principal_px"] = [127.5, 99.5, 1.0]  # wrong length
    data["processing"]["scan"]["interpolator"] = "cubic"  # bad choice
    data["sensor"]["full_well_e"] = "lots"  # a string where a number belongs
    with pytest.raises(ConfigError) as ei:
        parse_rig(data, "broken_rig.yaml")
    problems = problems_of(ei)
    assert len(problems) == 5, problems
    expected = {
        "cameras.cam1.focal_length_mm": "unknown key",
        "cameras.cam2.focal_px[0]": "-515",
        "projector.principal_px": "list of 2",
        "processing.scan.interpolator": "cubic",
        "sensor.full_well_e": "expected a number",
    }
    for key, fragment in expected.items():
        hits = problems_at(problems, key)
        assert len(hits) == 1, (key, problems)
        assert fragment in hits[0], hits[0]
    # The choice problem names what is allowed.
    assert "gaussian" in problems_at(problems, "processing.scan.interpolator")[0]
    # The message: file name, count, then every problem.
    msg = str(ei.value)
    assert msg.startswith("broken_rig.yaml: 5 problem(s): ")
    assert all(p in msg for p in problems)
    assert "\n" not in msg
    assert ei.value.path == "broken_rig.yaml"


def test_config_error_is_a_turbid3d_error_with_exit_code_2():
    with pytest.raises(Turbid3dError) as ei:
        parse_rig({"nonsense": 1})
    assert isinstance(ei.value, ConfigError)
    assert ei.value.exit_code == 2


def test_unknown_top_level_key_lists_the_allowed_keys():
    data = demo_rig_data()
    data["camera"] = data["cameras"]  # a typo next to the right key
    with pytest.raises(ConfigError) as ei:
        parse_rig(data)
    (p,) = problems_of(ei)
    assert p.startswith("camera: unknown key")
    assert "cameras" in p and "projector" in p


def test_unknown_nested_key_names_its_full_path():
    data = set_key(demo_rig_data(), "sequences.line_sweep.widht_px", 2.0)
    with pytest.raises(ConfigError) as ei:
        parse_rig(data)
    (p,) = problems_of(ei)
    assert p.startswith("sequences.line_sweep.widht_px: unknown key")
    assert "width_px" in p


def test_missing_required_blocks():
    data = demo_rig_data()
    del data["cameras"]["cam2"]
    del data["projector"]["focal_px"]
    with pytest.raises(ConfigError) as ei:
        parse_rig(data)
    problems = problems_of(ei)
    assert problems_at(problems, "cameras.cam2")
    assert problems_at(problems, "projector.focal_px") == ["projector.focal_px: required"]


@pytest.mark.parametrize(
    "key, value, path, fragment",
    [
        ("sensor.bit_depth", 11, "sensor.bit_depth", "8, 10, 12, 14, 16"),
        ("processing.scan.peaks", 5, "processing.scan.peaks", "<= 4"),
        ("processing.scan.peaks", 0, "processing.scan.peaks", ">= 1"),
        ("processing.scan.peaks", 2.5, "processing.scan.peaks", "whole number"),
        ("processing.scan.threshold", -3.0, "processing.scan.threshold", "> 0"),
        ("processing.scan.threshold", "automatic", "processing.scan.threshold", "number"),
        ("processing.crosscheck.t_mm", 0.0, "processing.crosscheck.t_mm", "> 0"),
        ("processing.crosscheck.t_mm", "automatic", "processing.crosscheck.t_mm", "number"),
        ("processing.crosscheck.t_mode", "adaptive", "processing.crosscheck.t_mode", "fixed"),
        ("processing.crosscheck.neighbourhood_px", 4, "processing.crosscheck.neighbourhood_px",
         "<= 3"),
        ("processing.triangulate.depth_max_mm", 200.0, "processing.triangulate.depth_max_mm",
         "greater than depth_min_mm"),
        ("processing.triangulate.indirect_glow_mrad", -1.0,
         "processing.triangulate.indirect_glow_mrad", ">= 0"),
        ("board.marker_fill", 0.95, "board.marker_fill", "<= 0.9"),
        ("board.kind", "charuco", "board.kind", "marked_checkerboard"),
        ("board.marker_square", [12, 2], "board.marker_square", "outside the board"),
        ("sequences.graycode.columns", "yes", "sequences.graycode.columns", "true or false"),
        ("processing.crosscheck.surface_check", 1, "processing.crosscheck.surface_check",
         "true or false"),
        ("sequences.line_sweep.width_px", 0.1, "sequences.line_sweep.width_px", ">= 0.5"),
        ("sequences.line_sweep.stop_px", 0.0, "sequences.line_sweep.stop_px",
         "greater than start_px"),
        # the demo projector is 256 columns wide (0-255): a sweep beyond it lights nothing
        ("sequences.line_sweep.start_px", 300, "sequences.line_sweep.start_px",
         "beyond the projector's last column (255"),
        ("sequences.line_sweep.stop_px", 400, "sequences.line_sweep.stop_px",
         "beyond the projector's last column (255"),
        ("sequences.line_sweep.start_px", 254.5, "sequences.line_sweep",
         "sweeps 1 frame(s) (start_px 254.5 to 255 by step_px 1); a peak needs"),
        ("cameras.cam1.resolution", [4, 240], "cameras.cam1.resolution[0]", ">= 8"),
        ("cameras.cam1.resolution", [320.5, 240], "cameras.cam1.resolution[0]", "whole number"),
        ("cameras.cam1.resolution", 320, "cameras.cam1.resolution", "list of 2"),
        ("cameras.cam2.distortion", [0, 0, 0, 0, 11], "cameras.cam2.distortion[4]", "<= 10"),
        ("cameras.cam2.rotation_deg", [0, 200, 0], "cameras.cam2.rotation_deg[1]", "<= 180"),
        ("cameras.cam2.position_mm", [0, 0, True], "cameras.cam2.position_mm[2]", "number"),
        ("projector.focal_px", [1.0, 410.0], "projector.focal_px[0]", "> 1"),
        ("projector.line_blur_px", 11.0, "projector.line_blur_px", "<= 10"),
        ("projector.focal_px", [math.nan, 410.0], "projector.focal_px[0]", "finite"),
        ("sensor", [1, 2], "sensor", "expected a mapping"),
    ],
)
def test_range_and_type_checks(key, value, path, fragment):
    data = set_key(demo_rig_data(), key, value)
    with pytest.raises(ConfigError) as ei:
        parse_rig(data)
    hits = problems_at(problems_of(ei), path)
    assert hits, problems_of(ei)
    assert fragment in hits[0], hits[0]


def test_multi_line_sweep_needs_lines_apart():
    data = demo_rig_data()
    data["sequences"]["line_sweep"].update(lines_per_frame=4, spacing_px=3.0, width_px=1.0)
    with pytest.raises(ConfigError) as ei:
        parse_rig(data)
    assert problems_at(problems_of(ei), "sequences.line_sweep.spacing_px")
    data["sequences"]["line_sweep"]["spacing_px"] = 4.0  # exactly 4 x width is enough
    assert parse_rig(data).line_sweep.lines_per_frame == 4


@pytest.mark.parametrize(
    "key, value",
    [
        ("processing.scan.peaks", 4),
        ("processing.scan.peaks", 1),
        ("processing.scan.threshold", 25),
        ("processing.crosscheck.t_mm", 1e-3),
        ("sensor.bit_depth", 16),
        ("sensor.bit_depth", 8),
        ("board.marker_fill", 0.9),
        ("cameras.cam1.rotation_deg", [-180, 180, 0]),
        ("cameras.cam1.resolution", [8, 8]),
    ],
)
def test_boundary_values_are_accepted(key, value):
    rig = parse_rig(set_key(demo_rig_data(), key, value))
    assert isinstance(rig, RigConfig)


def test_infinite_integer_is_a_config_error_not_a_crash():
    data = set_key(demo_rig_data(), "cameras.cam1.resolution", [math.inf, 240])
    with pytest.raises(ConfigError) as ei:
        parse_rig(data)
    assert problems_at(problems_of(ei), "cameras.cam1.resolution[0]")


# --------------------------------------------------------------------------- YAML files


def test_yaml_syntax_error_gives_line_and_column(tmp_path):
    path = tmp_path / "rig.yaml"
    # Line 3: the ':' after 'cx' (column 11) starts a mapping where none may start.
    path.write_text("name: demo\ncameras:\n  cam1: cx: 3\n", encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_rig(path)
    msg = str(ei.value)
    assert str(path) in msg
    assert "line 3, column 11" in msg, msg
    assert "\n" not in msg


def test_yaml_syntax_error_position_matches_the_bad_line(tmp_path):
    path = tmp_path / "bad.yaml"
    lines = ["name: demo"] * 5 + ["  oops: 1"]  # a bad indent on line 6, ':' at column 7
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_yaml(path)
    (p,) = ei.value.problems
    assert p.startswith("not valid YAML at line 6, column 7"), p


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n"])
def test_empty_file(tmp_path, text):
    path = tmp_path / "empty.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_rig(path)
    assert "the file is empty" in ei.value.problems
    with pytest.raises(ConfigError) as ei:
        load_scene(path)
    assert "the file is empty" in ei.value.problems


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError) as ei:
        load_rig(tmp_path / "nope.yaml")
    assert ei.value.problems == ["file not found"]
    assert "nope.yaml" in str(ei.value)


def test_a_folder_is_not_a_config_file(tmp_path):
    with pytest.raises(ConfigError):
        load_rig(tmp_path)


def test_top_level_must_be_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n", encoding="utf-8")
    with pytest.raises(ConfigError) as ei:
        load_rig(path)
    assert any("expected a mapping, got list" in p for p in ei.value.problems)


def test_non_utf8_file_is_a_config_error(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: d\xe9mo\n".encode("latin-1"))
    with pytest.raises(ConfigError):
        load_rig(path)


# --------------------------------------------------------------------------- scene


def test_scene_unknown_object_type_and_duplicate_names():
    data = scene_data()
    data["objects"] = [
        {"name": "rod", "type": "cylinder", "center_mm": [0, 0, 700], "radius_mm": 10,
         "length_mm": 600},
        {"name": "cone", "type": "cone", "center_mm": [0, 0, 700]},
        {"name": "rod", "type": "sphere", "center_mm": [0, 0, 900], "radius_mm": 50},
    ]
    with pytest.raises(ConfigError) as ei:
        parse_scene(data, "scene.yaml")
    problems = problems_of(ei)
    (t,) = problems_at(problems, "objects[1].type")
    assert "'cone'" in t and "plane" in t and "sphere" in t
    (d,) = problems_at(problems, "objects")
    assert "'rod'" in d and "2 times" in d
    assert len(problems) == 2, problems


def test_scene_object_keys_depend_on_the_type():
    data = scene_data()
    data["objects"] = [
        {"name": "ball", "type": "sphere", "center_mm": [0, 0, 900], "normal": [0, 0, 1]},
    ]
    with pytest.raises(ConfigError) as ei:
        parse_scene(data)
    problems = problems_of(ei)
    assert problems_at(problems, "objects[0].normal")[0].endswith(
        "unknown key (allowed: albedo, center_mm, material, name, radius_mm, roughness, "
        "specular, texture, type)")
    assert problems_at(problems, "objects[0].radius_mm") == ["objects[0].radius_mm: required"]


@pytest.mark.parametrize(
    "obj, path, fragment",
    [
        ({"type": "plane", "center_mm": [0, 0, 1], "normal": [0, 0, 0]}, "objects[0].normal",
         "zero vector"),
        ({"type": "sphere", "center_mm": [0, 0, 1], "radius_mm": -1}, "objects[0].radius_mm",
         "> 0"),
        ({"type": "box", "center_mm": [0, 0, 1], "size_mm": [1, 1]}, "objects[0].size_mm",
         "list of 3"),
        ({"type": "sphere", "center_mm": [0, 0, 1], "radius_mm": 1, "albedo": 1.5},
         "objects[0].albedo", "<= 1"),
        ({"type": "sphere", "center_mm": [0, 0, 1], "radius_mm": 1, "material": "glass"},
         "objects[0].material", "lambert"),
        ({"type": "sphere", "center_mm": [0, 0, 1], "radius_mm": 1,
          "texture": {"kind": "dots"}}, "objects[0].texture.kind", "checker"),
        ("a plane", "objects[0]", "expected a mapping"),
    ],
)
def test_scene_object_checks(obj, path, fragment):
    data = scene_data()
    data["objects"] = [obj]
    with pytest.raises(ConfigError) as ei:
        parse_scene(data)
    hits = problems_at(problems_of(ei), path)
    assert hits and fragment in hits[0], problems_of(ei)


def test_scene_directions_are_normalised():
    data = scene_data()
    data["objects"] = [{"name": "p", "type": "plane", "center_mm": [0, 0, 500],
                        "normal": [0, 0, -2], "up": [0, 3, 4]}]
    (plane,) = parse_scene(data).objects
    assert plane.normal == pytest.approx((0, 0, -1))
    assert plane.up == pytest.approx((0, 0.6, 0.8))


def test_scene_objects_must_be_a_list_and_sections_checked():
    data = scene_data()
    data["objects"] = {"name": "rod"}
    data["water"]["salinity_psu"] = 50
    data["acquisition"]["calibration"]["distance_mm"] = [1000, 600]
    with pytest.raises(ConfigError) as ei:
        parse_scene(data)
    problems = problems_of(ei)
    assert problems_at(problems, "objects")
    assert problems_at(problems, "water.salinity_psu")
    assert problems_at(problems, "acquisition.calibration.distance_mm")


def test_scene_object_type_of_the_wrong_type_is_a_config_error():
    data = scene_data()
    data["objects"] = [{"name": "p", "type": ["plane"], "center_mm": [0, 0, 500]}]
    with pytest.raises(ConfigError) as ei:
        parse_scene(data)
    assert problems_at(problems_of(ei), "objects[0].type")


# --------------------------------------------------------------------------- via the CLI


def _broken_rig_file(tmp_path) -> Path:
    data = demo_rig_data()
    data["cameras"]["cam1"]["focal_length_mm"] = 6.0
    data["cameras"]["cam2"]["focal_px"] = [-515.0, 515.0]
    data["processing"]["scan"]["interpolator"] = "cubic"
    path = tmp_path / "BAD.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_cli_reports_a_broken_config_in_one_line(tmp_path):
    bad = _broken_rig_file(tmp_path)
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["patterns", str(bad), "-o", str(out)])
    assert result.exit_code == 2
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    (line,) = lines
    assert line.startswith("turbid3d: error: ")
    assert str(bad) in line
    assert "3 problem(s)" in line
    for key in ("cameras.cam1.focal_length_mm", "cameras.cam2.focal_px[0]",
                "processing.scan.interpolator"):
        assert key in line
    assert "Traceback" not in result.output
    assert not out.exists()


def test_cli_reports_yaml_syntax_errors_with_position(tmp_path):
    bad = tmp_path / "syntax.yaml"
    bad.write_text("name: demo\ncameras: [1, 2\n", encoding="utf-8")
    result = CliRunner().invoke(cli, ["patterns", str(bad), "-o", str(tmp_path / "o")])
    assert result.exit_code == 2
    (line,) = result.stderr.splitlines()
    assert line.startswith("turbid3d: error: ") and "not valid YAML at line" in line
    assert "Traceback" not in result.output


def test_cli_verbose_lets_the_traceback_through(tmp_path):
    bad = _broken_rig_file(tmp_path)
    result = CliRunner().invoke(cli, ["-v", "patterns", str(bad), "-o", str(tmp_path / "o")])
    assert result.exit_code != 0
    assert isinstance(result.exception, ConfigError)
    assert result.exc_info is not None and result.exc_info[2] is not None


def test_demo_rig_round_trips_through_yaml_dump(tmp_path):
    """A rig re-dumped by PyYAML (as the conftest helpers do) still loads identically."""
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(copy.deepcopy(demo_rig_data())), encoding="utf-8")
    a, b = load_rig(DEMO_RIG), load_rig(path)
    assert dataclasses.replace(a, source="") == dataclasses.replace(b, source="")


@pytest.mark.parametrize("reader,expected", [("rig", "a rig config"),
                                             ("scene", "a scene config"),
                                             ("calibration", "a calibration"),
                                             ("capture", "a capture description")])
def test_a_turbid3d_file_in_the_wrong_place_is_one_problem(tmp_path, reader, expected):
    """A capture.yaml or calibration.yaml given where another file belongs: one problem
    naming what it is, not a line per key that does not fit."""
    from turbid3d_cli.config import FILE_KINDS
    from turbid3d_cli.io import calibration, capture

    assert {calibration.KIND, capture.KIND} <= set(FILE_KINDS)
    other = capture.KIND if reader != "capture" else calibration.KIND
    path = tmp_path / "capture.yaml"
    path.write_text(f"kind: {other}\nschema_version: 1\ncameras: {{}}\n")
    read = {"rig": load_rig, "scene": load_scene, "calibration": calibration.read_calibration,
            "capture": capture.read_capture}[reader]
    with pytest.raises(ConfigError) as ei:
        read(path)
    assert len(ei.value.problems) == 1
    assert FILE_KINDS[other] in ei.value.problems[0]
    assert f"not {expected}" in ei.value.problems[0]


@pytest.mark.parametrize("given, reader, expected", [
    ("rig_demo.yaml", "calibration", "a calibration"), ("rig_demo.yaml", "scene", "a scene"),
    ("rig_demo.yaml", "capture", "a capture description"),
    ("scene_default.yaml", "rig", "a rig config"),
    ("scene_default.yaml", "calibration", "a calibration")])
def test_a_rig_or_scene_config_in_the_wrong_place_is_one_problem(tmp_path, given, reader,
                                                                 expected):
    """The hand-written configs have no `kind`; their top-level keys tell them apart (a
    rig has cameras and a projector, a scene objects). Given where another file belongs,
    each is one problem naming what it is, and each is still read where it belongs."""
    from turbid3d_cli.io import calibration, capture

    src = Path(__file__).resolve().parents[1] / "configs" / given
    path = tmp_path / "capture.yaml"  # read_capture takes the folder's capture.yaml
    path.write_text(src.read_text())
    read = {"rig": load_rig, "scene": load_scene, "calibration": calibration.read_calibration,
            "capture": capture.read_capture}[reader]
    with pytest.raises(ConfigError) as ei:
        read(path)
    assert len(ei.value.problems) == 1
    what = "a rig config" if given.startswith("rig") else "a scene config"
    assert f"this is {what}, not {expected}" in ei.value.problems[0]
    (load_rig if given.startswith("rig") else load_scene)(src)


def test_a_bit_depth_given_as_text_is_one_problem_not_two():
    """'8' (quoted in YAML) is not a number: said once, not followed by 'expected one of
    8, 10, 12, 14, 16, got 0' about a value the user never wrote."""
    with pytest.raises(ConfigError) as ei:
        parse_rig(set_key(demo_rig_data(), "sensor.bit_depth", "8"))
    hits = problems_at(problems_of(ei), "sensor.bit_depth")
    assert len(hits) == 1 and "number" in hits[0] and "got 0" not in hits[0]


@pytest.mark.parametrize("head, says", [
    (b"\x89HDF\r\n\x1a\n\x00\x00\xff\xfe", "this is an HDF5 file (a turbid3d artifact"),
    (b"II*\x00\x08\x00\x00\x00\xff\xfe", "this is a TIFF image (a camera stack?)"),
    (b"\xff\xfe\x00\x81", "not UTF-8 text")])
def test_a_binary_file_given_for_a_yaml_one_is_named(tmp_path, head, says):
    """`process RIG CAPTURE crosscheck.h5`: an artifact in the calibration's place was
    "not UTF-8 text (invalid start byte at byte 0)"; it is now named, with the likely
    cause. Unknown binary data keeps the plain message."""
    from turbid3d_cli.config import load_yaml

    path = tmp_path / "calibration.yaml"
    path.write_bytes(head + bytes(range(256)))
    with pytest.raises(ConfigError) as err:
        load_yaml(path)
    assert says in str(err.value) and "\n" not in str(err.value)
