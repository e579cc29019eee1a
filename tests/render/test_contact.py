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


def _reference_table_occlusion(points, foot):
    """table_occlusion as it was first written: every point indexed into the grid."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    from kgdata.render.contact import CELL_M, GRID_CELLS, REACH_RADII, occlusion

    out = np.zeros(len(points), np.float32)
    reach = REACH_RADII * foot.radius
    lo = foot.outline.min(axis=0) - reach
    extent = float((foot.outline.max(axis=0) + reach - lo).max())
    cell = max(CELL_M, extent / GRID_CELLS)
    size = int(np.ceil(extent / cell)) + 1
    inside = np.ones((size, size), np.uint8)
    cv2.fillConvexPoly(inside, np.round((foot.outline - lo) / cell).astype(np.int32), 0)
    distance = distance_transform_edt(inside).astype(np.float32) * np.float32(cell)
    index = np.floor((np.asarray(points) - lo) / cell).astype(np.int64)
    near = ((index >= 0) & (index < size)).all(axis=1)
    d = distance[index[near, 1], index[near, 0]]
    out[near] = np.where(d < reach, occlusion(d, foot.radius, foot.height), 0.0)
    return out


def test_the_ring_on_the_backgrounds_grid_is_the_ring_computed_per_frame():
    """table_open_sky on a background's precomputed table_grid gives the values it gives from
    the depth, and table_occlusion (the grid's points only) the values of indexing every
    point, for feet at random places, turns and sizes (the grid's ring to float32 rounding,
    the indexing exactly); and each call gives the same values as the call before (cv2 5.1's
    precise distance transform, used before, did not)."""
    from kgdata.render.camera import Intrinsics, pixel_rays
    from kgdata.render.contact import footprint, table_grid, table_occlusion, table_open_sky

    rng = np.random.default_rng(3)
    k = Intrinsics(520.0, 515.0, 159.5, 119.5, 320, 240)
    plane = Plane(tuple(np.array([0.05, -0.9, -0.4]) / np.linalg.norm([0.05, -0.9, -0.4])),
                  0.45)
    rays = pixel_rays(k)
    depth = (-plane.offset / (rays @ np.asarray(plane.normal))).astype(np.float32)
    depth[:30, :50] *= 0.8  # a real object off the table
    depth[200:, 300:] = 0.0  # no depth
    grid = table_grid(depth, rays, plane, 0.01)
    for _ in range(5):
        feet = [None]
        for _ in range(3):
            centre = rays[rng.integers(240), rng.integers(320)]
            centre = centre * (-plane.offset / (centre @ np.asarray(plane.normal)))
            angle = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi, 7, endpoint=False)
            r = rng.uniform(0.01, 0.06)
            frame = plane.frame()
            outline = (centre + r * np.cos(angle)[:, None] * frame[:, 0]
                       + r * np.sin(angle)[:, None] * frame[:, 2])
            feet.append(footprint(outline, rng.uniform(0.02, 0.2), plane))
        expected = table_open_sky(depth, rays, feet, plane, 0.01)
        assert (expected < 0.9).any()
        np.testing.assert_allclose(table_open_sky(None, None, feet, None, None, grid),
                                   expected, rtol=1e-5, atol=1e-7)
        for foot in feet[1:]:
            first = table_occlusion(grid.coords, foot)
            np.testing.assert_array_equal(first, _reference_table_occlusion(grid.coords, foot))
            np.testing.assert_array_equal(first, table_occlusion(grid.coords, foot))


def test_the_distance_at_the_points_is_scipys_distance_transform():
    """The distance the ring is read from, computed at the points only, equals scipy's exact
    distance transform of the whole grid, bit for bit, for random footprints (tiny, thin, large,
    at the grid's edges), at the centre of every cell."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    from kgdata.render.contact import _outline_distance

    rng = np.random.default_rng(11)
    lo, cell = np.array([0.1, -0.2]), 0.002
    for _ in range(200):
        size = int(rng.integers(3, 258))
        corners = rng.uniform(0, size - 1, (int(rng.integers(1, 12)), 2))
        if rng.random() < 0.3:
            corners = corners * rng.uniform(0.01, 0.3) + rng.uniform(0, 0.6 * size, 2)
        hull = cv2.convexHull(corners.astype(np.float32)).reshape(-1, 2)
        inside = np.ones((size, size), np.uint8)
        cv2.fillConvexPoly(inside, np.round(hull).astype(np.int32).clip(0, size - 1), 0)
        expected = distance_transform_edt(inside).astype(np.float32) * np.float32(cell)
        rows = np.round(hull[:, 1]).clip(0, size - 1)  # the fill stays within its corners'
        ys, xs = np.mgrid[0:size, 0:size]
        points = lo + (np.column_stack([xs.ravel(), ys.ravel()]) + 0.5) * cell
        near, distance = _outline_distance(points, lo, cell, inside, int(rows.min()),
                                            int(rows.max()))
        np.testing.assert_array_equal(near, np.arange(size * size))
        np.testing.assert_array_equal(distance, expected.ravel())
