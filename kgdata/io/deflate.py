"""Raw deflate streams (RFC 1951) of bytes given as runs, and their CRC-32, in one compiled pass.

zlib compresses what it is handed byte by byte: a scene's collision grids, ~10^8 booleans of
which 99 % are ``True``, cost it ~0.4 s per frame at level 6, half of a frame's labelling. Here
the stream is written from the runs themselves, without the bytes: each run is its first byte
as a literal and the rest as copies of distance 1 (length <= 258), all in one fixed-Huffman
block (RFC 1951 section 3.2.6), about 13 bits per 258 equal bytes. Any inflater reads it (zlib,
:mod:`zipfile`, ``numpy.load``). The archive's CRC-32 comes from the runs in the same pass: n
equal bytes map the CRC register affinely, and those maps are tabulated once (every n below
256, and n = 2^k). A grid's runs are mostly 1 to 15 bytes and their lengths follow no pattern,
so the pass avoids branching on them: a run of up to 259 bytes is one table look-up for its
code and one for its CRC map.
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
#: Runs shorter than 2^_SHORT_BITS bytes take one tabulated CRC map; longer ones one more per
#: set bit of their length above those.
_SHORT_BITS = 8
_SHORT = 1 << _SHORT_BITS


def _reversed_bits(code: int, count: int) -> int:
    return int(f"{code:0{count}b}"[::-1], 2)


def _fixed_tables() -> tuple[np.ndarray, ...]:
    """Fixed-Huffman codes (bit-reversed, to be written LSB first): per literal/length symbol
    (288) its code (uint64) and size in bits; per copy length 3..258 at distance 1 its whole
    code (the length symbol's code, its extra value, the distance code 0 in five bits) and
    size."""
    codes = np.zeros(288, np.uint64)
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
    copy_codes = np.zeros(MAX_COPY + 1, np.uint64)
    copy_sizes = np.zeros(MAX_COPY + 1, np.int64)
    for k, base in enumerate(_LENGTH_BASE):
        top = _LENGTH_BASE[k + 1] if k + 1 < len(_LENGTH_BASE) else MAX_COPY + 1
        symbol = 257 + k
        for length in range(base, top):
            copy_codes[length] = int(codes[symbol]) | ((length - base) << int(sizes[symbol]))
            copy_sizes[length] = sizes[symbol] + _LENGTH_EXTRA[k] + 5
    return codes, sizes, copy_codes, copy_sizes


_CODES = _fixed_tables()


def _crc_tables(levels: int) -> tuple[np.ndarray, ...]:
    """CRC-32 (zlib's: reflected 0xEDB88320) as maps of the register, for runs of equal bytes.

    One byte b maps the register r to A r ^ T[b], A linear over GF(2); n bytes of b map it to
    A^n r ^ V_n[b]. Returned, all uint32, A^n as four byte-sliced lookup tables: T (256,);
    for n < :data:`_SHORT` (every n) A^n (_SHORT, 4, 256) and V_n (_SHORT, 256); for
    n = 2^k A^n (levels, 4, 256) and V_n (levels, 256).
    """
    table = np.zeros(256, np.uint64)
    for byte in range(256):
        r = byte
        for _ in range(8):
            r = (r >> 1) ^ (0xEDB88320 if r & 1 else 0)
        table[byte] = r
    bits = (np.arange(256)[:, None] >> np.arange(8)[None, :]) & 1  # (256, 8)

    def sliced(columns: np.ndarray) -> np.ndarray:  # (..., 32) images of the unit vectors
        out = np.zeros((*columns.shape[:-1], 4, 256), np.uint64)
        for j in range(4):
            picked = np.where(bits == 1, columns[..., None, 8 * j:8 * j + 8], 0)
            out[..., j, :] = np.bitwise_xor.reduce(picked, axis=-1)
        return out

    def apply(maps: np.ndarray, r: np.ndarray) -> np.ndarray:
        return (maps[0][r & 255] ^ maps[1][(r >> 8) & 255] ^ maps[2][(r >> 16) & 255]
                ^ maps[3][(r >> 24) & 255])

    units = np.uint64(1) << np.arange(32, dtype=np.uint64)
    columns = table[units & np.uint64(255)] ^ (units >> np.uint64(8))  # A on the unit vectors
    one = sliced(columns)
    short_columns = np.zeros((_SHORT, 32), np.uint64)
    short_runs = np.zeros((_SHORT, 256), np.uint64)
    short_columns[0] = units
    for n in range(1, _SHORT):  # A^n = A A^(n-1), V_n = A V_(n-1) ^ T
        short_columns[n] = apply(one, short_columns[n - 1])
        short_runs[n] = apply(one, short_runs[n - 1]) ^ table
    maps = np.zeros((levels, 4, 256), np.uint64)
    runs = np.zeros((levels, 256), np.uint64)
    runs[0] = table
    for k in range(levels):
        maps[k] = sliced(columns)
        if k + 1 < levels:  # doubling: A^2n = A^n A^n, V_2n = A^n V_n ^ V_n
            runs[k + 1] = apply(maps[k], runs[k]) ^ runs[k]
            columns = apply(maps[k], columns)
    return tuple(a.astype(np.uint32) for a in (table, sliced(short_columns), short_runs, maps,
                                               runs))


_CRC = _crc_tables(_CRC_LEVELS)


@numba.njit(cache=True, inline="always")
def _put(words, w, acc, used, bits, count):
    """Append ``count`` <= 32 ``bits`` to the register ``acc`` (``used`` < 64 bits held),
    stored as ``words[w]`` and restarted with the bits that did not fit once it fills:
    (w, acc, used) after. Branch-free: ``words[w]`` is stored every time (a mispredicted
    branch per filled word had cost more than the whole rest of a run)."""
    acc |= bits << np.uint64(used)
    total = used + count
    full = total >= 64
    words[w] = acc
    w += full
    used = total - 64 * full
    spill = bits >> np.uint64((count - used) & 63)
    acc = spill if full else acc
    return w, acc, used


@numba.njit(cache=True, inline="always")
def _crc_map(maps, k, r, offset):
    """The register ``r`` through the map ``maps[k]`` (byte-sliced), plus ``offset``."""
    return (maps[k, 0, r & 0xFF] ^ maps[k, 1, (r >> np.uint32(8)) & 0xFF]
            ^ maps[k, 2, (r >> np.uint32(16)) & 0xFF] ^ maps[k, 3, (r >> np.uint32(24)) & 0xFF]
            ^ offset)


@numba.njit(cache=True)
def _encode(prefix, values, lengths, crc, codes, sizes, copy_codes, copy_sizes, table,
            short_maps, short_runs, maps, runs, out):
    """Write the block to ``out`` ((N,) uint64 words, filled LSB first): its header,
    ``prefix`` as literals, the runs, the end of block. Returns its size in bytes and the
    CRC-32 of the bytes, continuing ``crc``.

    A run is its first byte as a literal, then copies of ``min(left, 258)`` at distance 1
    while at least 3 bytes are left, then the last one or two as literals. A run of up to 259
    bytes is one literal and one copy or up to two literals, at most 27 bits: it is appended
    at once, without a branch on its length.
    """
    r = np.uint32(crc) ^ np.uint32(0xFFFFFFFF)
    word, acc, used = _put(out, 0, np.uint64(0), 0, np.uint64(3), 3)  # BFINAL, fixed Huffman
    for i in range(len(prefix)):
        word, acc, used = _put(out, word, acc, used, codes[prefix[i]], sizes[prefix[i]])
        r = table[(r ^ prefix[i]) & 0xFF] ^ (r >> np.uint32(8))
    for i in range(len(values)):
        value, left = values[i], lengths[i]
        low = left & (_SHORT - 1)  # the CRC of the run: its first n mod 256 bytes at once,
        r = _crc_map(short_maps, low, r, short_runs[low, value])
        k, high = _SHORT_BITS, left >> _SHORT_BITS
        while high > 0:  # then 2^k bytes per set bit k above those
            if high & 1:
                r = _crc_map(maps, k, r, runs[k, value])
            high >>= 1
            k += 1
        if left == 0:
            continue
        code, size = codes[value], sizes[value]
        left -= 1  # after the run's first literal
        head, head_size = code, size
        if left > MAX_COPY:  # a long run: copies of 258 until the rest fits one copy
            word, acc, used = _put(out, word, acc, used, code, size)
            long_code, long_size = copy_codes[MAX_COPY], copy_sizes[MAX_COPY]
            while left > 2 * MAX_COPY:
                word, acc, used = _put(out, word, acc, used,
                                       long_code | (long_code << np.uint64(long_size)),
                                       2 * long_size)
                left -= 2 * MAX_COPY
            if left > MAX_COPY:
                word, acc, used = _put(out, word, acc, used, long_code, long_size)
                left -= MAX_COPY
            head, head_size = np.uint64(0), 0
        # the rest: a copy (>= 3 bytes) or up to two literals
        repeated = min(left, 2)
        literals = (code | (code << np.uint64(size))) & (
            (np.uint64(1) << np.uint64(size * repeated)) - np.uint64(1))
        tail = copy_codes[left] if left >= 3 else literals
        tail_size = copy_sizes[left] if left >= 3 else size * repeated
        word, acc, used = _put(out, word, acc, used, head | (tail << np.uint64(head_size)),
                               head_size + tail_size)
    word, acc, used = _put(out, word, acc, used, codes[256], sizes[256])  # end of block
    out[word] = acc
    return 8 * word + (used + 7) // 8, r ^ np.uint32(0xFFFFFFFF)


def deflate_runs(prefix: bytes, values: np.ndarray, lengths: np.ndarray,
                 crc: int = 0) -> tuple[bytes, int]:
    """Raw deflate stream (no zlib header; ``wbits = -15``) of ``prefix`` followed by
    ``values[i]`` repeated ``lengths[i]`` times, for all i, and ``zlib.crc32`` of those bytes
    continuing ``crc``, without making them.

    values: (R,) uint8; lengths: (R,) int64 in [0, 2^40) (zero-length runs are skipped).
    """
    values = np.ascontiguousarray(values, np.uint8)
    lengths = np.ascontiguousarray(lengths, np.int64)
    if len(lengths) and (lengths.min() < 0 or lengths.max() >= 1 << _CRC_LEVELS):
        raise ValueError(f"run lengths must be in [0, 2^{_CRC_LEVELS})")
    head = np.frombuffer(prefix, np.uint8)
    # worst case: 3 header bits, a 9-bit literal per prefix byte, per run a literal and a
    # copy or two literals (<= 27 bits) after 13 bits per 258 bytes, the 7-bit end
    bits = 10 + 9 * len(head) + 27 * len(lengths) + 13 * (int(lengths.sum()) // MAX_COPY)
    out = np.empty(bits // 64 + 2, np.uint64)
    size, crc = _encode(head, values, lengths, crc, *_CODES, *_CRC, out)
    return out.astype("<u8", copy=False).view(np.uint8)[:size].tobytes(), int(crc)


def bool_runs(size: int, positions: np.ndarray, fill: bool) -> tuple[np.ndarray, np.ndarray]:
    """Runs of a flat bool array of ``size`` that is ``fill`` everywhere but at ``positions``
    ((K,) int64, sorted, unique, in [0, size); ValueError otherwise): (R,) uint8 values and
    (R,) int64 lengths, alternating ``fill`` and not, first and last ``fill`` (maybe empty)."""
    positions = np.ascontiguousarray(positions, np.int64)
    values = np.empty(2 * len(positions) + 1, np.uint8)
    lengths = np.empty(2 * len(positions) + 1, np.int64)
    count = _bool_runs(positions, size, fill, values, lengths)
    if count < 0:
        raise ValueError(f"positions must be sorted, unique and in [0, {size})")
    return values[:count], lengths[:count]


@numba.njit(cache=True)
def _bool_runs(positions, size, fill, values, lengths):
    """Fill ``values``/``lengths`` with the runs; their count, or -1 for bad positions."""
    count, end, start = 0, 0, 0  # the exceptions' current run: [start, end)
    for i in range(len(positions)):
        at = positions[i]
        if at < end or at >= size:  # below the last one (or negative), or past the end
            return -1
        if at > end or i == 0:  # a new run of exceptions, after a run of fill
            if i > 0:
                lengths[count] = end - start
                values[count] = not fill
                count += 1
            values[count], lengths[count] = fill, at - end
            count += 1
            start = at
        end = at + 1
    if len(positions):
        values[count], lengths[count] = not fill, end - start
        count += 1
    values[count], lengths[count] = fill, size - end
    return count + 1
