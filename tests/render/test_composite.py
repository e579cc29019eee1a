"""Compositing over the background and the exact NOCS map, against their definitions computed
independently in float64."""

from __future__ import annotations

import numpy as np

from kgdata.render.camera import Intrinsics
from kgdata.render.composite import composite, darkened, nocs_map


def _pose(rng: np.random.Generator, distance: float) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    pose = np.eye(4)
    pose[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    pose[:3, :3] *= rng.uniform(0.1, 0.3)  # sRT: a scale too
    pose[:3, 3] = rng.normal(0, 0.05, 3) + [0, 0, distance]
    return pose


def test_the_nocs_map_is_the_inverse_pose_of_the_backprojected_depth():
    rng = np.random.default_rng(4)
    k = Intrinsics(500.0, 510.0, 31.5, 23.0, 64, 48)
    ids = rng.integers(0, 4, (48, 64)).astype(np.uint8)
    ids[:5], ids[:, :7] = 0, 0  # the objects' box starts inside the frame
    depth = np.where(ids > 0, rng.uniform(0.4, 1.2, ids.shape), 0).astype(np.float32)
    poses = [_pose(rng, 0.8), None, _pose(rng, 0.9)]
    ids[ids == 2] = 0  # object 2 is hidden
    coords = nocs_map(ids, depth, poses, k)
    assert coords.dtype == np.float32 and coords.shape == (48, 64, 3)
    rows, cols = np.mgrid[0:48, 0:64]
    points = np.stack([(cols - k.cx) / k.fx, (rows - k.cy) / k.fy, np.ones(ids.shape)], -1)
    points *= depth[..., None].astype(np.float64)
    for index, pose in enumerate(poses, 1):
        where = ids == index
        if pose is None:
            continue
        expected = (np.linalg.inv(pose) @ np.column_stack([points[where],
                                                           np.ones(where.sum())]).T).T[:, :3]
        np.testing.assert_allclose(coords[where], expected, atol=2e-6)
    assert not coords[ids == 0].any()


def test_the_colour_is_the_alpha_blend_of_the_object_over_the_background():
    rng = np.random.default_rng(5)
    shape = (40, 50)
    background = rng.integers(0, 256, shape + (3,)).astype(np.uint8)
    background_depth = rng.uniform(0.5, 1.5, shape).astype(np.float32)
    ids = rng.integers(0, 3, shape).astype(np.uint8)
    depth = np.where(ids > 0, rng.uniform(0.3, 1.7, shape), 0).astype(np.float32)
    shaded = rng.uniform(0, 1, shape + (3,)).astype(np.float32)
    rgba = rng.integers(0, 256, shape + (4,)).astype(np.uint8)
    alpha = rgba[..., 3]  # a strided view, as the normal pass's alpha is
    out = composite(background, background_depth, shaded, alpha, ids, depth)
    wins = (ids > 0) & (depth < background_depth)
    a = alpha.astype(np.float64)[..., None] / 255.0
    expected = np.where(wins[..., None], np.round(a * shaded * 255.0 + (1 - a) * background),
                        background)
    difference = np.abs(out.color.astype(int) - expected)
    assert difference.max() <= 1 and (difference == 0).mean() > 0.99  # float32 at the .5s
    assert np.array_equal(out.ids, np.where(wins, ids, 0))
    assert np.array_equal(out.object_depth, np.where(wins, depth, 0))
    assert np.array_equal(out.composed_depth, np.where(wins, depth, background_depth))


def _srgb_decode(v: np.ndarray) -> np.ndarray:
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def _srgb_encode(v: np.ndarray) -> np.ndarray:
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * np.maximum(v, 0.0031308) ** (1 / 2.4)
                    - 0.055)


def test_darkening_scales_the_pixels_below_the_share_in_linear_light():
    rng = np.random.default_rng(6)
    color = rng.integers(0, 256, (30, 40, 3)).astype(np.uint8)
    box = (5, 7, 25, 32)
    kept = rng.uniform(-0.1, 1.0, (20, 25)).astype(np.float32)
    out = darkened(color, box, kept, 0.9)
    inside = out[5:25, 7:32].astype(int)
    share = np.maximum(kept, 0.0)[..., None]
    expected = np.round(255 * _srgb_encode(_srgb_decode(color[5:25, 7:32] / 255.0) * share))
    dark = kept < 0.9
    difference = np.abs(inside - expected)[dark]
    assert difference.max() <= 1 and (difference == 0).mean() > 0.99
    assert np.array_equal(inside[~dark], color[5:25, 7:32][~dark])
    outside = np.ones(color.shape[:2], bool)
    outside[5:25, 7:32] = False
    assert np.array_equal(out[outside], color[outside])
    assert darkened(color, box, np.ones((20, 25), np.float32), 0.9) is color
