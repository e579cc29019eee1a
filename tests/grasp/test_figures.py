"""``kgdata.grasp.figures``: the point image of the best-grasp panels."""

from __future__ import annotations

import numpy as np

from kgdata.grasp.figures import nearest_point_image


def test_each_pixel_shows_its_nearest_point_and_empty_pixels_are_nan():
    lo, hi = np.array([0.0, 0.0]), np.array([0.2, 0.1])  # 0.2 m across, 0.1 m up
    across = np.array([0.0, 0.0, 0.2, 0.1])
    up = np.array([0.1, 0.1, 0.0, 0.05])
    depth = np.array([0.3, -0.2, 0.5, 0.1])
    image = nearest_point_image(across, up, depth, lo, hi, pixels=21)
    assert image.shape == (11, 21)  # the longer side has the pixels, square pixels
    assert image[0, 0] == -0.2  # top left: the nearer of the two points there
    assert image[10, 20] == 0.5  # bottom right
    assert image[5, 10] == 0.1
    assert np.isnan(image).sum() == image.size - 3
