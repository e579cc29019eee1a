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
