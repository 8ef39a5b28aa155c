"""Input checksums in provenance: correct SHA-256, remembered across calls, and
recomputed when the file changes."""

import hashlib
import os

from turbid3d_cli.stages import common


def test_checksum_is_sha256_and_cached_until_the_file_changes(tmp_path, monkeypatch):
    monkeypatch.setenv("TURBID3D_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(common, "_CACHE", None)
    monkeypatch.setattr(common, "_CACHE_MIN_BYTES", 1)
    f = tmp_path / "stack.bin"
    data = os.urandom(1 << 16)
    f.write_bytes(data)
    assert common.sha256_file(f) == hashlib.sha256(data).hexdigest()
    assert (tmp_path / "cache" / "sha256.jsonl").is_file()
    # a fresh process reads the cache: the file is not hashed again
    monkeypatch.setattr(common, "_CACHE", None)
    monkeypatch.setattr(common.hashlib, "sha256", None)
    assert common.sha256_file(f) == hashlib.new("sha256", data).hexdigest()
    monkeypatch.undo()
    # a changed file (size or mtime) is hashed again
    monkeypatch.setenv("TURBID3D_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(common, "_CACHE_MIN_BYTES", 1)
    f.write_bytes(data + b"x")
    assert common.sha256_file(f) == hashlib.sha256(data + b"x").hexdigest()


def test_unwritable_cache_does_not_fail(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TURBID3D_CACHE", str(blocker / "sub"))
    monkeypatch.setattr(common, "_CACHE", None)
    monkeypatch.setattr(common, "_CACHE_MIN_BYTES", 1)
    f = tmp_path / "a.bin"
    f.write_bytes(b"abc" * 1000)
    assert common.sha256_file(f) == hashlib.sha256(b"abc" * 1000).hexdigest()
