"""What every stage shares: provenance records, checksums, progress reporting."""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import sys
from pathlib import Path

from .. import __version__
from ..config import to_plain

_CHUNK = 8 << 20


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            block = fh.read(_CHUNK)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


def describe_inputs(paths) -> list:
    """[{path, bytes, sha256}] for files; folders are listed file by file."""
    out = []
    for p in paths:
        p = Path(p)
        files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
        for q in files:
            out.append({"path": str(q), "bytes": q.stat().st_size, "sha256": sha256_file(q)})
    return out


def provenance(stage: str, parameters, inputs) -> dict:
    """The record every artifact carries: what made it, with what, from what."""
    return {
        "stage": stage,
        "tool": "turbid3d",
        "tool_version": __version__,
        "command": " ".join(sys.argv),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "parameters": json.loads(json.dumps(to_plain(parameters), default=str)),
        "inputs": describe_inputs(inputs),
    }


class Reporter:
    """Progress on stderr (silenced by quiet), summaries on stdout."""

    def __init__(self, quiet=False, verbose=False, stream=None):
        self.quiet = quiet
        self.verbose = verbose
        self.stream = stream or sys.stderr

    def progress(self, iterable, length=None, label=""):
        if self.quiet:
            yield from iterable
            return
        import click

        with click.progressbar(iterable, length=length, label=label, file=self.stream,
                               show_pos=True, show_eta=True) as bar:
            yield from bar

    def info(self, msg):
        if not self.quiet:
            print(msg, file=self.stream)

    def debug(self, msg):
        if self.verbose:
            print(msg, file=self.stream)

    def result(self, msg):
        print(msg)


QUIET = Reporter(quiet=True)
