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
