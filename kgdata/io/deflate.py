"""Raw deflate streams (RFC 1951) of bytes given as runs, in one compiled pass.

zlib compresses what it is handed byte by byte: a scene's collision grids, ~10^8 booleans of
which 99 % are ``True``, cost it ~0.4 s per frame at level 6, half of a frame's labelling. Here
the stream is written from the runs themselves, without the bytes: each run is its first byte
as a literal and the rest as copies of distance 1 (length <= 258), all in one fixed-Huffman
block (RFC 1951 section 3.2.6), about 13 bits per 258 equal bytes. Any inflater reads it (zlib,
:mod:`zipfile`, ``numpy.load``). The archive's CRC-32 comes from the runs too
(:func:`crc32_runs`: the CRC register's map for 2^k equal bytes, tabulated once).
"""

from __future__ import annotations

import numba
import numpy as np

from kgdata.compiled import listen

listen()  # count this process's compilations of the kernels below

#: RFC 1951 3.2.5: base length and extra bits of length symbols 257..285.
_LENGTH_BASE = (3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83,
                99, 115, 131, 163, 195, 227, 258)
_LENGTH_EXTRA = (0,) * 8 + (1,) * 4 + (2,) * 4 + (3,) * 4 + (4,) * 4 + (5,) * 4 + (0,)
MAX_COPY = 258
#: Runs are shorter than 2^_CRC_LEVELS bytes (1 TiB).
_CRC_LEVELS = 40


def _reversed_bits(code: int, count: int) -> int:
    return int(f"{code:0{count}b}"[::-1], 2)


def _fixed_tables() -> tuple[np.ndarray, ...]:
    """Fixed-Huffman codes (bit-reversed, to be written LSB first) of the 288 literal/length
    symbols and, per copy length 3..258, its symbol, extra-bit count and extra value."""
    codes = np.zeros(288, np.int64)
    sizes = np.zeros(288, np.int64)
    for symbol in range(288):
        if symbol < 144:
            code, size = 0x30 + symbol, 8
        elif symbol < 256:
            code, size = 0x190 + symbol - 144, 9
        elif symbol < 280:
            code, size = symbol - 256, 7
        else:
            code, size = 0xC0 + symbol - 280, 8
        codes[symbol], sizes[symbol] = _reversed_bits(code, size), size
    length_symbol = np.zeros(MAX_COPY + 1, np.int64)
    length_extra = np.zeros(MAX_COPY + 1, np.int64)
    length_value = np.zeros(MAX_COPY + 1, np.int64)
    for k, base in enumerate(_LENGTH_BASE):
        top = _LENGTH_BASE[k + 1] if k + 1 < len(_LENGTH_BASE) else MAX_COPY + 1
        length_symbol[base:top] = 257 + k
        length_extra[base:top] = _LENGTH_EXTRA[k]
        length_value[base:top] = np.arange(top - base)
    return codes, sizes, length_symbol, length_extra, length_value


_TABLES = _fixed_tables()


@numba.njit(cache=True)
def _encode(prefix, values, lengths, codes, sizes, length_symbol, length_extra, length_value,
            out):
    """Bytes written to ``out``: the block header, ``prefix`` as literals, the runs, the end."""
    acc, used, pos = 3, 3, 0  # BFINAL = 1, BTYPE = 01 (fixed Huffman), LSB first
    for i in range(len(prefix) + len(values)):
        if i < len(prefix):
            symbol, run = prefix[i], 1
        else:
            symbol, run = values[i - len(prefix)], lengths[i - len(prefix)]
        left = run
        while left > 0:
            if left == run or left < 3:  # the run's first byte, or too few left to copy
                acc |= codes[symbol] << used
                used += sizes[symbol]
                left -= 1
            else:
                length = min(left, MAX_COPY)
                s = length_symbol[length]
                acc |= codes[s] << used
                used += sizes[s]
                acc |= length_value[length] << used
                used += length_extra[length]
                used += 5  # distance 1: distance code 0 in five bits, no extra bits
                left -= length
            while used >= 8:
                out[pos] = acc & 0xFF
                acc >>= 8
                used -= 8
                pos += 1
    used += sizes[256]  # end of block: code 0000000
    while used > 0:
        out[pos] = acc & 0xFF
        acc >>= 8
        used -= 8
        pos += 1
    return pos


def deflate_runs(prefix: bytes, values: np.ndarray, lengths: np.ndarray) -> bytes:
    """Raw deflate stream (no zlib header; ``wbits = -15``) of ``prefix`` followed by
    ``values[i]`` repeated ``lengths[i]`` times, for all i.

    values: (R,) uint8; lengths: (R,) int64 >= 0 (zero-length runs are skipped).
    """
    values = np.ascontiguousarray(values, np.uint8)
    lengths = _checked_lengths(lengths)
    head = np.frombuffer(prefix, np.uint8)
    # worst case per run: three 9-bit literals and an 18-bit copy per 258 bytes, plus one
    bound = 8 + (9 * len(head) + int(np.sum(27 + 18 * (lengths // MAX_COPY + 1)))) // 8
    out = np.empty(bound, np.uint8)
    size = _encode(head, values, lengths, *_TABLES, out)
    return out[:size].tobytes()


def _checked_lengths(lengths: np.ndarray) -> np.ndarray:
    lengths = np.ascontiguousarray(lengths, np.int64)
    if len(lengths) and (lengths.min() < 0 or lengths.max() >= 1 << _CRC_LEVELS):
        raise ValueError(f"run lengths must be in [0, 2^{_CRC_LEVELS})")
    return lengths


def bool_runs(size: int, positions: np.ndarray, fill: bool) -> tuple[np.ndarray, np.ndarray]:
    """Runs of a flat bool array of ``size`` that is ``fill`` everywhere but at ``positions``
    (sorted, unique): (R,) uint8 values and (R,) int64 lengths, alternating values."""
    positions = np.asarray(positions, np.int64)
    if not len(positions):
        return np.asarray([fill], np.uint8), np.asarray([size], np.int64)
    breaks = np.flatnonzero(np.diff(positions) != 1)
    starts = positions[np.r_[0, breaks + 1]]
    ends = positions[np.r_[breaks, len(positions) - 1]] + 1  # exclusive
    gaps = starts - np.r_[0, ends[:-1]]  # the fill run before each exception run
    lengths = np.empty(2 * len(starts) + 1, np.int64)
    lengths[0:-1:2], lengths[1::2], lengths[-1] = gaps, ends - starts, size - ends[-1]
    values = np.empty(len(lengths), np.uint8)
    values[0::2], values[1::2] = fill, not fill
    return values, lengths


def _crc_tables(levels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CRC-32 (zlib's: reflected 0xEDB88320) as maps of the register, for runs of equal bytes.

    One byte b maps the register r to A r ^ T[b], A linear over GF(2). Returned: T (256,); for
    n = 2^k bytes of b the map r -> A^n r ^ V[k, b], A^n as four byte-sliced lookup tables
    (levels, 4, 256) and V (levels, 256), all uint32.
    """
    table = np.zeros(256, np.uint64)
    for byte in range(256):
        r = byte
        for _ in range(8):
            r = (r >> 1) ^ (0xEDB88320 if r & 1 else 0)
        table[byte] = r
    bits = (np.arange(256)[:, None] >> np.arange(8)[None, :]) & 1  # (256, 8)

    def sliced(columns: np.ndarray) -> np.ndarray:  # (32,) images of the unit vectors
        out = np.zeros((4, 256), np.uint64)
        for j in range(4):
            picked = np.where(bits == 1, columns[None, 8 * j:8 * j + 8], 0)
            out[j] = np.bitwise_xor.reduce(picked, axis=1)
        return out

    def apply(maps: np.ndarray, r: np.ndarray) -> np.ndarray:
        return (maps[0][r & 255] ^ maps[1][(r >> 8) & 255] ^ maps[2][(r >> 16) & 255]
                ^ maps[3][(r >> 24) & 255])

    units = np.uint64(1) << np.arange(32, dtype=np.uint64)
    columns = table[units & np.uint64(255)] ^ (units >> np.uint64(8))  # A on the unit vectors
    maps = np.zeros((levels, 4, 256), np.uint64)
    runs = np.zeros((levels, 256), np.uint64)
    runs[0] = table
    for k in range(levels):
        maps[k] = sliced(columns)
        if k + 1 < levels:  # doubling: A^2n = A^n A^n, V_2n = A^n V_n ^ V_n
            runs[k + 1] = apply(maps[k], runs[k]) ^ runs[k]
            columns = apply(maps[k], columns)
    return table.astype(np.uint32), maps.astype(np.uint32), runs.astype(np.uint32)


_CRC = _crc_tables(_CRC_LEVELS)


@numba.njit(cache=True)
def _crc32(prefix, values, lengths, table, maps, runs, crc):
    r = np.uint32(crc) ^ np.uint32(0xFFFFFFFF)
    for i in range(len(prefix)):
        r = table[(r ^ prefix[i]) & 0xFF] ^ (r >> np.uint32(8))
    for i in range(len(values)):
        b, n = values[i], lengths[i]
        if n < 16:  # byte by byte
            for _ in range(n):
                r = table[(r ^ b) & 0xFF] ^ (r >> np.uint32(8))
            continue
        k = 0
        while n > 0:
            if n & 1:
                r = (maps[k, 0, r & 0xFF] ^ maps[k, 1, (r >> np.uint32(8)) & 0xFF]
                     ^ maps[k, 2, (r >> np.uint32(16)) & 0xFF]
                     ^ maps[k, 3, (r >> np.uint32(24)) & 0xFF] ^ runs[k, b])
            n >>= 1
            k += 1
    return r ^ np.uint32(0xFFFFFFFF)


def crc32_runs(prefix: bytes, values: np.ndarray, lengths: np.ndarray, crc: int = 0) -> int:
    """``zlib.crc32`` of the bytes :func:`deflate_runs` encodes, continuing ``crc``, without
    making them: a run of n equal bytes costs one table step per set bit of n."""
    return int(_crc32(np.frombuffer(prefix, np.uint8), np.ascontiguousarray(values, np.uint8),
                      _checked_lengths(lengths), *_CRC, crc))
