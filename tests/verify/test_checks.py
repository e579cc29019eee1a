"""``kgdata.verify.checks``: Umeyama, rotation errors, 3D IoU."""

from __future__ import annotations

import numpy as np

from kgdata.geometry import rotation_about_y, umeyama
from kgdata.seeding import unit_rng
from kgdata.verify.checks import iou_3d, robust_umeyama, rotation_error_deg


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_umeyama_recovers_a_similarity_and_ignores_outliers():
    rng = unit_rng(0, "test", "umeyama")
    source = rng.uniform(-0.5, 0.5, (400, 3))
    rotation, scale, translation = random_rotation(rng), 0.23, np.array([0.1, -0.2, 0.9])
    target = scale * source @ rotation.T + translation
    s, r, t = umeyama(source, target)
    assert abs(s - scale) < 1e-9 and np.allclose(r, rotation) and np.allclose(t, translation)
    target[:20] += rng.normal(0, 0.05, (20, 3))  # edge pixels with the wrong depth
    s, r, t = robust_umeyama(source, target)
    assert abs(s / scale - 1) < 1e-3 and rotation_error_deg(rotation, r, False) < 0.1


def test_rotation_error_of_symmetric_classes_is_the_y_axis_angle():
    tilt = np.array([[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    spun = tilt @ rotation_about_y(1.0)  # turned about its own symmetry axis
    assert rotation_error_deg(tilt, spun, True) < 1e-6
    assert abs(rotation_error_deg(tilt, spun, False) - np.degrees(1.0)) < 1e-6
    assert abs(rotation_error_deg(np.eye(3), tilt, True) - np.degrees(0.1)) < 1e-6


def test_iou_of_known_boxes():
    size = np.array([0.6, 0.6, 0.5])
    pose = np.diag([0.2, 0.2, 0.2, 1.0])
    assert abs(iou_3d(pose, pose, size, False) - 1.0) < 1e-12
    shifted = pose.copy()
    shifted[0, 3] = 0.06  # half the box width (0.6 * 0.2 / 2)
    assert abs(iou_3d(pose, shifted, size, False) - 1.0 / 3.0) < 1e-9
    # a box turned about y: worse when asymmetric, perfect when symmetric about y
    turned = pose.copy()
    turned[:3, :3] = 0.2 * rotation_about_y(np.pi / 2)
    assert iou_3d(pose, turned, size, False) < 0.8
    assert abs(iou_3d(pose, turned, size, True) - 1.0) < 1e-9
