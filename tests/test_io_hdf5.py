"""HDF5 artifacts (DESIGN §6): provenance, units/doc, and a strict reader."""

from __future__ import annotations

import datetime as dt
import os
import threading

import h5py
import numpy as np
import pytest

from turbid3d_cli import __version__
from turbid3d_cli.errors import ArtifactError
from turbid3d_cli.io.hdf5 import (CHUNK_BYTES, SCHEMAS, ArtifactWriter, Kept, _read_deflated,
                                  read_artifact)

PROVENANCE = {
    "stage": "scan",
    "command": "turbid3d scan capture -o out",
    "parameters": {"peaks": 2, "threshold": 3.5, "interpolator": "gaussian"},
    "inputs": [{"path": "capture/cam1.tif", "blake3": "ab" * 32, "bytes": 1234}],
    "tool_version": __version__,
}


def write_peaks(path, **extra):
    rng = np.random.default_rng(1)
    frame = rng.uniform(0, 255, size=(2, 6, 8)).astype(np.float32)
    big = rng.integers(0, 4096, size=(80, 90)).astype(np.uint16)  # > 4096 values: compressed
    with ArtifactWriter(path, "peaks", PROVENANCE,
                        attrs={"cameras": ["cam1", "cam2"], "shape": [6, 8], "k": 2,
                               **extra}) as w:
        w.put("cam1/frame", frame, units="frame", doc="sub-frame peak position")
        w.put("cam1/amplitude", big, units="DN", doc="peak amplitude after filtering")
        ds = w.create("cam2/width", (4, 5), np.float64, units="frame", doc="peak width",
                      fill=np.nan)
        for row in range(4):  # filled incrementally, as a streaming stage does
            ds[row] = np.arange(5) + 10 * row
        w.set_attr("ntu", 1.4, group="cam1")
    return frame, big


def test_round_trip_with_attributes_and_provenance(tmp_path):
    path = tmp_path / "peaks.h5"
    frame, big = write_peaks(path)
    with read_artifact(path, "peaks") as art:
        np.testing.assert_array_equal(art["cam1/frame"], frame)
        assert art["cam1/frame"].dtype == np.float32
        np.testing.assert_array_equal(art["cam1/amplitude"], big)
        np.testing.assert_array_equal(art["cam2/width"],
                                      np.arange(5)[None, :] + 10 * np.arange(4)[:, None])
        assert "cam1/frame" in art and "cam3/frame" not in art
        assert art.dataset("cam1/frame").attrs["units"] == "frame"
        assert art.dataset("cam1/amplitude").attrs["doc"] == "peak amplitude after filtering"
        assert art.dataset("cam1/frame")[1, 2, 3] == frame[1, 2, 3]  # partial read
        attrs = art.attrs
        assert attrs["kind"] == "peaks"
        assert attrs["schema_version"] == SCHEMAS["peaks"]
        assert attrs["tool_version"] == __version__
        assert attrs["complete"] is True
        assert attrs["cameras"] == ["cam1", "cam2"]
        assert list(attrs["shape"]) == [6, 8]
        assert attrs["k"] == 2
        created = dt.datetime.fromisoformat(attrs["created"])
        assert created.tzinfo is not None
        assert abs((dt.datetime.now(dt.timezone.utc) - created).total_seconds()) < 300
        assert art.provenance == PROVENANCE


def test_layout_seen_by_plain_h5py(tmp_path):
    """Every dataset has `units` and `doc`; root attributes and /provenance are there."""
    path = tmp_path / "peaks.h5"
    write_peaks(path)
    with h5py.File(path, "r") as f:
        for key in ("kind", "schema_version", "tool_version", "created", "complete"):
            assert key in f.attrs
        assert bool(f.attrs["complete"])
        assert "provenance" in f
        assert f["provenance"].attrs["command"] == PROVENANCE["command"]
        datasets = []
        f.visititems(lambda name, obj: datasets.append(obj)
                     if isinstance(obj, h5py.Dataset) else None)
        assert len(datasets) == 3
        for ds in datasets:
            assert ds.attrs["units"] and ds.attrs["doc"], ds.name
        assert f["cam1/amplitude"].compression == "gzip"
        assert f["cam1"].attrs["ntu"] == 1.4


def test_missing_dataset_is_an_artifact_error(tmp_path):
    path = tmp_path / "peaks.h5"
    write_peaks(path)
    with read_artifact(path, "peaks") as art:
        with pytest.raises(ArtifactError, match="no dataset 'cam9/frame'"):
            art["cam9/frame"]


def test_unknown_kind_is_refused_by_the_writer(tmp_path):
    with pytest.raises(ValueError, match="unknown artifact kind"):
        ArtifactWriter(tmp_path / "x.h5", "selfies", {})


# --------------------------------------------------------------------------- refusals


def test_reader_refuses_the_wrong_kind(tmp_path):
    path = tmp_path / "peaks.h5"
    write_peaks(path)
    with pytest.raises(ArtifactError) as ei:
        read_artifact(path, "points")
    msg = str(ei.value)
    assert str(path) in msg and "'peaks'" in msg and "'points'" in msg


def test_reader_refuses_an_unknown_schema_version(tmp_path):
    path = tmp_path / "peaks.h5"
    write_peaks(path)
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(ArtifactError, match="schema version 99") as ei:
        read_artifact(path, "peaks")
    assert "rerun" in str(ei.value)


def test_reader_refuses_a_file_without_complete(tmp_path):
    path = tmp_path / "half.h5"
    with h5py.File(path, "w") as f:  # what a killed writer would leave, had it no temp file
        f.attrs["kind"] = "peaks"
        f.attrs["schema_version"] = SCHEMAS["peaks"]
        f.attrs["complete"] = False
        f.create_dataset("cam1/frame", data=np.zeros(3))
    with pytest.raises(ArtifactError, match="incomplete"):
        read_artifact(path, "peaks")
    with h5py.File(path, "r+") as f:
        del f.attrs["complete"]
    with pytest.raises(ArtifactError, match="incomplete"):
        read_artifact(path, "peaks")


def test_exception_inside_the_writer_leaves_no_file(tmp_path):
    path = tmp_path / "peaks.h5"
    with pytest.raises(RuntimeError, match="stage crashed"):
        with ArtifactWriter(path, "peaks", PROVENANCE) as w:
            w.put("cam1/frame", np.zeros((4, 4)), units="frame", doc="x")
            raise RuntimeError("stage crashed")
    assert not path.exists()
    assert os.listdir(tmp_path) == []
    with pytest.raises(ArtifactError, match="no such file"):
        read_artifact(path, "peaks")


def test_failed_rewrite_keeps_the_previous_artifact(tmp_path):
    path = tmp_path / "peaks.h5"
    frame, _ = write_peaks(path)
    with pytest.raises(RuntimeError):
        with ArtifactWriter(path, "peaks", PROVENANCE) as w:
            w.put("cam1/frame", np.ones((1,)), units="frame", doc="x")
            raise RuntimeError("half way")
    with read_artifact(path, "peaks") as art:
        np.testing.assert_array_equal(art["cam1/frame"], frame)
    assert os.listdir(tmp_path) == ["peaks.h5"]


def test_reader_refuses_a_non_hdf5_file(tmp_path):
    path = tmp_path / "fake.h5"
    path.write_text("kind: peaks\n")
    with pytest.raises(ArtifactError, match="not an HDF5 file"):
        read_artifact(path, "peaks")


def test_reader_refuses_a_foreign_hdf5_file(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("data", data=np.arange(3))
    with pytest.raises(ArtifactError, match="not a turbid3d artifact"):
        read_artifact(path, "peaks")


def test_reader_refuses_a_missing_file(tmp_path):
    with pytest.raises(ArtifactError, match="no such file"):
        read_artifact(tmp_path / "nope.h5", "peaks")
    with pytest.raises(ArtifactError, match="no such file"):
        read_artifact(tmp_path, "peaks")  # a folder is not an artifact


def test_failure_while_entering_the_writer_leaves_no_temp_file(tmp_path):
    writer = ArtifactWriter(tmp_path / "peaks.h5", "peaks", {"parameters": {1, 2}})
    with pytest.raises(TypeError):
        with writer:
            pass
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("shape,dtype", [
    ((1080, 1440, 2, 3), np.float32),  # several chunks, the last one partial
    ((333, 211, 2), np.int32),
    ((700, 1300), np.uint16),
    ((5000,), np.float64),  # one axis
    ((3, 2000, 1000), np.int8),  # one 2 MB slab per chunk: each chunk is a single slab
])
@pytest.mark.parametrize("shuffle", [True, False])
def test_deflated_datasets_are_standard_hdf5_and_read_back_exactly(tmp_path, shape, dtype,
                                                                    shuffle):
    """Chunks deflated by the module's thread pool must be what HDF5's own (shuffle+)
    deflate pipeline reads (h5py's plain read is the independent decoder), and the
    parallel reader must return the same array."""
    rng = np.random.default_rng(7)
    if np.dtype(dtype).kind == "f":
        data = rng.normal(0, 100, shape).astype(dtype)
        data[rng.random(shape) < 0.8] = np.nan  # mostly NaN, as candidates are
    else:
        info = np.iinfo(dtype)
        data = rng.integers(max(info.min, -1000), min(info.max, 1000), shape).astype(dtype)
        data[rng.random(shape) < 0.8] = 0  # mostly empty, as per-pixel maps are
    path = tmp_path / "a.h5"
    with ArtifactWriter(path, "points", PROVENANCE, shuffle=shuffle) as w:
        w.put("cam1/x", data, units="mm", doc="test")
    with h5py.File(path, "r") as f:
        ds = f["cam1/x"]
        assert ds.compression == "gzip" and ds.shuffle == shuffle and ds.chunks is not None
        np.testing.assert_array_equal(ds[()], data)  # HDF5's own filters decode it
        if data.nbytes >= 4 * CHUNK_BYTES:  # large enough for the parallel reader
            np.testing.assert_array_equal(_read_deflated(ds), data)
    assert os.path.getsize(path) < data.nbytes  # it is compressed
    with read_artifact(path, "points") as a:
        np.testing.assert_array_equal(a["cam1/x"], data)


def _deflate_threads():
    return [t for t in threading.enumerate() if t.name.startswith("turbid3d-deflate")]


def test_the_deflate_threads_serve_one_artifact_and_end_with_it(tmp_path):
    """One pool for all of an artifact's datasets (started at the first that needs it),
    and no thread left once it is closed, written whole or not: the simulator forks, and
    a fork must not copy a live pool."""
    big = np.arange(3 * CHUNK_BYTES // 4, dtype=np.float32).reshape(-1, 64)  # >1 chunk
    before = set(_deflate_threads())
    with ArtifactWriter(tmp_path / "a.h5", "points", PROVENANCE) as w:
        w.put("cam1/x", big, units="mm", doc="test")
        first = set(_deflate_threads()) - before
        w.put("cam1/y", big + 1, units="mm", doc="test")
        assert first and set(_deflate_threads()) - before == first  # the same threads
    assert not set(_deflate_threads()) - before
    with pytest.raises(RuntimeError, match="stop"):
        with ArtifactWriter(tmp_path / "b.h5", "points", PROVENANCE) as w:
            w.put("cam1/x", big, units="mm", doc="test")
            raise RuntimeError("stop")
    assert not set(_deflate_threads()) - before
    assert not (tmp_path / "b.h5").exists()
    with read_artifact(tmp_path / "a.h5", "points") as a:
        np.testing.assert_array_equal(a["cam1/y"], big + 1)


def test_reader_falls_back_for_other_layouts(tmp_path):
    """A dataset written by another tool (HDF5's filters, another chunking) reads too."""
    data = np.arange(3_000_000, dtype=np.float32).reshape(1000, 3000)
    path = tmp_path / "b.h5"
    with ArtifactWriter(path, "points", PROVENANCE) as w:
        w.put("small", np.arange(10), units="-", doc="test")
    with h5py.File(path, "a") as f:
        f.create_dataset("lzf", data=data, compression="lzf", chunks=(100, 300))
        f.create_dataset("gz", data=data, compression="gzip", chunks=(100, 300), shuffle=True)
        rows = f.create_dataset("rows", shape=data.shape, dtype=data.dtype, chunks=(100, 3000),
                                compression="gzip", shuffle=True, fillvalue=-1.0)
        rows[:300] = data[:300]  # chunks never written: the parallel reader must step aside
        fletcher = f.create_dataset("fletcher", data=data, chunks=(100, 3000),
                                    compression="gzip", fletcher32=True)
        assert _read_deflated(rows) is None and _read_deflated(fletcher) is None
        # HDF5's own deflate (no shuffle) in whole rows is the parallel reader's layout
        plain = f.create_dataset("deflate_only", data=data, chunks=(100, 3000),
                                 compression="gzip")
        np.testing.assert_array_equal(_read_deflated(plain), data)
    expected = np.where(np.arange(1000)[:, None] < 300, data, -1.0)
    with read_artifact(path, "points") as a:
        np.testing.assert_array_equal(a["lzf"], data)
        np.testing.assert_array_equal(a["gz"], data)
        np.testing.assert_array_equal(a["rows"], expected)
        np.testing.assert_array_equal(a["deflate_only"], data)
        np.testing.assert_array_equal(a["fletcher"], data)


def test_a_failed_write_removes_the_folders_it_created(tmp_path):
    """`-o new/dir/a.h5` that fails: no empty new/dir is left; a folder that existed, or
    one that holds something else by then, stays."""
    (tmp_path / "kept").mkdir()
    for target, gone, stays in ((tmp_path / "new" / "dir" / "a.h5", tmp_path / "new", None),
                                (tmp_path / "kept" / "sub" / "a.h5", tmp_path / "kept" / "sub",
                                 tmp_path / "kept")):
        with pytest.raises(RuntimeError):
            with ArtifactWriter(target, "points", PROVENANCE) as w:
                w.put("x", np.arange(10), units="-", doc="test")
                raise RuntimeError("boom")
        assert not gone.exists()
        assert stays is None or stays.is_dir()
    busy = tmp_path / "busy" / "a.h5"
    with pytest.raises(RuntimeError):
        with ArtifactWriter(busy, "points", PROVENANCE) as w:
            (busy.parent / "other.txt").write_text("not ours")
            raise RuntimeError("boom")
    assert (busy.parent / "other.txt").is_file() and not busy.exists()


def _write_kept(path, keep, data):
    with ArtifactWriter(path, "points", PROVENANCE, keep=keep) as w:
        for name, a in data.items():
            w.put(name, a, units="mm", doc="d")


def test_kept_datasets_equal_the_files_and_are_taken_once(tmp_path):
    """A stage in the same process reads what the last one wrote from memory (`Kept`):
    the same values, dtype and C layout as the file gives, once; then the file again."""
    rng = np.random.default_rng(3)
    hwk = np.moveaxis(rng.normal(size=(2, 40, 60)).astype(np.float32), 0, 2)  # a view
    data = {"cam1/point": hwk, "cam1/status": rng.integers(0, 5, (40, 60, 2)).astype(np.uint8),
            "cam1/small": np.arange(6, dtype=np.int32)}
    keep, path = Kept(), tmp_path / "p.h5"
    _write_kept(path, keep, data)
    with read_artifact(path, "points") as f:
        from_file = {n: f[n] for n in data}
    with read_artifact(path, "points", keep) as a:
        assert a.attrs["kind"] == "points"  # attributes still come from the file
        for n, want in from_file.items():
            got = a[n]
            assert got.dtype == want.dtype and got.flags.c_contiguous
            np.testing.assert_array_equal(got, want)
    keep, path = Kept(), tmp_path / "q.h5"
    _write_kept(path, keep, data)
    with read_artifact(path, "points", keep) as a:
        assert a["cam1/point"] is not hwk  # the view was made contiguous, as read
        assert a["cam1/status"] is data["cam1/status"]  # no copy where none is needed
        second = a["cam1/status"]  # a name is taken once: then the file is read
        assert second is not data["cam1/status"]
        np.testing.assert_array_equal(second, data["cam1/status"])
    with read_artifact(path, "points", keep) as again:  # taken: from the file now
        assert again["cam1/point"] is not hwk
        np.testing.assert_array_equal(again["cam1/point"], hwk)


def test_kept_datasets_of_a_replaced_file_are_not_used(tmp_path):
    """If the file changed after it was written (another run, by hand), it is read."""
    keep, path = Kept(), tmp_path / "p.h5"
    _write_kept(path, keep, {"cam1/x": np.zeros(5000, np.float32)})
    _write_kept(path, None, {"cam1/x": np.ones(5000, np.float32)})  # replaced, not kept
    with read_artifact(path, "points", keep) as a:
        np.testing.assert_array_equal(a["cam1/x"], np.ones(5000, np.float32))


def test_nothing_is_kept_from_a_failed_write(tmp_path):
    """A rewrite that fails leaves the file and what is kept of it as they were."""
    keep, path = Kept(), tmp_path / "p.h5"
    _write_kept(path, keep, {"cam1/x": np.ones(5000, np.float32)})
    with pytest.raises(RuntimeError):
        with ArtifactWriter(path, "points", PROVENANCE, keep=keep) as w:
            w.put("cam1/x", np.zeros(5000, np.float32), units="1", doc="d")
            raise RuntimeError("boom")
    with read_artifact(path, "points", keep) as a:
        np.testing.assert_array_equal(a["cam1/x"], np.ones(5000, np.float32))


def test_a_kept_scalar_reads_back_as_from_the_file(tmp_path):
    keep, path = Kept(), tmp_path / "s.h5"
    _write_kept(path, keep, {"cam1/n": np.float64(2.5), "cam1/v": np.arange(3)})
    with read_artifact(path, "points") as f:
        want = f["cam1/n"]
    with read_artifact(path, "points", keep) as a:
        got = a["cam1/n"]
        assert type(got) is type(want) and got == want and np.ndim(got) == 0


def test_an_output_that_is_one_of_its_inputs_is_refused_and_left_alone(tmp_path):
    """`triangulate ... -o peaks.h5` (a typo) must not replace the peaks it reads."""
    from turbid3d_cli.errors import InputError

    src = tmp_path / "peaks.h5"
    src.write_bytes(b"the scan's output")
    prov = {"stage": "triangulate", "inputs": [{"path": str(tmp_path / "." / "peaks.h5")}]}
    with pytest.raises(InputError, match="is an input of this points artifact"):
        ArtifactWriter(src, "points", prov)
    assert src.read_bytes() == b"the scan's output"


@pytest.mark.parametrize("kind", [OSError, RuntimeError])
def test_a_full_disk_found_by_hdf5_is_the_file_systems_error_for_the_artifact(tmp_path,
                                                                               kind):
    """HDF5 finds a full disk when the file is closed (its cache is flushed); h5py's error
    names the temporary and hides errno 28 in its text (an OSError, or for some a
    RuntimeError). It comes out as ENOSPC for the artifact's own path, and neither the
    artifact nor its temporary is left."""
    import errno

    final = tmp_path / "peaks.h5"
    with pytest.raises(OSError) as err:
        with ArtifactWriter(final, "peaks", {"stage": "test", "inputs": []}) as w:
            w.put("a", np.arange(10.0), units="-", doc="-")
            real = w.file.close

            def full(*a):
                real()
                raise kind(f"Can't close file (file write failed: time = now, filename = "
                              f"'{tmp_path}/.peaks.h5.x.h5', file descriptor = 7, errno = 28, "
                              f"error message = 'No space left on device', buf = 0x1, "
                              f"total write size = 4096)")

            w.file.close = full
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(final)
    assert err.value.strerror == "No space left on device"
    assert list(tmp_path.iterdir()) == []
