"""The verify stage on rendered frames: it passes on sound ones and names every broken one
(which the shard stage refuses)."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import VerifyConfig
from kgdata.io import nocs
from kgdata.io.shards import ShardReader
from kgdata.shard.stage import run_shard
from kgdata.verify.stage import run_verify
from tests.run_fixtures import SHARD, copy_tree

# --- verify sees every broken frame; shard packs only sound ones ------------------------------

def _write_png(path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", image)
    assert ok
    path.write_bytes(data.tobytes())


def _damage(scene: Path, kind: str) -> str:
    """Break frame 0001 of ``scene`` one way; returns words the report must contain."""
    def file(suffix: str) -> Path:
        return nocs.frame_path(scene, 1, suffix)

    mask = cv2.imread(str(file("mask")))
    ids = [i for i in np.unique(mask[:, :, 2]) if i != 255]
    if kind in ("meta", "mask", "coord", "depth", "label"):
        file(kind).unlink()
        return "missing"
    if kind == "jpeg":
        ok, data = cv2.imencode(".jpg", cv2.imread(str(file("color"))))
        file("color").write_bytes(data.tobytes())
        return "not a PNG"
    if kind == "zero_depth":
        depth = cv2.imread(str(file("depth")), cv2.IMREAD_UNCHANGED)
        depth[mask[:, :, 2] == ids[0]] = 0
        _write_png(file("depth"), depth)
        return "depth is 0"
    if kind == "stray_id":
        mask[:20, :20] = 17
        _write_png(file("mask"), mask)
        return "not in meta.txt"
    coord = cv2.imread(str(file("coord")))
    where = mask[:, :, 2] == ids[0]
    if kind == "noisy_nocs":
        coord[where] = np.random.default_rng(0).integers(0, 256, (int(where.sum()), 3))
        _write_png(file("coord"), coord)
        return "noisy NOCS"
    if kind == "nocs_out_of_box":
        coord[where] = np.array([250, 5, 250], np.uint8)  # corners of the unit cube
        _write_png(file("coord"), coord)
        return "outside its box"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["meta", "mask", "coord", "depth", "label", "jpeg",
                                  "zero_depth", "stray_id", "noisy_nocs", "nocs_out_of_box"])
def test_verify_reports_and_shard_refuses_a_broken_frame(project, reference, tmp_path, kind):
    out = copy_tree(project, tmp_path)
    words = _damage(out / "scenes" / "00000", kind)
    report = run_verify(VerifyConfig(), out / "scenes", LocalExecutor(1))
    assert report["frames"] == 4
    problems = {f["key"]: "; ".join(f["problems"]) for f in report["failed"]}
    assert list(problems) == ["00000/0001"] and words in problems["00000/0001"], problems
    shards = run_shard(SHARD, out / "scenes", out / "priors", out / "shards", LocalExecutor(1))
    refused = [f for f in shards["failed"] if f["key"] == "00000/0001"]
    assert len(refused) == 1 and refused[0]["path"], shards["failed"]
    keys = {s["key"] for s in ShardReader(out / "shards", split=None)}
    assert keys and not any(k.startswith("00000/0001/") for k in keys)


def test_verify_passes_and_catches_damage(rendered, tmp_path):
    out, _, _ = rendered
    report = run_verify(VerifyConfig(), out, LocalExecutor(1))
    assert report["ok"], report["failed"]
    damaged = tmp_path / "damaged"
    shutil.copytree(out / "00000", damaged / "00000")
    mask_path = damaged / "00000" / "0000_mask.png"
    mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
    mask[mask == 1] = 17
    cv2.imwrite(str(mask_path), mask)
    (damaged / "00000" / "0001_coord.png").write_bytes(b"not a png")
    report = run_verify(VerifyConfig(), damaged, LocalExecutor(1))
    problems = {f["key"]: " ".join(f["problems"]) for f in report["failed"]}
    assert "mask ids [17]" in problems["00000/0000"]
    assert "0001_coord.png is not a PNG file" in problems["00000/0001"]
