"""The shard stage on scenes rendered from samples/: every stored value recomputed from the frame
files the way SPD's loader reads them, the split and index, determinism, bad inputs, and the
files it removes (only its own)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.errors import InputError
from kgdata.io.hashing import sha256_file
from kgdata.io.shards import ShardReader, read_index
from kgdata.shard.stage import run_shard
from tests.run_fixtures import SHARD, copy_tree
from tests.shard_fixtures import CONFIG, GRASP_FRAME, graspable_map, graspness_map, spd_get_bbox

# --- never delete what kgdata did not write -------------------------------------------------

def test_shard_removes_only_its_own_shards_and_its_temp_files(project, reference, tmp_path):
    out = copy_tree(project, tmp_path)
    shards = out / "shards"
    shards.mkdir()
    (shards / "experiment-00001.h5").write_bytes(b"a user's own file")
    (shards / "train-00042.h5").write_bytes(b"named like a shard, but not kgdata's")
    (shards / ".train-00000.abcd1234.tmp.h5").write_bytes(b"left by a killed write")
    small = SHARD.model_copy(update={"per_shard": 2})
    first = run_shard(small, out / "scenes", out / "priors", shards, LocalExecutor(1))
    many = {s["name"] for s in json.loads((shards / "index.json").read_text())["shards"]}
    assert first["counts"]["failed"] == 0 and len(many) > 1
    run_shard(SHARD, out / "scenes", out / "priors", shards, LocalExecutor(1))
    index = json.loads((shards / "index.json").read_text())
    assert len(index["shards"]) < len(many)
    kept = {p.name for p in shards.iterdir()}
    assert {"experiment-00001.h5", "train-00042.h5"} <= kept
    assert not [n for n in kept if ".tmp" in n]
    assert kept - {"experiment-00001.h5", "train-00042.h5", "index.json", "report.json"} == \
        {s["name"] for s in index["shards"]}


def test_shards_of_an_interrupted_run_are_still_known(project, reference, tmp_path):
    out = copy_tree(project, tmp_path)
    shards = out / "shards"
    shards.mkdir()
    # a run killed after withdrawing its index: only the journal knows its shard names
    (shards / "val-00003.h5").write_bytes(b"an old shard")
    (shards / ".kgdata-shards.json").write_text(json.dumps({"shards": ["val-00003.h5"]}))
    (shards / "val-00004.h5").write_bytes(b"not listed anywhere: not ours")
    run_shard(SHARD, out / "scenes", out / "priors", shards, LocalExecutor(1))
    names = {p.name for p in shards.iterdir()}
    assert "val-00003.h5" not in names and "val-00004.h5" in names
    assert ".kgdata-shards.json" not in names


def load_frame(prefix: Path) -> dict:
    color = cv2.imread(f"{prefix}_color.png")[:, :, :3][:, :, ::-1]
    depth = cv2.imread(f"{prefix}_depth.png", -1)
    mask = cv2.imread(f"{prefix}_mask.png")[:, :, 2]
    coord = cv2.imread(f"{prefix}_coord.png")[:, :, :3][:, :, (2, 1, 0)]
    coord = np.array(coord, dtype=np.float32) / 255
    coord[:, :, 2] = 1 - coord[:, :, 2]
    label = json.loads(Path(f"{prefix}_label.json").read_text())
    return {"color": color, "depth": depth, "mask": mask, "coord": coord,
            "instances": {i["inst_id"]: i for i in label["instances"]}}


def eligible(scenes: Path, min_points: int) -> set[str]:
    keys = set()
    for label in scenes.glob("*/*_label.json"):
        for inst in json.loads(label.read_text())["instances"]:
            if inst["class_id"] > 0 and inst["visible_px"] >= min_points:
                keys.add(f"{label.parent.name}/{label.name[:4]}/{inst['inst_id']}")
    return keys


# --- tests ------------------------------------------------------------------------------------

def test_values_equal_those_recomputed_from_the_frame_files(sharded, scenes, priors):
    out, report = sharded
    assert not report["failed"]
    reader = ShardReader(out, split=None)
    assert len(reader) == len(eligible(scenes, CONFIG.min_points)) > 10
    camera = json.loads((scenes / "00000" / "scene_camera.json").read_text())
    fx, fy, cx, cy = (camera[k] for k in ("fx", "fy", "cx", "cy"))
    s, p = CONFIG.crop, CONFIG.points
    frames: dict[str, dict] = {}
    subsampled = padded = grasped = 0
    for sample in reader:
        scene, frame, inst_id = sample["key"].split("/")
        prefix = f"{scene}/{frame}"
        if prefix not in frames:
            frames[prefix] = load_frame(scenes / scene / frame)
        f, inst = frames[prefix], frames[prefix]["instances"][int(inst_id)]
        # label values
        assert (sample["scene"], sample["frame"], sample["inst_id"]) == (int(scene), int(frame),
                                                                         int(inst_id))
        assert sample["class_id"] == inst["class_id"] and sample["model_id"] == inst["model_id"]
        np.testing.assert_allclose(sample["sRT"], inst["sRT"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(sample["scale"], inst["scale"], rtol=1e-9)
        np.testing.assert_allclose(sample["size"], inst["size"], rtol=1e-6)
        np.testing.assert_allclose(sample["metric_size"], inst["metric_size"], rtol=1e-6)
        assert list(sample["bbox"]) == inst["bbox"]
        np.testing.assert_allclose(sample["intrinsics"], [fx, fy, cx, cy])
        # crop window and the chosen pixels
        rmin, rmax, cmin, cmax = spd_get_bbox(inst["bbox"])
        assert tuple(sample["window"]) == (rmin, rmax, cmin, cmax)
        valid = (f["mask"] == int(inst_id)) & (f["depth"] > 0)
        inside = np.zeros_like(valid)
        inside[rmin:rmax, cmin:cmax] = valid[rmin:rmax, cmin:cmax]
        rows, cols = sample["pixels"][:, 0].astype(int), sample["pixels"][:, 1].astype(int)
        assert sample["pixels"].shape == (p, 2) and inside[rows, cols].all()
        flat = (rows - rmin) * (rmax - rmin) + (cols - cmin)
        if inside.sum() > p:  # SPD: a random subset, kept in window order
            assert (np.diff(flat) > 0).all()
            subsampled += 1
        else:  # SPD: every valid pixel, then repeated from the start (np.pad wrap)
            assert (flat == np.resize(np.flatnonzero(inside[rmin:rmax, cmin:cmax]), p)).all()
            padded += 1
        ratio = s / (rmax - rmin)
        choose = (np.floor((rows - rmin) * ratio) * s + np.floor((cols - cmin) * ratio))
        assert (sample["choose"] == choose.astype(np.int64)).all()
        # points, NOCS, crop
        z = f["depth"][rows, cols][:, None] / 1000.0
        points = np.concatenate([(cols[:, None] - cx) * z / fx, (rows[:, None] - cy) * z / fy,
                                 z], axis=1)
        np.testing.assert_allclose(sample["points"], points, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(sample["nocs"], f["coord"][rows, cols] - 0.5)
        crop = cv2.resize(f["color"][rmin:rmax, cmin:cmax], (s, s),
                          interpolation=cv2.INTER_LINEAR)
        np.testing.assert_array_equal(sample["rgb"], crop)
        # graspness and the frame's graspable label where the frame has a file, NaN and
        # false elsewhere
        if (scene, int(frame)) == GRASP_FRAME:
            np.testing.assert_array_equal(sample["graspness"],
                                          graspness_map(f["mask"].shape)[rows, cols])
            np.testing.assert_array_equal(sample["graspable"],
                                          graspable_map(f["mask"].shape)[rows, cols])
            grasped += 1
        else:
            assert np.isnan(sample["graspness"]).all() and not sample["graspable"].any()
        # model points: a subset of the instance's points.npy; the category's prior
        model_points = np.load(scenes / inst["model_path"] / "points.npy")[:, :3]
        assert sample["model"].shape == (CONFIG.model_points, 3)
        assert np.isin(sample["model"].view("V12"), model_points.view("V12")).all()
        category = ("bottle", "bowl", "camera", "can", "laptop", "mug")[inst["class_id"] - 1]
        np.testing.assert_array_equal(sample["prior"], np.load(priors / category / "model.npy"))
        np.testing.assert_array_equal(sample["dpm"], np.load(priors / category / "dpm.npy"))
    assert subsampled and grasped


def test_split_by_scene_index_and_checksums(sharded, scenes):
    out, report = sharded
    index = read_index(out)
    assert index["schema_version"] == 2 and index["options"] == CONFIG.fingerprint()
    assert (out / index["provenance"]["scenes"]).resolve() == scenes.resolve()
    assert index["provenance"]["frames"] == 6
    assert set(index["provenance"]["priors_sha256"]) == {"bottle", "bowl", "camera", "can",
                                                         "laptop", "mug"}
    names = sorted(p.name for p in out.glob("*.h5"))
    assert names == sorted(s["name"] for s in index["shards"])
    for shard in index["shards"]:
        assert shard["sha256"] == sha256_file(out / shard["name"])
        assert 0 < shard["count"] <= CONFIG.per_shard
    train, val = ShardReader(out, "train"), ShardReader(out, "val")
    assert len(train) + len(val) == index["counts"]["samples"] == report["samples"]["samples"]
    assert len(train) == index["splits"]["train"]["count"] and train.verify() == []
    scenes_of = {split: {r["key"][:5] for r in reader}
                 for split, reader in (("train", train), ("val", val))}
    assert not scenes_of["train"] & scenes_of["val"]
    assert scenes_of["train"] | scenes_of["val"] == {"00000", "00001", "00002"}
    assert scenes_of["train"] == set(index["splits"]["train"]["scenes"])


def test_same_bytes_whatever_the_workers_and_same_samples_whatever_the_shard_size(
        sharded, scenes, priors, grasps, tmp_path):
    out, _ = sharded
    again = tmp_path / "again"
    run_shard(CONFIG, scenes, priors, again, LocalExecutor(1), grasps_dir=grasps)
    first, second = read_index(out), read_index(again)
    assert [s["sha256"] for s in first["shards"]] == [s["sha256"] for s in second["shards"]]
    bigger = tmp_path / "bigger"
    run_shard(CONFIG.model_copy(update={"per_shard": 1000}), scenes, priors, bigger,
              LocalExecutor(1), grasps_dir=grasps)
    small, large = ShardReader(out, None), ShardReader(bigger, None)
    assert len(large.shards) == 2 and len(small) == len(large)
    by_key = {s["key"]: s for s in large}
    for sample in small:
        other = by_key[sample["key"]]
        for name in ("rgb", "choose", "points", "nocs", "model"):
            np.testing.assert_array_equal(sample[name], other[name])


def test_samples_left_out_and_bad_frames_are_reported(sharded, scenes, priors, tmp_path):
    copy = tmp_path / "scenes"
    shutil.copytree(scenes, copy, ignore=shutil.ignore_patterns("models"))
    (copy / "models").symlink_to(scenes / "models")
    (copy / "00001" / "0000_color.png").write_bytes(b"not a png")
    report = run_shard(CONFIG, copy, priors, tmp_path / "out", LocalExecutor(1))
    assert [f["key"] for f in report["failed"]] == ["00001/0000"]
    assert report["failed"][0]["path"].endswith("0000_color.png")
    broken = {k for k in eligible(copy, CONFIG.min_points) if k.startswith("00001/0000/")}
    reader = ShardReader(tmp_path / "out", split=None)
    assert {s["key"] for s in reader} == eligible(copy, CONFIG.min_points) - broken
    strict = CONFIG.model_copy(update={"min_points": 10_000_000})
    report = run_shard(strict, scenes, priors, tmp_path / "none", LocalExecutor(1))
    assert report["samples"]["samples"] == 0 and report["samples"]["left_out"] > 0


def test_a_category_without_prior_fails_before_any_work(scenes, priors, tmp_path):
    partial = tmp_path / "priors"
    shutil.copytree(priors / "bowl", partial / "bowl")
    with pytest.raises(InputError, match="no prior for"):
        run_shard(CONFIG, scenes, partial, tmp_path / "out", LocalExecutor(1))
    assert not (tmp_path / "out").exists()
    with pytest.raises(InputError, match="no scene folders"):
        run_shard(CONFIG, tmp_path, priors, tmp_path / "out", LocalExecutor(1))
