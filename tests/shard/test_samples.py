"""``kgdata.shard.samples``: SPD's crop window, point selection and resize."""

from __future__ import annotations

import numpy as np

from kgdata.shard.samples import crop_window, resize_choose, select_points
from tests.shard_fixtures import spd_get_bbox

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
