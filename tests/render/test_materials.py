"""``kgdata.render.materials``: the rendered colour is the source's albedo, for every source."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.appearance_fixtures import BLUE, RED
from tests.render_fixtures import flat_render, frames_of, load_frame


def mean_visible_color(out: Path) -> tuple[np.ndarray, int]:
    """Mean RGB over the eroded masks of every frame, and the pixel count."""
    values = []
    for prefix in frames_of(out):
        frame = load_frame(prefix)
        inside = cv2.erode((frame["mask"] != 255).astype(np.uint8), np.ones((5, 5), np.uint8))
        values.append(frame["color"][inside.astype(bool)].reshape(-1, 3))
    values = np.concatenate(values)
    return values.astype(float).mean(axis=0), len(values)


@pytest.mark.parametrize("name", ["obj_texture", "glb_texture", "dae_texture", "ply_colors"])
def test_rendered_colour_is_the_source_albedo(normalised, tmp_path, name):
    out, _ = normalised
    models = tmp_path / "models"
    (models / "can").mkdir(parents=True)
    os.symlink(out / "can" / name, models / "can" / name)
    report = flat_render(models, tmp_path / "out")
    assert report["frames_written"] == 2
    mean, count = mean_visible_color(tmp_path / "out")
    # checkerboard and random two-colour vertex colours: the area-weighted mean albedo is the
    # mean of the two colours (half the area each), visible from any side
    expected = (RED + BLUE) / 2.0
    print(f"\n{name}: mean {mean.round(1)} over {count} px, expected {expected}")
    assert count > 500
    assert np.abs(mean - expected).max() <= 10.0
