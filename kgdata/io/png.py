"""PNG files of 8-bit colour photographs (``_color.png``, the contact sheet) in two compiled
passes: the same kind of file cv2 writes with the Sub filter and Huffman-only deflate
(``IMWRITE_PNG_FILTER_SUB``, ``IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY``), ~2.5 times as fast
(640 x 480: ~3.7 ms instead of ~9.9 on a loaded machine, files 0.25 % smaller).

cv2's time goes to zlib's Huffman-only deflate: with its string matching off, what remains is
counting the bytes, building the codes and writing them, which numba loops do faster. The
file:

- the PNG signature, then three chunks (PNG spec section 5: big-endian length, type, data,
  CRC-32 of type and data): ``IHDR`` (width, height, bit depth 8, colour type 2 (RGB),
  compression 0, filter 0, interlace 0), one ``IDAT`` and ``IEND``;
- ``IDAT`` holds a zlib stream (RFC 1950): ``78 01`` (deflate, 32 KiB window, no dictionary),
  the deflate stream, the Adler-32 of the filtered rows, big-endian;
- the filtered rows (PNG spec section 9): per row the filter type 1 (Sub) and, per byte of
  the row's R, G, B samples, its difference (mod 256) from the byte 3 before it (0 before the
  row's first pixel); cv2's arrays are B, G, R, so the channels are reversed on the way;
- the deflate stream (RFC 1951): one dynamic-Huffman block (BTYPE 10, section 3.2.7) per
  :data:`BLOCK_BYTES` of filtered rows (whole rows), the last with BFINAL set. Each block's
  literal/length code covers symbols 0..256 (HLIT 0: literals and end-of-block; no copies are
  written), its codes the canonical codes (section 3.2.2) of the block's byte histogram, at
  most 15 bits; its distance code has two symbols of length 1 (HDIST 1): no distance is ever
  used, but zlib writes at least two so that every inflater accepts the code. The code
  lengths are run-length coded with symbols 16, 17 and 18, themselves Huffman coded (at most
  7 bits).

Every such file decodes, with any PNG reader, to the array given.
"""

from __future__ import annotations

import struct
import zlib

import numba
import numpy as np

from kgdata.compiled import listen

listen()  # count this process's compilations of the kernels below

#: Filtered bytes per deflate block, at most (whole rows; one row at least). A block per
#: 123 KiB (64 rows of 640 pixels) made a frame's file 0.5 % smaller than one block, at
#: ~0.8 ms per block for its code and header in Python: one block per frame, a few per
#: contact sheet.
BLOCK_BYTES = 1 << 20
#: The literal/length symbols written: bytes 0..255 and end-of-block.
_SYMBOLS = 257
_END_OF_BLOCK = 256
#: RFC 1951 3.2.7: the order the code-length code's lengths are written in.
_CODE_LENGTH_ORDER = (16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15)
#: Each 15-bit number's bits in reverse order.
_REVERSED = sum(((np.arange(1 << 15) >> bit) & 1) << (14 - bit) for bit in range(15))
_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: RFC 1950: CM 8 (deflate), CINFO 7 (32 KiB window), FLEVEL 0, FCHECK making it a multiple of 31.
_ZLIB_HEADER = b"\x78\x01"


@numba.njit(cache=True)
def _sub_filter(image, block_rows, out, counts):
    """Sub-filtered rows of a B, G, R ``image`` (H, W, 3) uint8, written as R, G, B to ``out``
    (H * (1 + 3 W),) uint8; ``counts`` (blocks, 257) int64 += each block's byte histogram."""
    height, width = image.shape[0], image.shape[1]
    stride = 1 + 3 * width
    for y in range(height):
        hist = counts[y // block_rows]
        row = y * stride
        out[row] = 1
        hist[1] += 1
        for c in range(3):
            previous = 0
            for x in range(width):
                value = image[y, x, 2 - c]
                byte = (value - previous) & 255
                out[row + 1 + 3 * x + c] = byte
                hist[byte] += 1
                previous = value


@numba.njit(cache=True)
def _put(acc, used, value, bits, out, pos):
    """Append ``bits`` (<= 32) bits of ``value`` to the bit register ``acc`` holding ``used``
    (< 32) bits and store its low 32 bits at ``out[pos]``, moving on a word when it is full;
    returns the new (acc, used, pos). Always storing spares a branch per call."""
    acc |= value << used
    used += bits
    out[pos] = np.uint32(acc & np.uint64(0xFFFFFFFF))
    full = used >> np.uint64(5)  # 1 when a word is complete
    acc >>= full << np.uint64(5)
    return acc, used - (full << np.uint64(5)), pos + full


@numba.njit(cache=True)
def _pack(data, starts, table, headers, header_bits, out):
    """Write the deflate blocks to ``out`` (words of 32 bits, LSB first); returns the stream's
    length in bits.

    Block ``b`` is bytes ``data[starts[b]:starts[b + 1]]``: its header (``header_bits[b]``
    bits of ``headers[b]``, LSB first), each byte's code and the end-of-block code;
    ``table[b, symbol]`` (uint64) holds a code (bit-reversed: deflate writes a Huffman code
    from its most significant bit on, into an LSB-first stream) in its low 32 bits and its
    length above. Bytes go two at a time: 2 x 15 bits and the register's 31 fit 64 bits."""
    acc, used, pos = np.uint64(0), np.uint64(0), 0
    low, shift = np.uint64(0xFFFFFFFF), np.uint64(32)
    for b in range(len(starts) - 1):
        for i in range((header_bits[b] + 7) // 8):
            bits = min(8, header_bits[b] - 8 * i)
            acc, used, pos = _put(acc, used, np.uint64(headers[b, i]), np.uint64(bits), out, pos)
        code = table[b]
        start, stop = starts[b], starts[b + 1]
        for i in range(start, stop - 1, 2):
            first, second = code[data[i]], code[data[i + 1]]
            size = first >> shift
            acc, used, pos = _put(acc, used, (first & low) | ((second & low) << size),
                                  size + (second >> shift), out, pos)
        if (stop - start) % 2:
            last = code[data[stop - 1]]
            acc, used, pos = _put(acc, used, last & low, last >> shift, out, pos)
        end = code[_END_OF_BLOCK]
        acc, used, pos = _put(acc, used, end & low, end >> shift, out, pos)
    out[pos] = np.uint32(acc & low)  # what the last word was given after it was stored
    return 32 * pos + used


def huffman_lengths(counts: np.ndarray, limit: int) -> np.ndarray:
    """Huffman code lengths (n,) int64 of symbol counts (n,), none over ``limit`` bits; 0 for
    an unused symbol. At least two symbols get a length (a one-symbol code is incomplete,
    which inflaters reject for literals and code lengths): unused ones count 1 if need be."""
    counts = np.asarray(counts, np.int64).copy()
    for symbol in range(len(counts)):
        if np.count_nonzero(counts) >= 2:
            break
        counts[symbol] = max(counts[symbol], 1)
    used = np.flatnonzero(counts)
    used = used[np.argsort(counts[used], kind="stable")]  # rarest first
    depths = _tree_depths(counts[used].tolist())
    lengths = np.zeros(len(counts), np.int64)
    lengths[used] = _limited(depths, limit)
    return lengths


def _tree_depths(weights: list[int]) -> list[int]:
    """Leaf depths of a Huffman tree of ``weights`` (>= 2, ascending): the two-queue method,
    the merged nodes coming out in ascending order as the leaves do."""
    n = len(weights)
    weight = weights + [0] * (n - 1)  # node n + k: the k-th merge
    parent = [0] * (2 * n - 1)
    leaf, merged = 0, n
    for node in range(n, 2 * n - 1):
        pair = []
        for _ in range(2):
            if leaf < n and (merged == node or weight[leaf] <= weight[merged]):
                pair.append(leaf)
                leaf += 1
            else:
                pair.append(merged)
                merged += 1
        weight[node] = weight[pair[0]] + weight[pair[1]]
        parent[pair[0]] = parent[pair[1]] = node
    depth = [0] * (2 * n - 1)
    for node in range(2 * n - 3, -1, -1):  # parents come after their children: root last
        depth[node] = depth[parent[node]] + 1
    return depth[:n]


def _limited(depths: list[int], limit: int) -> np.ndarray:
    """Code lengths of leaves ordered rarest first, at most ``limit``: the overlong leaves are
    moved up and a shorter leaf moved down to make room, keeping the code complete (JPEG's
    Annex K.3 adjustment); then the lengths are dealt out again, the shortest to the most
    frequent."""
    count = np.bincount(depths, minlength=limit + 1).tolist()  # Python ints: a fast loop
    for bits in range(len(count) - 1, limit, -1):
        while count[bits] > 0:
            shorter = bits - 2
            while count[shorter] == 0:
                shorter -= 1
            count[bits] -= 2  # two leaves at ``bits``: one goes up a level ...
            count[bits - 1] += 1
            count[shorter + 1] += 2  # ... the other joins a shorter leaf moved down a level
            count[shorter] -= 1
    return np.repeat(np.arange(len(count))[::-1], count[::-1])


def canonical_codes(lengths: np.ndarray) -> np.ndarray:
    """RFC 1951 3.2.2's codes (n,) int64 of code lengths (n,), bit-reversed: deflate writes
    a Huffman code from its most significant bit on, into an LSB-first bit stream."""
    bl_count = np.bincount(lengths, minlength=16)
    bl_count[0] = 0
    first = np.zeros(16, np.int64)  # the first code of each length
    for bits in range(1, 16):
        first[bits] = (first[bits - 1] + bl_count[bits - 1]) << 1
    order = np.lexsort((np.arange(len(lengths)), lengths))  # by length, then symbol
    order = order[lengths[order] > 0]
    ranks = np.arange(len(order)) - (np.cumsum(bl_count) - bl_count)[lengths[order]]
    codes = np.zeros(len(lengths), np.int64)
    size = lengths[order]
    codes[order] = _REVERSED[first[size] + ranks] >> (15 - size)
    return codes


def _run_length(lengths: np.ndarray) -> list[tuple[int, int, int]]:
    """The code lengths as (code-length symbol, extra value, extra bits) (RFC 1951 3.2.7):
    16 repeats the previous length 3..6 times, 17 writes 3..10 zeros, 18 11..138 zeros."""
    out: list[tuple[int, int, int]] = []
    i = 0
    while i < len(lengths):
        value, run = int(lengths[i]), 1
        while i + run < len(lengths) and lengths[i + run] == value:
            run += 1
        i += run
        if value == 0:
            while run >= 11:
                out.append((18, min(run, 138) - 11, 7))
                run -= min(run, 138)
            if run >= 3:
                out.append((17, run - 3, 3))
                run = 0
        else:
            out.append((value, 0, 0))
            run -= 1
            while run >= 3:
                out.append((16, min(run, 6) - 3, 2))
                run -= min(run, 6)
        out += [(value, 0, 0)] * run
    return out


def block_header(lengths: np.ndarray, final: bool) -> tuple[np.ndarray, int]:
    """A dynamic block's header (RFC 1951 3.2.7) for literal/length code lengths (257,):
    its bytes (LSB first) and its length in bits."""
    sequence = _run_length(np.concatenate([lengths, [1, 1]]))  # two distance codes, 1 bit
    cl_counts = np.bincount([s for s, _, _ in sequence], minlength=19)
    cl_lengths = huffman_lengths(cl_counts, 7)
    cl_codes = canonical_codes(cl_lengths)
    ordered = [int(cl_lengths[s]) for s in _CODE_LENGTH_ORDER]
    hclen = max(4, 19 - next((k for k, v in enumerate(reversed(ordered)) if v), 19))
    fields = [(int(final), 1), (2, 2), (len(lengths) - 257, 5), (1, 5), (hclen - 4, 4)]
    fields += [(v, 3) for v in ordered[:hclen]]
    for symbol, extra, extra_bits in sequence:
        fields += [(int(cl_codes[symbol]), int(cl_lengths[symbol])), (extra, extra_bits)]
    value, bits = 0, 0
    for field, width in fields:
        value |= field << bits
        bits += width
    return np.frombuffer(value.to_bytes((bits + 7) // 8, "little"), np.uint8), bits


def _chunk(kind: bytes, data: bytes) -> bytes:
    """A PNG chunk: length, type, data, CRC-32 of type and data (big-endian)."""
    crc = zlib.crc32(data, zlib.crc32(kind))
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def encode_photo(image: np.ndarray) -> bytes:
    """PNG bytes of a B, G, R ``image`` (H, W, 3) uint8 (cv2's order: the file is R, G, B, as
    cv2 writes it); see the module's docstring for the bytes."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise ValueError(f"photo PNGs are (H, W, 3) uint8, not {image.shape} {image.dtype}")
    height, width = image.shape[:2]
    stride = 1 + 3 * width
    block_rows = max(1, BLOCK_BYTES // stride)
    blocks = -(-height // block_rows)
    filtered = np.empty(height * stride, np.uint8)
    counts = np.zeros((blocks, _SYMBOLS), np.int64)
    counts[:, _END_OF_BLOCK] = 1
    _sub_filter(np.ascontiguousarray(image), block_rows, filtered, counts)
    starts = np.minimum(np.arange(blocks + 1) * block_rows, height) * stride
    stream = deflate(filtered, starts, counts)
    adler = struct.pack(">I", zlib.adler32(filtered))
    idat = [b"IDAT", _ZLIB_HEADER, stream, adler]
    crc = 0
    for part in idat:
        crc = zlib.crc32(part, crc)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB
    size = struct.pack(">I", len(_ZLIB_HEADER) + len(stream) + len(adler))
    # one copy of the stream: joined, not concatenated chunk by chunk
    return b"".join([_SIGNATURE, _chunk(b"IHDR", ihdr), size, *idat, struct.pack(">I", crc),
                     _chunk(b"IEND", b"")])


def deflate(data: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> memoryview:
    """Deflate stream of ``data`` (n,) uint8 in Huffman-only dynamic blocks: block ``b`` is
    ``data[starts[b]:starts[b + 1]]`` with byte histogram ``counts[b]`` (257,) (end of
    block counted once)."""
    blocks = len(counts)
    table = np.zeros((blocks, _SYMBOLS), np.uint64)
    headers, header_bits = [], np.zeros(blocks, np.int64)
    for b in range(blocks):
        lengths = huffman_lengths(counts[b], 15)
        table[b] = canonical_codes(lengths).astype(np.uint64) | (lengths.astype(np.uint64) << 32)
        header, header_bits[b] = block_header(lengths, final=b == blocks - 1)
        headers.append(header)
    header_bytes = np.zeros((blocks, max(map(len, headers))), np.uint8)
    for b, header in enumerate(headers):
        header_bytes[b, :len(header)] = header
    bound = int(header_bits.sum() + (table[:, :256] >> 32).max(axis=1).astype(np.int64)
                @ np.diff(starts) + 15 * blocks)
    out = np.empty(bound // 32 + 2, np.uint32)
    bits = _pack(data, starts, table, header_bytes, header_bits, out)
    return memoryview(out.astype("<u4", copy=False).view(np.uint8)[:(bits + 7) // 8])
