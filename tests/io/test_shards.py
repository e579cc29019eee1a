"""``kgdata.io.shards``: ``ShardReader`` in several processes, and the files it reads treated as
untrusted (index names, HDF5 links, class ids and model indices, a class without its prior)."""

from __future__ import annotations

import json
import multiprocessing
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from kgdata.errors import InputError
from kgdata.io.shards import ShardReader

# --- ShardReader and prior update treat files as untrusted ------------------------------------

def _shard_copy(project: Path, tmp_path: Path) -> Path:
    out = tmp_path / "shards"
    shutil.copytree(project / "reference" / "shards", out)
    return out


@pytest.mark.parametrize(("name", "field"), [("../reference/shards/train-00000.h5", "name"),
                                             ("/etc/passwd", "name"), ("sub/x.h5", "name"),
                                             (".hidden.h5", "name")])
def test_index_shard_names_must_be_plain_files_in_the_folder(project, reference, tmp_path,
                                                             name, field):
    out = _shard_copy(project, tmp_path)
    index = json.loads((out / "index.json").read_text())
    index["shards"][0]["name"] = name
    (out / "index.json").write_text(json.dumps(index))
    with pytest.raises(InputError, match=r"index\.json: shards\[0\]\.name"):
        ShardReader(out, split=None)


def _edit_shard(out: Path, edit) -> Path:
    index = json.loads((out / "index.json").read_text())
    path = out / index["shards"][0]["name"]
    with h5py.File(path, "r+") as h5:
        edit(h5)
    return path


def test_hdf5_links_are_not_followed(project, reference, tmp_path):
    out = _shard_copy(project, tmp_path)
    outside = tmp_path / "outside.h5"
    with h5py.File(outside, "w") as h5:
        h5["rgb"] = np.zeros((1, 4, 4, 3), np.uint8)

    def link(h5):
        del h5["rgb"]
        h5["rgb"] = h5py.ExternalLink(str(outside), "rgb")

    path = _edit_shard(out, link)
    reader = ShardReader(out, split=None)
    with pytest.raises(InputError, match="rgb: a ExternalLink") as error:
        reader[0]
    assert str(path) in str(error.value)


@pytest.mark.parametrize(("field", "value", "words"), [("class_id", 0, "class_id: 0"),
                                                       ("class_id", 9, "class_id: 9"),
                                                       ("model_index", 99, "model_index: 99")])
def test_class_ids_and_model_indices_are_range_checked(project, reference, tmp_path, field,
                                                       value, words):
    out = _shard_copy(project, tmp_path)

    def edit(h5):
        data = h5[field][()]
        data[0] = value
        h5[field][...] = data

    path = _edit_shard(out, edit)
    reader = ShardReader(out, split=None)
    with pytest.raises(InputError, match=words) as error:
        reader[0]
    assert str(path) in str(error.value)


def test_a_class_without_its_prior_is_an_error_not_another_categorys_prior(
        project, reference, tmp_path):
    out = _shard_copy(project, tmp_path)

    def edit(h5):
        h5["class_id"][...] = np.full(h5["class_id"].shape, 3, np.uint8)  # camera: no prior

    _edit_shard(out, edit)
    with pytest.raises(InputError, match="no prior for camera"):
        ShardReader(out, split=None)[0]


_FORKED: ShardReader | None = None


def _keys_in_child(indices: list[int]) -> list[tuple[str, float]]:
    return [(_FORKED[i]["key"], float(_FORKED[i]["points"].sum())) for i in indices]


def _keys_of(args: tuple[ShardReader, list[int]]) -> list[tuple[str, float]]:
    reader, indices = args
    return [(reader[i]["key"], float(reader[i]["points"].sum())) for i in indices]


def test_reader_random_access_in_several_processes(sharded):
    global _FORKED
    out, _ = sharded
    reader = ShardReader(out, split=None, fields=("points",), priors=False)
    assert "rgb" not in reader[0] and "prior" not in reader[0]
    assert reader[-1]["key"] == reader[len(reader) - 1]["key"]
    with pytest.raises(IndexError):
        reader[len(reader)]
    expected = [(reader[i]["key"], float(reader[i]["points"].sum())) for i in range(len(reader))]
    assert len({k for k, _ in expected}) == len(reader)
    chunks = [list(range(len(reader)))[k::3][::-1] for k in range(3)]
    _FORKED = reader  # already open in the parent: the forked children must reopen
    with multiprocessing.get_context("fork").Pool(2) as pool:
        forked = pool.map(_keys_in_child, chunks)
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        spawned = pool.map(_keys_of, [(reader, c) for c in chunks])
    for result in (forked, spawned):
        for chunk, got in zip(chunks, result, strict=True):
            assert got == [expected[i] for i in chunk]
    reader.close()
