"""``kgdata.render.textures``: an untextured model gets a procedural texture."""

from __future__ import annotations

import os

import cv2
import numpy as np

from tests.render_fixtures import flat_render, frames_of, load_frame


def test_untextured_model_gets_a_procedural_texture(normalised, tmp_path):
    out, _ = normalised
    models = tmp_path / "models"
    (models / "can").mkdir(parents=True)
    os.symlink(out / "can" / "stl_plain", models / "can" / "stl_plain")
    flat_render(models, tmp_path / "flat", textures="flat")
    flat_render(models, tmp_path / "procedural")
    spreads = {}
    for kind in ("flat", "procedural"):
        frame = load_frame(frames_of(tmp_path / kind)[0])
        inside = cv2.erode((frame["mask"] != 255).astype(np.uint8), np.ones((5, 5), np.uint8))
        spreads[kind] = frame["color"][inside.astype(bool)].astype(float).std(axis=0).max()
    print(f"\ncolour spread inside the mask: {spreads}")
    assert spreads["flat"] < 1.0  # one albedo under flat light: uniform
    assert spreads["procedural"] > 10.0  # a label, stripes and marks


def test_a_model_whose_texture_is_missing_renders_procedural_under_auto_white_under_source(
        tmp_path):
    from kgdata.batch.executors import LocalExecutor
    from kgdata.config import NormalizeConfig
    from kgdata.normalize.stage import run_normalize
    from tests.appearance_fixtures import checker, cylinder_with_uv, write_obj_with_texture

    mesh, uv = cylinder_with_uv()
    write_obj_with_texture(tmp_path / "raw" / "can" / "lost", mesh, uv, checker(),
                           write_texture=False)
    models = tmp_path / "models"
    assert not run_normalize(NormalizeConfig(), tmp_path / "raw", models, LocalExecutor(1),
                             figure=False)["failed"]
    spreads, frames = {}, {}
    for textures in ("auto", "source"):
        flat_render(models, tmp_path / textures, textures=textures)
        frame = frames[textures] = load_frame(frames_of(tmp_path / textures)[0])
        inside = cv2.erode((frame["mask"] != 255).astype(np.uint8), np.ones((5, 5), np.uint8))
        spreads[textures] = frame["color"][inside.astype(bool)].astype(float).std(axis=0).max()
    print(f"\ncolour spread inside the mask: {spreads}")
    for layer in ("mask", "depth", "coord"):  # appearance changes the colour only
        assert (frames["auto"][layer] == frames["source"][layer]).all(), layer
    # the file's white Kd is one colour (only the shading varies); the can's procedural label
    # has stripes and marks
    assert spreads["auto"] > 10.0 and spreads["auto"] > 3.0 * spreads["source"]
