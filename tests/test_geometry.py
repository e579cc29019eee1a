"""``kgdata.geometry``: the plane fit and the collision BVH that stages share."""

from __future__ import annotations

import fcl
import numpy as np
import trimesh

from kgdata.geometry import bvh_model, fit_plane


def test_fit_plane_recovers_a_noisy_table_facing_the_camera():
    rng = np.random.default_rng(0)
    normal = np.array([0.0, -0.8, -0.6])  # up, out of a table seen from above
    xy = rng.uniform(-0.5, 0.5, (400, 2))
    basis = np.linalg.svd(normal[None])[2][1:]  # two in-plane axes
    points = xy @ basis - 0.75 * normal + rng.normal(0, 1e-4, (400, 1)) * normal
    fitted, offset = fit_plane(points)
    assert abs(offset - 0.75) < 1e-3 and np.allclose(fitted, normal, atol=1e-3)
    below = points @ np.diag([1.0, -1.0, -1.0])  # the table mirrored behind the camera
    assert fit_plane(below)[1] > 0 and fit_plane(below)[0] @ below.mean(axis=0) < 0


def test_bvh_model_collides_where_the_meshes_overlap():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    a = fcl.CollisionObject(bvh_model(box.vertices, box.faces), fcl.Transform())
    request, result = fcl.CollisionRequest(), fcl.CollisionResult()
    near = fcl.CollisionObject(bvh_model(box.vertices, box.faces),
                               fcl.Transform(np.array([0.09, 0.0, 0.0])))
    far = fcl.CollisionObject(bvh_model(box.vertices, box.faces),
                              fcl.Transform(np.array([0.11, 0.0, 0.0])))
    assert fcl.collide(a, near, request, result) > 0
    assert fcl.collide(a, far, request, fcl.CollisionResult()) == 0
