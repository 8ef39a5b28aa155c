"""The `turbid3d` group: --version, --help, -q/-v, and how failures are reported."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

import turbid3d_cli
from turbid3d_cli.cli.main import cli
from turbid3d_cli.errors import InputError

DEMO_RIG = Path(__file__).resolve().parents[1] / "configs" / "rig_demo.yaml"
SUBCOMMANDS = ["patterns", "simulate", "decode-graycode", "calibrate", "scan", "triangulate",
               "crosscheck", "process", "evaluate"]


def run(*args):
    return CliRunner().invoke(cli, list(args), prog_name="turbid3d")


def test_version_prints_the_package_version():
    result = run("--version")
    assert result.exit_code == 0
    assert result.stdout == f"turbid3d, version {turbid3d_cli.__version__}\n"
    # The installed distribution agrees with the package (pyproject.toml's version).
    assert importlib.metadata.version("turbid3d") == turbid3d_cli.__version__


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_lists_every_subcommand(flag):
    result = run(flag)
    assert result.exit_code == 0
    assert result.stdout.startswith("Usage: turbid3d")
    commands = result.stdout.split("Commands:")[1].split()
    for name in SUBCOMMANDS:
        assert name in commands, name
    for opt in ("--version", "-v, --verbose", "-q, --quiet"):
        assert opt in result.stdout


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_every_subcommand_has_help(name):
    result = run(name, "--help")
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith(f"Usage: turbid3d {name}")


def test_unknown_subcommand_is_a_usage_error():
    result = run("reconstruct")
    assert result.exit_code == 2
    assert "No such command" in result.stderr
    assert "Traceback" not in result.output


def test_missing_rig_file_is_a_usage_error(tmp_path):
    result = run("patterns", str(tmp_path / "nope.yaml"), "-o", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert "nope.yaml" in result.stderr
    assert "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, says", [
    (["scan", "{tmp}/nope.yaml", "{tmp}"], "'RIG': File '{tmp}/nope.yaml' does not exist"),
    (["scan"], "Missing argument 'RIG'"),
    (["scan", "--peaks", "9", str(DEMO_RIG), "{tmp}"], "'--peaks': 9 is not in the range"),
    (["scan", "--peaks"], "Option '--peaks' requires an argument"),  # raised without a ctx
])
def test_a_subcommands_usage_error_is_one_line_naming_its_help(tmp_path, args, says):
    result = run(*(a.format(tmp=tmp_path) for a in args))
    assert result.exit_code == 2 and result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("turbid3d: error: ")
    assert says.format(tmp=tmp_path) in lines[0]
    assert lines[0].endswith("; see 'turbid3d scan --help'")


@pytest.mark.parametrize("args, line", [
    (["--bogus"], "No such option '--bogus'. Did you mean '--verbose'? See 'turbid3d --help'."),
    (["--color"], "No such option '--color'; see 'turbid3d --help'"),
    (["--versio"], "No such option '--versio'. (Did you mean one of: '--verbose', "
                   "'--version'?) See 'turbid3d --help'."),
    (["reconstruct"], "No such command 'reconstruct'; see 'turbid3d --help'"),
    (["proces"], "No such command 'proces'. Did you mean 'process'? See 'turbid3d --help'."),
])
def test_a_usage_error_of_the_group_itself_is_one_line_too(args, line):
    """The group's own options are parsed before any subcommand: the same one line."""
    result = run(*args)
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr == f"turbid3d: error: {line}\n"
    verbose = run("-v", *args)
    assert verbose.exit_code == 2 and "Usage: turbid3d" in verbose.stderr


@pytest.mark.parametrize("option", ["-q", "--verbose"])
def test_a_group_option_after_the_command_says_where_it_goes(tmp_path, option):
    """`process ... -q` said "No such option '-q'; see 'turbid3d process --help'", whose
    help does not list it either."""
    result = run("scan", str(DEMO_RIG), str(tmp_path), "-o", str(tmp_path / "p.h5"), option)
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr == (f"turbid3d: error: {option} is an option of turbid3d itself, "
                             f"not of scan: put it before the command (turbid3d {option} "
                             f"scan ...)\n")


def test_process_without_its_calibration_says_that_is_what_is_missing(tmp_path):
    """`process RIG CAPTURE -o DIR`: click took the capture for the calibration and asked
    for CAPTURE..."""
    (tmp_path / "cap").mkdir()
    result = run("process", str(DEMO_RIG), str(tmp_path / "cap"), "-o", str(tmp_path / "o"))
    assert result.exit_code == 2 and result.stdout == ""
    (line,) = result.stderr.splitlines()
    assert "cap is a folder (a capture?), and no CALIBRATION file follows" in line
    assert not (tmp_path / "o").exists()


def test_turbid3d_alone_prints_its_help_and_a_later_v_is_not_the_groups():
    """No arguments: the help, not an error line. -v after the subcommand's name is that
    subcommand's business: the group's own usage error stays one line."""
    alone = run()
    assert alone.exit_code == 0 and alone.stdout.startswith("Usage: turbid3d")
    assert "Commands:" in alone.stdout and "error:" not in alone.output
    later = run("--bogus", "scan", "-v")
    assert later.exit_code == 2
    assert later.stderr.count("\n") == 1 and "No such option '--bogus'" in later.stderr


def test_a_usage_error_that_asks_a_question_keeps_it_and_verbose_keeps_clicks_text():
    result = run("scan", "--peeks", "3")
    assert result.exit_code == 2
    assert result.stderr == ("turbid3d: error: No such option '--peeks'. Did you mean "
                             "'--peaks'? See 'turbid3d scan --help'.\n")
    verbose = run("-v", "nope")
    assert verbose.exit_code == 2 and "Usage: turbid3d" in verbose.stderr


def test_quiet_silences_progress_on_stderr(tmp_path):
    args = ["patterns", str(DEMO_RIG), "--sequence", "graycode"]
    loud = run(*args, "-o", str(tmp_path / "loud"))
    quiet = run("-q", *args, "-o", str(tmp_path / "quiet"))
    assert loud.exit_code == quiet.exit_code == 0
    assert "graycode" in loud.stderr  # the progress label
    assert quiet.stderr == ""
    # Results go to stdout either way, and the outputs are the same.
    assert quiet.stdout == loud.stdout.replace("loud", "quiet")
    assert "graycode: 34 frames" in quiet.stdout
    assert len(list((tmp_path / "quiet" / "graycode").glob("*.png"))) == 34


def test_expected_failures_are_one_line_with_exit_code_2(tmp_path, monkeypatch):
    from turbid3d_cli.stages import patterns

    def fail(*args, **kwargs):
        raise InputError("capture/cam1.tif: 12 frames, but the sequence has 34")

    monkeypatch.setattr(patterns, "run", fail)
    result = run("patterns", str(DEMO_RIG), "-o", str(tmp_path / "o"))
    assert result.exit_code == 2
    assert result.stdout == ""
    assert result.stderr == ("turbid3d: error: capture/cam1.tif: 12 frames, but the "
                             "sequence has 34\n")


def test_a_full_disk_is_one_line_saying_what_to_do(tmp_path, monkeypatch):
    import errno

    from turbid3d_cli.stages import patterns

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", "out/peaks.h5")

    monkeypatch.setattr(patterns, "run", full)
    result = run("patterns", str(DEMO_RIG), "-o", str(tmp_path / "o"))
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr == ("turbid3d: error: out/peaks.h5: No space left on device; free "
                             "some space or write the output elsewhere (-o)\n")
    verbose = run("-v", "patterns", str(DEMO_RIG), "-o", str(tmp_path / "o"))
    assert isinstance(verbose.exception, OSError)


@pytest.mark.parametrize("output, says", [
    ("/dev/null", "/dev/null: is a device, pipe or socket, not a folder"),
    ("afile/sub", "afile: is a file, not a folder")])
def test_an_output_folder_that_is_no_folder_is_named_as_such(tmp_path, output, says):
    """`-o /dev/null` (or a file) where a command writes a folder: mkdir said only "File
    exists", blamed on the path and the free space."""
    (tmp_path / "afile").write_text("x")
    out = output if output.startswith("/") else str(tmp_path / output)
    result = run("-q", "patterns", str(DEMO_RIG), "-o", out)
    assert result.exit_code == 2 and result.stdout == ""
    (line,) = result.stderr.splitlines()
    assert says in line and "check the output path (-o)" in line and "File exists" not in line


def test_evaluate_into_a_device_is_refused_before_the_work(tmp_path, monkeypatch):
    """`evaluate -o /dev/null`: refused in one line before any input is read (it ran the
    whole evaluation first, a helper found)."""
    from turbid3d_cli.stages import evaluate

    def no_work(path):
        raise AssertionError(f"{path} was read")

    monkeypatch.setattr(evaluate, "_load", no_work)
    (tmp_path / "crosscheck.h5").write_bytes(b"")  # (there: click checks that it is)
    result = run("-q", "evaluate", str(DEMO_RIG), str(tmp_path / "crosscheck.h5"), "-o",
                 "/dev/null")
    assert result.exit_code == 2 and result.stdout == "", result.output
    (line,) = result.stderr.splitlines()
    assert "/dev/null: is not a folder" in line


def test_a_bug_is_one_line_with_exit_code_1_unless_verbose(tmp_path, monkeypatch):
    from turbid3d_cli.stages import patterns

    def crash(*args, **kwargs):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(patterns, "run", crash)
    result = run("patterns", str(DEMO_RIG), "-o", str(tmp_path / "o"))
    assert result.exit_code == 1
    (line,) = result.stderr.splitlines()
    assert line.startswith("turbid3d: error: internal error: ZeroDivisionError")
    assert "-v" in line
    assert "Traceback" not in result.output
    verbose = run("-v", "patterns", str(DEMO_RIG), "-o", str(tmp_path / "o"))
    assert isinstance(verbose.exception, ZeroDivisionError)


_FAST_EXIT_SCRIPT = """
import atexit, os, sys
class Teardown:  # prints when the interpreter tears its modules down (not on a fast exit)
    def __del__(self, write=os.write):
        write(2, b"teardown ran\\n")
keep = Teardown()
atexit.register(lambda: print("handler ran"))  # stdout, not flushed: the exit must do it
if sys.argv[1] == "traced":
    sys.settrace(lambda *a: None)
from turbid3d_cli.cli.main import main
sys.argv = ["turbid3d"] + sys.argv[2:]
main()
"""


def _console(*args):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # buffered
    return subprocess.run([sys.executable, "-c", _FAST_EXIT_SCRIPT, *map(str, args)],
                          capture_output=True, text=True, timeout=120, env=env)


def test_the_console_command_ends_fast_but_flushes_and_runs_exit_handlers(tmp_path):
    """`main` ends the process with os._exit (the module teardown does not run), after
    the exit handlers ran and their output was flushed, with the command's exit status;
    under a tracer (coverage, a debugger) it ends the ordinary way."""
    out = tmp_path / "patterns"
    ok = _console("fast", "patterns", DEMO_RIG, "-o", out)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.endswith("handler ran\n") and any(out.iterdir())
    assert "teardown ran" not in ok.stderr
    bad = _console("fast", "scan", DEMO_RIG, tmp_path / "none")
    assert bad.returncode == 2 and "handler ran" in bad.stdout
    assert "teardown ran" not in bad.stderr
    version = _console("fast", "--version")
    assert version.returncode == 0
    assert version.stdout == f"turbid3d, version {turbid3d_cli.__version__}\nhandler ran\n"
    traced = _console("traced", "--version")
    assert traced.returncode == 0 and "handler ran" in traced.stdout
    assert "teardown ran" in traced.stderr


_HUGEPAGE_SCRIPT = """
import atexit, sys
def report():
    import numpy
    print("huge pages", numpy._core.multiarray._get_madvise_hugepage())
atexit.register(report)
from turbid3d_cli.cli.console import run
sys.argv = ["turbid3d"] + sys.argv[1:]
run()
"""


@pytest.mark.parametrize("env, expected", [(None, False), ("1", True)])
def test_the_command_has_numpy_use_small_pages_unless_the_user_says(tmp_path, env, expected):
    """Huge pages for numpy's arrays stall the stages under a full page cache (see
    `runtime.small_pages_for_numpy`): the command turns numpy's advice off before numpy loads,
    and keeps a NUMPY_MADVISE_HUGEPAGE the user set."""
    import numpy
    if not hasattr(getattr(numpy, "_core", None), "multiarray") or not hasattr(
            numpy._core.multiarray, "_get_madvise_hugepage"):
        pytest.skip("this numpy does not say whether it advises huge pages")
    environ = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    if env is not None:
        environ["NUMPY_MADVISE_HUGEPAGE"] = env
    res = subprocess.run([sys.executable, "-c", _HUGEPAGE_SCRIPT, "-q", "patterns",
                          str(DEMO_RIG), "-o", str(tmp_path / "p")], capture_output=True,
                         text=True, env=environ, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-1] == f"huge pages {expected}"


_EARLY_STOP_SCRIPT = """
import signal, sys
stop = getattr(signal, sys.argv[1])
class StopWhileLoading:  # a stop signal while the command line's modules load
    def find_spec(self, name, path=None, target=None):
        if name == "turbid3d_cli.cli.main":
            signal.raise_signal(stop)
        return None
sys.meta_path.insert(0, StopWhileLoading())
from turbid3d_cli.cli.console import run
sys.argv = ["turbid3d"] + sys.argv[2:]
run()
"""


@pytest.mark.parametrize("signame, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stop_while_the_command_loads_is_one_line_and_runs_nothing(tmp_path, signame,
                                                                     code):
    """The installed console script is `console.run`, which notes a stop signal while
    click and the command line load (Python's own handler gave a traceback of the module
    being imported there); the command then does not start."""
    (script,) = [e for e in importlib.metadata.entry_points(group="console_scripts")
                 if e.name == "turbid3d"]
    assert script.value == "turbid3d_cli.cli.console:run"
    out = tmp_path / "patterns"
    proc = subprocess.run([sys.executable, "-c", _EARLY_STOP_SCRIPT, signame, "patterns",
                           str(DEMO_RIG), "-o", str(out)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == code, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"turbid3d: error: stopped by {signame}")
    assert not out.exists() and proc.stdout == ""


def test_real_process_reports_a_bad_config_without_traceback(tmp_path):
    """The console script, not CliRunner: what a user sees on a real terminal."""
    data = yaml.safe_load(DEMO_RIG.read_text(encoding="utf-8"))
    data["sensor"]["bit_depth"] = 13
    bad = tmp_path / "BAD.yaml"
    bad.write_text(yaml.safe_dump(data), encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-c", "from turbid3d_cli.cli.main import main; main()",
         "patterns", str(bad), "-o", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1
    assert proc.stderr.startswith(f"turbid3d: error: {bad}: 1 problem(s): sensor.bit_depth")
    assert "Traceback" not in proc.stderr


def test_an_unexpected_file_system_error_is_one_line_too(tmp_path):
    (tmp_path / "afile").write_text("")
    result = run("-q", "patterns", str(DEMO_RIG), "-o", str(tmp_path / "afile" / "out"))
    assert result.exit_code == 2 and result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("turbid3d: error: ")
    assert "afile" in lines[0] and "Traceback" not in result.output


@pytest.mark.parametrize("args, says", [
    (["crosscheck", "--t-mm", "nan"], "'--t-mm': nan is not a number"),
    (["process", "--t-mm", "nan"], "'--t-mm': nan is not a number"),
    (["simulate", "--ntu", "0.3,nan"], "'--ntu': expected NTU values between 0 and 50"),
    (["scan", "--threshold", "inf"], "'--threshold': must be a positive number of DN"),
])
def test_not_a_number_is_refused_where_a_range_is_asked(args, says):
    """NaN passes every `<` and `>` test, so a range check alone lets it through."""
    result = run(*args, str(DEMO_RIG), "x", "y")
    assert result.exit_code == 2 and says in result.stderr, result.stderr


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_simulate_stops_promptly_on_a_signal_to_its_process_group(tmp_path, signame):
    """Ctrl-C in a terminal (and systemd or docker stopping a service) signals the whole
    process group, the simulator's render workers too: it stops within seconds with one
    line and 128 + the signal, and leaves neither a worker nor a temporary file (it hung
    for ever: the workers died with frames the parent then waited for)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import DEFAULT_SCENE

    out = tmp_path / "sim"
    proc = subprocess.Popen(
        [sys.executable, "-m", "turbid3d_cli.cli.main", "-q", "simulate", str(DEMO_RIG),
         str(DEFAULT_SCENE), "-o", str(out), "--ntu", "0,1.4", "--poses", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:  # rendering a stack
            if out.is_dir() and any(p.name.startswith(".") for p in out.rglob("*")):
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        os.killpg(proc.pid, getattr(signal, signame))
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + getattr(signal, signame), stderr
    assert len(stderr.strip().splitlines()) == 1 and signame in stderr, stderr
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):  # no worker left in the group
        os.killpg(proc.pid, 0)
    assert not [p for p in out.rglob("*") if p.name.startswith(".")]


def test_corner_poses_without_calibration_poses_is_one_line(tmp_path):
    scene = DEMO_RIG.parent / "scene_default.yaml"
    r = CliRunner().invoke(cli, ["simulate", str(DEMO_RIG), str(scene), "-o",
                                 str(tmp_path / "s"), "--no-scans", "--poses", "0",
                                 "--corner-poses", "3"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    (line,) = [x for x in r.output.splitlines() if x.strip()]
    assert "--corner-poses 3 needs the poses every device sees whole" in line
    assert "--poses N > 0" in line
