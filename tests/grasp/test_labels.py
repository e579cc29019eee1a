"""``kgdata.grasp.labels``: a box's labels match its geometry; mu changes with depth where the
profile does."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles
from kgdata.grasp.labels import friction_labels, label_points, prepare_object
from tests.grasp_fixtures import GRASPNET, SMALL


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
