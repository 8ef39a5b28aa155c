"""Atomic output: a killed process never leaves a file at the output path."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import signal
import stat
import tempfile
import threading
from pathlib import Path

from ..errors import InputError

try:  # advisory locks (POSIX); elsewhere `exclusive` does not lock
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None


@contextlib.contextmanager
def atomic_path(final, suffix=None):
    """Yield a temporary path beside `final`; rename it onto `final` on success.

    On any exception the temporary file is removed and `final` is left untouched, and so
    are the folders above it: those created for it are removed again (if still empty).
    (A set of one: `atomic_files`.)
    """
    with atomic_files() as files:
        yield files.path(final, suffix)


_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process's umask (reading it means setting it for a moment: under a lock, so
    that two of our threads writing outputs at once cannot leave it at 0)."""
    with _UMASK_LOCK:
        mask = os.umask(0)
        os.umask(mask)
    return mask


def write_text(final, text: str):
    with atomic_path(final) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes(final, data):
    """`data`: bytes, or a list of bytes-like parts written one after the other."""
    with atomic_path(final) as tmp:
        _write_parts(tmp, data, final)


class FileSet:
    """A set of outputs, each written to a temporary file beside its path (`path` gives
    one to fill, `put` fills it) and all renamed onto their paths together by `commit`,
    or all removed by `discard`, with the folders made for them (`atomic_files`)."""

    def __init__(self):
        self._pending = []  # (temporary, final)
        self._created = []  # folders made for them
        self._stale = []  # an earlier run's files the set does not hold: removed with it

    def path(self, final, suffix=None) -> Path:
        """A temporary file to fill for `final`. A `final` that is a symbolic link is
        written through it (the file it points to is replaced, the link stays, as a shell's
        `>` does); one that is a device, pipe or socket is refused (`refuse_special`)."""
        final = Path(os.path.realpath(final)) if os.path.islink(final) else Path(final)
        refuse_special(final)
        d = final.parent
        while not d.exists():
            self._created.append(d)
            d = d.parent
        final.parent.mkdir(parents=True, exist_ok=True)
        try:  # (a name near the file system's 255 bytes leaves room for the temporary's)
            fd, name = tempfile.mkstemp(prefix=f".{final.name[:120]}.", suffix=suffix or ".tmp",
                                        dir=final.parent)
        except OSError as exc:  # (read-only, full, ...): name the output, not the temporary
            raise type(exc)(exc.errno, exc.strerror, str(final)) from None
        os.close(fd)
        tmp = Path(name)
        self._pending.append((tmp, final))
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes 0600; outputs are shared
        return tmp

    def put(self, final, data):
        """Write `final` (data as for `write_bytes`) into the set."""
        _write_parts(self.path(final), data, final)

    def remove(self, final):
        """Remove `final` (if it is there) when the set commits: a file of an earlier run
        that this set does not replace and that would no longer match it."""
        self._stale.append(Path(final))

    def commit(self):
        """Rename every file onto its path and remove the stale ones. A path that is a
        folder would stop them half-way (a mixed set): every path is checked first."""
        for final in [f for _, f in self._pending] + self._stale:
            refuse_special(final)  # made one since `path`, or a stale name that is one
            if final.is_dir():
                raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(final))
        with signals_held():  # a signal between two renames would leave a mixed set
            for tmp, final in self._pending:
                os.replace(tmp, final)
            for final in self._stale:
                final.unlink(missing_ok=True)
        self._pending, self._stale = [], []

    def discard(self):
        for tmp, _ in self._pending:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        self._pending = []
        for d in sorted(set(self._created), key=lambda p: len(p.parts), reverse=True):
            with contextlib.suppress(OSError):  # not empty (something else is in it now)
                d.rmdir()


def refuse_special(final):
    """InputError if `final` (or what it links to) is there and is neither a regular file
    nor a folder: a device (`-o /dev/null`), a pipe or a socket, which the rename of an
    output onto it would replace with a regular file (for /dev/null, the machine's)."""
    try:
        mode = os.stat(final).st_mode
    except OSError:  # not there, or a dangling link: an ordinary new file
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise InputError(f"{final}: is a device, pipe or socket, not a file, and the output "
                         f"would replace it; give the output a file path")


#: the signals a set's renames hold: Ctrl-C, a polite kill (job schedulers, `timeout`) and
#: a closed terminal
HELD_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, name))


@contextlib.contextmanager
def signals_held():
    """Hold a SIGINT, SIGTERM or SIGHUP that comes during the block until it is done, then
    deliver it as it would have been (its Python handler is called; with none, the
    signal's default action ends the process, after the block), also when the block
    failed: the stop is raised, with the block's error as its context. In the main thread,
    where Python handles signals; elsewhere the block just runs. An ignored signal stays
    ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held, previous = [], {}
    for sig in HELD_SIGNALS:
        before = signal.getsignal(sig)
        if before is signal.SIG_IGN or before is None:  # ignored, or not Python's to set
            continue
        previous[sig] = before
        signal.signal(sig, lambda signum, frame: held.append((signum, frame)))
    try:
        yield
    finally:  # the held signal is delivered even if the block failed: a stop wins
        for sig, before in previous.items():
            signal.signal(sig, before)
        if held:
            signum, frame = held[0]
            if callable(previous[signum]):
                previous[signum](signum, frame)
            else:  # SIG_DFL
                signal.raise_signal(signum)


@contextlib.contextmanager
def atomic_files():
    """Yield a `FileSet` for a set of outputs: when the block succeeds all are renamed
    onto their paths together (renames in one folder each, which need no space); on any
    exception none is, the earlier files stay as they were and the folders made for the
    set are removed again: a full disk half-way leaves no mix of two runs' files. An
    `io.hdf5.ArtifactWriter` joins the set with `files=`."""
    files = FileSet()
    try:
        yield files
        files.commit()
    except BaseException:
        files.discard()
        raise


def _write_parts(path, data, final=None):
    """Write `data` into `path`; a failed write (a full disk) names `final`, the output,
    not the temporary (a write's OSError names no file at all)."""
    parts = [data] if isinstance(data, (bytes, bytearray, memoryview)) else data
    try:
        with open(path, "wb") as fh:
            for part in parts:
                fh.write(part)
    except OSError as exc:
        if exc.errno is None:
            raise
        raise OSError(exc.errno, exc.strerror, str(final or path)) from exc


LOCK_NAME = ".turbid3d.lock"


@contextlib.contextmanager
def exclusive(folder):
    """While the block runs, the folder (which must exist) is ours to write into: a second
    turbid3d that asks for it (`process` into the same output folder, from another
    terminal or a second `make`) is refused with one line naming this one's process id,
    rather than both writing and leaving a mix of their artifacts. An advisory lock
    (`fcntl.flock`) on FOLDER/.turbid3d.lock, released however this process ends (the
    file is removed when the block is done); no lock where there is no fcntl."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    path = Path(folder) / LOCK_NAME
    fh = open(path, "a+", encoding="utf-8")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            pid = fh.read().strip() or "?"
            raise InputError(f"{folder}: another turbid3d (process {pid}) is writing into "
                             f"it; wait for it to finish, or write elsewhere (-o)") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        try:
            yield
        finally:
            path.unlink(missing_ok=True)  # (before the lock goes: no one else holds it)
    finally:
        fh.close()


@contextlib.contextmanager
def atomic_folder(final):
    """Yield a new empty folder beside `final` to fill; on success it takes `final`'s
    place whole (a folder there before is replaced, its contents gone, files of other
    programs in it too), on any exception it is removed and `final` is left as it was: a
    stopped run leaves no folder with some of its files (a capture with one camera's
    stack and no capture.yaml). What a killed run left beside it is removed first."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    for stale in final.parent.glob(f".{final.name}.*.partial"):  # of a run killed (SIGKILL)
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".partial",
                                dir=final.parent))
    try:
        os.chmod(tmp, 0o777 & ~current_umask())  # (mkdtemp makes it 0700)
        yield tmp
        with signals_held():  # the swap is not cut half-way by Ctrl-C
            old = None
            if final.is_symlink() or final.exists():
                if final.is_symlink() or not final.is_dir():
                    what = "a symbolic link" if final.is_symlink() else "not a folder"
                    raise InputError(f"{final}: is {what}, and the output folder would "
                                     f"replace it; give another output path")
                old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old",
                                            dir=final.parent))
                os.rename(final, old / final.name)
            try:
                os.rename(tmp, final)
            except BaseException:
                if old is not None:  # the earlier folder back in its place
                    os.rename(old / final.name, final)
                    shutil.rmtree(old, ignore_errors=True)
                raise
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
