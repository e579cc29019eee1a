"""``kgdata.render.contact``: the ambient light an object hides from the table at its foot."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.render.background import Plane


def test_occlusion_is_half_the_sky_at_the_foot_and_fades_with_distance():
    from kgdata.render.contact import occlusion

    near = occlusion(np.array([0.0, 0.01, 0.03, 0.1, 0.3]), 0.04, 0.1)
    assert near[0] == pytest.approx(0.5)
    assert (np.diff(near) < 0).all() and near[-1] < 0.02
    assert occlusion(np.array([0.02]), 0.04, 0.02)[0] < occlusion(np.array([0.02]), 0.04,
                                                                    0.2)[0]


def test_the_ring_follows_the_footprint_outline():
    """A 10 x 4 cm box on the table: points 1 cm beyond its long side and beyond its short
    side are equally occluded (distance to the outline, not to the centre); far points not."""
    from kgdata.render.contact import footprint, table_occlusion

    plane = Plane((0.0, -1.0, 0.0), 0.5)
    frame, origin = plane.frame(), -0.5 * np.asarray(plane.normal)
    corners = np.array([[-0.05, -0.02], [0.05, -0.02], [0.05, 0.02], [-0.05, 0.02]])
    outline = origin + corners[:, :1] * frame[:, 0] + corners[:, 1:] * frame[:, 2]
    foot = footprint(outline, 0.08, plane)
    assert foot.radius == pytest.approx(np.sqrt(0.004 / np.pi), rel=0.01)
    points = np.array([[0.0, 0.03], [0.06, 0.0], [0.0, 0.3]])
    occluded = table_occlusion(points, foot)
    assert occluded[0] == pytest.approx(occluded[1], abs=0.03) and occluded[0] > 0.15
    assert occluded[2] == 0.0


def test_the_table_keeps_less_sky_near_an_object_and_all_of_it_off_the_table():
    """A camera looking straight down at a table 0.5 m away, a 6 cm disk footprint at the
    centre: the table beside it keeps less of the sky, the far corner nearly all, the pixels off
    the table (a real object 10 cm above it) keep all of it."""
    from kgdata.render.camera import Intrinsics, pixel_rays
    from kgdata.render.contact import footprint, table_open_sky

    k = Intrinsics(500.0, 500.0, 99.5, 99.5, 200, 200)
    plane = Plane((0.0, 0.0, -1.0), 0.5)
    depth = np.full((200, 200), 0.5, np.float32)
    depth[:20, :20] = 0.4
    angle = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    outline = np.column_stack([0.03 * np.cos(angle), 0.03 * np.sin(angle), np.full(24, 0.5)])
    kept = table_open_sky(depth, pixel_rays(k), [None, footprint(outline, 0.1, plane)], plane,
                          0.01)
    assert kept[100, 135] < 0.75  # 1 cm beyond the outline (30 px radius + 5 px)
    assert kept[100, 135] < kept[100, 160] < 1.0
    assert kept[199, 199] > 0.95 and (kept[:16, :16] == 1.0).all()
