"""The shard stage on scenes rendered from samples/: every stored value recomputed from the frame
files the way SPD's loader reads them, the split and index, determinism, the reader in several
processes, graspness, and bad inputs."""

from __future__ import annotations

import json
import multiprocessing
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.config import RenderConfig, ShardConfig
from kgdata.errors import InputError
from kgdata.io.grasps import write_graspness
from kgdata.io.hashing import sha256_file
from kgdata.io.priors import CategoryPrior, write_category
from kgdata.io.shards import ShardReader, read_index
from kgdata.render.stage import run_render
from kgdata.shard.samples import crop_window, resize_choose, select_points
from kgdata.shard.stage import run_shard
from tests.conftest import link_sample_meshes

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "samples"
SUBSET = ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000", "can/can_001",
          "laptop/laptop_000", "mug/mug_000")
PRIOR_POINTS = 64
CONFIG = ShardConfig(per_shard=7, points=256, model_points=128, val_fraction=0.5, seed=3)
GRASP_FRAME = ("00000", 1)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    raw = link_sample_meshes(tmp_path_factory.mktemp("raw") / "meshes", SUBSET)
    out = tmp_path_factory.mktemp("scenes")
    config = RenderConfig(models=[raw], backgrounds=[SAMPLES / "backgrounds" / "table_000"],
                          frames=6, frames_per_scene=2, objects=4, min_visible_px=150, seed=11,
                          contact_sheet=False)
    report = run_render(config, out, LocalExecutor(1))
    assert report["frames_written"] >= 5
    return out


def synthetic_prior(category: str, seed: int) -> CategoryPrior:
    rng = np.random.default_rng(seed)
    model = (rng.random((PRIOR_POINTS, 3)) - 0.5).astype(np.float32)
    deltas = (0.01 * rng.standard_normal((2, PRIOR_POINTS, 3))).astype(np.float32)
    dpm = np.stack([deltas.mean(0), deltas.std(0, ddof=1)])
    return CategoryPrior(category, model, model, dpm, deltas, dpm[0].astype(float),
                         np.zeros((PRIOR_POINTS, 3)), [{"key": "a"}, {"key": "b"}], {})


@pytest.fixture(scope="module")
def priors(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("priors")
    for n, name in enumerate(("bottle", "bowl", "camera", "can", "laptop", "mug")):
        write_category(root / name, synthetic_prior(name, n))
    return root


def graspness_map(shape: tuple[int, int]) -> np.ndarray:
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    return ((rows * 7 + cols * 3) % 101 / 100.0).astype(np.float32)


def graspable_map(shape: tuple[int, int]) -> np.ndarray:
    """A graspable label unlike any threshold of :func:`graspness_map` (the shard copies the
    frame's label, it does not threshold graspness itself)."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    return (rows + cols) % 3 == 0


@pytest.fixture(scope="module")
def grasps(scenes, tmp_path_factory) -> Path:
    """A ``_graspness.npz`` for one frame, per kgdata.io.grasps (only the maps are used)."""
    root = tmp_path_factory.mktemp("grasps")
    scene, frame = GRASP_FRAME
    mask = cv2.imread(str(scenes / scene / f"{frame:04d}_mask.png"))[:, :, 2]
    values = graspness_map(mask.shape)
    values[mask == 255] = np.nan
    write_graspness(root / scene / f"{frame:04d}_graspness.npz",
                    {"graspness_map": values, "graspable_map": graspable_map(mask.shape),
                     "mu_max": np.float32(0.8)})
    return root


@pytest.fixture(scope="module")
def sharded(scenes, priors, grasps, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("shards")
    report = run_shard(CONFIG, scenes, priors, out, LocalExecutor(2), grasps_dir=grasps)
    return out, report


# --- SPD's loader, as written there (data/pose_dataset.py, lib/utils.py get_bbox) ----------

def spd_get_bbox(bbox):
    y1, x1, y2, x2 = bbox
    img_width, img_length = 480, 640
    window_size = min((max(y2 - y1, x2 - x1) // 40 + 1) * 40, 440)
    center = [(y1 + y2) // 2, (x1 + x2) // 2]
    rmin, rmax = center[0] - int(window_size / 2), center[0] + int(window_size / 2)
    cmin, cmax = center[1] - int(window_size / 2), center[1] + int(window_size / 2)
    if rmin < 0:
        delt = -rmin
        rmin, rmax = 0, rmax + delt
    if cmin < 0:
        delt = -cmin
        cmin, cmax = 0, cmax + delt
    if rmax > img_width:
        delt = rmax - img_width
        rmax, rmin = img_width, rmin - delt
    if cmax > img_length:
        delt = cmax - img_length
        cmax, cmin = img_length, cmin - delt
    return rmin, rmax, cmin, cmax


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


def test_torch_dataset_adapter(sharded):
    torch = pytest.importorskip("torch")
    out, _ = sharded
    dataset = ShardReader(out, split=None).torch()
    item = dataset[0]
    assert len(dataset) == len(ShardReader(out, split=None))
    assert isinstance(item["points"], torch.Tensor) and isinstance(item["key"], str)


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


def test_command_line(scenes, priors, tmp_path):
    import typer

    from kgdata_cli.shard import shard

    app = typer.Typer()
    app.command()(shard)
    result = CliRunner().invoke(app, [str(scenes), "--priors", str(priors), "--out",
                                      str(tmp_path / "s"), "--points", "64", "--model-points",
                                      "64", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert read_index(tmp_path / "s")["counts"]["samples"] > 0
    bad = CliRunner().invoke(app, [str(scenes), "--priors", str(priors), "--out",
                                   str(tmp_path / "t"), "--compression", "zip"])
    assert bad.exit_code == 2 and "compression" in bad.output


# --- the pure functions ---------------------------------------------------------------------

def test_crop_window_is_spds_get_bbox_and_stays_inside():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        y1, x1 = rng.integers(0, 470), rng.integers(0, 630)
        y2, x2 = rng.integers(y1 + 1, 481), rng.integers(x1 + 1, 641)
        window = crop_window([y1, x1, y2, x2], 480, 640)
        assert window == spd_get_bbox([y1, x1, y2, x2])
        rmin, rmax, cmin, cmax = window
        assert 0 <= rmin < rmax <= 480 and 0 <= cmin < cmax <= 640
        assert rmax - rmin == cmax - cmin
    assert crop_window([0, 0, 100, 100], 64, 80) == (0, 64, 16, 80)  # shifted back inside


def test_select_points_and_resize_choose():
    rng = np.random.default_rng(1)
    indices = np.arange(10, 20)
    np.testing.assert_array_equal(select_points(indices, 25, rng), np.resize(indices, 25))
    subset = select_points(np.arange(1000) * 2, 100, rng)
    assert len(set(subset)) == 100 and (np.diff(subset) > 0).all() and (subset % 2 == 0).all()
    np.testing.assert_array_equal(resize_choose(np.array([0, 1, 200, 399]), 20, 10),
                                  [0, 0, 50, 99])
