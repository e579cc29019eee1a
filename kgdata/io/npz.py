"""Writing ``.npz`` files that ``numpy.load`` reads, in bounded memory.

An ``.npz`` is a ZIP archive (PKWARE APPNOTE 6.3) of ``<name>.npy`` members, each a NumPy
``.npy`` stream (format 2.0 header, C order). The members written here are deflated and carry
ZIP64 sizes (a label file can pass 4 GiB), with the fixed time 1980-01-01 00:00 so that equal
arrays give equal bytes. The archive is written to a temporary name and moved into place
(:func:`~kgdata.io.atomic.atomic_path`).

Two kinds of member:

- :class:`Streamed`: an array arriving in blocks along its first axis, deflated by zlib block
  by block (level 6 by default, numpy's ``savez_compressed``);
- :class:`SparseBool`: a boolean array that is ``fill`` but at a few positions (a collision
  grid), deflated and check-summed from its runs (:func:`~kgdata.io.deflate.deflate_runs`)
  without its bytes ever being made.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kgdata.io.atomic import atomic_path
from kgdata.io.deflate import bool_runs, deflate_runs

#: DOS date of 1980-01-01 (time 00:00 is 0).
_DOS_DATE = (1 << 5) | 1
_ZIP64_VERSION = 45
_DEFLATED = 8  # the ZIP method number of deflate
_UNIX_MADE_BY = (3 << 8) | _ZIP64_VERSION
_FILE_ATTRIBUTES = 0o644 << 16


@dataclass
class Streamed:
    """An array of ``dtype`` and ``shape`` whose C-ordered blocks along the first axis come
    from ``blocks`` (their lengths add up to ``shape[0]``; a 0-d array comes as one block),
    deflated at zlib ``level``."""

    name: str
    dtype: np.dtype
    shape: tuple[int, ...]
    blocks: Iterator[np.ndarray]
    level: int = 6


@dataclass
class SparseBool:
    """A bool array of ``shape`` that is ``fill`` everywhere but at ``positions``: (K,) sorted
    unique flat (C-order) indices."""

    name: str
    shape: tuple[int, ...]
    positions: np.ndarray
    fill: bool = True


def npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    """The ``.npy`` format 2.0 header of a C-ordered array."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_2_0(
        buffer, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
                 "shape": tuple(int(s) for s in shape)})
    return buffer.getvalue()


def _streamed(fp, member: Streamed) -> tuple[int, int]:
    """Deflate ``member`` into ``fp``: (CRC-32, size) of its uncompressed bytes."""
    compressor = zlib.compressobj(member.level, zlib.DEFLATED, -15)
    header = npy_header(member.dtype, member.shape)
    crc, size = zlib.crc32(header), len(header)
    fp.write(compressor.compress(header))
    rows = 0
    for block in member.blocks:
        block = np.asarray(block, dtype=member.dtype, order="C")
        if block.ndim == 0:  # a scalar array comes whole
            rows = None
        else:
            if block.shape[1:] != tuple(member.shape[1:]):
                raise ValueError(f"{member.name}: block shape {block.shape} does not fit "
                                 f"{member.shape}")
            rows += len(block)
        data = block.reshape(-1).view(np.uint8)
        crc, size = zlib.crc32(data, crc), size + data.nbytes
        fp.write(compressor.compress(data))
    fp.write(compressor.flush())
    if rows is not None and rows != member.shape[0]:
        raise ValueError(f"{member.name}: blocks hold {rows} rows, expected {member.shape[0]}")
    return crc, size


def _sparse_bool(fp, member: SparseBool) -> tuple[int, int]:
    """Deflate ``member`` into ``fp`` from its runs: (CRC-32, size) of its uncompressed bytes."""
    header = npy_header(np.bool_, member.shape)
    size = int(np.prod(member.shape))
    try:
        values, lengths = bool_runs(size, member.positions, member.fill)
    except ValueError as exc:
        raise ValueError(f"{member.name}: {exc}") from None
    stream, crc = deflate_runs(header, values, lengths)
    fp.write(stream)
    return crc, len(header) + size


def _name_flags(name: bytes) -> int:
    """General-purpose flags: bit 11 says the name is UTF-8 (not needed for ASCII)."""
    return 0 if name.isascii() else 0x800


def _local_header(name: bytes, crc: int, compressed: int, size: int) -> bytes:
    return struct.pack("<IHHHHHIIIHH", 0x04034B50, _ZIP64_VERSION, _name_flags(name), _DEFLATED,
                       0, _DOS_DATE, crc, 0xFFFFFFFF, 0xFFFFFFFF, len(name), 20) + name \
        + struct.pack("<HHQQ", 1, 16, size, compressed)


def write_npz(path: Path, members: Sequence[Streamed | SparseBool]) -> None:
    """Write ``members`` as the ``.npz`` ``path``, atomically (see the module docstring)."""
    central = []
    with atomic_path(path) as tmp, open(tmp, "wb") as fp:
        for member in members:
            name = f"{member.name}.npy".encode()
            offset = fp.tell()
            fp.write(_local_header(name, 0, 0, 0))  # sizes and CRC patched below
            start = fp.tell()
            write = _sparse_bool if isinstance(member, SparseBool) else _streamed
            crc, size = write(fp, member)
            end = fp.tell()
            fp.seek(offset)
            fp.write(_local_header(name, crc, end - start, size))
            fp.seek(end)
            central.append(struct.pack(
                "<IHHHHHHIIIHHHHHII", 0x02014B50, _UNIX_MADE_BY, _ZIP64_VERSION,
                _name_flags(name), _DEFLATED, 0, _DOS_DATE, crc, 0xFFFFFFFF, 0xFFFFFFFF,
                len(name), 28, 0, 0, 0, _FILE_ATTRIBUTES, 0xFFFFFFFF) + name
                + struct.pack("<HHQQQ", 1, 24, size, end - start, offset))
        directory = fp.tell()
        for record in central:
            fp.write(record)
        directory_size = fp.tell() - directory
        end_record = fp.tell()
        count = len(central)
        fp.write(struct.pack("<IQHHIIQQQQ", 0x06064B50, 44, _UNIX_MADE_BY, _ZIP64_VERSION, 0, 0,
                             count, count, directory_size, directory))
        fp.write(struct.pack("<IIQI", 0x07064B50, 0, end_record, 1))
        fp.write(struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, min(count, 0xFFFF),
                             min(count, 0xFFFF), min(directory_size, 0xFFFFFFFF),
                             min(directory, 0xFFFFFFFF), 0))
