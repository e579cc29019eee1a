"""The fast scene-collision path (``kgdata.grasp.scene_collision``) against the exact one (FCL
for every pair): flags on 20 cluttered frames (objects touching, objects in mugs' and bowls'
openings, on the table), near-contact cases a millimetre either side, and the stage's graspness
and collision grids with both paths."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kgdata.config import GraspScenesConfig
from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles
from kgdata.grasp.collision import WIDTH_STEP, SceneCollider
from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
from kgdata.io.grasps import read_graspness
from kgdata.mesh.distance_field import distance_field
from kgdata.shapes.procedural import generate_instance
from tests.grasp.test_scenes import SMALL
from tests.grasp_fixtures import GRASPNET, make_model, on_table, random_rotations, write_scene

TABLE = (np.array([0.0, 0.0, 1.0]), 0.0)


def _frame(rng: np.random.Generator, kind: str) -> list[tuple[trimesh.Trimesh, np.ndarray]]:
    """Metric meshes and poses on the table z = 0: a ring of touching objects, something in a
    mug's or bowl's opening, or a pile near the table."""
    def shape(category, diagonal):
        mesh = generate_instance(category, rng)
        mesh.apply_scale(diagonal / np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
        return mesh

    def upright(mesh, x, y, z=None, yaw=0.0):
        # the generators' up axis is y (NOCS): turn it to z and stand on the table
        pose = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
        pose = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]) @ pose
        placed = mesh.copy()
        placed.apply_transform(pose)
        pose[:3, 3] = [x, y, -placed.bounds[0][2] if z is None else z]
        return mesh, pose

    if kind == "ring":
        objects = []
        for k, (category, size) in enumerate([("bottle", 0.2), ("can", 0.14), ("mug", 0.13),
                                              ("bowl", 0.18)]):
            angle = 2 * np.pi * k / 4 + rng.uniform(-0.2, 0.2)
            objects.append(upright(shape(category, size), 0.07 * np.cos(angle),
                                   0.07 * np.sin(angle), yaw=rng.uniform(0, 6.28)))
        return objects
    container = shape(kind, 0.16 if kind == "mug" else 0.2)
    inner = shape("can", 0.07)
    base, pose = upright(container, 0.0, 0.0)
    top = (base.copy().apply_transform(pose)).bounds[1][2]
    # a small can resting in the opening, sunk a little, off-centre
    return [(base, pose), upright(inner, rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01),
                                  z=top - 0.03)]


def _poses(rng, target: trimesh.Trimesh, pose: np.ndarray, count: int):
    """Gripper poses at points of ``target``'s surface, approaching from all sides."""
    points = trimesh.sample.sample_surface(target, count, seed=rng.integers(1 << 31))[0]
    points = points @ pose[:3, :3].T + pose[:3, 3]
    return (random_rotations(rng, count), points, rng.uniform(0.01, 0.1, count),
            rng.choice([0.01, 0.02, 0.03, 0.04], count))


def test_fast_flags_equal_exact_on_twenty_cluttered_frames():
    rng = np.random.default_rng(3)
    total = agree = 0
    for frame in range(20):
        objects = _frame(rng, ["ring", "mug", "bowl"][frame % 3])
        fields = [distance_field(mesh, 0.001, 0.02) for mesh, _ in objects]
        for k, (target, pose) in enumerate(objects):
            others = [o for j, o in enumerate(objects) if j != k]
            metric = [(m, p) for m, p in others]
            exact = SceneCollider(GRASPNET, metric, TABLE)
            fast = SceneCollider(GRASPNET, metric, TABLE,
                                 fields=[f for j, f in enumerate(fields) if j != k])
            rotations, origins, widths, depths = _poses(rng, target, pose, 400)
            expected = exact.collide(rotations, origins, widths, depths)
            got = fast.collide(rotations, origins, widths, depths)
            total += len(got)
            agree += int((got == expected).sum())
            # never a colliding grasp labelled free
            assert not (expected & ~got).any(), f"frame {frame}: a collision missed"
            assert fast.certified > 0
    assert total >= 20 * 2 * 400 and agree / total >= 0.995, agree / total


def test_grouped_depths_decide_as_each_pose_alone():
    """Poses indexed into rotation and origin tables, four depths (own openings) per grasp
    point and rotation, as the stage passes them: the kernel's swept-group certificates give
    each pose the flag it gets alone, and the exact path's."""
    rng = np.random.default_rng(5)
    for frame in range(6):
        objects = _frame(rng, ["ring", "mug", "bowl"][frame % 3])
        fields = [distance_field(mesh, 0.001, 0.02) for mesh, _ in objects]
        target, pose = objects[0]
        others = objects[1:]
        rotations, origins, _, _ = _poses(rng, target, pose, 300)
        index = np.repeat(np.arange(300, dtype=np.int32), 4)
        depths = np.tile([0.01, 0.02, 0.03, 0.04], 300)
        widths = rng.uniform(0.01, 0.1, len(index))
        fast = SceneCollider(GRASPNET, others, TABLE, fields=fields[1:])
        grouped = fast.collide(rotations, origins, widths, depths, rotation_index=index,
                               origin_index=index)
        alone = fast.collide(rotations[index], origins[index], widths, depths)
        expected = SceneCollider(GRASPNET, others, TABLE).collide(rotations[index],
                                                                  origins[index], widths, depths)
        assert np.array_equal(grouped, alone)
        assert not (expected & ~grouped).any() and (grouped == expected).mean() >= 0.995
        assert 0.05 < grouped.mean() < 0.95  # both outcomes occur


def test_plane_bounds_flag_as_the_hull_in_sweeps_near_the_table():
    """Poses laid out as the stage's (grasp points x views x angles x depths, each with its
    opening, indexed into the rotation table), the points from 2 cm below to 10 cm above the
    table: the fast path's plane test (a sweep's bounds over every angle of its view, a
    rotation's over every opening and depth, the hull classes' terms) flags the poses the
    exact hull test does. Sweeps wholly hit, wholly free and mixed all occur, so a bound that
    claims a sweep or a rotation wrongly changes flags."""
    rng = np.random.default_rng(11)
    table = grasp_rotations(fibonacci_views(60), inplane_angles(12)).reshape(-1, 3, 3)
    n_points = 40
    points = np.column_stack([rng.uniform(-0.1, 0.1, (n_points, 2)),
                              rng.uniform(-0.02, 0.1, n_points)])
    point = np.repeat(np.arange(n_points, dtype=np.int32), len(table) * 4)
    rotation = np.tile(np.repeat(np.arange(len(table), dtype=np.int32), 4), n_points)
    depths = np.tile([0.01, 0.02, 0.03, 0.04], len(point) // 4)
    widths = rng.uniform(0.01, 0.1, len(point))
    args = (table, points, widths, depths)
    expected = SceneCollider(GRASPNET, [], TABLE).collide(*args, rotation_index=rotation,
                                                          origin_index=point)
    got = SceneCollider(GRASPNET, [], TABLE, fields=[]).collide(
        *args, rotation_index=rotation, origin_index=point)
    assert np.array_equal(got, expected)
    per_sweep = expected.reshape(n_points * 60, -1).mean(axis=1)  # (point, view)
    assert (per_sweep == 1).mean() > 0.1 and (per_sweep == 0).mean() > 0.1
    assert ((per_sweep > 0) & (per_sweep < 1)).mean() > 0.1


@pytest.mark.parametrize("gap", [1e-6, -1e-6, 1e-10, -1e-10])
def test_plane_test_at_the_plane(gap):
    """Poses whose lowest hull vertex lies ``gap`` (m) above the table, down to a tenth of a
    nanometre (inside the bounds' rounding margin, so the vertices' own sums decide): the
    flag follows the geometry, on both paths."""
    rng = np.random.default_rng(13)
    rotations = random_rotations(rng, 500)
    widths = rng.integers(10, 100, 500) * WIDTH_STEP
    depths = rng.integers(100, 400, 500) * 1e-4
    fast = SceneCollider(GRASPNET, [], TABLE, fields=[])
    width_steps, depth_steps = fast.rounded(widths, depths)
    assert np.array_equal(width_steps * WIDTH_STEP, widths)  # these openings are tested as is
    # each pose's hull vertices (grasp frame), turned: their least height above z = 0
    local = (GRASPNET.hull_vertices[None]
             + (widths / 2.0)[:, None, None] * np.outer(GRASPNET.hull_alpha, [0, 1, 0])
             + depths[:, None, None] * np.outer(GRASPNET.hull_beta, [1, 0, 0]))
    lowest = np.einsum("cj,cvj->cv", rotations[:, 2, :], local).min(axis=1)
    origins = np.column_stack([rng.uniform(-0.1, 0.1, (500, 2)), gap - lowest])
    expected = SceneCollider(GRASPNET, [], TABLE).collide(rotations, origins, widths, depths)
    assert (expected == (gap < 0)).all()
    assert np.array_equal(fast.collide(rotations, origins, widths, depths), expected)


@pytest.mark.parametrize("gap", [0.001, -0.001])
def test_near_contact_millimetre_either_side(gap):
    """A finger 1 mm short of, or 1 mm into, a box's face: the flag follows the geometry."""
    block = trimesh.creation.box((0.1, 0.1, 0.1))
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 0.5]  # well above the table
    fast = SceneCollider(GRASPNET, [(block, pose)], TABLE,
                         fields=[distance_field(block, 0.001, 0.02)])
    exact = SceneCollider(GRASPNET, [(block, pose)], TABLE)
    # approach along -z onto the top face from above: the fingertips at the depth reach
    # (origin - depth) along z; the top face is z = 0.55
    rotation = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # x = -z
    assert np.isclose(np.linalg.det(rotation), 1.0) and np.allclose(rotation[:, 0], [0, 0, -1])
    depth, width = 0.02, 0.04
    origin = np.array([[0.0, 0.0, 0.55 + depth + gap]])
    args = (rotation[None], origin, np.array([width]), np.array([depth]))
    expected = exact.collide(*args)
    assert bool(expected[0]) == (gap < 0)
    assert np.array_equal(fast.collide(*args), expected)


@pytest.fixture(scope="module")
def touching_scene(tmp_path_factory):
    """A mug, a can and a bowl touching on the table, labelled at a small density."""
    root = tmp_path_factory.mktemp("touching")
    rng = np.random.default_rng(5)
    folders = []
    for name, size in (("mug", 0.13), ("can", 0.12), ("bowl", 0.16)):
        mesh = generate_instance(name, rng)
        mesh.apply_scale(size / np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
        folders.append(make_model(root / "models", name, f"{name}_a", mesh))
    report = run_grasp_objects(SMALL, root / "models", root / "labels")
    assert report["counts"]["failed"] == 0
    write_scene(root / "scenes", [(folders[0], on_table(folders[0], -0.045, 0.0)),
                                  (folders[1], on_table(folders[1], 0.03, 0.01)),
                                  (folders[2], on_table(folders[2], 0.0, 0.1))], scene=0)
    return root / "scenes", root / "labels"


def test_stage_fast_equals_exact_and_observed_scope(touching_scene, tmp_path):
    scenes, labels = touching_scene
    outputs = {}
    for name, options in {"exact": {"collision": "exact"}, "fast": {"collision": "fast"},
                          "observed": {"collision": "fast", "collision_scope": "observed"}
                          }.items():
        report = run_grasp_scenes(GraspScenesConfig(figure=False, **options), scenes, labels,
                                  tmp_path / name)
        assert not report["failed"]
        outputs[name] = (read_graspness(tmp_path / name / "00000" / "0000_graspness.npz"),
                         dict(np.load(tmp_path / name / "00000" / "0000_collision.npz")))
    (exact, exact_grid), (fast, fast_grid), (seen, seen_grid) = (outputs[k] for k in
                                                                 ("exact", "fast", "observed"))
    assert np.array_equal(exact["graspness"], fast["graspness"])
    for key in exact_grid:
        assert np.array_equal(exact_grid[key], fast_grid[key])
    # the observed scope changes nothing an observed point sees
    assert np.abs(seen["graspness"] - exact["graspness"]).max() <= 0.01
    tested = ~np.isnan(seen["label_graspness"])
    assert 0 < tested.sum() < len(tested)
    assert np.array_equal(seen["label_graspness"][tested], exact["label_graspness"][tested])
    for key in exact_grid:  # untested candidates stay flagged, tested ones match
        assert (seen_grid[key] >= exact_grid[key]).all()


def test_stage_fast_equals_exact_on_sparse_and_near_frames(touching_scene, tmp_path):
    """The same objects apart on the table (most sweeps clear every other object, many the
    table), and a few centimetres apart (the sweeps' bound against a neighbour decides some,
    the exact path still has pairs to test): the fast path's grids and graspness are the exact
    path's."""
    scenes, labels = touching_scene
    models = scenes.parent / "models"
    mug, can, bowl = (models / name / f"{name}_a" for name in ("mug", "can", "bowl"))
    write_scene(tmp_path / "frames", [(mug, on_table(mug, -0.16, 0.0)),
                                      (can, on_table(can, 0.0, 0.06)),
                                      (bowl, on_table(bowl, 0.17, -0.02))], scene=0)
    write_scene(tmp_path / "frames", [(mug, on_table(mug, -0.10, 0.0)),
                                      (can, on_table(can, 0.0, 0.03)),
                                      (bowl, on_table(bowl, 0.10, 0.09))], scene=1)
    outputs, checks = {}, {}
    for name in ("exact", "fast"):
        report = run_grasp_scenes(GraspScenesConfig(figure=False, collision=name),
                                  tmp_path / "frames", labels, tmp_path / name)
        assert not report["failed"]
        checks[name] = {key: frame["checks"] for key, frame in report["frames"].items()}
        for scene in ("00000", "00001"):
            outputs[name, scene] = (
                read_graspness(tmp_path / name / scene / "0000_graspness.npz"),
                dict(np.load(tmp_path / name / scene / "0000_collision.npz")))
    # apart, no pose needs a test against another object; near, some do
    assert sorted(checks["exact"].values())[0] == 0 and max(checks["exact"].values()) > 0
    for scene in ("00000", "00001"):
        (exact, exact_grid), (fast, fast_grid) = outputs["exact", scene], outputs["fast", scene]
        assert np.array_equal(exact["label_graspness"], fast["label_graspness"])
        for key in exact_grid:
            assert np.array_equal(exact_grid[key], fast_grid[key])
        flagged = np.mean([exact_grid[k].mean() for k in exact_grid if k != "inst_ids"])
        assert 0.0 < flagged < 1.0
