"""``kgdata.grasp.collision``: the object kernel against brute force, fingers entering the object,
and scene collisions (FCL) against an independent dense-point check."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles, view_frames
from kgdata.grasp.collision import SceneCollider, box_point_counts, merged_boxes
from kgdata.grasp.gripper import PRESETS, gripper_geometry
from kgdata.grasp.labels import label_points, prepare_object
from tests.grasp_fixtures import GRASPNET, SMALL, random_rotations

DETECTOR = gripper_geometry(PRESETS["graspnet-detector"])


def object_collisions(points, frames, n_angles, depths, widths, valid, geometry):
    """Solid hits and points between the fingers, as the object stage tests them."""
    solid = box_point_counts(points, frames, n_angles, depths, widths, valid,
                             merged_boxes(geometry.solids)) > 0
    inner = box_point_counts(points, frames, n_angles, depths, widths, valid, [geometry.inner])
    return solid, inner


# --- self-collision ---------------------------------------------------------------------------

def brute_force(points, views, n_angles, depths, widths, valid, geometry):
    """Per candidate: object points in the grasp frame against each box (the definition)."""
    rotations = grasp_rotations(views, inplane_angles(n_angles))
    collide = np.zeros((len(views), n_angles, len(depths)), bool)
    inner = np.zeros(collide.shape, int)
    for v, a in zip(*np.nonzero(valid.any(axis=2)), strict=True):
        q = points @ rotations[v, a]
        half = widths[v, a] / 2
        for j, depth in enumerate(depths):
            if not valid[v, a, j]:
                continue
            def inside(box, q=q, half=half[j], depth=depth):
                x_lo, x_hi = box.x[0] + box.beta[0] * depth, box.x[1] + box.beta[1] * depth
                return ((q[:, 0] >= x_lo) & (q[:, 0] <= x_hi)
                        & (q[:, 2] >= box.z[0]) & (q[:, 2] <= box.z[1])
                        & (q[:, 1] >= box.alpha[0] * half + box.y[0])
                        & (q[:, 1] <= box.alpha[1] * half + box.y[1]))
            collide[v, a, j] = any(inside(box).any() for box in geometry.solids)
            inner[v, a, j] = inside(geometry.inner).sum()
    return collide, inner


@pytest.mark.parametrize("geometry", [GRASPNET, DETECTOR], ids=["graspnet", "detector"])
def test_collision_kernel_equals_brute_force(geometry):
    rng = np.random.default_rng(2)
    points = rng.normal(0, 0.05, (120, 3))
    views, depths = fibonacci_views(30), np.array([0.01, 0.02, 0.03, 0.04])
    widths = rng.uniform(0.005, 0.1, (30, 12, 4))  # a width per depth
    valid = rng.random((30, 12, 4)) < 0.7
    collide, inner = object_collisions(points, view_frames(views), 12, depths, widths, valid,
                                       geometry)
    expected = brute_force(points, views, 12, depths, widths, valid, geometry)
    assert np.array_equal(collide, expected[0]) and np.array_equal(inner, expected[1])
    assert 0.1 < collide[valid].mean() < 0.97  # both outcomes occur
    # counting stops at the limit: min(count, limit) for every candidate, as the stage asks
    frames = view_frames(views)
    for limit in (1, 3):
        capped = box_point_counts(points, frames, 12, depths, widths, valid, [geometry.inner],
                                  limit=limit)
        assert np.array_equal(capped, np.minimum(expected[1], limit))
    assert np.array_equal(box_point_counts(points, frames, 12, depths, widths, valid,
                                           merged_boxes(geometry.solids), limit=1) > 0,
                          expected[0])
    assert (expected[1] > 3).any() and (0 < expected[1]).any()


def test_fingers_entering_the_object_are_flagged():
    # a 3 cm cube grasped from the top: closing across it is free; a 2 cm-wide opening is not
    cube = trimesh.creation.box((0.03, 0.03, 0.03))
    obj = prepare_object(cube, SMALL, np.random.default_rng(0))
    top = np.array([[0.0, 0.0, 0.015]])
    views = np.array([[0.0, 0.0, 1.0]])  # approach -z
    config = SMALL.model_copy(update={"views": 1})
    frames = view_frames(views)
    depths = np.asarray(config.depths)
    widths = np.full((1, 2, 4), 0.04)  # angles 0 and 90 degrees: across two pairs of faces
    free, inner = object_collisions(obj.surface_points - top, frames, 2, depths, widths,
                                    np.ones((1, 2, 4), bool), GRASPNET)
    assert not free.any() and (inner > 5).all()
    entering, _ = object_collisions(obj.surface_points - top, frames, 2, depths,
                                    np.full((1, 2, 4), 0.02), np.ones((1, 2, 4), bool), GRASPNET)
    assert entering.all()
    # the stage's own candidates: the side approach with the palm in the cube collides
    labels = label_points(obj, np.array([[0.015, 0.0, 0.0]]), SMALL, GRASPNET)
    assert labels["collision"].mean() > 0.5


def dense_check(points: np.ndarray, rotations, origins, widths, depths, geometry,
                margins=(0.0,)) -> np.ndarray:
    """(len(margins), C) bool: a dense scene point inside a solid box grown by each margin."""
    tree = cKDTree(points)
    centre, radius = geometry.bounding_sphere(float(depths.max()))
    centres = origins + rotations @ centre
    out = np.zeros((len(margins), len(origins)), bool)
    boxes = merged_boxes(geometry.solids)
    for c, near in enumerate(tree.query_ball_point(centres, radius + max(margins))):
        q = (points[near] - origins[c]) @ rotations[c]
        half, depth = widths[c] / 2, depths[c]
        for m, margin in enumerate(margins):
            out[m, c] = any((
                (q[:, 0] >= box.x[0] + box.beta[0] * depth - margin)
                & (q[:, 0] <= box.x[1] + box.beta[1] * depth + margin)
                & (q[:, 2] >= box.z[0] - margin) & (q[:, 2] <= box.z[1] + margin)
                & (q[:, 1] >= box.alpha[0] * half + box.y[0] - margin)
                & (q[:, 1] <= box.alpha[1] * half + box.y[1] + margin)).any() for box in boxes)
    return out


def test_scene_collisions_agree_with_dense_points():
    rng = np.random.default_rng(0)
    mug = trimesh.creation.annulus(0.03, 0.04, 0.09)
    box = trimesh.creation.box((0.05, 0.08, 0.06))
    poses = [np.eye(4), np.eye(4)]
    poses[0][:3, 3] = [0.0, 0.0, 0.045]
    poses[1][:3, 3] = [0.12, 0.02, 0.03]
    plane = (np.array([0.0, 0.0, 1.0]), 0.0)  # the table z = 0, free above
    collider = SceneCollider(GRASPNET, [(mug, poses[0]), (box, poses[1])], plane)
    n = 1000
    surface = np.vstack([trimesh.sample.sample_surface(m, 40_000, seed=1)[0] @ p[:3, :3].T
                         + p[:3, 3] for m, p in zip((mug, box), poses, strict=True)])
    grid = np.mgrid[-0.3:0.45:0.002, -0.3:0.3:0.002].reshape(2, -1).T
    table = np.hstack([grid, np.zeros((len(grid), 1))])
    # poses around the objects' surfaces, above the table: some touching, some clear
    anchors = surface[rng.integers(len(surface), size=n)] + rng.normal(0, 0.04, (n, 3))
    anchors[:, 2] = np.abs(anchors[:, 2]) + 0.005
    rotations = random_rotations(rng, n)
    widths = rng.integers(10, 101, n) / 1000.0  # whole mm: the collider's cached openings
    depths = rng.choice([0.01, 0.02, 0.03, 0.04], n)
    fcl_hit = collider.collide(rotations, anchors, widths, depths)
    dense_hit, grown, shrunk = dense_check(np.vstack([surface, table]), rotations, anchors,
                                           widths, depths, GRASPNET, (0.0, 0.003, -0.003))
    near = grown & ~shrunk  # within 3 mm of touching
    agreement = (fcl_hit == dense_hit).mean()
    assert 0.1 < fcl_hit.mean() < 0.95 and near.sum() > 50
    assert agreement >= 0.99, (agreement, near.sum(), (fcl_hit != dense_hit)[near].sum())
    assert collider.checks > 0
