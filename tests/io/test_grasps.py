"""``kgdata.io.grasps``: object label files that are corrupt or of an older layout are refused."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.io.grasps import iter_label_blocks, read_grasp_labels


def test_corrupt_label_file_is_a_clear_error(tmp_path):
    import zipfile

    from kgdata.errors import InputError
    from kgdata.io.grasps import iter_label_blocks, label_grid

    path = tmp_path / "bad.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points.npy", b"not an array")
        archive.writestr("scores.npy", b"garbage")
        archive.writestr("format.npy", b"")
    with pytest.raises(InputError, match="scores: not a .npy array"):
        label_grid(path)
    with pytest.raises(InputError, match="points: not a .npy array"):
        list(iter_label_blocks(path, 4))


def test_a_damaged_or_short_member_read_in_blocks_is_a_clear_error(tmp_path):
    """A member whose bytes were changed (its CRC fails at its end) or that ends before its
    header's shape: an error naming the file and the member, not zipfile's own."""
    import io
    import zipfile

    from kgdata.errors import InputError
    from kgdata.io.grasps import iter_member_blocks

    def npy(array):
        buffer = io.BytesIO()
        np.save(buffer, array)
        return buffer.getvalue()

    damaged = tmp_path / "damaged.npz"
    with zipfile.ZipFile(damaged, "w", zipfile.ZIP_STORED) as archive:
        archive.writestr("points.npy", npy(np.zeros((50_000, 3), np.float32)))
    data = bytearray(damaged.read_bytes())
    data[data.index(b"\x93NUMPY") + 500_000] ^= 0xFF  # inside the array's bytes, past its head
    damaged.write_bytes(bytes(data))
    with pytest.raises(InputError, match="damaged.npz.*points: damaged"):
        list(iter_member_blocks(damaged, "points", 4096))
    short = tmp_path / "short.npz"
    with zipfile.ZipFile(short, "w") as archive:
        archive.writestr("points.npy", npy(np.zeros((50, 3), np.float32))[:-12])
    with pytest.raises(InputError, match="short.npz.*points: ends 12 bytes short"):
        list(iter_member_blocks(short, "points", 8))


def test_label_file_of_an_older_layout_is_refused(tmp_path):
    from kgdata.errors import InputError
    from kgdata.io.grasps import label_grid

    path = tmp_path / "old.npz"
    n = 2
    np.savez(path, points=np.zeros((n, 3), np.float32),
             offsets=np.zeros((n, 4, 2, 1, 3), np.float32),
             collision=np.zeros((n, 4, 2, 1), bool), scores=np.zeros((n, 4, 2, 1), np.float32))
    for read in (read_grasp_labels, label_grid, lambda p: list(iter_label_blocks(p, 1))):
        with pytest.raises(InputError, match="old.npz: format: missing: .*older layout"):
            read(path)
