"""Finger contacts along closing lines, by batched ray casting (embree when installed).

A closing line is a centre c and a unit closing direction y. The jaws close from the ends of
the opening, c +- (W/2) y, towards c; each touches the first surface it meets coming from
outside. A contact counts when the ray meets a face from its outer side (a face met from the
inside means the jaw started inside the object: the object is wider than the opening).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass
class Contacts:
    """Contacts of M closing lines.

    Attributes
    ----------
    valid
        (M,) bool: both jaws touch the object from outside within the opening.
    u_pos, u_neg
        (M,) float64 positions (m) along y, relative to the centre, of the contacts of the jaw
        coming from +y and of the jaw coming from -y (u_pos >= u_neg where valid).
    cos_pos, cos_neg
        (M,) float64 cosines between each contact's inward normal and the line towards the
        other contact (the inputs of :func:`kgdata.grasp.force_closure.friction_label`).
    """

    valid: np.ndarray
    u_pos: np.ndarray
    u_neg: np.ndarray
    cos_pos: np.ndarray
    cos_neg: np.ndarray


class SurfaceRays:
    """First-hit ray queries on one mesh (embree through trimesh when available).

    Parameters
    ----------
    mesh
        The surface, in the frame and units of the queries; face winding gives the outside.
    """

    def __init__(self, mesh: trimesh.Trimesh):
        self.mesh = mesh
        self.normals = np.asarray(mesh.face_normals, np.float64)
        self.anchors = np.asarray(mesh.triangles[:, 0], np.float64)
        self.intersector = mesh.ray  # ray_pyembree when embreex is installed
        self.embree = type(self.intersector).__module__.endswith("ray_pyembree")

    def first_hits(self, origins: np.ndarray,
                   directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to and face of the first hit of (M, 3) rays: (M,) float64 (inf: no hit),
        (M,) int64 face index (-1: no hit)."""
        faces = np.asarray(self.intersector.intersects_first(origins, directions), np.int64)
        hit = faces >= 0
        distance = np.full(len(origins), np.inf)
        f = faces[hit]
        denominator = np.sum(directions[hit] * self.normals[f], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.sum((self.anchors[f] - origins[hit]) * self.normals[f], axis=1) / denominator
        distance[hit] = np.where(np.isfinite(t), np.maximum(t, 0.0), np.inf)
        return distance, faces


def closing_contacts(rays: SurfaceRays, centres: np.ndarray, directions: np.ndarray,
                     opening: float) -> Contacts:
    """Contacts of the two jaws on M closing lines.

    Parameters
    ----------
    rays
        The object surface (metric).
    centres, directions
        (M, 3) line centres (m) and unit closing directions.
    opening
        The largest opening W (m): the jaws start at c +- (W/2) y.
    """
    half = opening / 2.0
    origins = np.concatenate([centres + half * directions, centres - half * directions])
    dirs = np.concatenate([-directions, directions])
    distance, faces = rays.first_hits(origins, dirs)
    m = len(centres)
    hit = np.isfinite(distance) & (distance <= opening)
    normals = np.where(hit[:, None], rays.normals[np.maximum(faces, 0)], 0.0)
    facing = np.sum(normals * dirs, axis=1)  # < 0: met from the outside
    entered = hit & (facing < 0)
    u_pos, u_neg = half - distance[:m], distance[m:] - half
    valid = entered[:m] & entered[m:] & (u_pos >= u_neg)
    # the line between the contacts runs along -y from the + contact: inward normal . (-y)
    cos_pos = np.sum(normals[:m] * directions, axis=1)
    cos_neg = -np.sum(normals[m:] * directions, axis=1)
    return Contacts(valid, np.where(valid, u_pos, 0.0), np.where(valid, u_neg, 0.0),
                    np.where(valid, cos_pos, -1.0), np.where(valid, cos_neg, -1.0))
