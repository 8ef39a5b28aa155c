"""Atomic output: a killed process never leaves a file at the output path."""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from pathlib import Path


@contextlib.contextmanager
def atomic_path(final, suffix=None):
    """Yield a temporary path beside `final`; rename it onto `final` on success.

    On any exception the temporary file is removed and `final` is left untouched, and so
    are the folders above it: those created for it are removed again (if still empty).
    """
    final = Path(final)
    created = []  # the missing folders above `final`, deepest first
    d = final.parent
    while not d.exists():
        created.append(d)
        d = d.parent
    tmp = None
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=suffix or ".tmp",
                                    dir=final.parent)
        os.close(fd)
        tmp = Path(name)
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes 0600; outputs are shared
        yield tmp
        os.replace(tmp, final)
    except BaseException:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        for d in created:
            try:
                d.rmdir()
            except OSError:  # something else is in it now, or it never was made
                break
        raise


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
        _write_parts(tmp, data)


@contextlib.contextmanager
def atomic_files():
    """Yield `put(final, data)` (data as for `write_bytes`) for a set of outputs: each is
    written to a temporary file beside its path at once, and all are renamed onto their
    paths together when the block succeeds; on any exception none is, and the earlier
    files stay as they were (a full disk half-way leaves no mix of two runs' files). An
    `io.hdf5.ArtifactWriter` entered inside the block joins the set if the files are put
    before it closes (it renames at its own exit, the others just after)."""
    with contextlib.ExitStack() as stack:
        def put(final, data):
            _write_parts(stack.enter_context(atomic_path(final)), data)
        yield put


def _write_parts(path, data):
    parts = [data] if isinstance(data, (bytes, bytearray, memoryview)) else data
    with open(path, "wb") as fh:
        for part in parts:
            fh.write(part)
