"""The render stage on real RGB-D tabletop frames: planes, clutter, compositing, poses."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import PlaneConfig, RenderConfig, VerifyConfig
from kgdata.render.background import find_backgrounds, find_plane, load_background, support_region
from kgdata.render.camera import backproject
from kgdata.render.stage import run_render
from kgdata.verify.stage import run_verify
from tests.conftest import normalized_models

pytestmark = pytest.mark.real
SAMPLE_MESHES = Path(__file__).resolve().parents[2] / "samples" / "meshes"
TABLETOPS = ("uoc_tabletop_demo", "graspnet_baseline_example")


@pytest.mark.parametrize("folder", TABLETOPS)
def test_planes_found_on_real_tabletops(test_data, folder):
    for source in find_backgrounds(test_data / "rgbd" / folder)[:4]:
        background = load_background(source, 640, 480)
        assert background.color.shape == (480, 640, 3)  # the 1280x720 frame is fitted
        plane = find_plane(background, PlaneConfig(), np.random.default_rng(0))
        support = support_region(background, plane, PlaneConfig())
        points = backproject(background.depth, background.intrinsics)[support.mask]
        heights = np.abs(plane.signed_distance(points))
        print(f"\n{source.key}: {support.mask.mean():.0%} of the image is table, "
              f"median residual {np.median(heights) * 1000:.1f} mm, "
              f"{len(support.occupied)} clutter points")
        assert support.mask.mean() > 0.2 and np.median(heights) < 0.005
        assert len(support.occupied) > 100  # the real objects on these tables


def test_render_on_real_tables(test_data, tmp_path):
    models = normalized_models(SAMPLE_MESHES, tmp_path, seed=3)
    config = RenderConfig(models=[models], backgrounds=[
        test_data / "rgbd" / "uoc_tabletop_demo"], frames=3, frames_per_scene=3, objects=3,
        min_visible_px=300, placement_tries=400, seed=3)
    report = run_render(config, tmp_path, LocalExecutor(1))
    assert report["frames_written"] >= 2, report["frames_skipped"]
    check = run_verify(VerifyConfig(), tmp_path, LocalExecutor(1))
    assert check["ok"], check["failed"]
    assert check["worst"]["rotation_deg"] < 2 and check["worst"]["iou"] >= 0.9
    camera = json.loads((tmp_path / "00000" / "scene_camera.json").read_text())
    source = next(s for s in find_backgrounds(test_data / "rgbd" / "uoc_tabletop_demo")
                  if s.key == camera["background"]["key"])
    background = load_background(source, 640, 480)
    bg_mm = np.round(background.depth * 1000)
    for label_path in sorted((tmp_path / "00000").glob("*_label.json")):
        prefix = str(label_path)[: -len("_label.json")]
        mask = cv2.imread(prefix + "_mask.png")[:, :, 2]
        composed = cv2.imread(prefix + "_composed.png", -1).astype(float)
        on = mask != 255
        # objects win where they are nearer than the real scene, and only there
        assert (composed[on] <= np.where(bg_mm[on] > 0, bg_mm[on], np.inf)).all()
        assert np.array_equal(composed[~on], bg_mm[~on])
