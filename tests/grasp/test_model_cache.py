"""``kgdata.grasp.model_cache``: the model's distance field is built in the NOCS frame; a cache
file gives back the candidate table it was saved with."""

from __future__ import annotations

import numpy as np
import trimesh

from kgdata.grasp.model_cache import CandidateTable, _load, _save, model_field


def test_model_field_is_built_in_the_nocs_frame():
    mesh = trimesh.creation.box((0.5, 0.4, 0.3))
    field = model_field(mesh)
    lower, upper = field.scaled(0.2).bounds(np.array([[0.0, 0.0, 0.2 * 0.15 + 0.01]]))
    assert lower[0] <= 0.01 <= upper[0] and upper[0] - lower[0] < 0.005


def small_table() -> CandidateTable:
    rng = np.random.default_rng(2)
    return CandidateTable(rng.random((3, 3), dtype=np.float32), (3, 2, 2, 2),
                          np.array([0, 1, 2], np.int32), np.array([0, 3, 1], np.int32),
                          np.array([1, 0, 1], np.int8), np.full(3, 0.04, np.float32),
                          np.array([0.2, 0.4, 0.8], np.float32), rng.random((2, 3)),
                          np.array([0.0, np.pi / 2]), np.array([0.01, 0.02]))


def test_a_cache_file_keeps_the_table_and_its_grid(tmp_path):
    """What a frame reads back is what was saved, grid included; a file of an older layout
    (no grid) or another key is not read, so the model is labelled again."""
    table, field = small_table(), model_field(trimesh.creation.box((0.5, 0.4, 0.3)))
    path = tmp_path / "model.npz"
    _save(path, "key", table, field)
    loaded, _ = _load(path, "key", with_table=True)
    for name in ("points", "point", "rotation", "depth", "width", "score", "views", "angles",
                 "depths"):
        assert np.array_equal(getattr(loaded, name), getattr(table, name)), name
        assert getattr(loaded, name).dtype == getattr(table, name).dtype, name
    assert loaded.shape == table.shape
    assert np.array_equal(loaded.rotations, table.rotations)
    assert _load(path, "another key", with_table=True) is None
    with np.load(path) as data:
        older = {k: data[k] for k in data.files if k not in ("views", "angles", "depths")}
    np.savez(path, **older)
    assert _load(path, "key", with_table=True) is None
