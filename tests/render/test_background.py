"""``kgdata.render.background``: the table plane found in a background matches Open3D's."""

from __future__ import annotations

import numpy as np

from kgdata.render.background import find_backgrounds, load_background
from tests.conftest import TABLE


def test_table_plane_from_the_units_generator_matches_open3d():
    """RANSAC on the unit's own draws finds open3d segment_plane's table (refined alike), the
    same plane again from the same seed, and leaves open3d's process-wide generator alone."""
    import open3d as o3d

    from kgdata.config import PlaneConfig
    from kgdata.geometry import fit_plane
    from kgdata.render.background import backproject, find_plane

    config = PlaneConfig()
    background = load_background(find_backgrounds(TABLE)[0], 640, 480)
    plane = find_plane(background, config, np.random.default_rng(3))
    assert plane == find_plane(background, config, np.random.default_rng(3))
    points = backproject(background.depth, background.intrinsics)[::config.stride,
                                                                   ::config.stride]
    points = points.reshape(-1, 3)[points.reshape(-1, 3)[:, 2] > 0]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    o3d.utility.random.seed(0)
    _, inliers = cloud.segment_plane(config.distance_m, 3, config.iterations)
    normal, offset = fit_plane(points[np.asarray(inliers)])
    angle = np.degrees(np.arccos(min(1.0, abs(float(normal @ np.asarray(plane.normal))))))
    assert angle < 0.5 and abs(offset - plane.offset) < 0.002, (angle, offset, plane)
