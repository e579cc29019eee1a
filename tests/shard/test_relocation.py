"""A run moved or copied elsewhere still shards: labels that point at models the move left
behind resolve against the run's own ``models/``, or against ``--models``; models that are
really missing fail once, naming the folder, before any work. The shards do not depend on
where the run lies."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.config import ShardConfig
from kgdata.errors import InputError
from kgdata.shard.stage import run_shard
from tests.run_fixtures import data_files

CONFIG = ShardConfig(model_points=128, points=256, val_fraction=0.0)


def shards(folder: Path) -> dict[str, bytes]:
    """The shard files (index.json's provenance says where the run was, so it is left out)."""
    return {k: v for k, v in data_files(folder).items() if k.endswith(".h5")}


def shard(run: Path, out: Path, models: Path | None = None) -> dict:
    return run_shard(CONFIG, run / "scenes", run / "priors", out, LocalExecutor(1),
                     models_dir=models)


def test_a_run_copied_with_its_models_shards_as_the_original(original, tmp_path):
    reference = shard(original / "run", tmp_path / "reference")
    assert reference["counts"]["failed"] == 0 and reference["samples"]["samples"] > 0
    copy = tmp_path / "copied" / "run"
    shutil.copytree(original / "run", copy)
    shutil.copytree(original / "elsewhere" / "models", copy / "models")
    report = shard(copy, tmp_path / "from_copy")
    assert report["counts"]["failed"] == 0
    assert shards(tmp_path / "from_copy") == shards(tmp_path / "reference") != {}


def test_models_named_with_the_models_option_are_used(original, tmp_path):
    moved = tmp_path / "moved"
    shutil.copytree(original / "run", moved / "run")
    shutil.copytree(original / "elsewhere" / "models", moved / "library" / "normalized")
    result = CliRunner().invoke(__import__("kgdata_cli.main", fromlist=["app"]).app, [
        "shard", str(moved / "run" / "scenes"), "--priors", str(moved / "run" / "priors"),
        "--out", str(tmp_path / "shards"), "--models", str(moved / "library" / "normalized"),
        "--model-points", "128", "--points", "256", "--val-fraction", "0", "--workers", "1"])
    assert result.exit_code == 0, result.output
    reference = shard(original / "run", tmp_path / "reference")
    assert reference["samples"] == shard(moved / "run", tmp_path / "again",
                                         moved / "library" / "normalized")["samples"]
    assert shards(tmp_path / "shards") == shards(tmp_path / "again") != {}


def test_missing_models_fail_once_naming_the_folder_before_any_work(original, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(original / "run", copy)  # without the models
    with pytest.raises(InputError) as error:
        shard(copy, tmp_path / "out")
    message = str(error.value)
    assert "2 of the 2 models" in message and "--models" in message
    assert message.count("mug_000") + message.count("bowl_000") == 1
    assert not (tmp_path / "out").exists()
    with pytest.raises(InputError, match=str(tmp_path / "nowhere")):
        shard(copy, tmp_path / "out", models=tmp_path / "nowhere")


def test_instances_labelled_without_a_model_are_refused_as_such(original, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(original / "run", copy)
    label = copy / "scenes" / "00000" / "0000_label.json"
    record = json.loads(label.read_text())
    record["instances"][0]["model_path"] = ""  # as ingest writes a release without obj_models
    label.write_text(json.dumps(record))
    with pytest.raises(InputError, match="have no model .* ingest the release with obj_models"):
        shard(copy, tmp_path / "out", models=original / "elsewhere" / "models")
    assert not (tmp_path / "out").exists()
