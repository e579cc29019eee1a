"""``kgdata.io.npz``: the one ``.npz`` writer, read back by zipfile and numpy.load."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from kgdata.io.deflate import deflate_runs
from kgdata.io.npz import SparseBool, Streamed, write_npz


def test_npz_reads_back_with_numpy_and_checks_crc(tmp_path):
    rng = np.random.default_rng(2)
    floats = rng.normal(size=(1001, 7, 3)).astype(np.float32)
    shape = (300, 30, 12, 4)
    positions = np.sort(rng.choice(int(np.prod(shape)), 5000, replace=False))
    grid = np.ones(int(np.prod(shape)), bool)
    grid[positions] = False
    members = lambda: [  # noqa: E731 - fresh iterators for each write
        Streamed("ids", np.int32, (3,), iter([np.arange(3, dtype=np.int32)])),
        Streamed("floats", np.float32, floats.shape, iter([floats[:400], floats[400:]])),
        SparseBool("arr_0", shape, positions),
        SparseBool("empty", (0, 3), np.zeros(0, np.int64)),
        Streamed("scalar", np.float32, (), iter([np.float32(2.5)])),
        Streamed("text", np.asarray("kgdata").dtype, (), iter([np.asarray("kgdata")]))]
    path = tmp_path / "a.npz"
    write_npz(path, members())
    with zipfile.ZipFile(path) as zf:
        assert zf.testzip() is None  # every member's CRC-32
        assert all(info.compress_type == zipfile.ZIP_DEFLATED for info in zf.infolist())
    with np.load(path, allow_pickle=False) as data:
        assert data.files == ["ids", "floats", "arr_0", "empty", "scalar", "text"]
        assert (data["ids"] == [0, 1, 2]).all() and (data["floats"] == floats).all()
        assert data["arr_0"].shape == shape and (data["arr_0"].ravel() == grid).all()
        assert data["empty"].shape == (0, 3)
        assert data["scalar"] == 2.5 and str(data["text"]) == "kgdata"
    first = path.read_bytes()
    write_npz(path, members())
    assert path.read_bytes() == first  # deterministic


def test_npz_keeps_non_ascii_names(tmp_path):
    path = tmp_path / "names.npz"
    write_npz(path, [Streamed("grün", np.int8, (2,), iter([np.zeros(2, np.int8)]))])
    with np.load(path) as data:
        assert data.files == ["grün"]


def test_npz_rejects_blocks_that_do_not_fit(tmp_path):
    path = tmp_path / "bad.npz"
    with pytest.raises(ValueError, match="rows"):
        write_npz(path, [Streamed("a", np.float32, (5, 2), iter([np.zeros((3, 2))]))])
    with pytest.raises(ValueError, match="does not fit"):
        write_npz(path, [Streamed("a", np.float32, (5, 2), iter([np.zeros((5, 3))]))])
    for positions in ([3, 3], [5, 2], [-1], [10]):  # repeated, unsorted, out of range
        with pytest.raises(ValueError, match="positions"):
            write_npz(path, [SparseBool("a", (10,), np.asarray(positions))])
    with pytest.raises(ValueError, match="run lengths"):
        deflate_runs(b"", np.asarray([1], np.uint8), np.asarray([-1]))
    assert not path.exists()  # nothing half-written left under the name
