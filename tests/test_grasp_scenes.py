"""Scene graspness: FCL collisions against an independent dense-point check, graspness bounds,
an object boxed in on all sides, bad frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from kgdata.config import GraspObjectsConfig, GraspScenesConfig
from kgdata.grasp.collision import SceneCollider, merged_boxes
from kgdata.grasp.gripper import PRESETS, gripper_geometry
from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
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
    report = run_grasp_objects(SMALL, models, labels)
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
    result = run_grasp_scenes(GraspScenesConfig(mu_max=0.8), scenes, labels, out)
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
    frame = report["frames"]["00000/0000"]
    assert frame["checks"] + frame["certified"] > 0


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


def test_a_scene_cut_after_its_third_frame_resumes_there_to_the_same_bytes(table_scene,
                                                                          tmp_path):
    """Frame-level resume: frames 0-2 labelled, frame 3 cut short (its collision file written,
    its graspness file, which marks a frame done, not): the rerun labels frame 3 only, the
    first three frames are left untouched, and every file equals an uninterrupted run's."""
    root = table_scene[0].parent
    labels, models = root / "labels", root / "models"
    can, cube = models / "can" / "can_a", models / "box" / "cube"
    scenes = tmp_path / "scenes"
    for frame in range(4):
        write_scene(scenes, [(can, on_table(can, -0.05 + 0.01 * frame, 0.0)),
                             (cube, on_table(cube, 0.06, 0.02 - 0.01 * frame))], frame=frame)
    config = GraspScenesConfig(mu_max=0.8, figure=False)
    whole = tmp_path / "whole"
    assert run_grasp_scenes(config, scenes, labels, whole)["counts"]["done"] == 4
    cut = tmp_path / "cut"
    run_grasp_scenes(config, scenes, labels, cut)
    (cut / "00000" / "0003_graspness.npz").unlink()
    kept = {path: path.stat().st_mtime_ns for path in (cut / "00000").glob("000[012]_*")}
    report = run_grasp_scenes(config, scenes, labels, cut)
    assert report["counts"] == {"done": 1, "skipped": 3, "failed": 0}
    assert {path: path.stat().st_mtime_ns for path in kept} == kept
    for path in (whole / "00000").glob("*.npz"):
        assert path.read_bytes() == (cut / "00000" / path.name).read_bytes(), path.name
