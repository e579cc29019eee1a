"""Object labels computed: one object's grasp points, contacts, force-closure mu and
self-collision flags on GraspNet's grid, as arrays (no files, no work units).

Per instance, at metric size (NOCS mesh times ``metric_diagonal``): grasp points (surface
samples thinned to one per voxel), candidates on GraspNet's grid, contacts on each candidate's
closing line (one ray per jaw), the closed-form force-closure label, and the self-collision
flags of the gripper's boxes against the object's surface points.

The closing line of a candidate is the line through ``p + depth * approach`` along its closing
direction (GraspNet's labelling and evaluation close the jaws there, dex-net's line of
action), so contacts, width and mu are computed for every depth.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from threadpoolctl import threadpool_limits

from kgdata.config import GraspObjectsConfig
from kgdata.errors import InputError
from kgdata.grasp.candidates import fibonacci_views, inplane_angles, turned_frames, view_frames
from kgdata.grasp.collision import SceneCollider, box_point_counts, merged_boxes
from kgdata.grasp.contacts import SurfaceRays, closing_contacts, grasp_widths
from kgdata.grasp.force_closure import friction_label
from kgdata.grasp.gripper import (
    GripperGeometry,
)
from kgdata.mesh.sample import sample_surface

OVERSAMPLING = 4
MAX_SAMPLES = 400_000


@dataclass
class ObjectGeometry:
    """An instance prepared for labelling (metric, NOCS axes).

    Attributes
    ----------
    mesh
        The metric mesh; ``rays`` casts on it.
    grasp_points
        (Np, 3) float64 grasp points (m).
    surface_points
        (N, 3) float64 points tested against the gripper's solid boxes (m), one per
        ``collision_spacing`` voxel.
    inner_points
        (N', 3) float64 points counted between the fingers, one per ``empty_voxel`` voxel of
        the gripper (GraspNet's evaluation: 8 mm).
    warnings
        E.g. a mesh that is not watertight.
    """

    key: str
    mesh: trimesh.Trimesh
    rays: SurfaceRays
    grasp_points: np.ndarray
    surface_points: np.ndarray
    inner_points: np.ndarray
    metric_diagonal: float
    warnings: list[str]
    colliders: dict = field(default_factory=dict)


def voxel_thin(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (sorted) of the first point in each occupied voxel of (N, 3) points."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def prepare_object(mesh: trimesh.Trimesh, config: GraspObjectsConfig, rng: np.random.Generator,
                   key: str = "object", metric_diagonal: float | None = None,
                   empty_voxel: float = 0.008) -> ObjectGeometry:
    """Sample grasp, collision and empty-test points of a metric mesh (deterministic for a
    given rng)."""
    warnings = []
    if not mesh.is_watertight:
        warnings.append("mesh is not watertight: contacts and collisions near holes may be "
                        "wrong")
    area = float(mesh.area)
    if not np.isfinite(area) or area <= 0:
        raise InputError(key, "the mesh has no surface area: no grasp points")
    count = int(min(MAX_SAMPLES, max(1000, OVERSAMPLING * area / config.collision_spacing**2)))
    samples, _ = sample_surface(mesh, count, rng)
    surface = samples[voxel_thin(samples, config.collision_spacing)]
    grasp = samples[voxel_thin(samples, config.voxel_size)]
    if not len(grasp):
        raise InputError(key, "no grasp points could be sampled")
    diagonal = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0))) if metric_diagonal is None \
        else metric_diagonal
    inner = samples[voxel_thin(samples, empty_voxel)]
    return ObjectGeometry(key, mesh, SurfaceRays(mesh), grasp, surface, inner, diagonal,
                          warnings)


def friction_labels(rays: SurfaceRays, points: np.ndarray, rotations: np.ndarray,
                    depths: np.ndarray, opening: float,
                    margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Force-closure mu and width of every candidate of grasp points.

    Parameters
    ----------
    rays
        The metric object surface.
    points
        (n, 3) grasp points (m).
    rotations
        (V, A, 3, 3) grasp rotations (columns x approach, y closing, z height).
    depths
        (D,) depths (m): the jaws close on the line through ``p + depth * x``.
    opening, margin
        The gripper's largest opening and the clearance per side (m).

    Returns
    -------
    mu
        (n, V, A, D) float64: the smallest friction level of a force closure, -1 without one.
    widths
        (n, V, A, D) float64 openings (m); ``opening`` where there are no contacts.
    """
    n_v, n_a = rotations.shape[:2]
    grid = (len(points), n_v, n_a, len(depths))
    centres = (points[:, None, None, None, :]
               + depths[None, None, None, :, None] * rotations[None, :, :, None, :, 0])
    centres = np.broadcast_to(centres, (*grid, 3)).reshape(-1, 3)
    directions = np.broadcast_to(rotations[None, :, :, None, :, 1], (*grid, 3)).reshape(-1, 3)
    contacts = closing_contacts(rays, centres, directions, opening)
    widths = np.where(contacts.valid, grasp_widths(contacts, margin, opening), opening)
    mu = np.where(contacts.valid, friction_label(contacts.cos_pos, contacts.cos_neg), -1.0)
    return mu.reshape(grid), widths.reshape(grid)


def label_points(obj: ObjectGeometry, points: np.ndarray, config: GraspObjectsConfig,
                 geometry: GripperGeometry) -> dict[str, np.ndarray]:
    """Labels of grasp points on the config's grid (:func:`label_candidates` of its views,
    angles and depths); shapes as in :mod:`kgdata.io.grasps`."""
    frames = view_frames(fibonacci_views(config.views))
    return label_candidates(obj, points, frames, config.angles,
                            np.asarray(config.depths, np.float64), config.width_margin, geometry,
                            config.collision_clearance)


def label_candidates(obj: ObjectGeometry, points: np.ndarray, frames: np.ndarray, n_angles: int,
                     depths: np.ndarray, width_margin: float, geometry: GripperGeometry,
                     clearance: float = 0.001) -> dict[str, np.ndarray]:
    """Labels of candidates, with GraspNet-1Billion's semantics.

    For every candidate (point, view, angle, depth) the jaws close on the line through
    ``p + (depth - closing_offset) * approach`` (GraspNet: through the fingertips)
    (:func:`~kgdata.grasp.contacts.closing_contacts`); mu is the closed-form force-closure level
    of those two contacts, so it is computed per depth; the width clears the farther contact
    (:func:`~kgdata.grasp.contacts.grasp_widths`). A candidate is flagged in ``collision`` when
    it has no force closure, when the gripper at its width and depth holds an object point in a
    solid part (box grippers) or meets the object's mesh (mesh grippers), or when fewer than
    ``empty_points`` object samples lie between the fingers (GraspNet's empty grasp).

    Parameters
    ----------
    points
        (n, 3) grasp points (m), on ``obj``'s surface.
    frames, n_angles
        (V, 3, 3) grasp frames at angle 0 and the number of in-plane angles k*pi/n_angles.
    depths
        (D,) ascending depths (m).
    clearance
        Box grippers: the solid boxes are grown by this (m), so that no object surface
        between the ``collision_spacing`` samples slips into a finger or the palm.

    Returns
    -------
    ``offsets`` (n, V, A, D, 3) float32, ``collision`` (n, V, A, D) bool, ``scores`` (n, V, A,
    D) float32.
    """
    angles = inplane_angles(n_angles)
    rotations = turned_frames(frames, angles)  # (V, A, 3, 3)
    mu, widths = friction_labels(obj.rays, points, rotations, depths - geometry.closing_offset,
                                 geometry.max_width, width_margin)
    graspable = mu > 0
    collision = ~graspable
    solids = [box.grown(clearance) for box in merged_boxes(geometry.solids)] \
        if geometry.collision == "boxes" else []
    # small matrix products: BLAS threads cost far more than they bring (units run in parallel)
    with threadpool_limits(limits=1, user_api="blas"):
        for i, point in enumerate(points):
            test = graspable[i]
            inner = box_point_counts(obj.inner_points - point, frames, n_angles, depths,
                                     widths[i], test, [geometry.inner],
                                     limit=geometry.empty_points)
            empty = inner < geometry.empty_points
            solid = box_point_counts(obj.surface_points - point, frames, n_angles, depths,
                                     widths[i], test & ~empty, solids, limit=1) > 0
            collision[i] |= empty | solid
    if geometry.collision == "mesh":
        i, v, a, d = np.nonzero(~collision)
        key = (geometry.name, geometry.max_width, len(geometry.vertices))
        if key not in obj.colliders:  # the object's BVH and the gripper's, once per process
            obj.colliders[key] = SceneCollider(geometry, [(obj.mesh, np.eye(4))])
        collider = obj.colliders[key]
        collision[i, v, a, d] = collider.collide(rotations[v, a], points[i], widths[i, v, a, d],
                                                 depths[d])
    offsets = np.empty((*mu.shape, 3), np.float32)
    offsets[..., 0] = angles[None, None, :, None]
    offsets[..., 1] = depths
    offsets[..., 2] = widths
    return {"offsets": offsets, "collision": collision, "scores": mu.astype(np.float32)}


# --- work units ---------------------------------------------------------------------------------
