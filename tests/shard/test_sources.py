"""Several scene sources in one set of shards: kgdata's composites beside ingested NOCS frames,
each sample's source and split recorded, and sampling by source weight."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.categories import SPD_ORDER
from kgdata.config import IngestNocsConfig, ShardConfig
from kgdata.config.shard import ShardSource
from kgdata.errors import InputError
from kgdata.io.priors import write_category
from kgdata.io.shards import ShardReader, read_index
from kgdata.pipeline.recipe import load_recipe
from kgdata.shard.stage import run_shard
from tests import conftest
from tests.prior_fixtures import synthetic_prior

RELEASED = conftest.test_data_root() / "nocs_released"
CONFIG = ShardConfig(val_fraction=0.0, points=256, model_points=256)


@pytest.fixture(scope="module")
def all_priors(tmp_path_factory) -> Path:
    """Synthetic priors of the six NOCS categories."""
    folder = tmp_path_factory.mktemp("priors")
    rng = np.random.default_rng(0)
    for name in SPD_ORDER:
        write_category(folder / name, synthetic_prior(name, rng.uniform(-0.3, 0.3, (32, 3))))
    return folder


@pytest.fixture(scope="module")
def camera_val(tmp_path_factory) -> Path:
    """The shared CAMERA25 val frames ingested with stand-in box models: ``<run>/scenes``."""
    if not RELEASED.is_dir():
        pytest.skip(f"released NOCS frames not found at {RELEASED}")
    from kgdata.ingest.stage import run_ingest_nocs
    from tests.ingest.test_ingest_nocs import released_tree, write_box_models

    root = released_tree(tmp_path_factory.mktemp("release") / "root")
    write_box_models(root)
    out = tmp_path_factory.mktemp("ingest") / "run"
    report = run_ingest_nocs(IngestNocsConfig(splits=("camera/val",), model_points=256), root,
                             out, LocalExecutor(1))
    assert report["models"]["counts"]["failed"] == 0
    return out / "scenes"


@pytest.fixture(scope="module")
def mixed(original, camera_val, all_priors, tmp_path_factory) -> Path:
    """kgdata's composites (weight 1) and the ingested CAMERA val frames (weight 3) sharded
    together, every sample in one shard folder."""
    out = tmp_path_factory.mktemp("mixed") / "shards"
    report = run_shard(CONFIG, original / "run" / "scenes", all_priors, out, LocalExecutor(1),
                       sources=[("camera", camera_val, 3.0)])
    assert report["failed"] == []
    return out


def test_mixed_shards_serve_every_sample_of_every_source_in_spd_format_with_its_source_and_split(
        mixed):
    index = read_index(mixed)
    reader = ShardReader(mixed, split=None)
    assert reader.sources == {"kgdata": 1.0, "camera": 3.0}
    sources = reader.sample_sources()
    assert set(sources) == {"kgdata", "camera"}
    samples = reader.samples("spd")
    assert len(samples) == len(reader) == index["counts"]["samples"]
    width = len(samples[0])
    for i in range(len(reader)):
        assert len(samples[i]) == width  # SPD's tuple, whatever the source
        sample = reader[i]
        assert sample["source"] == sources[i]
        assert sample["key"].startswith(f"{sources[i]}/")
    assert len(set(reader[i]["key"] for i in range(len(reader)))) == len(reader)
    # ingested CAMERA val frames go to val as released; kgdata's follow the scene rule (all train)
    assert index["sources"]["camera"]["counts"] == {"train": 0, "val": int(
        np.sum(sources == "camera"))}
    assert index["sources"]["kgdata"]["counts"] == {"train": int(np.sum(sources == "kgdata")),
                                                    "val": 0}
    assert set(ShardReader(mixed, split="val").sample_sources()) == {"camera"}


def test_weighted_indices_hold_the_weights_proportions_deterministically_and_all_valid(mixed):
    reader = ShardReader(mixed, split=None)
    sources = reader.sample_sources()
    drawn = reader.weighted_indices(4000, seed=7)
    assert drawn.shape == (4000,) and drawn.dtype == np.int64
    assert drawn.min() >= 0 and drawn.max() < len(reader)
    share = np.mean(sources[drawn] == "camera")
    assert abs(share - 0.75) < 0.01
    assert np.array_equal(drawn, reader.weighted_indices(4000, seed=7))
    assert not np.array_equal(drawn, reader.weighted_indices(4000, seed=8))
    # each source's samples are drawn without replacement before any repeats
    kgdata = np.flatnonzero(sources == "kgdata")
    first = drawn[sources[drawn] == "kgdata"][:len(kgdata)]
    assert sorted(first) == list(kgdata)


def test_the_torch_sampler_yields_the_weighted_indices_anew_per_epoch(mixed):
    pytest.importorskip("torch")
    reader = ShardReader(mixed, split=None)
    sampler = reader.torch_sampler(100, seed=1)
    assert len(sampler) == 100
    assert list(sampler) == reader.weighted_indices(100, 1).tolist()
    sampler.set_epoch(1)
    assert list(sampler) == reader.weighted_indices(100, 2).tolist()


def test_one_kgdata_source_writes_the_same_bytes_as_the_scenes_folder_call(original, tmp_path):
    scenes, priors = original / "run" / "scenes", original / "run" / "priors"
    old = run_shard(CONFIG, scenes, priors, tmp_path / "old", LocalExecutor(1))
    new = run_shard(CONFIG, None, priors, tmp_path / "new", LocalExecutor(1),
                    sources=[("kgdata", scenes, 2.0)])
    assert old["counts"]["done"] > 0
    for name in sorted(p.name for p in (tmp_path / "old").glob("*.h5")) + ["index.json"]:
        assert (tmp_path / "old" / name).read_bytes() == (tmp_path / "new" / name).read_bytes()
    assert ShardReader(tmp_path / "new").sources == {"kgdata": 1.0}
    assert set(ShardReader(tmp_path / "new").sample_sources()) == {"kgdata"}
    assert new["samples"] == old["samples"]


@pytest.mark.parametrize(("source", "reason"), [
    (("missing", "nowhere", 1.0), "source 'missing': no scene folders"),
    (("zero", None, 0.0), "source 'zero': weight 0.0"),
    (("negative", None, -1.0), "source 'negative': weight -1.0"),
    (("nan", None, math.nan), "source 'nan': weight nan"),
    (("kgdata", None, 1.0), "source 'kgdata': given twice"),
    (("a/b", None, 1.0), "source 'a/b': not a plain name"),
])
def test_a_bad_source_is_refused_naming_it_before_anything_is_written(original, tmp_path,
                                                                      source, reason):
    scenes = original / "run" / "scenes"
    name, folder, weight = source
    folder = scenes if folder is None else tmp_path / folder
    with pytest.raises(InputError, match=reason):
        run_shard(CONFIG, scenes, original / "run" / "priors", tmp_path / "out",
                  LocalExecutor(1), sources=[(name, folder, weight)])
    assert not (tmp_path / "out").exists()


def test_sources_in_the_config_write_the_same_shards_as_the_sources_argument(
        mixed, original, camera_val, all_priors, tmp_path):
    config = CONFIG.model_copy(update={"sources": (
        ShardSource(name="camera", scenes=camera_val, weight=3.0),)})
    run_shard(config, original / "run" / "scenes", all_priors, tmp_path / "shards",
              LocalExecutor(1))
    names = sorted(p.name for p in mixed.glob("*.h5")) + ["index.json"]
    assert names == sorted(p.name for p in (tmp_path / "shards").glob("*.h5")) + ["index.json"]
    for name in names:
        assert (mixed / name).read_bytes() == (tmp_path / "shards" / name).read_bytes()


def test_a_recipes_shard_sources_are_relative_to_the_recipe(tmp_path):
    recipe = tmp_path / "recipes" / "mix.toml"
    recipe.parent.mkdir()
    recipe.write_text('out = "../out"\nstages = ["shard"]\n[shard]\n'
                      'sources = [{name = "real", scenes = "../nocs-real/scenes", weight = 1}]\n')
    (tmp_path / "out" / "scenes").mkdir(parents=True)
    (tmp_path / "out" / "priors").mkdir()
    sources = load_recipe(recipe).settings["shard"].sources
    assert [(s.name, s.scenes, s.weight) for s in sources] == [
        ("real", tmp_path / "nocs-real" / "scenes", 1.0)]
