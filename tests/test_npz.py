"""The ``.npz`` writer and its run-length deflate, read back by zlib, zipfile and numpy.load."""

from __future__ import annotations

import zipfile
import zlib

import numpy as np
import pytest

from kgdata.io.deflate import bool_runs, crc32_runs, deflate_runs
from kgdata.io.npz import SparseBool, Streamed, write_npz

EDGE_LENGTHS = (0, 1, 2, 3, 4, 10, 11, 114, 115, 226, 227, 257, 258, 259, 260, 261, 516, 517, 518)


def test_deflate_runs_inflates_to_the_runs():
    rng = np.random.default_rng(0)
    for _ in range(200):
        count = int(rng.integers(0, 30))
        lengths = rng.choice([*EDGE_LENGTHS, int(rng.integers(0, 50_000))], count)
        values = rng.integers(0, 256, count).astype(np.uint8)
        prefix = rng.integers(0, 256, int(rng.integers(0, 300))).astype(np.uint8).tobytes()
        stream = deflate_runs(prefix, values, lengths)
        assert zlib.decompress(stream, wbits=-15) == prefix + np.repeat(values, lengths).tobytes()


def test_deflate_runs_is_compact_on_long_runs():
    # 13 bits of copy per 258 equal bytes: ~0.6 % of the input
    stream = deflate_runs(b"", np.asarray([1], np.uint8), np.asarray([10_000_000]))
    assert len(stream) < 10_000_000 * 13 / 8 / 258 * 1.01 + 16


def test_bool_runs_describe_the_array():
    rng = np.random.default_rng(1)
    for size in (1, 7, 1000):
        for count in (0, 1, size // 3, size):
            positions = np.sort(rng.choice(size, count, replace=False))
            for fill in (True, False):
                dense = np.full(size, fill)
                dense[positions] = not fill
                values, lengths = bool_runs(size, positions, fill)
                assert lengths.sum() == size and (lengths >= 0).all()
                assert (np.repeat(values.astype(bool), lengths) == dense).all()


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


def test_crc32_runs_equals_zlib():
    rng = np.random.default_rng(3)
    for _ in range(200):
        count = int(rng.integers(0, 30))
        lengths = rng.choice([*EDGE_LENGTHS, 15, 16, 17, int(rng.integers(0, 1 << 22))], count)
        values = rng.integers(0, 256, count).astype(np.uint8)
        prefix = rng.integers(0, 256, int(rng.integers(0, 100))).astype(np.uint8).tobytes()
        start = int(rng.integers(0, 1 << 32))
        data = prefix + np.repeat(values, lengths).tobytes()
        assert crc32_runs(prefix, values, lengths, start) == zlib.crc32(data, start)
