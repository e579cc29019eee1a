"""Trainer-ready samples' reference: frames rendered, priors and one frame's graspness sharded once
per session (a plugin of tests/conftest.py), and an independent re-implementation of SPD's
``PoseDataset.__getitem__`` (evaluation mode) written from its documented steps."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import RenderConfig, ShardConfig
from kgdata.io.grasps import write_graspness
from kgdata.io.priors import CategoryPrior, write_category
from kgdata.io.shards import ShardReader
from kgdata.render.stage import run_render
from kgdata.shard.stage import run_shard
from tests.conftest import TABLE, link_sample_meshes, normalized_models

SUBSET = ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000", "can/can_001",
          "laptop/laptop_000", "mug/mug_000", "mug/mug_001")
NAMES = ("bottle", "bowl", "camera", "can", "laptop", "mug")
CONFIG = ShardConfig(per_shard=9, points=200, model_points=100, val_fraction=0.0, seed=5)
GRASP_FRAME = ("00000", 2)


@pytest.fixture(scope="session")
def data(tmp_path_factory) -> dict:
    raw = link_sample_meshes(tmp_path_factory.mktemp("raw") / "meshes", SUBSET)
    scenes = tmp_path_factory.mktemp("scenes")
    run_render(RenderConfig(models=[normalized_models(raw, scenes, seed=21)],
                            backgrounds=[TABLE], frames=5, frames_per_scene=5,
                            objects=5, min_visible_px=150, seed=21, contact_sheet=False),
               scenes, LocalExecutor(2))
    priors = tmp_path_factory.mktemp("priors")
    rng = np.random.default_rng(0)
    for name in NAMES:
        model = rng.uniform(-0.3, 0.3, (48, 3)).astype(np.float32)
        if name == "mug":  # handle side wider than the body
            model[:, 0] = rng.uniform(-0.2, 0.45, 48)
        deltas = (0.01 * rng.standard_normal((3, 48, 3))).astype(np.float32)
        dpm = np.stack([deltas.mean(0), deltas.std(0, ddof=1)])
        write_category(priors / name, CategoryPrior(
            name, model, model, dpm, deltas, dpm[0].astype(float), np.zeros((48, 3)),
            [{"key": "a"}, {"key": "b"}, {"key": "c"}], {}))
    grasps = tmp_path_factory.mktemp("grasps")
    scene, frame = GRASP_FRAME
    rows, cols = np.mgrid[0:480, 0:640]
    values = ((rows * 5 + cols * 3) % 97 / 96.0).astype(np.float32)
    graspable = (rows + 2 * cols) % 5 < 2  # the frame's label, no threshold of values
    write_graspness(grasps / scene / f"{frame:04d}_graspness.npz",
                    {"graspness_map": values, "graspable_map": graspable,
                     "mu_max": np.float32(0.8)})
    shards = tmp_path_factory.mktemp("shards")
    run_shard(CONFIG, scenes, priors, shards, LocalExecutor(2), grasps_dir=grasps)
    return {"scenes": scenes, "priors": priors, "shards": shards, "grasps": grasps}


# --- SPD's sample construction, re-implemented from its description ------------------------

def spd_window(bbox, height=480, width=640):
    y1, x1, y2, x2 = bbox
    size = min((max(y2 - y1, x2 - x1) // 40 + 1) * 40, 440)
    cy, cx = (y1 + y2) // 2, (x1 + x2) // 2
    rmin, rmax, cmin, cmax = cy - size // 2, cy + size // 2, cx - size // 2, cx + size // 2
    if rmin < 0:
        rmin, rmax = 0, rmax - rmin
    if cmin < 0:
        cmin, cmax = 0, cmax - cmin
    if rmax > height:
        rmin, rmax = rmin - (rmax - height), height
    if cmax > width:
        cmin, cmax = cmin - (cmax - width), width
    return rmin, rmax, cmin, cmax


def spd_mug_meta(points):
    """SPD's shape preprocessing: shift x to the body axis, scale to the box diagonal."""
    shift = np.array([(points[:, 2].min() - points[:, 2].max()) / 2 - points[:, 0].min(), 0, 0])
    return shift, 1.0 / np.linalg.norm(2 * np.abs(points + shift).max(0))


def spd_reference(data: dict, key: str, pixels: np.ndarray, model: np.ndarray,
                  crop: int = 192) -> tuple:
    """SPD ``PoseDataset.__getitem__`` (mode test) on the frame files, given the chosen
    pixels (the random part) and the instance's model points (M, 3), NOCS frame."""
    scene, frame, inst_id = key.split("/")
    prefix = str(data["scenes"] / scene / frame)
    rgb = cv2.imread(prefix + "_color.png")[:, :, :3][:, :, ::-1]
    depth = cv2.imread(prefix + "_depth.png", -1)
    coord = cv2.imread(prefix + "_coord.png")[:, :, :3][:, :, (2, 1, 0)]
    coord = np.array(coord, dtype=np.float32) / 255
    coord[:, :, 2] = 1 - coord[:, :, 2]
    camera = json.loads((data["scenes"] / scene / "scene_camera.json").read_text())
    label = json.loads(Path(prefix + "_label.json").read_text())
    inst = next(i for i in label["instances"] if i["inst_id"] == int(inst_id))
    rmin, rmax, cmin, cmax = spd_window(inst["bbox"])
    rows, cols = pixels[:, 0].astype(np.int64), pixels[:, 1].astype(np.int64)
    side = rmax - rmin
    choose = (rows - rmin) * side + (cols - cmin)
    pt2 = depth[rows, cols][:, None] / 1000.0
    pt0 = (cols[:, None] - camera["cx"]) * pt2 / camera["fx"]
    pt1 = (rows[:, None] - camera["cy"]) * pt2 / camera["fy"]
    points = np.concatenate((pt0, pt1, pt2), axis=1)
    nocs = coord[rmin:rmax, cmin:cmax, :].reshape((-1, 3))[choose, :] - 0.5
    rgb = cv2.resize(rgb[rmin:rmax, cmin:cmax, :], (crop, crop), interpolation=cv2.INTER_LINEAR)
    ratio = crop / side
    choose = (np.floor(choose // side * ratio) * crop + np.floor(choose % side * ratio)).astype(
        np.int64)
    tensor = rgb.astype(np.float32) / 255.0  # ToTensor, then Normalize
    rgb = ((tensor - np.array([0.485, 0.456, 0.406], np.float32))
           / np.array([0.229, 0.224, 0.225], np.float32)).transpose(2, 0, 1)
    cat_id = inst["class_id"] - 1
    prior = np.load(data["priors"] / NAMES[cat_id] / "model.npy").astype(np.float64)
    model = model.astype(np.float64)
    rotation, translation, scale = np.array(inst["R"]), np.array(inst["t"]), inst["scale"]
    points = points.astype(np.float32)
    dpm = np.load(data["priors"] / NAMES[cat_id] / "dpm.npy").astype(np.float64)
    if cat_id == 5:
        vertices = np.loadtxt(data["scenes"] / inst["model_path"] / "bbox.txt")
        t0, s0 = spd_mug_meta(vertices)
        nocs, model = s0 * (nocs + t0), s0 * (model + t0)
        translation, scale = translation - scale * rotation @ t0, scale / s0  # pose_data.py
        t_prior, s_prior = spd_mug_meta(prior)
        prior, dpm = s_prior * (prior + t_prior), s_prior * dpm
    if cat_id in (0, 1, 3):
        theta_x = rotation[0, 0] + rotation[2, 2]
        theta_y = rotation[0, 2] - rotation[2, 0]
        r_norm = math.sqrt(theta_x ** 2 + theta_y ** 2)
        s_map = np.array([[theta_x / r_norm, 0.0, -theta_y / r_norm], [0.0, 1.0, 0.0],
                          [theta_y / r_norm, 0.0, theta_x / r_norm]])
        rotation = rotation @ s_map
        nocs = nocs @ s_map
    srt = np.identity(4, dtype=np.float32)
    srt[:3, :3] = scale * rotation
    srt[:3, 3] = translation
    return (points, rgb, choose, np.int64(cat_id), model.astype(np.float32),
            prior.astype(np.float32), srt, nocs.astype(np.float32), dpm.astype(np.float32))


def references(data: dict) -> list[tuple]:
    reader = ShardReader(data["shards"], split=None)
    out = []
    for i in range(len(reader)):
        sample = reader[i]
        out.append((*spd_reference(data, sample["key"], sample["pixels"], sample["model"]),
                    sample["graspness"], sample["pixels"]))
    reader.close()
    return out


def assert_same(ours, theirs, name: str) -> None:
    assert np.asarray(ours).dtype == np.asarray(theirs).dtype, name
    assert np.shape(ours) == np.shape(theirs), name
    if name == "choose":
        assert np.array_equal(ours, theirs), name
    else:
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=2e-5, err_msg=name)


SPD_NAMES = ("points", "rgb", "choose", "cat_id", "model", "prior", "sRT", "nocs")
