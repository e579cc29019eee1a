"""Gripper collisions: with the grasped object (point-in-box tests) and with a scene (FCL).

Object stage: every candidate's solid boxes (fingers, palm, approach corridor) must hold none of
the object's surface points, and the space between the pads at least a few of them. All
candidates of one grasp point are tested at once. A point at polar coordinates (r, phi) in the
(y0, z0) plane of a view lies in the finger-height slab |z| <= H of in-plane angle theta only
when |r sin(phi - theta)| <= H, i.e. for the few angles within arcsin(H / r) of phi (mod pi), so
(point, angle) pairs are generated only where they can matter. The depth test of a pair is an
interval of depth indices, accumulated with a difference array; nothing loops in Python.

Scene stage: :class:`SceneCollider` builds the FCL objects of the obstacles once per frame and
one gripper BVH per opening (rounded up to 1 mm, so conservative by at most 0.5 mm a side) once
per process; each check only sets a transform. Spheres around the gripper and the obstacles skip
far pairs (broad phase); the support plane is an exact half-space test on the gripper's hull
vertices, vectorised.
"""

from __future__ import annotations

import numpy as np
import trimesh

from kgdata.grasp.gripper import Box, GripperGeometry, bounding_sphere

#: Opening step of the cached gripper BVHs in the scene stage (m).
WIDTH_STEP = 0.001


def _reach(boxes: list[Box], half_widths: np.ndarray) -> tuple[float, float, np.ndarray, float]:
    """x range (lo, hi), largest |y| per half opening (V,) and largest |z| of boxes.

    |alpha * h + beta| is convex in h, so over openings in [0, h] it peaks at an end.
    """
    x_lo = min(b.x[0] for b in boxes)
    x_hi = max(b.x[1] for b in boxes)
    y = np.zeros(len(half_widths))
    for box in boxes:
        for a, v in zip(box.alpha, box.y, strict=True):
            y = np.maximum(y, np.maximum(abs(v), np.abs(a * half_widths + v)))
    z = max(abs(v) for b in boxes for v in b.z)
    return x_lo, x_hi, y, z


def _depth_counts(cand: np.ndarray, x: np.ndarray, box: Box, depths: np.ndarray,
                  n_cand: int) -> np.ndarray:
    """Per candidate and depth, how many pairs lie within the box's x range: (C, D) int64.

    A pair at x is inside for the depths d with x - d in [x_lo, x_hi], an interval of depth
    indices [j_lo, j_hi) of the ascending ``depths``.
    """
    d = len(depths)
    j_lo = np.searchsorted(depths, x - np.float32(box.x[1]), side="left")
    j_hi = np.searchsorted(depths, x - np.float32(box.x[0]), side="right")
    keep = j_lo < j_hi
    base = cand[keep] * (d + 1)
    size = n_cand * (d + 1)
    diff = (np.bincount(base + j_lo[keep], minlength=size)
            - np.bincount(base + j_hi[keep], minlength=size))
    return np.cumsum(diff.reshape(n_cand, d + 1), axis=1)[:, :d]


def _merged(boxes: tuple[Box, ...]) -> list[Box]:
    """Boxes with equal y and z extents whose x ranges touch, merged (palm + corridor)."""
    merged: list[Box] = []
    for box in sorted(boxes, key=lambda b: (b.y, b.alpha, b.z, b.x)):
        last = merged[-1] if merged else None
        if last and (last.y, last.alpha, last.z) == (box.y, box.alpha, box.z) \
                and box.x[0] <= last.x[1]:
            merged[-1] = Box(f"{last.name} + {box.name}", (last.x[0], max(last.x[1], box.x[1])),
                             box.y, box.alpha, box.z)
        else:
            merged.append(box)
    return merged


def _valid_angles(valid: np.ndarray, column: np.ndarray, k_lo: np.ndarray,
                  count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Expand (entry, angle range) to (entry, angle) pairs, only for valid angles.

    Entry e covers angles k_lo[e] .. k_lo[e] + count[e] - 1 (mod A) of view ``column[e]``; the
    valid ones are counted with prefix sums over the angle ring unrolled to [-2A, 3A), so the
    pairs are generated directly without materialising the invalid ones.

    Parameters
    ----------
    valid
        (V', A) bool.
    column, k_lo, count
        (E,) int32.

    Returns
    -------
    (P,) entry index and (P,) angle of each valid pair.
    """
    n_views, n_angles = valid.shape
    span = 5 * n_angles
    unrolled = np.tile(valid, (1, 5))  # column q is angle (q - 2A) mod A
    prefix = np.zeros((n_views, span + 1), np.int32)
    np.cumsum(unrolled, axis=1, out=prefix[:, 1:])
    row_start = np.concatenate([[0], np.cumsum(prefix[:, -1])[:-1]]).astype(np.int64)
    positions = np.flatnonzero(unrolled.ravel()) % span  # q of each valid slot, row by row
    lo = k_lo + 2 * n_angles
    first = prefix[column, lo]
    n_valid = prefix[column, lo + count] - first
    pair = np.repeat(np.arange(len(column), dtype=np.int32), n_valid)
    start = row_start[column] + first - (np.cumsum(n_valid) - n_valid)
    q = positions[np.repeat(start, n_valid) + np.arange(len(pair))]
    return pair, (q % n_angles).astype(np.int64)


def object_collisions(points: np.ndarray, frames: np.ndarray, n_angles: int, depths: np.ndarray,
                      widths: np.ndarray, valid: np.ndarray,
                      geometry: GripperGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Self-collision and inner point counts of the candidates of one grasp point.

    Parameters
    ----------
    points
        (N, 3) object surface points (m) relative to the grasp point.
    frames
        (V, 3, 3) grasp rotations at angle 0 (:func:`kgdata.grasp.candidates.view_frames`);
        angle k turns them by k*pi/n_angles about x.
    depths
        (D,) ascending depths (m).
    widths
        (V, A) openings (m).
    valid
        (V, A) bool: candidates to test (others report no collision and no points).

    Returns
    -------
    collide
        (V, A, D) bool: a solid box holds an object point.
    inner
        (V, A, D) int64: object points between the finger pads.
    """
    n_views = len(frames)
    n_cand = n_views * n_angles
    shape = (n_views, n_angles, len(depths))
    solids = _merged(geometry.solids)
    keep_views = np.flatnonzero(valid.any(axis=1))
    if not len(keep_views):
        return np.zeros(shape, bool), np.zeros(shape, np.int64)
    half_widths = np.where(valid, widths, 0.0).max(axis=1)[keep_views] / 2.0
    x_lo, x_hi, y_max, z_max = _reach([*solids, geometry.inner], half_widths)
    points = np.asarray(points, np.float32)
    axes = np.asarray(frames[keep_views], np.float32)
    x = points @ axes[:, :, 0].T  # (N, V') contiguous
    y0 = points @ axes[:, :, 1].T
    z0 = points @ axes[:, :, 2].T
    r2 = y0 * y0 + z0 * z0
    near = ((x >= x_lo + depths[0]) & (x <= x_hi + depths[-1])
            & (r2 <= (y_max**2 + z_max**2).astype(np.float32)[None, :]))
    index = np.flatnonzero(near)
    column = (index % len(keep_views)).astype(np.int32)
    x, y0, z0, r2 = (a.ravel()[index] for a in (x, y0, z0, r2))
    r = np.sqrt(r2)
    phi = np.arctan2(z0, y0)
    step = np.float32(np.pi / n_angles)
    half = np.arcsin(np.minimum(np.float32(z_max) / np.maximum(r, np.float32(1e-9)), 1))
    k_lo = np.ceil((phi - half) / step).astype(np.int32)
    count = np.clip(np.floor((phi + half) / step).astype(np.int32) - k_lo + 1, 0, n_angles)
    pair, k = _valid_angles(valid[keep_views], column, k_lo, count)
    cand = keep_views[column[pair]] * n_angles + k
    psi = phi[pair] - k.astype(np.float32) * step
    y = r[pair] * np.cos(psi)
    z = r[pair] * np.sin(psi)
    x = x[pair]
    half_width = (widths.ravel()[cand] / 2.0).astype(np.float32)
    depths = np.asarray(depths, np.float32)
    slabs: dict[tuple[float, float], np.ndarray] = {}

    def counts(box: Box) -> np.ndarray:
        if box.z not in slabs:
            slabs[box.z] = (z >= box.z[0]) & (z <= box.z[1])
        inside = (slabs[box.z] & (y >= box.alpha[0] * half_width + np.float32(box.y[0]))
                  & (y <= box.alpha[1] * half_width + np.float32(box.y[1])))
        return _depth_counts(cand[inside], x[inside], box, depths, n_cand)

    solid = sum(counts(box) for box in solids)
    inner = counts(geometry.inner)
    return (solid > 0).reshape(shape), inner.reshape(shape)


def _bvh(mesh: trimesh.Trimesh):
    import fcl

    model = fcl.BVHModel()
    model.beginModel(len(mesh.vertices), len(mesh.faces))
    model.addSubModel(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))
    model.endModel()
    return model


class SceneCollider:
    """Collision of gripper poses with obstacle meshes (python-fcl) and a support plane.

    Parameters
    ----------
    geometry
        The gripper.
    obstacles
        ``(mesh, T)`` pairs: metric mesh in its own frame and its 4x4 pose in the scene frame.
    plane
        ``(normal (3,), offset)`` of the support plane ``normal . X + offset = 0`` with the
        normal pointing to the free side, or ``None``.

    Attributes
    ----------
    checks
        Narrow-phase FCL checks made so far (gripper pose x obstacle).
    """

    def __init__(self, geometry: GripperGeometry,
                 obstacles: list[tuple[trimesh.Trimesh, np.ndarray]],
                 plane: tuple[np.ndarray, float] | None = None):
        import fcl

        self._fcl = fcl
        self.geometry = geometry
        self.plane = None if plane is None else (np.asarray(plane[0], float), float(plane[1]))
        self.objects = []
        centres, radii = [], []
        for mesh, pose in obstacles:
            pose = np.asarray(pose, np.float64)
            self.objects.append(fcl.CollisionObject(
                _bvh(mesh), fcl.Transform(pose[:3, :3], pose[:3, 3])))
            centre, radius = bounding_sphere(np.asarray(mesh.vertices))
            centres.append(pose[:3, :3] @ centre + pose[:3, 3])
            radii.append(radius)
        self.centres = np.reshape(centres, (-1, 3))
        self.radii = np.asarray(radii, float)
        self.sphere_centre, self.sphere_radius = geometry.bounding_sphere()
        self._grippers: dict[int, object] = {}
        self._request = fcl.CollisionRequest()
        self.checks = 0

    def _gripper(self, width: float):
        key = int(np.ceil(width / WIDTH_STEP - 1e-6))
        if key not in self._grippers:
            mesh = self.geometry.surface(min(key * WIDTH_STEP, self.geometry.max_width + 1e-3))
            self._grippers[key] = self._fcl.CollisionObject(_bvh(mesh), self._fcl.Transform())
        return self._grippers[key]

    def plane_collisions(self, rotations: np.ndarray, origins: np.ndarray,
                         widths: np.ndarray) -> np.ndarray:
        """(C,) bool: part of the gripper lies below the plane (exact for the hull)."""
        if self.plane is None:
            return np.zeros(len(origins), bool)
        normal, offset = self.plane
        local = np.einsum("cij,i->cj", rotations, normal)  # the normal in each grasp frame
        heights = (local @ self.geometry.hull_vertices.T
                   + (local[:, 1] * widths / 2.0)[:, None] * self.geometry.hull_alpha[None, :])
        return heights.min(axis=1) + origins @ normal + offset < 0.0

    def candidate_pairs(self, rotations: np.ndarray, origins: np.ndarray) -> np.ndarray:
        """Broad phase: (P, 2) int64 (pose, obstacle) whose bounding spheres overlap."""
        if not len(self.objects):
            return np.zeros((0, 2), np.int64)
        centres = origins + rotations @ self.sphere_centre
        gap = np.linalg.norm(centres[:, None, :] - self.centres[None], axis=2)
        return np.argwhere(gap < self.sphere_radius + self.radii[None, :])

    def collide(self, rotations: np.ndarray, origins: np.ndarray,
                widths: np.ndarray) -> np.ndarray:
        """Collision of C gripper poses.

        Parameters
        ----------
        rotations
            (C, 3, 3) grasp rotations (scene frame).
        origins
            (C, 3) positions of the fingertip centre, x = 0 of the gripper frame (m).
        widths
            (C,) openings (m).

        Returns
        -------
        (C,) bool.
        """
        hit = self.plane_collisions(rotations, origins, widths)
        fcl = self._fcl
        for pose, obstacle in self.candidate_pairs(rotations, origins):
            if hit[pose]:
                continue
            gripper = self._gripper(float(widths[pose]))
            gripper.setTransform(fcl.Transform(rotations[pose], origins[pose]))
            self.checks += 1
            if fcl.collide(gripper, self.objects[obstacle], self._request,
                           fcl.CollisionResult()):
                hit[pose] = True
        return hit
