"""Grasp labels: analytic force-closure cases, the closed form against the definition, gripper
configs, the collision kernel against brute force, and the object stage end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.config import GraspObjectsConfig
from kgdata.errors import ConfigError
from kgdata.grasp.candidates import (
    fibonacci_views,
    grasp_rotations,
    inplane_angles,
    view_frames,
)
from kgdata.grasp.collision import box_point_counts, merged_boxes
from kgdata.grasp.contacts import SurfaceRays, closing_contacts, grasp_widths
from kgdata.grasp.force_closure import FRICTION_LEVELS, friction_label, min_friction
from kgdata.grasp.gripper import PRESETS, gripper_from_dict, gripper_geometry, load_gripper
from kgdata.grasp.labels import friction_labels, label_points, prepare_object
from kgdata.grasp.stage import run_grasp_objects
from kgdata.io.grasps import iter_label_blocks, read_grasp_labels
from kgdata_cli.grasp import app as grasp_app
from tests.grasp_fixtures import make_model

runner = CliRunner()
GRASPNET = gripper_geometry(PRESETS["graspnet"])
DETECTOR = gripper_geometry(PRESETS["graspnet-detector"])
SMALL = GraspObjectsConfig(views=24, angles=6, voxel_size=0.02, collision_spacing=0.004)


def object_collisions(points, frames, n_angles, depths, widths, valid, geometry):
    """Solid hits and points between the fingers, as the object stage tests them."""
    solid = box_point_counts(points, frames, n_angles, depths, widths, valid,
                             merged_boxes(geometry.solids)) > 0
    inner = box_point_counts(points, frames, n_angles, depths, widths, valid, [geometry.inner])
    return solid, inner


def contact_labels(mesh: trimesh.Trimesh, centres: np.ndarray, directions: np.ndarray,
                   opening: float = 0.1) -> np.ndarray:
    contacts = closing_contacts(SurfaceRays(mesh), centres, directions, opening)
    assert contacts.valid.all()
    return friction_label(contacts.cos_pos, contacts.cos_neg)


# --- analytic cases -------------------------------------------------------------------------

def test_box_across_parallel_faces_is_mu_01():
    box = trimesh.creation.box((0.04, 0.05, 0.06))
    rng = np.random.default_rng(0)
    centres = rng.uniform(-0.01, 0.01, (200, 3))
    for axis in range(3):
        directions = np.zeros((200, 3))
        directions[:, axis] = rng.choice([-1.0, 1.0], 200)
        assert np.all(contact_labels(box, centres, directions) == np.float32(0.1))


@pytest.mark.parametrize("theta", [np.arctan(0.3), np.arctan(1.0), 0.1, 0.4, 0.6, 0.79,
                                   np.radians(15.0)])
def test_tilted_closing_axis_gets_smallest_level_above_tan(theta):
    box = trimesh.creation.box((0.04, 0.5, 0.5))  # faces at x = +-0.02
    direction = np.array([[np.cos(theta), np.sin(theta), 0.0]])
    above = [level for level in FRICTION_LEVELS if level >= np.tan(theta) - 1e-9]
    expected = above[0] if above else -1.0
    assert contact_labels(box, np.zeros((1, 3)), direction)[0] == np.float32(expected)


def test_sphere_through_its_centre_is_antipodal_from_every_view():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.03)
    directions = grasp_rotations(fibonacci_views(300), inplane_angles(12))[..., 1].reshape(-1, 3)
    labels = contact_labels(sphere, np.zeros_like(directions), directions)
    assert np.all(labels == np.float32(0.1))


def test_closed_form_equals_nguyen_test_at_every_level():
    rng = np.random.default_rng(1)
    n = 20_000
    p1, p2 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    n1, n2 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    # bias half of the pairs towards antipodal so every level occurs
    n1[: n // 2] = -(p2 - p1)[: n // 2] + 0.5 * n1[: n // 2]
    n2[: n // 2] = -(p1 - p2)[: n // 2] + 0.5 * n2[: n // 2]
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)

    def in_cone(point, normal, other, mu):  # the definition: angle(-normal, line) <= atan(mu)
        line = (other - point) / np.linalg.norm(other - point, axis=1, keepdims=True)
        angle = np.arccos(np.clip(np.sum(-normal * line, axis=1), -1, 1))
        return angle <= np.arctan(mu)

    reference = np.full(n, -1.0)
    for mu in FRICTION_LEVELS[::-1]:  # keep the smallest level that closes
        closed = in_cone(p1, n1, p2, mu) & in_cone(p2, n2, p1, mu)
        reference[closed] = mu
    labels = min_friction(p1, n1, p2, n2)
    assert np.array_equal(labels, reference.astype(np.float32))
    assert len(np.unique(labels)) == 11


# --- gripper configs --------------------------------------------------------------------------

def test_graspnet_presets_and_unknown_fields(tmp_path):
    gripper = load_gripper("graspnet")  # GraspNet-1Billion's evaluation gripper
    assert (gripper.finger_width, gripper.height, gripper.depth_base) == (0.01, 0.02, 0.02)
    assert (gripper.max_width, gripper.empty_points, gripper.empty_voxel) == (0.1, 10, 0.008)
    # its boxes at width 6 cm, depth 3 cm: fingers x in (-0.02, 0.03), palm (-0.03, -0.02)
    boxes = {b.name: b.bounds(0.06, 0.03) for b in GRASPNET.solids}
    assert np.allclose(boxes["right finger"][0], [-0.02, 0.03, -0.01])
    assert np.allclose(boxes["right finger"][1], [0.03, 0.04, 0.01])
    assert np.allclose(boxes["palm"][0], [-0.03, -0.04, -0.01])
    assert np.allclose(boxes["palm"][1], [-0.02, 0.04, 0.01])
    detector = load_gripper("graspnet-detector")  # graspnet-baseline's post-processing box
    assert (detector.finger_width, detector.finger_length, detector.height) == (0.01, 0.06, 0.02)
    assert (detector.approach_corridor, detector.max_width) == (0.03, 0.1)
    bad = tmp_path / "bad.toml"
    bad.write_text('kind = "box"\nfinger_widht = 0.02\n')
    with pytest.raises(ConfigError, match="finger_widht"):
        load_gripper(bad)
    with pytest.raises(ConfigError, match="hand"):
        gripper_from_dict({"kind": "mesh", "hand": "nope.stl", "finger": "nope.stl",
                           "max_width": 0.08})
    with pytest.raises(ConfigError, match="neither a preset"):
        load_gripper("no-such-gripper")


def test_gripper_show_prints_and_draws(tmp_path):
    toml = tmp_path / "wide.toml"
    toml.write_text('kind = "box"\nmax_width = 0.14\nfinger_length = 0.05\n')
    result = runner.invoke(grasp_app, ["gripper", "show", str(toml), "--picture",
                                       str(tmp_path / "wide.png")])
    assert result.exit_code == 0, result.output
    printed = json.loads(result.stdout[: result.stdout.rindex("}") + 1])
    assert printed["config"]["max_width"] == 0.14 and printed["config"]["name"] == "wide"
    assert (tmp_path / "wide.png").stat().st_size > 1000
    assert runner.invoke(grasp_app, ["gripper", "show", "nope"]).exit_code == 2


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


def test_labels_of_a_box_match_its_geometry():
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    obj = prepare_object(box, SMALL, np.random.default_rng(0))
    labels = label_points(obj, np.array([[0.0, 0.0, 0.025]]), SMALL, GRASPNET)
    good = (labels["scores"] > 0) & ~labels["collision"]
    assert good.any()
    widths = labels["offsets"][..., 2][good]
    # across the 5 cm box with 5 mm clearance per side: 6 cm, or wider for oblique lines
    assert 0.06 - 1e-6 <= widths.min() < 0.065 and widths.max() <= 0.1
    # the approach of the free ones points down into the box (from above)
    rotations = grasp_rotations(fibonacci_views(SMALL.views), inplane_angles(SMALL.angles))
    _, v, a, _ = np.nonzero(good)
    assert (rotations[v, a][:, 2, 0] < 0).all()


# --- the stage --------------------------------------------------------------------------------

def test_grasp_objects_stage(tmp_path):
    models = tmp_path / "models"
    make_model(models, "can", "can_a", trimesh.creation.cylinder(0.03, 0.1, sections=48))
    leaky = trimesh.creation.box((0.04, 0.05, 0.06))
    leaky.update_faces(np.arange(len(leaky.faces)) != 0)
    make_model(models, "box", "leaky", leaky)
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    make_model(models, "box", "flat", trimesh.Trimesh(
        np.vstack([flat.vertices, [[0, 1e-9, 0]]]), [[0, 1, 2], [0, 1, 3]], process=False))
    out = tmp_path / "labels"
    report = run_grasp_objects(SMALL, models, out, LocalExecutor(1))
    assert report["counts"] == {"done": 2, "skipped": 0, "failed": 1}
    assert report["failed"][0]["key"] == "box/flat"
    assert "no surface area" in report["failed"][0]["reason"]
    assert any("not watertight" in w for w in report["warnings"]["box/leaky"])
    labels = read_grasp_labels(out / "can" / "can_a.npz")
    n = len(labels.points)
    assert labels.offsets.shape == (n, 24, 6, 4, 3) and labels.collision.dtype == bool
    assert set(np.unique(labels.scores)) <= {-1.0, *FRICTION_LEVELS.astype(np.float32)}
    assert np.allclose(labels.offsets[0, 0, :, 0, 0], inplane_angles(6))
    assert np.allclose(labels.offsets[0, 0, 0, :, 1], SMALL.depths)
    blocks = list(iter_label_blocks(out / "can" / "can_a.npz", 7))
    assert np.array_equal(np.concatenate([b.scores for b in blocks]), labels.scores)
    with np.load(out / "can" / "can_a.npz") as data:  # GraspNet's loader reads it this way
        assert {"points", "offsets", "collision", "scores"} <= set(data.files)
        assert np.allclose(data["views"], fibonacci_views(24))  # and it describes itself
        assert np.allclose(data["depths"], SMALL.depths)
        assert json.loads(str(data["gripper"]))["name"] == "graspnet"
    summary = json.loads((out / "summary.json").read_text())
    free = int(((labels.scores > 0) & ~labels.collision).sum())
    assert summary["instances"]["can/can_a"]["collision_free"] == free > 0
    assert sum(summary["instances"]["can/can_a"]["per_mu"].values()) == free
    assert (out / "can" / "can_a.png").is_file()
    first = (out / "can" / "can_a.npz").read_bytes()
    orphan = out / "can" / ".can_a.parts"  # as a run killed after writing the record leaves
    orphan.mkdir()
    (orphan / "0000000-abc.npz").write_bytes(b"")
    again = run_grasp_objects(SMALL, models, out, LocalExecutor(1))
    assert not orphan.exists()
    assert again["counts"] == {"done": 0, "skipped": 2, "failed": 1}
    assert (out / "can" / "can_a.npz").read_bytes() == first


def test_grasp_objects_cli_parallel_blocks_are_identical(tmp_path):
    models = tmp_path / "models"
    make_model(models, "can", "can_a", trimesh.creation.cylinder(0.03, 0.08, sections=32))
    one, two = tmp_path / "one", tmp_path / "two"
    run_grasp_objects(SMALL, models, one, LocalExecutor(1))
    result = runner.invoke(grasp_app, ["objects", str(models), "--out", str(two), "--views",
                                       "24", "--angles", "6", "--voxel-size", "0.02",
                                       "--block-points", "5", "--workers", "2"])
    assert result.exit_code == 0, result.output
    assert (one / "can" / "can_a.npz").read_bytes() == (two / "can" / "can_a.npz").read_bytes()
    bad = runner.invoke(grasp_app, ["objects", str(models), "--out", str(two), "--depths",
                                    "0.03,0.01"])
    assert bad.exit_code == 2 and "ascending" in bad.output


def test_corrupt_label_file_is_a_clear_error(tmp_path):
    import zipfile

    from kgdata.errors import InputError
    from kgdata.io.grasps import iter_label_blocks, label_grid

    path = tmp_path / "bad.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points.npy", b"not an array")
        archive.writestr("scores.npy", b"garbage")
        archive.writestr("format.npy", b"")
    with pytest.raises(InputError, match="scores: not a .npy array"):
        label_grid(path)
    with pytest.raises(InputError, match="points: not a .npy array"):
        list(iter_label_blocks(path, 4))


def test_label_file_of_an_older_layout_is_refused(tmp_path):
    from kgdata.errors import InputError
    from kgdata.io.grasps import label_grid

    path = tmp_path / "old.npz"
    n = 2
    np.savez(path, points=np.zeros((n, 3), np.float32),
             offsets=np.zeros((n, 4, 2, 1, 3), np.float32),
             collision=np.zeros((n, 4, 2, 1), bool), scores=np.zeros((n, 4, 2, 1), np.float32))
    for read in (read_grasp_labels, label_grid, lambda p: list(iter_label_blocks(p, 1))):
        with pytest.raises(InputError, match="old.npz: format: missing: .*older layout"):
            read(path)


# --- dex-net's line of action: half-lines, per-depth contacts ---------------------------------

def test_thin_wall_to_one_side_of_the_centre_has_no_grasp():
    wall = trimesh.creation.box((0.2, 0.005, 0.2))
    wall.apply_translation([0.0, 0.0125, 0.0])  # y in (0.01, 0.015): all on the + side
    y = np.array([[0.0, 1.0, 0.0]])
    contacts = closing_contacts(SurfaceRays(wall), np.zeros((1, 3)), y, 0.1)
    assert not contacts.valid[0]  # the - jaw travels to the centre and meets nothing
    # straddling the centre, the same wall is a grasp across its two faces
    centred = closing_contacts(SurfaceRays(wall), np.array([[0.0, 0.0125, 0.0]]), y, 0.1)
    assert centred.valid[0] and friction_label(centred.cos_pos, centred.cos_neg)[0] == \
        np.float32(0.1)


def test_jaw_starting_inside_the_object_is_no_grasp():
    box = trimesh.creation.box((0.2, 0.12, 0.2))  # wider than the 10 cm opening
    contacts = closing_contacts(SurfaceRays(box), np.zeros((1, 3)), np.array([[0, 1.0, 0]]),
                                0.1)
    assert not contacts.valid[0]


def test_cylinder_across_and_along_its_axis():
    cylinder = trimesh.creation.cylinder(0.02, 0.06, sections=256)  # axis z, radius 2 cm
    rng = np.random.default_rng(3)
    angle = rng.uniform(0, 2 * np.pi, 100)
    across = np.stack([np.cos(angle), np.sin(angle), np.zeros(100)], axis=1)
    centres = np.zeros((100, 3))
    centres[:, 2] = rng.uniform(-0.02, 0.02, 100)
    assert np.all(contact_labels(cylinder, centres, across) == np.float32(0.1))
    widths = grasp_widths(closing_contacts(SurfaceRays(cylinder), centres, across, 0.1), 0.005,
                          0.1)
    assert np.allclose(widths, 0.04 + 0.01, atol=2e-4)  # the diameter plus the margins
    along = np.tile([[0.0, 0.0, 1.0]], (10, 1))
    assert np.all(contact_labels(cylinder, np.zeros((10, 3)), along) == np.float32(0.1))


def test_mu_changes_with_depth_where_the_profile_does():
    # a cylinder (r 2 cm, z 0.025..0.05) on a cone frustum whose wall leans by 25 degrees
    lean = np.radians(25.0)
    bottom = 0.02 - 0.025 * np.tan(lean)
    profile = np.array([[0.0, 0.0], [bottom, 0.0], [0.02, 0.025], [0.02, 0.05], [0.0, 0.05]])
    solid = trimesh.creation.revolve(profile, sections=256)
    assert solid.is_watertight
    obj = prepare_object(solid, SMALL, np.random.default_rng(0))
    top = np.array([[0.0, 0.0, 0.05]])
    config = SMALL.model_copy(update={"depths": (0.01, 0.02, 0.03, 0.04)})
    x, y = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])  # approach down, close on x
    rotation = np.stack([x, y, np.cross(x, y)], axis=1)[None, None]
    mu, _ = friction_labels(obj.rays, top, rotation, np.asarray(config.depths), 0.1, 0.005)
    # depth 1, 2 cm: across the cylinder; 3, 4 cm: across the frustum, mu = tan 25 -> 0.5
    assert mu[0, 0, 0].tolist() == pytest.approx([0.1, 0.1, 0.5, 0.5])


# --- bad gripper configs ----------------------------------------------------------------------

def test_mesh_gripper_errors_name_the_file_and_key(tmp_path):
    hand = trimesh.creation.box((0.2, 0.06, 0.06))
    hand.apply_translation([0.0, 0.0, -0.03])
    finger = trimesh.creation.box((0.02, 0.02, 0.05))
    finger.apply_translation([-0.01, 0.0, 0.025])  # on the -x side of the closing axis x
    hand.export(tmp_path / "hand.stl")
    finger.export(tmp_path / "finger.stl")
    base = 'kind = "mesh"\nhand = "hand.stl"\nfinger = "{finger}"\nmax_width = 0.08\n{extra}'
    good = tmp_path / "good.toml"
    good.write_text(base.format(finger="finger.stl", extra=""))
    geometry = gripper_geometry(load_gripper(good))
    assert geometry.collision == "mesh" and geometry.inner.x[1] == pytest.approx(0.0)
    leaky = finger.copy()
    leaky.update_faces(np.arange(len(leaky.faces)) != 0)
    leaky.export(tmp_path / "leaky.stl")
    cases = {"leaky.toml": (base.format(finger="leaky.stl", extra=""),
                            "leaky.stl: finger: .*not watertight"),
             "crossed.toml": (base.format(finger="finger.stl", extra='finger_side = "+"\n'),
                              "finger_mount/finger_side"),
             "missing.toml": ('kind = "mesh"\nhand = "hand.stl"\nfinger = "finger.stl"\n',
                              "missing.toml: max_width: Field required"),
             "axes.toml": (base.format(finger="finger.stl", extra='closing = "+z"\n'),
                           "not perpendicular")}
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ConfigError, match=message):
            load_gripper(tmp_path / name)
