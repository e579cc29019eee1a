"""``kgdata.io.shard_schema`` through :class:`kgdata.io.shards.ShardReader`: shards off the
documented schema (dtypes, shapes, non-finite values, values out of their documented ranges,
another schema version) and index files that lie about the shards. Every case is one
:class:`InputError` naming the shard (or index) file and the dataset, from the reader and from
the trainer formats, and the files are byte-identical afterwards."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from kgdata.errors import InputError
from kgdata.io.shard_schema import ARRAY_FIELDS
from kgdata.io.shards import ShardPriors, ShardReader, write_index, write_shard

CROP, POINTS, MODEL_POINTS, PRIOR_POINTS, SAMPLES = 8, 16, 32, 16, 3


def valid_sample(number: int) -> dict:
    """One sample that keeps every documented range: a can 0.6 m in front of the camera."""
    rng = np.random.default_rng(number)
    scale = 0.2
    sample = {name: np.zeros(shape(CROP, POINTS), dtype)
              for name, (shape, dtype) in ARRAY_FIELDS.items()}
    sample.update({
        "rgb": rng.integers(0, 256, (CROP, CROP, 3), np.uint8),
        "choose": rng.integers(0, CROP * CROP, POINTS).astype(np.int32),
        "pixels": rng.integers(0, 96, (POINTS, 2)).astype(np.uint16),
        "points": (rng.uniform(-0.05, 0.05, (POINTS, 3)) + [0.0, 0.0, 0.6]).astype(np.float32),
        "nocs": rng.uniform(-0.5, 0.5, (POINTS, 3)).astype(np.float32),
        "graspness": rng.uniform(0.0, 1.0, POINTS).astype(np.float32),
        "key": f"00000/{number:04d}/1", "scene": 0, "frame": number, "inst_id": 1,
        "class_id": 4, "model_id": "can_a", "model_key": "can/can_a",
        "model": rng.uniform(-0.5, 0.5, (MODEL_POINTS, 3)).astype(np.float32),
        "sRT": np.diag([scale, scale, scale, 1.0]),
        "scale": scale, "size": [0.4, 0.8, 0.4], "metric_size": [0.08, 0.16, 0.08],
        "bbox": [10, 20, 40, 50], "window": [5, 45, 15, 55],
        "intrinsics": [110.0, 110.0, 63.5, 47.5], "handle_visible": -1,
    })
    sample["sRT"][:3, 3] = [0.0, 0.0, 0.6]
    return sample


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    """A shard folder of one train shard of three samples, as ``kgdata shard`` lays it out."""
    root = tmp_path_factory.mktemp("shards") / "shards"
    root.mkdir()
    prior = np.random.default_rng(9).uniform(-0.5, 0.5, (PRIOR_POINTS, 3)).astype(np.float32)
    priors = ShardPriors.stack({"can": (prior, np.zeros((2, PRIOR_POINTS, 3), np.float32))})
    count = write_shard(root / "train-00000.h5", (valid_sample(i) for i in range(SAMPLES)),
                        SAMPLES, CROP, POINTS, priors,
                        {"split": "train", "kgdata_version": "test", "options": {}})
    shards = [{"name": "train-00000.h5", "split": "train", "count": count, "sha256": "",
               "bytes": 0, "scenes": [0]}]
    write_index(root, {"shards": shards,
                       "splits": {"train": {"count": count, "shards": 1, "scenes": 1},
                                  "val": {"count": 0, "shards": 0, "scenes": 0}},
                       "counts": {"samples": count, "train": count, "val": 0, "left_out": 0}})
    return root


def replace(name: str, values: Callable[[np.ndarray], np.ndarray]) -> Callable[[h5py.File], None]:
    """An edit that stores dataset ``name`` anew as ``values(old values)``."""
    def edit(h5: h5py.File) -> None:
        old = h5[name][()]
        del h5[name]
        h5.create_dataset(name, data=values(old))
    return edit


def set_row(name: str, row: int, value) -> Callable[[h5py.File], None]:
    """An edit that writes ``value`` into row ``row`` of dataset ``name`` (same dtype)."""
    def edit(h5: h5py.File) -> None:
        data = h5[name][()]
        data[row] = value
        h5[name][...] = data
    return edit


def set_attr(name: str, value) -> Callable[[h5py.File], None]:
    """An edit that sets the root attribute ``name``."""
    def edit(h5: h5py.File) -> None:
        h5.attrs[name] = value
    return edit


def skewed_rotation(srt: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses whose row 1 is stretched along one axis."""
    srt = srt.copy()
    srt[1, 0, :3] *= 3.0  # row 1's sRT is no longer scale x a rotation
    return srt


#: (case, edit of the shard file, dataset the error must name)
SHARD_CASES = [
    ("points stored as int32 millimetres", replace("points", lambda v: (v * 1000).astype(
        np.int32)), "points: stored as int32"),
    ("points with two coordinates", replace("points", lambda v: v[..., :2]), "points: shape"),
    ("a (10, 3) prior", replace("priors/model", lambda v: v[0, :10]), "priors/model: shape"),
    ("an (M, 2) model", replace("models", lambda v: v[..., :2]), "models: shape"),
    ("rgb with one channel", replace("rgb", lambda v: v[..., :1]), "rgb: shape"),
    ("rgb stored as floats", replace("rgb", lambda v: v.astype(np.float32) / 255), "rgb: stored"),
    ("sRT stored as strings", replace("sRT", lambda v: np.array(
        [str(m.tolist()) for m in v], dtype=object).astype("S")), "sRT: stored as"),
    ("choose of 10**8", set_row("choose", 1, 10**8), "choose: 100000000 at row 1"),
    ("choose below 0", set_row("choose", 2, -1), "choose: -1 at row 2"),
    ("scale 0", set_row("scale", 0, 0.0), "scale: 0.0 at row 0"),
    ("scale NaN", set_row("scale", 1, np.nan), "scale: nan at row 1"),
    ("graspness 7", set_row("graspness", 1, 7.0), "graspness: 7.0 at row 1"),
    ("graspness infinite", set_row("graspness", 0, -np.inf), "graspness: -inf at row 0"),
    ("schema version 99", set_attr("schema_version", 99), "schema_version 99"),
    ("schema version a string", set_attr("schema_version", "1"), "schema_version '1'"),
    ("NaN points", set_row("points", 2, np.nan), "points: nan at row 2"),
    ("points in float millimetres", replace("points", lambda v: v * 1000), "points: "),
    ("points behind the camera", replace("points", lambda v: v * np.float32([1, 1, -1])),
     "points: -"),
    ("nocs outside the unit cube", set_row("nocs", 1, 3.0), "nocs: 3.0 at row 1"),
    ("sRT not scale x rotation", replace("sRT", skewed_rotation), "sRT: .* at row 1"),
    ("sRT with NaN", set_row("sRT", 0, np.nan), "sRT: nan at row 0"),
    ("zero focal length", set_row("intrinsics", 2, [0.0, 110.0, 63.5, 47.5]),
     "intrinsics: 0.0 at row 2"),
    ("window ending before it starts", set_row("window", 0, [45, 5, 15, 55]), "window: "),
    ("handle_visible 5", set_row("handle_visible", 1, 5), "handle_visible: 5 at row 1"),
    ("a DPM of other points", replace("priors/dpm", lambda v: v[:, :, :4]), "priors/dpm: shape"),
    ("NaN model points", replace("models", lambda v: v * np.nan), "models: nan"),
    ("keys stored as numbers", replace("key", lambda v: np.arange(len(v))), "key: stored as"),
    ("a crop that is not square", replace("rgb", lambda v: v[:, :, :-1]), "rgb: shape"),
    ("a split the schema does not know", set_attr("split", "test"), "split 'test'"),
    ("a count that is no number", set_attr("count", "3"), "count '3'"),
]


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def read_every_sample(root: Path, format: str = "dict") -> None:
    reader = ShardReader(root, split=None)
    samples = reader if format == "dict" else reader.samples(format)
    for i in range(len(samples)):
        samples[i]


@pytest.fixture
def shards(pristine, tmp_path) -> Path:
    root = tmp_path / "shards"
    shutil.copytree(pristine, root)
    return root


def test_the_pristine_shards_read_in_every_format(shards):
    for format in ("dict", "spd", "kgnet"):
        read_every_sample(shards, format)


#: Every case in every format that reads the dataset attacked (SPD's reads no graspness).
FORMAT_CASES = [pytest.param(format, *case, id=f"{case[0]}-{format}")
                for case in SHARD_CASES for format in ("dict", "spd", "kgnet")
                if not (format == "spd" and case[2].startswith("graspness"))]


@pytest.mark.parametrize(("format", "case", "edit", "words"), FORMAT_CASES)
def test_a_shard_off_the_schema_is_one_input_error_naming_the_file_and_dataset(
        shards, format, case, edit, words):
    path = shards / "train-00000.h5"
    with h5py.File(path, "r+") as h5:
        edit(h5)
    before = snapshot(shards)
    with pytest.raises(InputError, match=words) as error:
        read_every_sample(shards, format)
    assert error.value.path == str(path)
    assert snapshot(shards) == before


def relisted(**entry) -> Callable[[dict], None]:
    """A careful lie: the first shard's entry changed, and the totals to match."""
    def edit(index: dict) -> None:
        index["shards"][0].update(entry)
        for split in ("train", "val"):
            total = sum(s["count"] for s in index["shards"] if s["split"] == split)
            index["splits"][split]["count"] = index["counts"][split] = total
    return edit


#: (case, edit of index.json, words the error must hold, file it names)
INDEX_CASES = [
    ("a count the file does not hold", relisted(count=2),
     "count: 3 samples, the index says 2", "train-00000.h5"),
    ("a larger count than the file holds", relisted(count=300),
     "count: 3 samples, the index says 300", "train-00000.h5"),
    ("a train shard listed as val", relisted(split="val"),
     "split: the file is a train shard, the index lists it as val", "train-00000.h5"),
    ("an empty train shard listed as val", relisted(split="val", count=0),
     "split: the file is a train shard", "train-00000.h5"),
    ("a split total the shards do not hold", lambda i: i["splits"]["train"].update(count=99),
     r"splits\.train\.count 99", "index.json"),
    ("a sample count the shards do not hold", lambda i: i["counts"].update(val=5),
     r"counts\.val 5", "index.json"),
    ("splits that are no table", lambda i: i.update(splits=[1, 2]), "splits: not an object",
     "index.json"),
]


@pytest.mark.parametrize("split", ["train", "val", None])
@pytest.mark.parametrize(("case", "edit", "words", "named"), INDEX_CASES,
                         ids=[c[0] for c in INDEX_CASES])
def test_an_index_that_lies_cannot_move_or_resize_a_shard(shards, case, edit, words, named,
                                                          split):
    index = json.loads((shards / "index.json").read_text())
    edit(index)
    (shards / "index.json").write_text(json.dumps(index))
    before = snapshot(shards)
    with pytest.raises(InputError, match=words) as error:
        ShardReader(shards, split=split)
    assert error.value.path == str(shards / named)
    assert snapshot(shards) == before


def test_the_torch_formats_raise_the_readers_error_not_cv2s(shards):
    torch = pytest.importorskip("torch")
    path = shards / "train-00000.h5"
    with h5py.File(path, "r+") as h5:
        replace("rgb", lambda v: v[..., :1])(h5)
    for format in ("spd", "kgnet"):
        dataset = ShardReader(shards, split=None).torch(format=format)
        loader = torch.utils.data.DataLoader(dataset, batch_size=2)
        with pytest.raises(InputError, match="rgb: shape"):
            next(iter(loader))
