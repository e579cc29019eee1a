"""The shard tests' inputs: scenes rendered from samples/, synthetic priors, one frame's
graspness and the shards written from them, built once per session (a plugin of
tests/conftest.py); SPD's crop window as its loader writes it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import RenderConfig, ShardConfig
from kgdata.io.grasps import write_graspness
from kgdata.io.priors import CategoryPrior, write_category
from kgdata.render.stage import run_render
from kgdata.shard.stage import run_shard
from tests.conftest import REPO, link_sample_meshes, normalized_models

SAMPLES = REPO / "samples"
SUBSET = ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000", "can/can_001",
          "laptop/laptop_000", "mug/mug_000")
PRIOR_POINTS = 64
CONFIG = ShardConfig(per_shard=7, points=256, model_points=128, val_fraction=0.5, seed=3)
GRASP_FRAME = ("00000", 1)


@pytest.fixture(scope="session")
def scenes(tmp_path_factory) -> Path:
    raw = link_sample_meshes(tmp_path_factory.mktemp("raw") / "meshes", SUBSET)
    out = tmp_path_factory.mktemp("scenes")
    config = RenderConfig(models=[normalized_models(raw, out, seed=11)],
                          backgrounds=[SAMPLES / "backgrounds" / "table_000"],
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


@pytest.fixture(scope="session")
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


@pytest.fixture(scope="session")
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


@pytest.fixture(scope="session")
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
