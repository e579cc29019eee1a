"""The shard stage refuses what ``kgdata verify`` refuses: a frame whose ``_meta.txt`` class,
instance or model disagrees with its label is recorded as failed, naming the frame, and no
sample of it is packed."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import ShardConfig
from kgdata.io.shards import ShardReader
from kgdata.shard.stage import run_shard


def rewrite_first_meta_row(meta: Path, column: int, value: str) -> None:
    rows = [line.split() for line in meta.read_text().splitlines()]
    rows[0][column] = value
    meta.write_text("".join(" ".join(r) + "\n" for r in rows))


@pytest.mark.parametrize(("case", "column", "value", "words"), [
    ("class", 1, "4", "does not match meta.txt"),
    ("instance", 0, "9", "not in meta.txt"),
    ("model", 3, "another_model", "does not match meta.txt"),
])
def test_a_frame_whose_meta_disagrees_with_its_label_is_not_packed(original, tmp_path, case,
                                                                    column, value, words):
    run = tmp_path / "run"
    shutil.copytree(original / "run", run, symlinks=True)
    (run / "models").symlink_to(original / "elsewhere" / "models")
    meta = run / "scenes" / "00000" / "0001_meta.txt"
    rewrite_first_meta_row(meta, column, value)
    report = run_shard(ShardConfig(model_points=128, points=256, val_fraction=0.0),
                       run / "scenes", run / "priors", tmp_path / "shards", LocalExecutor(1))
    failed = {f["key"]: f for f in report["failed"]}
    assert list(failed) == ["00000/0001"] and words in failed["00000/0001"]["reason"]
    keys = {s["key"] for s in ShardReader(tmp_path / "shards")}
    assert keys and not any(k.startswith("00000/0001/") for k in keys)
