"""``kgdata.synth.background``: procedural tabletop backgrounds."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.geometry import camera_rays
from kgdata.seeding import unit_rng
from kgdata.synth.background import CLUTTER, TABLE_TOP, make_table_background

# --- background ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def frames():
    return [make_table_background(unit_rng(seed, "test", "background")) for seed in (0, 1, 2)]


def test_background_is_deterministic(frames):
    again = make_table_background(unit_rng(0, "test", "background"))
    assert np.array_equal(again.color, frames[0].color)
    assert np.array_equal(again.depth, frames[0].depth)


def test_background_depth_lies_on_the_true_plane(frames):
    for frame in frames:
        k = frame.intrinsics
        assert set(k) == {"width", "height", "fx", "fy", "cx", "cy", "depth_unit_m",
                          "depth_invalid_value", "note"}
        assert frame.color.shape == (480, 640, 3) and frame.color.dtype == np.uint8
        assert frame.depth.shape == (480, 640) and frame.depth.dtype == np.uint16
        normal, offset = np.array(frame.plane["normal"]), frame.plane["offset"]
        assert abs(np.linalg.norm(normal) - 1) < 1e-12 and 0.5 <= offset <= 0.9
        pitch = np.rad2deg(np.arcsin(-normal[2]))  # optical axis below the horizon
        assert 30 <= pitch <= 55
        rays = camera_rays(k["width"], k["height"], k["fx"], k["fy"], k["cx"], k["cy"])
        table = frame.labels == TABLE_TOP
        assert table.mean() > 0.2
        expected_mm = -offset / (rays[table] @ normal) * 1000
        assert np.abs(frame.depth[table] - expected_mm).max() <= 1.0
        clutter = frame.labels == CLUTTER
        assert clutter.any()
        above = rays[clutter] * frame.depth[clutter, None] / 1000 @ normal + offset
        # boxes stand on the table (bottom edge within the 1 mm depth rounding), rising from it
        assert above.min() > -1e-3 and np.median(above) > 0.01
        assert np.all(frame.depth[frame.labels > 0] > 0)
