"""Finger contacts along closing lines, by batched ray casting (embree when installed).

A closing line is a centre c and a unit closing direction y. The jaws close from the ends of
the opening, c +- (W/2) y, towards c and no further (dex-net's line of action); each touches
the first surface it meets. A contact counts when the ray meets a face from its outer side (a
face met from the inside means the jaw started inside the object).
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
        (M,) bool: both jaws touch the object from outside, each on its half of the line.
    u_pos, u_neg
        (M,) float64 positions (m) along y, relative to the centre, of the contacts of the jaw
        coming from +y (u_pos >= 0) and of the jaw coming from -y (u_neg <= 0); 0 where invalid.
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
    """Contacts of the two jaws on M closing lines, as dex-net's line of action.

    Each jaw starts at ``c +- (W/2) y`` and travels towards the centre c only, half the opening
    (dex-net's ``ParallelJawPtGrasp3D.create_line_of_action``, which GraspNet's labelling and
    evaluation use); its contact is its first surface crossing. A line is valid when both jaws
    cross the surface on their half-lines, each from outside: an object that does not straddle
    the centre leaves one jaw without contact, and a crossing from inside means the jaw started
    inside the object. The - jaw is cast only where the + jaw found a contact.

    Parameters
    ----------
    rays
        The object surface (metric).
    centres, directions
        (M, 3) line centres (m) and unit closing directions.
    opening
        The opening W (m) the jaws start from.
    """
    half = opening / 2.0
    m = len(centres)
    u_pos, u_neg = np.zeros(m), np.zeros(m)
    cos_pos, cos_neg = np.full(m, -1.0), np.full(m, -1.0)
    valid = np.zeros(m, bool)
    jaws = ((centres + half * directions, -directions),  # the + jaw, moving along -y
            (centres - half * directions, directions))   # the - jaw, moving along +y
    todo = np.arange(m)
    for side, (origins, travel) in enumerate(jaws):
        distance, faces = rays.first_hits(origins[todo], travel[todo])
        hit = np.isfinite(distance) & (distance <= half)
        normals = rays.normals[np.maximum(faces, 0)]
        entered = hit & (np.sum(normals * travel[todo], axis=1) < 0)  # met from outside
        todo, distance, normals = todo[entered], distance[entered], normals[entered]
        if side == 0:
            u_pos[todo] = half - distance
            # the line between the contacts runs along -y from the + contact
            cos_pos[todo] = np.sum(normals * directions[todo], axis=1)
        else:
            u_neg[todo] = distance - half
            cos_neg[todo] = -np.sum(normals * directions[todo], axis=1)
            valid[todo] = True
    u_pos[~valid], cos_pos[~valid] = 0.0, -1.0
    return Contacts(valid, u_pos, u_neg, cos_pos, cos_neg)


def grasp_widths(contacts: Contacts, margin: float, max_width: float) -> np.ndarray:
    """Openings of valid contact lines: (M,) float64 metres, clipped to ``max_width``.

    GraspNet's evaluation re-closes a grasp from +-width/2 about the line centre, so the width
    must clear the farther contact: ``2 * max(u_pos, -u_neg) + 2 * margin`` (the contact
    separation plus the margins when the contacts are centred). Clipped to the largest opening,
    the jaws start where the contact search started, so they meet the same contacts.
    """
    reach = np.maximum(contacts.u_pos, -contacts.u_neg)
    return np.minimum(2.0 * reach + 2.0 * margin, max_width)
