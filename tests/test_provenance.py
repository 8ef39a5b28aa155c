"""Input checksums in provenance: BLAKE3 (the published test vectors), the same over any
read block size, remembered across calls, and recomputed when the file changes."""

import os

import blake3
import pytest

from turbid3d_cli.stages import common

# BLAKE3's published hashes (the reference implementation's README and test vectors)
EMPTY = "af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262"
ABC = "6437b3ac38465133ffb63b75273a8db548c558465d79db03fd359c6cd5bd9d85"


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TURBID3D_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(common, "_CACHE", None)
    monkeypatch.setattr(common, "_CACHE_MIN_BYTES", 1)
    return tmp_path / "cache"


def test_checksum_is_blake3(tmp_path, fresh_cache):
    (tmp_path / "empty").write_bytes(b"")
    (tmp_path / "abc").write_bytes(b"abc")
    assert common.checksum_file(tmp_path / "empty") == EMPTY
    assert common.checksum_file(tmp_path / "abc") == ABC


def test_checksum_does_not_depend_on_the_read_block(tmp_path, fresh_cache, monkeypatch):
    data = os.urandom(100_003)
    f = tmp_path / "stack.bin"
    f.write_bytes(data)
    whole = blake3.blake3(data).hexdigest()
    for chunk in (4096, 65_536, 1 << 20):
        monkeypatch.setattr(common, "_CACHE", {})  # no remembered value
        monkeypatch.setattr(common, "_CHUNK", chunk)
        assert common.checksum_file(f) == whole


def test_a_large_file_is_hashed_mapped_or_read_alike(tmp_path, fresh_cache, monkeypatch):
    # 3 MiB + 5: mapped and hashed on all cores (BLAKE3's tree: the same digest), and,
    # where the file cannot be mapped, read in blocks
    data = os.urandom(3 * (1 << 20) + 5)
    f = tmp_path / "stack.bin"
    f.write_bytes(data)
    want = blake3.blake3(data).hexdigest()
    assert common.checksum_file(f) == want
    monkeypatch.setattr(common, "_CACHE", {})
    monkeypatch.setattr(common, "_MAP_PART", 1 << 20)  # in four parts: the same digest
    assert common.checksum_file(f) == want

    def unmappable(*a, **k):
        raise OSError(19, "No such device")  # a file system that cannot map the file

    monkeypatch.setattr(common, "_CACHE", {})
    monkeypatch.setattr(common.mmap, "mmap", unmappable)
    assert common.checksum_file(f) == want


def test_checksum_is_cached_until_the_file_changes(tmp_path, fresh_cache, monkeypatch):
    f = tmp_path / "stack.bin"
    data = os.urandom(1 << 16)
    f.write_bytes(data)
    want = blake3.blake3(data).hexdigest()
    assert common.checksum_file(f) == want
    assert (fresh_cache / "blake3.jsonl").is_file()
    # a fresh process reads the cache: the file is not hashed again
    monkeypatch.setattr(common, "_CACHE", None)
    monkeypatch.setattr(common.blake3, "blake3", None)
    assert common.checksum_file(f) == want
    monkeypatch.undo()
    # a changed file (size or mtime) is hashed again
    monkeypatch.setenv("TURBID3D_CACHE", str(fresh_cache))
    monkeypatch.setattr(common, "_CACHE_MIN_BYTES", 1)
    f.write_bytes(data + b"x")
    assert common.checksum_file(f) == blake3.blake3(data + b"x").hexdigest()


def test_describe_inputs_hashes_each_file_of_a_folder(tmp_path, fresh_cache):
    folder = tmp_path / "cap"
    folder.mkdir()
    blobs = {f"{i:04d}.png": os.urandom(1000 + i) for i in range(5)}
    for name, b in blobs.items():
        (folder / name).write_bytes(b)
    (tmp_path / "abc").write_bytes(b"abc")
    got = common.describe_inputs([folder, tmp_path / "abc"])
    assert [d["path"] for d in got] == [str(folder / n) for n in sorted(blobs)] + [
        str(tmp_path / "abc")]
    for d in got[:-1]:
        b = blobs[os.path.basename(d["path"])]
        assert d["bytes"] == len(b) and d["blake3"] == blake3.blake3(b).hexdigest()
    assert got[-1] == {"path": str(tmp_path / "abc"), "bytes": 3, "blake3": ABC}


def test_unwritable_cache_does_not_fail(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TURBID3D_CACHE", str(blocker / "sub"))
    monkeypatch.setattr(common, "_CACHE", None)
    monkeypatch.setattr(common, "_CACHE_MIN_BYTES", 1)
    f = tmp_path / "a.bin"
    f.write_bytes(b"abc")
    assert common.checksum_file(f) == ABC


def test_an_edit_with_its_mtime_set_back_is_hashed_again(tmp_path, fresh_cache):
    """`touch -r` / `rsync -t` restore the mtime after an in-place edit; the ctime moves."""
    import time

    f = tmp_path / "stack.bin"
    data = bytearray(os.urandom(1 << 16))
    f.write_bytes(bytes(data))
    st = f.stat()
    first = common.checksum_file(f)
    time.sleep(0.01)
    data[100] ^= 0xFF
    with open(f, "r+b") as fh:  # same size, same inode
        fh.seek(100)
        fh.write(bytes([data[100]]))
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert f.stat().st_mtime_ns == st.st_mtime_ns and f.stat().st_ino == st.st_ino
    again = common.checksum_file(f)
    assert again != first and again == blake3.blake3(bytes(data)).hexdigest()


def test_a_folder_stack_is_described_by_its_frames_only(tmp_path, fresh_cache):
    """A folder input is the stack `StackReader` reads: its numbered images, in frame
    order. A note, a thumbnail cache or a subfolder beside them is no input (adding one
    must not make `process --resume` redo the capture); a changed frame is."""
    import cv2
    import numpy as np

    folder = tmp_path / "cam1"
    folder.mkdir()
    for i in (10, 9, 11):
        assert cv2.imwrite(str(folder / f"f_{i}.png"), np.full((4, 5), i, np.uint16))
    before = common.describe_inputs([folder])
    assert [os.path.basename(d["path"]) for d in before] == ["f_9.png", "f_10.png",
                                                             "f_11.png"]
    (folder / "notes.txt").write_text("dive 3, second pass")
    (folder / "Thumbs.db").write_bytes(b"\0" * 64)
    (folder / "preview").mkdir()
    assert cv2.imwrite(str(folder / "preview" / "f_1.png"), np.zeros((4, 5), np.uint16))
    assert common.describe_inputs([folder]) == before
    assert cv2.imwrite(str(folder / "f_10.png"), np.full((4, 5), 99, np.uint16))
    after = common.describe_inputs([folder])
    assert [d[common.CHECKSUM] == e[common.CHECKSUM] for d, e in zip(before, after)] == \
           [True, False, True]


def test_inputs_given_by_relative_path_are_recorded_by_absolute_path(tmp_path, monkeypatch):
    """`triangulate st/peaks.h5 ...` run from some folder: the provenance says where the
    file was (a relative path would not, once the artifact moves), keeping a symlink's own
    name."""
    import os

    from turbid3d_cli.stages.common import describe_inputs

    (tmp_path / "st").mkdir()
    (tmp_path / "st" / "peaks.h5").write_bytes(b"peaks")
    os.symlink(tmp_path / "st" / "peaks.h5", tmp_path / "link.h5")
    monkeypatch.chdir(tmp_path)
    got = describe_inputs(["st/peaks.h5", "link.h5"])
    assert [d["path"] for d in got] == [str(tmp_path / "st" / "peaks.h5"),
                                        str(tmp_path / "link.h5")]


def test_inputs_described_ahead_are_those_described_now(tmp_path, fresh_cache):
    for name, data in (("a", b"abc"), ("b", os.urandom(2 << 20))):
        (tmp_path / name).write_bytes(data)
    files = [tmp_path / "a", tmp_path / "b"]
    assert common.describe_ahead(files).result(timeout=60) == common.describe_inputs(files)
    assert common.describe_ahead(files).result(timeout=60)[0][common.CHECKSUM] == ABC
    gone = common.describe_ahead([tmp_path / "a", tmp_path / "missing"])
    with pytest.raises(FileNotFoundError):  # raised where the stage asks for the list
        gone.result(timeout=60)


def test_hashing_ahead_stops_when_asked(tmp_path, fresh_cache):
    """A stage that fails while its stacks are hashed on a thread stops that hashing (it
    went on for every gigabyte, beside a batch's next capture): the list raises
    HashingStopped, and the thread is gone within a part of a file."""
    import threading
    import time

    big = tmp_path / "big.tif"
    with open(big, "wb") as fh:  # sparse: 4 GiB of zeros without the disk
        fh.truncate(4 << 30)
    ahead = common.describe_ahead([big])
    ahead.stop()
    with pytest.raises(common.HashingStopped):
        ahead.result(timeout=30)
    deadline = time.monotonic() + 10
    while any(t.name == "turbid3d-hash-ahead" for t in threading.enumerate()):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    small = tmp_path / "small.bin"
    small.write_bytes(os.urandom(3 << 20))  # and unstopped, mapped parts hash as a whole
    assert common.describe_ahead([small]).result(timeout=30)[0][common.CHECKSUM] == \
        blake3.blake3(small.read_bytes()).hexdigest()
