"""``kgdata.io.deflate``: the run-length deflate and its CRC, read back by zlib."""

from __future__ import annotations

import zlib

import numpy as np

from kgdata.io.deflate import bool_runs, deflate_runs

EDGE_LENGTHS = (0, 1, 2, 3, 4, 10, 11, 114, 115, 226, 227, 255, 256, 257, 258, 259, 260, 261, 512,
                516, 517, 518, 774, 775, 776)


def test_deflate_runs_inflates_to_the_runs():
    rng = np.random.default_rng(0)
    for _ in range(200):
        count = int(rng.integers(0, 30))
        lengths = rng.choice([*EDGE_LENGTHS, int(rng.integers(0, 50_000))], count)
        values = rng.integers(0, 256, count).astype(np.uint8)
        prefix = rng.integers(0, 256, int(rng.integers(0, 300))).astype(np.uint8).tobytes()
        stream, _ = deflate_runs(prefix, values, lengths)
        assert zlib.decompress(stream, wbits=-15) == prefix + np.repeat(values, lengths).tobytes()


def test_deflate_runs_is_compact_on_long_runs():
    # 13 bits of copy per 258 equal bytes: ~0.6 % of the input
    stream, _ = deflate_runs(b"", np.asarray([1], np.uint8), np.asarray([10_000_000]))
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


def test_deflate_runs_crc_equals_zlib():
    rng = np.random.default_rng(3)
    for _ in range(200):
        count = int(rng.integers(0, 30))
        lengths = rng.choice([*EDGE_LENGTHS, 15, 16, 17, int(rng.integers(0, 1 << 22))], count)
        values = rng.integers(0, 256, count).astype(np.uint8)
        prefix = rng.integers(0, 256, int(rng.integers(0, 100))).astype(np.uint8).tobytes()
        start = int(rng.integers(0, 1 << 32))
        data = prefix + np.repeat(values, lengths).tobytes()
        assert deflate_runs(prefix, values, lengths, start)[1] == zlib.crc32(data, start)
