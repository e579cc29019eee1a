"""GraspNet's candidate grid: approach views on a Fibonacci sphere, in-plane angles, depths.

Grasp frame (GraspNet): origin at the grasp point, x = approach, y = closing direction, z =
finger height. A candidate (point i, view v, angle k, depth j) approaches along ``-views[v]``,
is turned by ``angles[k]`` about its approach axis, and its fingertips pass ``depths[j]`` beyond
the grasp point.
"""

from __future__ import annotations

import numpy as np

#: GraspNet's grid: 300 views, 12 angles k*pi/12, 4 depths (m).


def fibonacci_views(count: int) -> np.ndarray:
    """GraspNet's ``generate_views``: (count, 3) float64 unit vectors on a Fibonacci sphere."""
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    index = np.arange(count, dtype=np.float64)
    z = (2.0 * index + 1.0) / count - 1.0
    ring = np.sqrt(1.0 - z**2)
    return np.stack([ring * np.cos(2.0 * index * np.pi * phi),
                     ring * np.sin(2.0 * index * np.pi * phi), z], axis=1)


def inplane_angles(count: int) -> np.ndarray:
    """In-plane rotations k*pi/count, k = 0..count-1: (count,) float64 radians."""
    return np.arange(count, dtype=np.float64) * np.pi / count


def view_frames(views: np.ndarray) -> np.ndarray:
    """Grasp rotations at angle 0 for (V, 3) views: (V, 3, 3), columns x (approach), y, z.

    As GraspNet's ``viewpoint_params_to_matrix(-view, 0)``: x = -view, y = (-x_y, x_x, 0)
    normalised ((0, 1, 0) when x is vertical), z = x cross y.
    """
    x = -np.asarray(views, np.float64)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    y = np.stack([-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)
    norm = np.linalg.norm(y, axis=1, keepdims=True)
    y = np.where(norm > 0, y / np.where(norm > 0, norm, 1.0), [0.0, 1.0, 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=2)


def grasp_rotations(views: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Grasp rotations of every (view, angle): (V, A, 3, 3) float64, columns x, y, z.

    GraspNet's ``batch_viewpoint_params_to_matrix(-views, angles)``: the angle-0 frame turned
    about its x axis, so y = cos(a) y0 + sin(a) z0 and z = -sin(a) y0 + cos(a) z0.
    """
    return turned_frames(view_frames(views), angles)


def turned_frames(base: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(V, 3, 3) frames turned about their x axis by (A,) angles: (V, A, 3, 3)."""
    c, s = np.cos(angles)[None, :, None], np.sin(angles)[None, :, None]
    x0, y0, z0 = base[:, None, :, 0], base[:, None, :, 1], base[:, None, :, 2]
    x = np.broadcast_to(x0, (len(base), len(angles), 3))
    return np.stack([x, c * y0 + s * z0, -s * y0 + c * z0], axis=3)
