"""Gripper collisions: with the grasped object (point-in-box tests) and with a scene (FCL).

Object stage: a box gripper's solid boxes (fingers, palm, approach corridor) must hold none of
the object's surface points, and the space between the fingers at least ``empty_points`` of its
``empty_voxel`` samples; a mesh gripper's surface is tested against the object's mesh with FCL
(:class:`SceneCollider` with the object as the only obstacle). All candidates of one grasp
point are tested in one compiled pass per view: a point is turned to the view's angles only
when it lies in the gripper's reach along and around the approach, and only to the angles that
still have candidates to count; callers that compare a count with a threshold pass it as a
limit, so a candidate stops being counted once it holds that many points (one point in a solid
box decides a collision).

Scene stage: :class:`SceneCollider` builds the FCL objects of the obstacles once per frame and
one gripper BVH per opening (rounded up to 1 mm, so conservative by at most 0.5 mm a side) and
depth once per process; each check only sets a transform. Spheres around the gripper and the
obstacles skip far pairs (broad phase); the support plane is an exact half-space test on the
gripper's hull vertices, vectorised.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numba
import numpy as np
import trimesh

from kgdata.compiled import listen
from kgdata.geometry import bvh_model
from kgdata.grasp.gripper import Box, GripperGeometry, bounding_sphere
from kgdata.grasp.scene_collision import HIT, UNKNOWN, scene_status
from kgdata.mesh.triangle_grid import triangle_grid

listen()  # count this process's compilations of the kernels below

#: Opening step of the cached gripper BVHs in the scene stage (m).
WIDTH_STEP = 0.001
#: Cell size (m) of the obstacles' triangle grids a collider builds itself.
GRID_SPACING = 0.005
#: Per process: the gripper's FCL objects per (opening, depth) step, per geometry.
_GRIPPER_BVHS: dict = {}


def _x_range(box: Box, depth: float) -> tuple[float, float]:
    return box.x[0] + box.beta[0] * depth, box.x[1] + box.beta[1] * depth


def _reach(boxes: list[Box], half_widths: np.ndarray,
           depths: np.ndarray) -> tuple[float, float, np.ndarray, float]:
    """x range (lo, hi) over the depths, largest |y| per half opening (V,) and largest |z|.

    Extents are affine in the half opening h and the depth, so over h in [0, h_max] and the
    depths they peak at the ends.
    """
    x_lo = min(_x_range(b, d)[0] for b in boxes for d in (depths[0], depths[-1]))
    x_hi = max(_x_range(b, d)[1] for b in boxes for d in (depths[0], depths[-1]))
    y = np.zeros(len(half_widths))
    for box in boxes:
        for a, v in zip(box.alpha, box.y, strict=True):
            y = np.maximum(y, np.maximum(abs(v), np.abs(a * half_widths + v)))
    z = max(abs(v) for b in boxes for v in b.z)
    return x_lo, x_hi, y, z


def merged_boxes(boxes: tuple[Box, ...]) -> list[Box]:
    """Boxes with equal y, z and depth factors whose x ranges touch, merged (palm + corridor)."""
    merged: list[Box] = []
    for box in sorted(boxes, key=lambda b: (b.y, b.alpha, b.z, b.beta, b.x)):
        last = merged[-1] if merged else None
        if last and (last.y, last.alpha, last.z, last.beta) == (box.y, box.alpha, box.z,
                                                                 box.beta) \
                and box.x[0] <= last.x[1]:
            merged[-1] = Box(f"{last.name} + {box.name}", (last.x[0], max(last.x[1], box.x[1])),
                             box.y, box.alpha, box.z, box.beta)
        else:
            merged.append(box)
    return merged


def box_point_counts(points: np.ndarray, frames: np.ndarray, n_angles: int,
                     depths: np.ndarray, widths: np.ndarray, valid: np.ndarray,
                     boxes: list[Box], limit: int | None = None) -> np.ndarray:
    """How many object points lie in gripper boxes, for every candidate of one grasp point.

    Parameters
    ----------
    points
        (N, 3) object points (m) relative to the grasp point.
    frames
        (V, 3, 3) grasp rotations at angle 0 (:func:`kgdata.grasp.candidates.view_frames`);
        angle k turns them by k*pi/n_angles about x.
    depths
        (D,) ascending depths (m).
    widths
        (V, A, D) openings (m).
    valid
        (V, A, D) bool: candidates to test (the others count 0).
    boxes
        The boxes (a point in two boxes counts twice).
    limit
        Stop counting a candidate at this many points (its count is ``limit``): callers that
        compare the count with a threshold need no more, and a candidate's points stop being
        tested once all its depths reach it.

    Returns
    -------
    (V, A, D) int64, ``min(count, limit)``.
    """
    n_views = len(frames)
    n_depths = len(depths)
    shape = (n_views, n_angles, n_depths)
    any_depth = valid.any(axis=2)
    keep_views = np.flatnonzero(any_depth.any(axis=1))
    counts = np.zeros((n_views * n_angles, n_depths), np.int64)
    if not len(keep_views) or not boxes or not len(points) or limit == 0:
        return counts.reshape(shape)
    half_widths = np.where(valid, widths, 0.0).max(axis=(1, 2))[keep_views] / 2.0
    x_lo, x_hi, y_max, z_max = _reach(boxes, half_widths, depths)
    x_range = np.asarray([[_x_range(box, depth) for box in boxes]
                          for depth in np.asarray(depths, np.float64)], np.float32)  # (D, B, 2)
    box_yz = np.asarray([(*box.alpha, *box.y, *box.z) for box in boxes], np.float32)  # (B, 6)
    turns = np.arange(n_angles) * np.pi / n_angles
    valid = np.ascontiguousarray(valid.reshape(-1, n_depths))
    _count_in_boxes(np.asarray(points, np.float32), np.asarray(frames, np.float32),
                    keep_views.astype(np.int64), np.float32(x_lo), np.float32(x_hi),
                    (y_max**2 + z_max**2).astype(np.float32),
                    np.cos(turns).astype(np.float32), np.sin(turns).astype(np.float32),
                    valid.sum(axis=1), np.ascontiguousarray(widths.reshape(-1, n_depths)),
                    valid, x_range, box_yz, np.iinfo(np.int64).max if limit is None else limit,
                    counts)
    return counts.reshape(shape)


@numba.njit(cache=True)
def _count_in_boxes(points, frames, views, x_lo, x_hi, r2_max, cos_turn, sin_turn,
                    open_depths, widths, valid, x_range, box_yz, limit, counts):
    """counts[c, j] += the points inside each box at depth j, where ``valid[c, j]``, up to
    ``limit``; c = view * A + k.

    Points (N, 3) float32 relative to the grasp point, frames (V, 3, 3) float32 at angle 0,
    angle k turning them by k pi / A about x (cosine and sine ``cos_turn[k]``,
    ``sin_turn[k]``). A point out of [x_lo, x_hi] along a view's approach or farther than
    sqrt(r2_max[view]) from it reaches no box; the others are turned to each angle of the view
    that still has candidates to count (``open_depths[c]``, mutated: the valid depths of c
    below ``limit``); a view whose candidates are all full is left. In float32 like the
    points, with the half opening widths[c, j] / 2 and the box bounds rounded to float32 first
    (x_range: (D, B, 2) per depth; box_yz: (B, 6) alpha0, alpha1, y0, y1, z0, z1).
    """
    n_angles = len(cos_turn)
    open_angles = np.empty(n_angles, np.int64)
    for vi in range(len(views)):
        view = views[vi]
        n_open = 0
        for k in range(n_angles):
            if open_depths[view * n_angles + k] > 0:
                open_angles[n_open] = k
                n_open += 1
        axes = frames[view]
        for e in range(points.shape[0]):
            if n_open == 0:
                break
            p0, p1, p2 = points[e, 0], points[e, 1], points[e, 2]
            px = p0 * axes[0, 0] + p1 * axes[1, 0] + p2 * axes[2, 0]
            if not x_lo <= px <= x_hi:
                continue
            y0 = p0 * axes[0, 1] + p1 * axes[1, 1] + p2 * axes[2, 1]
            z0 = p0 * axes[0, 2] + p1 * axes[1, 2] + p2 * axes[2, 2]
            if y0 * y0 + z0 * z0 > r2_max[vi]:
                continue
            closed = False
            for i in range(n_open):
                k = open_angles[i]
                c = view * n_angles + k
                if open_depths[c] == 0:
                    continue
                py = y0 * cos_turn[k] + z0 * sin_turn[k]
                pz = z0 * cos_turn[k] - y0 * sin_turn[k]
                for b in range(box_yz.shape[0]):
                    if not box_yz[b, 4] <= pz <= box_yz[b, 5]:  # the slab: the same at every depth
                        continue
                    for j in range(widths.shape[1]):
                        if valid[c, j] and counts[c, j] < limit \
                                and x_range[j, b, 0] <= px <= x_range[j, b, 1]:
                            half_width = np.float32(widths[c, j] / 2.0)
                            if box_yz[b, 0] * half_width + box_yz[b, 2] <= py \
                                    <= box_yz[b, 1] * half_width + box_yz[b, 3]:
                                counts[c, j] += 1
                                if counts[c, j] == limit:
                                    open_depths[c] -= 1
                                    closed |= open_depths[c] == 0
            if closed:  # drop the angles no point can change the counts of any more
                n_left = 0
                for i in range(n_open):
                    if open_depths[view * n_angles + open_angles[i]] > 0:
                        open_angles[n_left] = open_angles[i]
                        n_left += 1
                n_open = n_left


def plane_collisions(geometry: GripperGeometry, plane: tuple[np.ndarray, float] | None,
                     rotations: np.ndarray, origins: np.ndarray, widths: np.ndarray,
                     depths: np.ndarray) -> np.ndarray:
    """Gripper poses reaching below a support plane, exactly for the parts' convex hulls.

    Parameters
    ----------
    plane
        ``(normal (3,), offset)`` with ``normal . X + offset = 0`` and the normal pointing to
        the free side; ``None``: no plane.
    rotations, origins, widths, depths
        (C, 3, 3) grasp rotations, (C, 3) grasp points (m), (C,) openings and depths (m).

    Returns
    -------
    (C,) bool.
    """
    if plane is None:
        return np.zeros(len(origins), bool)
    normal, offset = np.asarray(plane[0], float), float(plane[1])
    local = np.einsum("cij,i->cj", rotations, normal)  # the normal in each grasp frame
    heights = (local @ geometry.hull_vertices.T
               + (local[:, 1] * widths / 2.0)[:, None] * geometry.hull_alpha[None, :]
               + (local[:, 0] * depths)[:, None] * geometry.hull_beta[None, :])
    return heights.min(axis=1) + origins @ normal + offset < 0.0


def _spans(arrays: list[np.ndarray], dtype, width: int | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """Arrays stacked along their first axis (flattened when ``width`` is None, else as rows
    of ``width``) and the (len, 2) int64 [start, stop) rows of each in the result."""
    parts = [np.ascontiguousarray(a, dtype).reshape((-1,) if width is None else (-1, width))
             for a in arrays]
    stop = np.cumsum([len(p) for p in parts], dtype=np.int64)
    spans = np.column_stack([stop - [len(p) for p in parts], stop]).astype(np.int64)
    empty = np.zeros((0,) if width is None else (0, width), dtype)
    return (np.concatenate(parts) if parts else empty), spans.reshape(-1, 2)


@dataclass(frozen=True)
class ObstacleArrays:
    """Obstacles' distance fields and triangle grids as the fast path's kernel reads them
    (:func:`~kgdata.grasp.scene_collision.scene_status`): each array kind concatenated over
    the obstacles, obstacle m's part at rows ``*_span[m]`` ((M, 2) int64 start, stop), the
    per-obstacle rows beside. Plain arrays whatever the obstacles' number, so one compiled
    signature serves every frame; made once per frame (:func:`obstacle_arrays`), and
    :meth:`subset` picks a collider's obstacles without copying the concatenations."""

    field_values: np.ndarray
    field_span: np.ndarray
    field_shape: np.ndarray
    field_origin: np.ndarray
    field_spacing: np.ndarray
    field_slack: np.ndarray
    field_bounds: np.ndarray
    field_scale: np.ndarray
    vertices: np.ndarray
    vertex_span: np.ndarray
    faces: np.ndarray
    triangle_bounds: np.ndarray
    face_span: np.ndarray
    grid_origin: np.ndarray
    grid_spacing: np.ndarray
    grid_shape: np.ndarray
    cells: np.ndarray
    cell_span: np.ndarray
    items: np.ndarray
    item_span: np.ndarray

    def subset(self, rows) -> ObstacleArrays:
        """The obstacles at ``rows`` (indices), in that order."""
        rows = np.asarray(rows, np.int64)
        return dataclasses.replace(self, **{f.name: getattr(self, f.name)[rows]
                                            for f in dataclasses.fields(self)
                                            if f.name not in _SHARED})

    def kernel_args(self) -> tuple:
        """The arrays in ``scene_status``'s order."""
        return tuple(getattr(self, f.name) for f in dataclasses.fields(self))


#: The concatenations themselves (shared by every subset).
_SHARED = ("field_values", "vertices", "faces", "triangle_bounds", "cells", "items")


_NO_FIELDS: tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray] = (
    (), np.zeros(0, np.float32), np.zeros((0, 2), np.int64))
#: The last :func:`obstacle_arrays` call's field values, and their concatenation.
_LAST_FIELDS = _NO_FIELDS


def _field_values(values: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``_spans`` of the fields' values, the last call's again when they are the same arrays.

    A scene's frames hold the same objects, whose fields (cached per model, not scaled: a
    field's scale is apart) are ~15 M values a frame of five: copying them cost ~8 % of a
    sparse frame. The arrays are kept with their concatenation, so their identities stay
    theirs; the kernels only read it.
    """
    global _LAST_FIELDS
    last, concatenated, spans = _LAST_FIELDS
    if len(last) != len(values) or any(a is not b for a, b in zip(last, values, strict=True)):
        del last, concatenated  # the old concatenation goes before the new one is made
        _LAST_FIELDS = _NO_FIELDS
        concatenated, spans = _spans(values, np.float32)
        _LAST_FIELDS = (tuple(values), concatenated, spans)
    return concatenated, spans


def obstacle_arrays(distance_fields: list, grids: list) -> ObstacleArrays:
    """The :class:`ObstacleArrays` of one :class:`~kgdata.mesh.distance_field.DistanceField`
    and one :class:`~kgdata.mesh.triangle_grid.TriangleGrid` per obstacle."""
    values, field_span = _field_values([f.values for f in distance_fields])
    vertices, vertex_span = _spans([g.vertices for g in grids], np.float64, 3)
    faces, face_span = _spans([g.faces for g in grids], np.int32, 3)
    bounds, _ = _spans([g.bounds for g in grids], np.float64, 6)
    cells, cell_span = _spans([g.start for g in grids], np.int64)
    items, item_span = _spans([g.items for g in grids], np.int32)
    return ObstacleArrays(
        values, field_span,
        np.asarray([f.values.shape for f in distance_fields], np.int64).reshape(-1, 3),
        np.asarray([f.origin for f in distance_fields], np.float64).reshape(-1, 3),
        np.asarray([f.spacing for f in distance_fields], np.float64),
        np.asarray([(f.slack_low, f.slack_high) for f in distance_fields],
                   np.float64).reshape(-1, 2),
        np.asarray([f.surface_bounds for f in distance_fields], np.float64).reshape(-1, 2, 3),
        np.asarray([f.value_scale for f in distance_fields], np.float64),
        vertices, vertex_span, faces, bounds, face_span,
        np.asarray([g.origin for g in grids], np.float64).reshape(-1, 3),
        np.asarray([g.spacing for g in grids], np.float64),
        np.asarray([g.shape for g in grids], np.int64).reshape(-1, 3),
        cells, cell_span, items, item_span)


def _kernel_inputs(geometry: GripperGeometry, plane, poses: np.ndarray, centres: np.ndarray,
                   radii: np.ndarray, arrays: ObstacleArrays) -> tuple:
    """The arrays :func:`~kgdata.grasp.scene_collision.scene_status` takes after the poses."""
    boxes = np.asarray([(*b.x, *b.beta, *b.y, *b.alpha, *b.z) for b in geometry.solids],
                       np.float64).reshape(-1, 10)
    hull = np.column_stack([geometry.hull_vertices, geometry.hull_alpha, geometry.hull_beta])
    plane_row = np.zeros(4) if plane is None else np.append(plane[0], plane[1])
    spheres = np.column_stack([centres, radii]).reshape(-1, 4)
    return (boxes, np.ascontiguousarray(hull, np.float64), plane_row, poses, spheres,
            *arrays.kernel_args())


@numba.njit(cache=True)
def _rounded_steps(widths, depths):
    """(C,) int64 opening steps ``ceil(w / WIDTH_STEP − 1e−6)`` and depth steps
    ``rint(d · 10^4)`` of (C,) float64 openings and depths (m), in one pass (numpy's
    temporaries cost ~2 ms an instance a frame)."""
    width_steps = np.empty(len(widths), np.int64)
    depth_steps = np.empty(len(depths), np.int64)
    for c in range(len(widths)):
        width_steps[c] = np.int64(np.ceil(widths[c] / WIDTH_STEP - 1e-6))
        depth_steps[c] = np.int64(np.rint(depths[c] * 1e4))
    return width_steps, depth_steps


@numba.njit(cache=True)
def _sizes_of_steps(width_steps, depth_steps, widest):
    """(C,) float64 openings ``min(steps · WIDTH_STEP, widest)`` and depths ``steps · 10^−4``
    (m) of (C,) int64 steps."""
    widths = np.empty(len(width_steps), np.float64)
    depths = np.empty(len(depth_steps), np.float64)
    for c in range(len(width_steps)):
        widths[c] = min(width_steps[c] * WIDTH_STEP, widest)
        depths[c] = depth_steps[c] * 1e-4
    return widths, depths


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
    fields
        One :class:`~kgdata.mesh.distance_field.DistanceField` per obstacle (its frame), or
        their :class:`ObstacleArrays` with the grids (a frame's, made once, then
        :meth:`~ObstacleArrays.subset`): the fast path (:mod:`kgdata.grasp.scene_collision`);
        ``None``: FCL for every pair.
    grids
        One :class:`~kgdata.mesh.triangle_grid.TriangleGrid` per obstacle for the fast path's
        exact tests; ``None``: built here from the meshes (unused with :class:`ObstacleArrays`).
    levels
        Halvings of the gripper's boxes before the exact test (fast path).
    bvhs
        ``id(mesh) -> (BVH, mesh)`` shared by the colliders of a frame, so each obstacle's FCL
        model is built once.

    Attributes
    ----------
    checks
        Narrow-phase FCL checks made so far (gripper pose x obstacle).
    certified
        Poses the fast path decided without FCL so far.
    """

    def __init__(self, geometry: GripperGeometry,
                 obstacles: list[tuple[trimesh.Trimesh, np.ndarray]],
                 plane: tuple[np.ndarray, float] | None = None,
                 fields: list | ObstacleArrays | None = None, grids: list | None = None,
                 levels: int = 8, bvhs: dict | None = None):
        import fcl

        bvhs = {} if bvhs is None else bvhs
        self._fcl = fcl
        self.geometry = geometry
        self.fields = fields
        self.levels = levels
        self.poses = np.reshape([np.asarray(pose, np.float64) for _, pose in obstacles],
                                (-1, 4, 4))
        self.plane = None if plane is None else (np.asarray(plane[0], float), float(plane[1]))
        self._meshes = [mesh for mesh, _ in obstacles]
        self._bvhs = bvhs
        self._objects: dict[int, object] = {}
        centres, radii = [], []
        for mesh, pose in obstacles:
            pose = np.asarray(pose, np.float64)
            centre, radius = bounding_sphere(np.asarray(mesh.vertices))
            centres.append(pose[:3, :3] @ centre + pose[:3, 3])
            radii.append(radius)
        self.centres = np.reshape(centres, (-1, 3))
        self.radii = np.asarray(radii, float)
        if fields is not None:
            if not isinstance(fields, ObstacleArrays):
                if grids is None:
                    grids = [triangle_grid(mesh.vertices, mesh.faces, GRID_SPACING)
                             for mesh, _ in obstacles]
                fields = obstacle_arrays(fields, grids)
            self._kernel_inputs = _kernel_inputs(geometry, self.plane, self.poses,
                                                 self.centres, self.radii, fields)
        # keyed by identity (geometries are cached per config), the geometry kept alive
        self._grippers = _GRIPPER_BVHS.setdefault(id(geometry), (geometry, {}))[1]
        self._request = fcl.CollisionRequest()
        self.checks = 0
        self.certified = 0

    def rounded(self, widths: np.ndarray, depths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Openings rounded up to ``WIDTH_STEP`` (conservative; at most ``max_width`` + 1 mm)
        and depths to 0.1 mm, as integer steps (C,), (C,): the tested gripper is exactly the
        one at these steps."""
        return _rounded_steps(np.ascontiguousarray(widths, np.float64),
                              np.ascontiguousarray(depths, np.float64))

    def _step_sizes(self, width_steps: np.ndarray,
                    depth_steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The opening and depth (m) of (C,) int64 steps: (C,), (C,) float64."""
        return _sizes_of_steps(np.ascontiguousarray(width_steps, np.int64),
                               np.ascontiguousarray(depth_steps, np.int64),
                               self.geometry.max_width + 1e-3)

    def _gripper(self, width_step: int, depth_step: int):
        """The gripper's FCL object at an opening and depth in steps, built once per process."""
        key = (int(width_step), int(depth_step))
        if key not in self._grippers:
            width, depth = self._step_sizes(np.asarray(key[:1]), np.asarray(key[1:]))
            mesh = self.geometry.surface(float(width[0]), float(depth[0]))
            self._grippers[key] = self._fcl.CollisionObject(bvh_model(mesh.vertices, mesh.faces),
                                                             self._fcl.Transform())
        return self._grippers[key]

    def _object(self, index: int):
        """Obstacle ``index`` as an FCL object at its pose, made when FCL first needs it (the
        fast path mostly never does); its BVH shared through ``bvhs``."""
        if index not in self._objects:
            mesh, pose = self._meshes[index], self.poses[index]
            if id(mesh) not in self._bvhs:  # the mesh kept beside its BVH: its id stays unique
                self._bvhs[id(mesh)] = (bvh_model(mesh.vertices, mesh.faces), mesh)
            self._objects[index] = self._fcl.CollisionObject(
                self._bvhs[id(mesh)][0], self._fcl.Transform(pose[:3, :3], pose[:3, 3]))
        return self._objects[index]

    def plane_collisions(self, rotations: np.ndarray, origins: np.ndarray, widths: np.ndarray,
                         depths: np.ndarray) -> np.ndarray:
        """(C,) bool: part of the gripper lies below the plane (exact for the hull)."""
        return plane_collisions(self.geometry, self.plane, rotations, origins, widths, depths)

    def candidate_pairs(self, rotations: np.ndarray, origins: np.ndarray,
                        max_depth: float) -> np.ndarray:
        """Broad phase: (P, 2) int64 (pose, obstacle) whose bounding spheres overlap."""
        if not len(self._meshes) or not len(origins):
            return np.zeros((0, 2), np.int64)
        sphere_centre, sphere_radius = self.geometry.bounding_sphere(max_depth)
        centres = origins + rotations @ sphere_centre
        gap = np.linalg.norm(centres[:, None, :] - self.centres[None], axis=2)
        return np.argwhere(gap < sphere_radius + self.radii[None, :])

    def collide(self, rotations: np.ndarray, origins: np.ndarray, widths: np.ndarray,
                depths: np.ndarray, rotation_index: np.ndarray | None = None,
                origin_index: np.ndarray | None = None) -> np.ndarray:
        """Collision of C gripper poses.

        Parameters
        ----------
        rotations
            (C, 3, 3) grasp rotations (scene frame), or an (R, 3, 3) table of them that
            ``rotation_index`` (C,) indexes.
        origins
            (C, 3) grasp points, the origin of the grasp frame (m), or a (P, 3) table that
            ``origin_index`` (C,) indexes.
        widths, depths
            (C,) openings and depths (m).

        Returns
        -------
        (C,) bool.
        """
        depths = np.asarray(depths, np.float64)
        rotations = np.ascontiguousarray(rotations, np.float64)
        origins = np.ascontiguousarray(origins, np.float64)
        if self.fields is None:  # the reference path works on gathered poses
            rotations = rotations if rotation_index is None else rotations[rotation_index]
            origins = origins if origin_index is None else origins[origin_index]
            rotation_index = origin_index = None
        width_steps, depth_steps = self.rounded(widths, depths)
        if self.fields is not None:
            every = np.arange(len(depths), dtype=np.int32)
            rotation_index = every if rotation_index is None else rotation_index
            origin_index = every if origin_index is None else origin_index
            status, pair = scene_status(
                rotations, np.asarray(rotation_index, np.int32), origins,
                np.asarray(origin_index, np.int32),
                *self._step_sizes(width_steps, depth_steps), *self._kernel_inputs, self.levels,
                self.geometry.collision == "boxes")
            hit = status == HIT
            self.certified += int(np.count_nonzero(status != UNKNOWN))
            open_poses = np.flatnonzero(status == UNKNOWN)  # few: most are decided
            pairs = np.argwhere(pair[open_poses] == UNKNOWN)
            pairs[:, 0] = open_poses[pairs[:, 0]]
        else:
            hit = self.plane_collisions(rotations, origins,
                                        *self._step_sizes(width_steps, depth_steps))
            near = np.flatnonzero(~hit)
            max_depth = float(depths.max()) if len(depths) else 0.0
            pairs = self.candidate_pairs(rotations[near], origins[near], max_depth)
            pairs[:, 0] = near[pairs[:, 0]]
        fcl = self._fcl
        for pose, obstacle in pairs:
            if hit[pose]:
                continue
            gripper = self._gripper(width_steps[pose], depth_steps[pose])
            rotation = rotations[pose if rotation_index is None else rotation_index[pose]]
            origin = origins[pose if origin_index is None else origin_index[pose]]
            gripper.setTransform(fcl.Transform(rotation, origin))
            self.checks += 1
            if fcl.collide(gripper, self._object(obstacle), self._request,
                           fcl.CollisionResult()):
                hit[pose] = True
        return hit
