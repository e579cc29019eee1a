"""Small geometric helpers shared by the stages: rotations, transforms, point-set distances,
plane fits and collision BVHs."""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

AXIS_NAMES = {"x": 0, "y": 1, "z": 2}


def axis_vector(axis: str) -> np.ndarray:
    """Unit vector of a signed axis name such as ``"+z"``, ``"-y"`` or ``"x"``: (3,) float64."""
    text = axis.strip().lower()
    sign = -1.0 if text.startswith("-") else 1.0
    name = text.lstrip("+-")
    if name not in AXIS_NAMES:
        raise ValueError(f"not an axis: {axis!r} (use x, y, z with an optional sign)")
    vector = np.zeros(3)
    vector[AXIS_NAMES[name]] = sign
    return vector


def axis_aligned_rotations() -> np.ndarray:
    """The 24 proper rotations that map coordinate axes to coordinate axes: (24, 3, 3) float64.

    Identity first; the order is fixed so that ties resolve the same way on every run.
    """
    rotations = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            matrix = np.zeros((3, 3))
            matrix[np.arange(3), perm] = signs
            if np.linalg.det(matrix) > 0:
                rotations.append(matrix)
    return np.stack(rotations)


def rotation_about_y(angle: float) -> np.ndarray:
    """Rotation by ``angle`` radians about +y: (3, 3) float64."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_from_up_front(up: str, front: str | None = None) -> np.ndarray:
    """Rotation taking the source axis ``up`` to canonical +y and ``front`` to canonical +x.

    ``front`` is the side a mug's handle, a camera's lens or a laptop's user is on. Without
    it, the first source axis perpendicular to ``up`` (in x, y, z order) becomes +x.

    Returns
    -------
    (3, 3) float64 rotation R with ``R @ up = (0, 1, 0)``.
    """
    up_vector = axis_vector(up)
    if front is None:
        front_vector = next(v for v in np.eye(3) if abs(v @ up_vector) < 0.5)
    else:
        front_vector = axis_vector(front)
    if abs(front_vector @ up_vector) > 1e-9:
        raise ValueError(f"front axis {front!r} is not perpendicular to up axis {up!r}")
    return np.stack([front_vector, up_vector, np.cross(front_vector, up_vector)])


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 homogeneous transform to points: (N, 3) -> (N, 3)."""
    return points @ transform[:3, :3].T + transform[:3, 3]


def bbox_center_extents(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and extents of the axis-aligned bounding box of (N, 3) points."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2.0, hi - lo


def nocs_normalize_points(points: np.ndarray) -> np.ndarray:
    """Centre (N, 3) points at their bbox centre and scale the bbox diagonal to 1."""
    center, extents = bbox_center_extents(points)
    return (points - center) / np.linalg.norm(extents)


def chamfer_distance(a: np.ndarray, b: np.ndarray, tree_a: cKDTree | None = None,
                     tree_b: cKDTree | None = None) -> tuple[float, float]:
    """Both directions of the (unsquared) Chamfer distance between point sets.

    Parameters
    ----------
    a, b
        (N, 3) and (M, 3) points.
    tree_a, tree_b
        KD-trees of ``a`` and ``b`` when the caller already has them.

    Returns
    -------
    a_to_b
        Mean distance from each point of ``a`` to its nearest point in ``b``.
    b_to_a
        Mean distance from each point of ``b`` to its nearest point in ``a``.
    The symmetric Chamfer distance is their mean.
    """
    tree_a = tree_a if tree_a is not None else cKDTree(a)
    tree_b = tree_b if tree_b is not None else cKDTree(b)
    return float(tree_b.query(a)[0].mean()), float(tree_a.query(b)[0].mean())


def camera_rays(width: int, height: int, fx: float, fy: float, cx: float,
                cy: float) -> np.ndarray:
    """(H, W, 3) float64 ray directions in the camera frame, scaled so that z = 1.

    With this scaling the ray parameter of a hit is its depth.
    """
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    return np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)


def backproject_pixels(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, fx: float, fy: float,
                       cx: float, cy: float) -> np.ndarray:
    """Camera-frame points (N, 3) float64 of pixels (N,) ``rows``, ``cols`` at depths (N,) ``z``.

    The pinhole model (OpenCV frame): ``x = (col − cx)·z/fx``, ``y = (row − cy)·z/fy``; ``z`` in
    metres gives metres. (Whole images: :func:`kgdata.render.camera.backproject`.)
    """
    return np.stack([(cols - cx) * z / fx, (rows - cy) * z / fy, z], axis=1)


def umeyama(source: np.ndarray, target: np.ndarray,
            about_y: bool = False) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity taking paired ``source`` points onto ``target`` (Umeyama 1991).

    Parameters
    ----------
    source, target
        (N, 3) paired points, N >= 3, in any units (the translation comes out in the target's).
    about_y
        Restrict the rotation to rotations about +y (closed form for the angle): categories
        symmetric about y.

    Returns
    -------
    scale, rotation, translation
        float, (3, 3) float64 proper rotation, (3,) float64 minimising
        ``sum |scale R source_k + t - target_k|^2``. When every source point is the same
        (no spread, e.g. a flat NOCS map) there is no similarity: ``0.0, I, mean(target)``.
    """
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    s, t = source - mu_s, target - mu_t
    variance = float((s * s).sum())
    if not variance > 0:
        return 0.0, np.eye(3), mu_t
    cross = t.T @ s  # (3, 3): sum_k t_k s_k^T
    if about_y:
        rotation = rotation_about_y(np.arctan2(cross[0, 2] - cross[2, 0],
                                               cross[0, 0] + cross[2, 2]))
    else:
        u, _, vt = np.linalg.svd(cross)
        fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
        rotation = u @ fix @ vt
    scale = float(np.sum(cross * rotation)) / variance
    return scale, rotation, mu_t - scale * rotation @ mu_s


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane ``normal . X + offset = 0`` of (N, 3) points, N >= 3.

    Returns
    -------
    normal, offset
        (3,) float64 unit normal facing the origin (the camera: ``offset >= 0``) and the
        origin's distance from the plane (same unit as the points).
    """
    centre = points.mean(axis=0)
    normal = np.linalg.svd(points - centre, full_matrices=False)[2][2]
    offset = -float(normal @ centre)
    if offset < 0:
        normal, offset = -normal, -offset
    return normal, offset


def bvh_model(vertices: np.ndarray, faces: np.ndarray):
    """An FCL triangle BVH (``fcl.BVHModel``) of a mesh: (V, 3) vertices, (F, 3) faces."""
    import fcl

    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(faces))
    model.addSubModel(np.asarray(vertices, np.float64), np.asarray(faces, np.int32))
    model.endModel()
    return model
