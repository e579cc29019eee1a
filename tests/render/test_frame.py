"""``kgdata.render.frame``: anti-aliasing touches only silhouettes, and the labels stay exact."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from kgdata.batch.executors import LocalExecutor
from kgdata.config import RenderConfig
from kgdata.render.stage import run_render
from tests.conftest import TABLE
from tests.render_fixtures import QUIET, frames_of, load_frame, similarity

# --- anti-aliasing and labels ------------------------------------------------------------------

def test_antialiasing_touches_only_silhouettes_and_labels_stay_exact(tmp_path):
    from tests.conftest import link_sample_meshes, normalized_models

    raw = link_sample_meshes(tmp_path / "raw" / "meshes",
                             ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000",
                              "can/can_001", "laptop/laptop_000", "mug/mug_001"))
    models = normalized_models(raw, tmp_path, seed=11)
    outs = {}
    for aa in (True, False):
        config = RenderConfig(models=[models], backgrounds=[TABLE], frames=2, frames_per_scene=2,
                              objects=4, min_visible_px=300, seed=11, antialias=aa,
                              sensor=QUIET)
        outs[aa] = tmp_path / f"aa_{aa}"
        run_render(config, outs[aa], LocalExecutor(1))
    camera = json.loads((outs[True] / "00000" / "scene_camera.json").read_text())
    k = np.array(camera["K"])
    errors, changed_total = [], 0
    for prefix in frames_of(outs[True]):
        other = outs[False] / prefix.relative_to(outs[True])
        for suffix in ("mask.png", "coord.png", "depth.png", "composed.png"):
            assert Path(f"{prefix}_{suffix}").read_bytes() == Path(f"{other}_{suffix}").read_bytes()
        on, off = load_frame(prefix), load_frame(other)
        mask = on["mask"]
        grown = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        shrunk = cv2.erode(mask, np.ones((3, 3), np.uint8))
        silhouette = grown != shrunk  # a label changes within the pixel's 3x3 neighbourhood
        changed = (on["color"] != off["color"]).any(axis=2)
        changed_total += changed.sum()
        assert not (changed & ~silhouette).any()
        # pose recovery from NOCS map + depth, as the field's preprocessing does it
        h, w = mask.shape
        vv, uu = np.mgrid[0:h, 0:w]
        for inst in on["label"]["instances"]:
            where = (mask == inst["inst_id"]) & (on["depth"] > 0)
            if where.sum() < 500:
                continue
            z = on["depth"][where] / 1000.0
            points = np.column_stack([(uu[where] - k[0, 2]) * z / k[0, 0],
                                      (vv[where] - k[1, 2]) * z / k[1, 1], z])
            s, r, t = similarity(on["coord"][where].astype(float), points)
            srt, r_true = np.array(inst["sRT"]), np.array(inst["R"])
            if inst["category"] in ("bottle", "bowl", "can"):
                angle = np.arccos(np.clip(r_true[:, 1] @ r[:, 1], -1, 1))
            else:
                angle = np.arccos(np.clip((np.trace(r_true.T @ r) - 1) / 2, -1, 1))
            errors.append((np.degrees(angle), np.linalg.norm(t - srt[:3, 3]) * 100))
    errors = np.array(errors)
    print(f"\n{changed_total} px changed by anti-aliasing; {len(errors)} instances: worst "
          f"{errors[:, 0].max():.3f} deg, {errors[:, 1].max():.3f} cm")
    assert changed_total > 100
    assert len(errors) >= 4
    assert errors[:, 0].max() <= 0.3 and errors[:, 1].max() <= 0.1
