"""Scene graspness: FCL collisions against an independent dense-point check, graspness bounds,
an object boxed in on all sides, bad frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from kgdata.config import GraspObjectsConfig, GraspScenesConfig
from kgdata.grasp.collision import SceneCollider, _merged
from kgdata.grasp.gripper import PRESETS, gripper_geometry
from kgdata.grasp.objects import grasp_objects
from kgdata.grasp.scenes import grasp_scenes
from kgdata.io.grasps import read_graspness
from tests.grasp_fixtures import make_model, on_table, write_scene

GRASPNET = gripper_geometry(PRESETS["graspnet"])
SMALL = GraspObjectsConfig(views=24, angles=6, voxel_size=0.012, collision_spacing=0.004)


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 2] *= -1
    return q


def dense_check(points: np.ndarray, rotations, origins, widths, depths, geometry,
                margins=(0.0,)) -> np.ndarray:
    """(len(margins), C) bool: a dense scene point inside a solid box grown by each margin."""
    tree = cKDTree(points)
    centre, radius = geometry.bounding_sphere(float(depths.max()))
    centres = origins + rotations @ centre
    out = np.zeros((len(margins), len(origins)), bool)
    boxes = _merged(geometry.solids)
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


@pytest.fixture(scope="module")
def table_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    models = root / "models"
    can = make_model(models, "can", "can_a", trimesh.creation.cylinder(0.025, 0.08, sections=40))
    cube = make_model(models, "box", "cube", trimesh.creation.box((0.04, 0.04, 0.04)))
    wall_x = make_model(models, "wall", "wall_x", trimesh.creation.box((0.01, 0.08, 0.075)))
    wall_y = make_model(models, "wall", "wall_y", trimesh.creation.box((0.075, 0.08, 0.01)))
    lid = make_model(models, "wall", "lid", trimesh.creation.box((0.075, 0.01, 0.075)))
    labels = root / "labels"
    report = grasp_objects(models, labels, SMALL, workers=1)
    assert report["counts"]["failed"] == 0
    for category in ("wall",):  # walls are obstacles only
        for path in (labels / category).glob("*.json"):
            path.unlink()
    scenes = root / "scenes"
    write_scene(scenes, [(can, on_table(can, -0.05, 0.0)), (cube, on_table(cube, 0.06, 0.02))],
                scene=0)
    gap = 0.02 + 0.003 + 0.005  # a 3 mm gap around the cube: no finger fits
    lid_pose = on_table(lid, 0.0, 0.0)
    lid_pose[2, 3] = 0.6 - 0.04 - 0.003 - 0.005
    write_scene(scenes, [(cube, on_table(cube, 0.0, 0.0)),
                         (wall_x, on_table(wall_x, gap, 0.0)),
                         (wall_x, on_table(wall_x, -gap, 0.0)),
                         (wall_y, on_table(wall_y, 0.0, gap)),
                         (wall_y, on_table(wall_y, 0.0, -gap)), (lid, lid_pose)], scene=1)
    write_scene(scenes, [(can, on_table(can, 0.0, 0.0))], scene=2)
    (scenes / "00002" / "0000_label.json").unlink()
    out = root / "out"
    result = grasp_scenes(scenes, labels, out, GraspScenesConfig(mu_max=0.8), workers=1)
    return out, result


def test_scene_graspness_outputs(table_scene):
    out, report = table_scene
    assert report["counts"] == {"done": 2, "skipped": 0, "failed": 1}
    data = read_graspness(out / "00000" / "0000_graspness.npz")
    assert set(np.unique(data["label_instance"])) == {1, 2}
    for key in ("label_graspness", "graspness"):
        assert np.all((data[key] >= 0) & (data[key] <= 1))
    assert data["label_graspness"].max() > 0.01
    shown = np.isfinite(data["graspness_map"])
    assert shown.sum() == len(data["graspness"]) > 100
    rows, cols = data["pixels"].T
    assert np.allclose(data["graspness_map"][rows, cols], data["graspness"])
    assert np.median(data["distance"]) < 0.01  # observed points lie on the labelled surface
    # GSNet's targets: min-max over the frame's observed points, graspable above 0.1
    raw = data["graspness"].astype(np.float64)
    expected = (raw - raw.min()) / (raw.max() - raw.min())
    assert np.allclose(data["graspness_normalized"], expected, atol=1e-6)
    assert data["graspness_normalized"].min() == 0 and data["graspness_normalized"].max() == 1
    assert np.array_equal(data["graspable"], expected > 0.1)
    assert 0 < data["graspable"].mean() < 1
    assert np.array_equal(data["graspable_map"][rows, cols], data["graspable"])
    assert data["graspable_map"].sum() == data["graspable"].sum()
    with np.load(out / "00000" / "0000_collision.npz") as collision:
        assert list(collision["inst_ids"]) == [1, 2]
        assert collision["arr_0"].shape[1:] == (24, 6, 4)
    assert (out / "00000" / "0000_graspness.png").stat().st_size > 1000
    assert report["frames"]["00000/0000"]["checks"] > 0


def test_boxed_in_object_has_zero_graspness(table_scene):
    out, report = table_scene
    data = read_graspness(out / "00001" / "0000_graspness.npz")
    assert len(data["label_graspness"]) > 10
    assert np.all(data["label_graspness"] == 0)
    assert any("obstacle only" in w for w in report["warnings"]["00001/0000"])
    alone = read_graspness(out / "00000" / "0000_graspness.npz")
    assert alone["label_graspness"][alone["label_instance"] == 2].max() > 0  # same cube, free


def test_frame_without_labels_fails_clearly_and_rerun_skips(table_scene, tmp_path):
    out, report = table_scene
    failure = report["failed"][0]
    assert failure["key"] == "00002/0000" and "_label.json" in failure["path"]
    assert "no _label.json" in failure["reason"]
    saved = json.loads((out / "report.json").read_text())
    assert saved["counts"]["failed"] == 1


# --- the fast path (distance-grid prune + FCL) against the exact FCL path -------------------

def test_distance_grid_never_overestimates():
    from kgdata.grasp.collision import DistanceGrid, surface_samples

    rng = np.random.default_rng(4)
    mesh = trimesh.creation.annulus(0.03, 0.04, 0.09)
    grid = DistanceGrid(surface_samples(mesh, 0.002, rng), 0.002)
    queries = rng.uniform(-0.15, 0.15, (3000, 3))
    true = np.abs(trimesh.proximity.signed_distance(mesh, queries))
    bound = grid.lower_bound(queries)
    assert np.all(bound <= true + 1e-9)
    assert np.mean(true - bound) < 0.02  # and tight enough to prune


def test_fast_path_equals_fcl_on_cluttered_frames():
    """20 cluttered arrangements (touching objects, a cube in a mug's opening, the table):
    the pruned path gives exactly the FCL flags while skipping FCL for poses clear of all."""
    from kgdata.grasp.collision import DistanceGrid, surface_samples

    rng = np.random.default_rng(5)
    mug = trimesh.creation.annulus(0.03, 0.04, 0.09)
    mug_pose = np.eye(4)
    mug_pose[2, 3] = 0.045
    total, pruned = 0, 0
    for _frame in range(20):
        obstacles = []
        cube = trimesh.creation.box((0.03, 0.03, 0.03))
        inside = np.eye(4)  # in the mug's opening, at the rim or deeper
        inside[:3, 3] = [rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01),
                         rng.uniform(0.06, 0.09)]
        obstacles.append((cube, inside))
        for _ in range(3):  # neighbours touching the mug or each other
            extents = rng.uniform(0.02, 0.07, 3)
            pose = trimesh.transformations.rotation_matrix(rng.uniform(0, np.pi), [0, 0, 1])
            angle = rng.uniform(0, 2 * np.pi)
            pose[:3, 3] = [(0.04 + extents[0] / 2 + rng.uniform(-0.004, 0.004)) * np.cos(angle),
                           (0.04 + extents[1] / 2 + rng.uniform(-0.004, 0.004)) * np.sin(angle),
                           extents[2] / 2]
            obstacles.append((trimesh.creation.box(extents), pose))
        plane = (np.array([0.0, 0.0, 1.0]), 0.0)
        samples = np.vstack([surface_samples(m, 0.002, rng) @ p[:3, :3].T + p[:3, 3]
                             for m, p in obstacles])
        exact = SceneCollider(GRASPNET, obstacles, plane)
        fast = SceneCollider(GRASPNET, obstacles, plane, DistanceGrid(samples, 0.002))
        n = 1500  # grasps at the mug's surface, the mug being the labelled object
        points = trimesh.sample.sample_surface(mug, n, seed=rng)[0] + mug_pose[:3, 3]
        rotations = random_rotations(rng, n)
        widths = rng.integers(20, 101, n) / 1000.0
        depths = rng.choice([0.01, 0.02, 0.03, 0.04], n)
        assert np.array_equal(exact.collide(rotations, points, widths, depths),
                              fast.collide(rotations, points, widths, depths))
        total += n
        pruned += fast.pruned
    assert pruned > 0.01 * total  # poses clear of the clutter skip FCL


@pytest.mark.parametrize("offset, colliding", [(-0.001, True), (0.001, False)])
def test_fast_path_near_contact(offset, colliding):
    """A wall 1 mm into / 1 mm clear of a finger's outer face: both paths say so."""
    from kgdata.grasp.collision import DistanceGrid, surface_samples

    width, depth = 0.06, 0.02
    outer = width / 2 + 0.01  # the +y finger's outer face
    rng = np.random.default_rng(0)
    for shift in np.linspace(-0.01, 0.01, 9):  # the wall slid along the approach
        wall = trimesh.creation.box((0.04, 0.01, 0.04))
        pose = np.eye(4)
        pose[:3, 3] = [shift, outer + offset + 0.005, 0.0]
        grid = DistanceGrid(surface_samples(wall, 0.002, rng) + pose[:3, 3], 0.002)
        for collider in (SceneCollider(GRASPNET, [(wall, pose)]),
                         SceneCollider(GRASPNET, [(wall, pose)], None, grid)):
            hit = collider.collide(np.eye(3)[None], np.zeros((1, 3)), np.array([width]),
                                   np.array([depth]))[0]
            assert hit == colliding


def test_fast_and_exact_stage_paths_give_the_same_graspness(tmp_path):
    """20 cluttered frames through ``grasp scenes`` both ways: the same flags and graspness."""
    models = tmp_path / "models"
    mug = make_model(models, "mug", "ring", trimesh.creation.annulus(0.03, 0.04, 0.08))
    can = make_model(models, "can", "can_a", trimesh.creation.cylinder(0.025, 0.08, sections=40))
    cube = make_model(models, "box", "cube", trimesh.creation.box((0.04, 0.04, 0.04)))
    small = make_model(models, "box", "small", trimesh.creation.box((0.025, 0.025, 0.025)))
    labels = tmp_path / "labels"
    coarse = SMALL.model_copy(update={"views": 12, "angles": 4, "voxel_size": 0.015})
    assert not grasp_objects(models, labels, coarse, workers=1)["failed"]
    rng = np.random.default_rng(3)
    scenes = tmp_path / "scenes"
    for frame in range(20):
        gap = rng.uniform(0.0, 0.004)  # touching to a few mm apart
        inner = on_table(small, rng.uniform(-0.005, 0.005), rng.uniform(-0.005, 0.005))
        inner[2, 3] -= rng.uniform(0.0, 0.05)  # down into the ring's opening
        write_scene(scenes, [(mug, on_table(mug, 0.0, 0.0)), (small, inner),
                             (can, on_table(can, 0.04 + 0.025 + gap, 0.0)),
                             (cube, on_table(cube, -0.04 - 0.02 - gap, 0.01,
                                             rng.uniform(0, 1.5)))],
                    scene=frame // 10, frame=frame % 10)
    out = {}
    for path in ("exact", "fast"):
        report = grasp_scenes(scenes, labels, tmp_path / path,
                              GraspScenesConfig(collision=path, figure=False), workers=1)
        assert report["counts"]["done"] == 20, report["failed"]
        out[path] = tmp_path / path
    agree = total = 0
    for scene in ("00000", "00001"):
        for frame in range(10):
            name = f"{frame:04d}"
            with np.load(out["exact"] / scene / f"{name}_collision.npz") as a, \
                    np.load(out["fast"] / scene / f"{name}_collision.npz") as b:
                for key in (k for k in a.files if k.startswith("arr_")):
                    agree += int((a[key] == b[key]).sum())
                    total += a[key].size
            ga = read_graspness(out["exact"] / scene / f"{name}_graspness.npz")
            gb = read_graspness(out["fast"] / scene / f"{name}_graspness.npz")
            assert np.abs(ga["graspness"] - gb["graspness"]).max() <= 0.01
    assert agree == total
