"""Grasp labels mean what GraspNet-1Billion's evaluation means, on real meshes.

Everything kgdata computes here is checked against code written in this file from the
definitions, not against kgdata: a signed-distance field (open3d's closest points, signed by
the closest face) with jaws stepping along their half-lines and friction cones tested level by
level (dex-net's ``close_fingers`` / ``force_closure``), GraspNet's evaluation gripper as point
masks, GraspNet's documented 6-DoF decoding, and ACRONYM's simulated outcomes for the Franka hand.
"""

from __future__ import annotations

import h5py
import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial import cKDTree

from kgdata.config import GraspObjectsConfig
from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles
from kgdata.grasp.gripper import PRESETS, gripper_geometry, load_gripper
from kgdata.grasp.labels import friction_labels, label_candidates, label_points, prepare_object
from tests.grasp_fixtures import FRANKA_TOML

pytestmark = pytest.mark.real

MESHES = {"mug": "mug/objectsim_grab_mug.stl", "bottle": "bottle/objectsim_grab_waterbottle.stl",
          "bowl": "bowl/objectsim_grab_bowl.stl",
          "can": "can/ycb_YcbTomatoSoupCan/textured_simple_reoriented.obj"}
LEVELS = np.round(np.arange(1, 11) * 0.1, 10)
OPENING = 0.1
CONFIG = GraspObjectsConfig()  # the defaults a user gets


# --- the definitions, written independently ---------------------------------------------------

def viewpoint_to_matrix(toward: np.ndarray, angle: float) -> np.ndarray:
    """GraspNet's ``viewpoint_params_to_matrix(towards, angle)``: columns approach, closing,
    height; approach = towards, y0 = (-a_y, a_x, 0) (or (0, 1, 0) when vertical), then a turn by
    ``angle`` about the approach."""
    x = toward / np.linalg.norm(toward)
    y = np.array([-x[1], x[0], 0.0])
    y = np.array([0.0, 1.0, 0.0]) if np.linalg.norm(y) == 0 else y / np.linalg.norm(y)
    z = np.cross(x, y)
    base = np.stack([x, y, z], axis=1)
    c, s = np.cos(angle), np.sin(angle)
    return base @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


class SignedDistance:
    """Signed distance to a mesh: open3d's closest point, the sign from that face's normal."""

    def __init__(self, mesh: trimesh.Trimesh):
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        query = o3d.core.Tensor(np.asarray(points, np.float32))
        closest = self.scene.compute_closest_points(query)
        offset = points - closest["points"].numpy()
        side = np.sum(offset * closest["primitive_normals"].numpy(), axis=1)
        return np.where(side >= 0, 1.0, -1.0) * np.linalg.norm(offset, axis=1)

    def normal(self, points: np.ndarray, h: float = 2e-4) -> np.ndarray:
        """Outward unit normals as the SDF's central-difference gradient (as dex-net's SDF)."""
        grad = np.stack([self(points + h * e) - self(points - h * e) for e in np.eye(3)], axis=1)
        return grad / np.linalg.norm(grad, axis=1, keepdims=True)


def reference_mu(sdf: SignedDistance, centres: np.ndarray, closing: np.ndarray,
                 step: float = 2.5e-4) -> tuple[np.ndarray, np.ndarray]:
    """mu (or -1) of closing lines by stepping each jaw from +-W/2 to the centre; and a flag of
    lines whose object lies to one side of the centre (one jaw found it, the other did not)."""
    steps = np.arange(0.0, OPENING / 2 + 1e-12, step)
    contacts, found, empty = [], [], []
    for sign in (1.0, -1.0):
        start = centres + sign * (OPENING / 2) * closing
        travel = -sign * closing
        samples = start[:, None, :] + steps[None, :, None] * travel[:, None, :]
        values = sdf(samples.reshape(-1, 3)).reshape(len(centres), len(steps))
        inside = values <= 0
        first = np.argmax(inside, axis=1)
        ok = inside.any(axis=1) & (first > 0)  # a crossing from outside on the half-line
        k = np.maximum(first, 1)
        rows = np.arange(len(centres))
        before, after = values[rows, k - 1], values[rows, k]
        t = (k - 1 + before / np.where(ok, before - after, 1.0)) * step
        contacts.append(start + t[:, None] * travel)
        found.append(ok)
        empty.append(~inside.any(axis=1))  # nothing of the object on this half-line
    p1, p2 = contacts
    n1, n2 = -sdf.normal(p1), -sdf.normal(p2)  # inward
    mu = np.full(len(centres), -1.0)
    both = found[0] & found[1]
    for level in LEVELS[::-1]:  # the friction cone test at each level, keep the smallest
        closed = both.copy()
        for normal, here, other in ((n1, p1, p2), (n2, p2, p1)):
            line = other - here
            length = np.linalg.norm(line, axis=1)
            cos = np.sum(normal * line, axis=1) / np.where(length > 0, length, 1.0)
            closed &= (length > 0) & (np.arccos(np.clip(cos, -1, 1)) <= np.arctan(level))
        mu[closed] = level
    return mu, (found[0] & empty[1]) | (found[1] & empty[0])


@pytest.fixture(scope="module")
def objects(test_data):
    out = {}
    for name, rel in MESHES.items():
        mesh = trimesh.load(test_data / "meshes" / rel, force="mesh")
        obj = prepare_object(mesh, CONFIG, np.random.default_rng(0), name)
        out[name] = obj
    return out


def test_mu_agrees_with_a_reference_sdf_line_search(objects):
    """>= 95 % of 2,000 candidates (half valid, half -1) get the reference's mu bucket."""
    rng = np.random.default_rng(0)
    views, angles = fibonacci_views(300), inplane_angles(12)
    depths = np.asarray(CONFIG.depths)
    rotations = grasp_rotations(views, angles)
    agree, total, one_sided_total = 0, 0, 0
    for name, obj in objects.items():
        points = obj.grasp_points[rng.choice(len(obj.grasp_points), 16, replace=False)]
        mu, _ = friction_labels(obj.rays, points, rotations, depths, OPENING, 0.005)
        picks = []
        for want_valid in (True, False):
            index = np.flatnonzero((mu.ravel() > 0) == want_valid)
            picks.append(rng.choice(index, 250, replace=False))
        flat = np.concatenate(picks)
        i, v, a, d = np.unravel_index(flat, mu.shape)
        frames = np.stack([viewpoint_to_matrix(-views[vi], angles[ai])
                           for vi, ai in zip(v, a, strict=True)])
        centres = points[i] + depths[d, None] * frames[:, :, 0]
        expected, one_sided = reference_mu(SignedDistance(obj.mesh), centres, frames[:, :, 1])
        got = mu.ravel()[flat]
        assert np.all(got[one_sided] == -1.0), name  # an object to one side is never a grasp
        one_sided_total += int(one_sided.sum())
        agree += int(np.sum(np.isclose(got, expected)))
        total += len(flat)
        print(f"{name}: mu bucket agreement {np.mean(np.isclose(got, expected)):.3f}, "
              f"one-sided {one_sided.sum()}")
    print(f"overall {agree / total:.3f} of {total}, one-sided {one_sided_total}")
    assert total >= 2000 and one_sided_total >= 50
    assert agree / total >= 0.95


def test_good_labels_leave_the_evaluation_gripper_free(objects):
    """>= 99 % of label-good grasps (mu <= 0.4, collision-free): no object point (2 mm) in
    GraspNet's evaluation fingers or palm, >= 10 points (8 mm voxel) between the fingers."""
    geometry = gripper_geometry(PRESETS["graspnet"])
    views, angles = fibonacci_views(300), inplane_angles(12)
    rng = np.random.default_rng(1)
    ok, total = 0, 0
    for name, obj in objects.items():
        dense, _ = trimesh.sample.sample_surface(obj.mesh, 200_000, seed=2)
        fine = dense[np.unique(np.floor(dense / 0.002).astype(int), axis=0, return_index=True)[1]]
        coarse = dense[np.unique(np.floor(dense / 0.008).astype(int), axis=0,
                                 return_index=True)[1]]
        points = obj.grasp_points[rng.choice(len(obj.grasp_points), 12, replace=False)]
        labels = label_points(obj, points, CONFIG, geometry)
        good = (labels["scores"] > 0) & (labels["scores"] <= 0.4) & ~labels["collision"]
        for i, v, a, d in zip(*np.nonzero(good), strict=True):
            rotation = viewpoint_to_matrix(-views[v], angles[a])
            depth, width = labels["offsets"][i, v, a, d, 1:]
            half = width / 2
            q, c = (fine - points[i]) @ rotation, (coarse - points[i]) @ rotation
            slab = np.abs(q[:, 2]) < 0.01
            fingers = slab & (q[:, 0] > -0.02) & (q[:, 0] < depth) \
                & (np.abs(q[:, 1]) > half) & (np.abs(q[:, 1]) < half + 0.01)
            palm = slab & (q[:, 0] > -0.03) & (q[:, 0] < -0.02) & (np.abs(q[:, 1]) < half + 0.01)
            inner = (np.abs(c[:, 2]) < 0.01) & (c[:, 0] > -0.02) & (c[:, 0] < depth) \
                & (np.abs(c[:, 1]) < half)
            ok += int(not fingers.any() and not palm.any() and inner.sum() >= 10)
            total += 1
        print(f"{name}: {good.sum()} good grasps")
    print(f"free and not empty: {ok}/{total} = {ok / total:.4f}")
    assert total > 500 and ok / total >= 0.99


def test_full_grid_decodes_with_graspnets_documented_decoding(objects):
    """300 x 12 x 4 labels: decoded as graspnetAPI does (-views, angle, depth, width), the
    fingertips' line crosses the object between the fingers."""
    obj = objects["can"]
    points = obj.grasp_points[:6]
    labels = label_points(obj, points, CONFIG, gripper_geometry(PRESETS["graspnet"]))
    assert labels["scores"].shape == (6, 300, 12, 4)
    views = fibonacci_views(300)
    tree = cKDTree(trimesh.sample.sample_surface(obj.mesh, 200_000, seed=3)[0])
    i, v, a, d = np.nonzero((labels["scores"] > 0) & ~labels["collision"])
    assert len(i) > 100
    crossed = 0
    for k in range(len(i)):
        angle, depth, width = labels["offsets"][i[k], v[k], a[k], d[k]]
        rotation = viewpoint_to_matrix(-views[v[k]], angle)
        tip = points[i[k]] + depth * rotation[:, 0]
        line = tip + np.linspace(-width / 2, width / 2, 201)[:, None] * rotation[:, 1]
        near = tree.query(line)[0] < 0.0015
        crossed += bool(near[:100].any() and near[101:].any())  # object on both sides
    assert crossed / len(i) >= 0.99, crossed / len(i)




def test_franka_labels_against_acronym_simulation(test_data, tmp_path):
    """ACRONYM grasps matched to candidates (<= 1 cm, <= 15 deg), labelled with the Franka mesh
    gripper, against ACRONYM's simulated success (FleX, shaking test).

    Measured here: collision-free with force closure at mu <= 0.2 has precision 0.90 (recall
    0.16); at any mu precision 0.61, recall 0.37 (0.58 / 0.51 at ACRONYM's exact poses). The
    geometric definition has a ceiling: at the exact poses force closure alone holds for 93 %
    of ACRONYM's successes and 79 % of its failures (failures there are dynamic: slips and
    torques under shaking), so precision >= 0.9 comes only with a low mu threshold."""
    path = tmp_path / "franka.toml"
    path.write_text(FRANKA_TOML.format(root=test_data / "grippers" / "panda_contact_graspnet"))
    gripper = load_gripper(path)
    geometry = gripper_geometry(gripper)
    record = test_data / "grasps" / "acronym" / \
        "Mug_10f6e09036350e92b3f21f1137c3c347_0.0002682457830986903.h5"
    with h5py.File(record, "r") as f:
        scale = float(f["object/scale"][()])
        transforms = f["grasps/transforms"][()]
        success = f["grasps/qualities/flex/object_in_gripper"][()].astype(bool)
    raw = trimesh.load(test_data / "meshes" / "mug" /
                       "acronym_shapenetsem_mug_10f6e09036350e92b3f21f1137c3c347.obj",
                       force="mesh")
    mesh = trimesh.Trimesh(raw.vertices * scale, raw.faces)
    config = GraspObjectsConfig(voxel_size=0.004, collision_spacing=0.002,
                                depths=(0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.035, 0.04))
    obj = prepare_object(mesh, config, np.random.default_rng(0), "acronym-mug")
    views, angles = fibonacci_views(config.views), inplane_angles(config.angles)
    depths = np.asarray(config.depths)
    rotations = grasp_rotations(views, angles).reshape(-1, 3, 3)
    tips_offset = 0.0584 + 0.0538  # the Franka fingertips in front of the hand frame (m)
    tree = cKDTree(obj.grasp_points)
    matches = []  # (acronym index, point, view*angle, depth)
    for g, transform in enumerate(transforms):
        approach, closing = transform[:3, 2], transform[:3, 0]
        tip = transform[:3, 3] + tips_offset * approach
        # the jaw is symmetric: closing and -closing are the same grasp
        cos = np.maximum(np.abs(np.einsum("rj,j->r", rotations[:, :, 1], closing)), 0)
        aligned = np.flatnonzero((rotations[:, :, 0] @ approach > np.cos(np.radians(15)))
                                 & (cos > np.cos(np.radians(15))))
        best = None  # the nearest candidate in (distance / 1 cm) + (angle / 15 deg)
        for r in aligned:
            turn = np.degrees(np.arccos(np.clip(min(rotations[r, :, 0] @ approach,
                                                    cos[r]), -1, 1)))
            for j, depth in enumerate(depths):
                distance, point = tree.query(tip - depth * rotations[r, :, 0])
                cost = distance / 0.01 + turn / 15.0
                if distance <= 0.01 and (best is None or cost < best[0]):
                    best = (cost, point, r, j)
        if best is not None:
            matches.append((g, best[1], best[2], best[3]))
    matches = np.asarray(matches)
    assert len(matches) >= 500, len(matches)
    score, collision = np.zeros(len(matches)), np.zeros(len(matches), bool)
    for k, (_, point, r, j) in enumerate(matches):  # the stage's labelling of that candidate
        labels = label_candidates(obj, obj.grasp_points[point][None], rotations[r][None], 1,
                                  depths[j:j + 1], config.width_margin, geometry)
        score[k], collision[k] = labels["scores"].item(), labels["collision"].item()
    truth = success[matches[:, 0]]
    for level in (0.2, 0.3, 0.4, 0.6, 1.0):
        chosen = (score > 0) & (score <= level + 1e-6) & ~collision
        print(f"mu <= {level}: precision {(chosen & truth).sum() / max(chosen.sum(), 1):.3f}, "
              f"recall {(chosen & truth).sum() / max(truth.sum(), 1):.3f}")
    print(f"matched successes: force closure {(score > 0)[truth].mean():.3f}, of those "
          f"colliding {collision[truth & (score > 0)].mean():.3f}")
    # the same labelling at ACRONYM's exact poses (the jaws closing on its TCP line)
    exact_score, exact_collision = np.zeros(len(transforms)), np.zeros(len(transforms), bool)
    depth = 0.02
    for g, transform in enumerate(transforms):
        frame = np.stack([transform[:3, 2], transform[:3, 0],
                          np.cross(transform[:3, 2], transform[:3, 0])], axis=1)
        point = transform[:3, 3] + (tips_offset - depth) * transform[:3, 2]
        labels = label_candidates(obj, point[None], frame[None], 1, np.array([depth]),
                                  config.width_margin, geometry)
        exact_score[g], exact_collision[g] = labels["scores"].item(), labels["collision"].item()
    for level in (0.2, 0.4, 1.0):
        chosen = (exact_score > 0) & (exact_score <= level + 1e-6) & ~exact_collision
        print(f"exact poses, mu <= {level}: precision "
              f"{(chosen & success).sum() / max(chosen.sum(), 1):.3f}, recall "
              f"{(chosen & success).sum() / max(success.sum(), 1):.3f}")
    strict = (score > 0) & (score <= 0.2 + 1e-6) & ~collision
    strict_precision = (strict & truth).sum() / max(strict.sum(), 1)
    predicted = (score > 0) & ~collision
    precision = (predicted & truth).sum() / max(predicted.sum(), 1)
    recall = (predicted & truth).sum() / max(truth.sum(), 1)
    exact = (exact_score > 0) & ~exact_collision
    exact_recall = (exact & success).sum() / success.sum()
    print(f"ACRONYM mug, Franka: {len(matches)} of {len(transforms)} grasps matched; "
          f"precision {precision:.3f}, recall {recall:.3f} ({predicted.sum()} predicted, "
          f"{truth.sum()} successes)")
    assert strict.sum() >= 50 and strict_precision >= 0.85
    assert strict_precision > precision + 0.15  # a lower mu label is a better grasp
    assert recall >= 0.30 and exact_recall >= 0.50
