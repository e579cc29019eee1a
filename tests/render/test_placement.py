"""Placement checks against brute force."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from kgdata.render.background import Plane, Support
from kgdata.render.placement import CLUTTER_MARGIN, clear_of_clutter


def test_a_pose_is_clear_of_clutter_when_every_real_object_point_is_beyond_its_footprint():
    rng = np.random.default_rng(2)
    normal = np.array([0.0, -0.8, -0.6])
    plane = Plane(tuple(normal), 0.7)
    occupied = rng.uniform(-0.3, 0.3, (500, 2))
    support = Support(plane, np.zeros((4, 4), bool), np.zeros((0, 2), int), occupied)
    spec = SimpleNamespace(radius=0.04)
    origin = -plane.offset * normal
    verdicts = []
    for _ in range(300):
        pose = np.eye(4)
        pose[:3, 3] = origin + rng.normal(0, 0.2, 3)
        centre = plane.to_plane_coords(pose[None, :3, 3])[0]
        nearest = np.sqrt(((occupied - centre) ** 2).sum(axis=1)).min()
        verdicts.append(clear_of_clutter(spec, pose, support))
        assert verdicts[-1] == (nearest > spec.radius + CLUTTER_MARGIN)
    assert 0 < sum(verdicts) < len(verdicts)  # both verdicts were tried
    empty = Support(plane, np.zeros((4, 4), bool), np.zeros((0, 2), int), np.zeros((0, 2)))
    assert clear_of_clutter(spec, np.eye(4), empty)
