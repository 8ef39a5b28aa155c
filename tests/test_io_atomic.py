"""Atomic outputs: a file, or a set of files, appears whole at its path or not at all."""

import pytest

from turbid3d_cli.errors import InputError
from turbid3d_cli.io.atomic import atomic_files, atomic_path, current_umask, signals_held


def test_a_failed_file_leaves_no_trace_and_no_folder_made_for_it(tmp_path):
    final = tmp_path / "a" / "b" / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(final) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert not (tmp_path / "a").exists()
    with atomic_path(final) as tmp:
        tmp.write_text("whole")
    assert final.read_text() == "whole" and sorted(p.name for p in final.parent.iterdir()) \
        == ["out.txt"]


def test_a_set_is_renamed_together_or_not_at_all(tmp_path):
    """A failure after some files of the set are complete replaces none of the earlier
    set; a folder where one file goes is found before the first rename; the folders the
    set made are removed again; with room, all are replaced."""
    old = {name: tmp_path / "set" / name for name in ("a.h5", "b.ply", "c.png")}
    for p in old.values():
        p.parent.mkdir(exist_ok=True)
        p.write_text("earlier")
    with pytest.raises(OSError):
        with atomic_files() as files:
            files.put(old["a.h5"], b"new a")
            files.put(old["b.ply"], b"new b")
            files.put(tmp_path / "set" / "figures" / "d.png", b"new d")
            raise OSError(28, "No space left on device")
    assert all(p.read_text() == "earlier" for p in old.values())
    assert sorted(p.name for p in (tmp_path / "set").iterdir()) == sorted(old)
    old["c.png"].unlink()
    old["c.png"].mkdir()
    with pytest.raises(IsADirectoryError) as err:
        with atomic_files() as files:
            for name, p in old.items():
                files.put(p, f"new {name}".encode())
    assert err.value.filename == str(old["c.png"])
    assert old["a.h5"].read_text() == old["b.ply"].read_text() == "earlier"
    old["c.png"].rmdir()
    with atomic_files() as files:
        for name, p in old.items():
            files.put(p, [f"new {name}".encode(), b"!"])  # parts, one after the other
    assert {p.name: p.read_text() for p in old.values()} == {
        "a.h5": "new a.h5!", "b.ply": "new b.ply!", "c.png": "new c.png!"}
    assert sorted(p.name for p in (tmp_path / "set").iterdir()) == sorted(old)


def test_stale_files_go_with_the_set_and_errors_name_the_output(tmp_path, monkeypatch):
    """`remove`: an earlier run's file the set does not replace is removed when the set
    commits, kept when it fails, and a folder in its place is refused before any rename.
    A temporary that cannot be made is reported under the output's name."""
    import errno
    import tempfile

    keep, stale = tmp_path / "keep.txt", tmp_path / "old_label.png"
    keep.write_text("earlier")
    stale.write_text("earlier")
    with pytest.raises(RuntimeError):
        with atomic_files() as files:
            files.put(keep, b"new")
            files.remove(stale)
            raise RuntimeError("killed")
    assert keep.read_text() == stale.read_text() == "earlier"
    with atomic_files() as files:
        files.put(keep, b"new")
        files.remove(stale)
        files.remove(tmp_path / "never_there.png")
    assert keep.read_text() == "new" and not stale.exists()
    stale.mkdir()
    with pytest.raises(IsADirectoryError):
        with atomic_files() as files:
            files.put(keep, b"newer")
            files.remove(stale)
    assert keep.read_text() == "new"

    def read_only(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system", str(tmp_path / ".keep.txt.x.tmp"))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(OSError) as err:
        with atomic_path(keep):
            pass
    assert err.value.filename == str(keep) and err.value.errno == errno.EROFS


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_signal_during_the_renames_comes_after_them(tmp_path, monkeypatch, signame):
    """Ctrl-C, or the SIGTERM / SIGHUP that `turbid3d` turns into `Terminated`, while the
    set is being renamed: every file is renamed first, then the signal's handler runs (no
    mixed set), and the handler is the one it was before."""
    import os
    import signal

    from turbid3d_cli.errors import Terminated

    def terminated(signum, frame):
        raise Terminated(signum)

    sig = getattr(signal, signame)
    expected, before = KeyboardInterrupt, signal.getsignal(sig)
    if sig != signal.SIGINT:  # as the console command sets it up
        signal.signal(sig, terminated)
        expected = Terminated
    real = os.replace
    calls = []

    def replace_and_signal(src, dst):
        calls.append(dst)
        if len(calls) == 1:
            os.kill(os.getpid(), sig)
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace_and_signal)
    handler = signal.getsignal(sig)
    finals = [tmp_path / f"{name}.txt" for name in "abc"]
    try:
        with pytest.raises(expected):
            with atomic_files() as files:
                for p in finals:
                    files.put(p, p.name.encode())
        assert [p.read_text() for p in finals] == ["a.txt", "b.txt", "c.txt"]
        assert signal.getsignal(sig) is handler  # restored
    finally:
        signal.signal(sig, before)


def test_a_default_sigterm_during_the_renames_ends_the_process_after_them(tmp_path):
    """With SIGTERM at its default (a library caller that set no handler), the process
    still ends by SIGTERM, but only once the whole set is renamed."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import os, signal
        from pathlib import Path
        from turbid3d_cli.io.atomic import atomic_files
        real = os.replace
        calls = []
        def replace_and_signal(src, dst):
            calls.append(dst)
            if len(calls) == 1:
                os.kill(os.getpid(), signal.SIGTERM)
            real(src, dst)
        os.replace = replace_and_signal
        with atomic_files() as files:
            for name in "abc":
                files.put(Path({str(tmp_path)!r}) / (name + ".txt"), name.encode())
        print("not reached")
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == -15, res.stderr
    assert "not reached" not in res.stdout
    assert sorted((p.name, p.read_text()) for p in tmp_path.iterdir()) == [
        ("a.txt", "a"), ("b.txt", "b"), ("c.txt", "c")]  # renamed, no temporary left


def test_a_name_near_the_file_systems_limit_still_gets_a_temporary(tmp_path):
    final = tmp_path / ("x" * 250 + ".h5")
    with atomic_path(final) as tmp:
        tmp.write_bytes(b"whole")
    assert final.read_bytes() == b"whole"


def test_a_full_disk_while_writing_names_the_output(tmp_path, monkeypatch):
    """A write that fails (ENOSPC) names the output, not the temporary; the OSError of a
    write names no file at all."""
    import errno

    from turbid3d_cli.io import atomic

    real_open = open

    class Full:
        def __init__(self, path, mode):
            self.fh = real_open(path, mode)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic, "open", Full, raising=False)
    final = tmp_path / "cloud.ply"
    files = atomic.FileSet()
    for write in (lambda: atomic.write_bytes(final, b"ply"), lambda: files.put(final, b"ply")):
        with pytest.raises(OSError) as err:
            write()
        assert err.value.errno == errno.ENOSPC and err.value.filename == str(final)
    files.discard()
    assert list(tmp_path.iterdir()) == []


def test_a_signal_held_in_a_block_that_fails_is_still_delivered():
    """A Ctrl-C held by `signals_held` while its block fails: the stop comes out (it used
    to be dropped with the block's error), the error as its context."""
    import signal

    with pytest.raises(KeyboardInterrupt) as got:
        with signals_held():
            signal.raise_signal(signal.SIGINT)
            raise PermissionError("the disk said no")
    assert isinstance(got.value.__context__, PermissionError)
    with pytest.raises(PermissionError):  # no signal: the block's own error
        with signals_held():
            raise PermissionError("the disk said no")


def test_a_pipe_at_the_output_path_is_refused_and_left_as_it_was(tmp_path):
    """The rename would replace a device, pipe or socket with a regular file (`-o
    /dev/null` would take the machine's): refused in one line, the pipe still a pipe."""
    import os
    import stat

    from turbid3d_cli.errors import InputError
    from turbid3d_cli.stages.common import check_outputs

    fifo = tmp_path / "out.h5"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="device, pipe or socket"):
        with atomic_path(fifo) as tmp:
            tmp.write_text("x")
    with pytest.raises(InputError, match="device, pipe or socket"):
        check_outputs([fifo], [])
    link = tmp_path / "to_fifo.h5"
    link.symlink_to(fifo)
    with pytest.raises(InputError, match="device, pipe or socket"):
        with atomic_path(link) as tmp:
            tmp.write_text("x")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and link.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.h5", "to_fifo.h5"]


def test_an_output_path_that_is_a_link_is_written_through_it(tmp_path):
    """As a shell's `>`: the file the link names is replaced and the link stays (a
    dangling link makes its file)."""
    target = tmp_path / "runs" / "peaks.h5"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "latest.h5"
    link.symlink_to(target)
    with atomic_path(link) as tmp:
        tmp.write_text("new")
    assert link.is_symlink() and target.read_text() == "new"
    dangling = tmp_path / "next.h5"
    dangling.symlink_to(tmp_path / "runs" / "next_peaks.h5")
    with atomic_path(dangling) as tmp:
        tmp.write_text("made")
    assert dangling.is_symlink() and (tmp_path / "runs" / "next_peaks.h5").read_text() == "made"


def test_an_atomic_folder_appears_whole_or_not_at_all(tmp_path):
    """`atomic_folder`: filled beside its path, it takes the place of an earlier folder of
    that name whole (nothing of the earlier one left); a failure half-way leaves the
    earlier one as it was and no temporary folder; a file at the path is refused."""
    from turbid3d_cli.io.atomic import atomic_folder

    final = tmp_path / "scan_ntu1"
    final.mkdir()
    (final / "old.tif").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_folder(final) as d:
            (d / "cam1.tif").write_text("new")
            raise RuntimeError("stopped")
    assert sorted(p.name for p in final.iterdir()) == ["old.tif"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan_ntu1"]
    with atomic_folder(final) as d:
        assert d != final and d.parent == final.parent and not any(d.iterdir())
        (d / "cam1.tif").write_text("new")
        (d / "capture.yaml").write_text("kind: x")
    assert sorted(p.name for p in final.iterdir()) == ["cam1.tif", "capture.yaml"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan_ntu1"]
    assert oct(final.stat().st_mode & 0o777) == oct(0o777 & ~current_umask())
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="is not a folder"):
        with atomic_folder(tmp_path / "afile") as d:
            (d / "a").write_text("a")
    assert (tmp_path / "afile").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "scan_ntu1"]
