"""``kgdata.grasp.force_closure``: analytic force-closure cases and the closed form against the
definition (Nguyen's test at every friction level)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles
from kgdata.grasp.contacts import SurfaceRays, closing_contacts, grasp_widths
from kgdata.grasp.force_closure import FRICTION_LEVELS, friction_label, min_friction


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
