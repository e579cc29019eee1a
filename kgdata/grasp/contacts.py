"""Finger contacts along closing lines, by batched ray casting (embree when installed).

A closing line is a centre c and a unit closing direction y. The jaws close from the ends of
the opening, c +- (W/2) y, towards c and no further (dex-net's line of action); each touches
the first surface it meets. A contact counts when the ray meets a face from its outer side (a
face met from the inside means the jaw started inside the object).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import trimesh

from kgdata.compiled import listen

listen()  # count this process's compilations of the kernels below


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
    """First-hit ray queries on one mesh: embree (embreex) when installed, else trimesh's.

    The embree scene is built here rather than through ``mesh.ray``: trimesh re-normalises and
    copies every query, which cost more than the ray casting itself; the queries are shifted and
    scaled as trimesh does (vertices to a ~100-unit box, float32), and each ray stops at its
    reach.

    Parameters
    ----------
    mesh
        The surface, in the frame and units of the queries; face winding gives the outside.
    """

    def __init__(self, mesh: trimesh.Trimesh):
        self.mesh = mesh
        self.normals = np.asarray(mesh.face_normals, np.float64)
        self.anchors = np.asarray(mesh.triangles[:, 0], np.float64)
        self._scene = None
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError:
            return
        vertices = np.asarray(mesh.vertices, np.float64)
        self._origin = vertices.min(axis=0)
        self._scale = 100.0 / max(float(np.ptp(vertices, axis=0).max()), 1e-12)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=self._scene,
                     vertices=((vertices - self._origin) * self._scale).astype(np.float32),
                     indices=np.asarray(mesh.faces, np.int32))

    def first_faces(self, origins: np.ndarray, directions: np.ndarray,
                    reach: float) -> np.ndarray:
        """Face of the first hit of (M, 3) rays with unit directions, (M,) int64 (-1: none);
        with embree, hits beyond ``reach`` (m) are not searched (callers check the distance)."""
        if self._scene is None:
            return np.asarray(self.mesh.ray.intersects_first(origins, directions), np.int64)
        scaled = ((origins - self._origin) * self._scale).astype(np.float32)
        # float32 ray lengths: a little beyond the reach, so no hit within it is cut off
        stop = np.full(len(origins), reach * self._scale * (1 + 1e-4) + 1e-4, np.float32)
        return self._scene.run(scaled, np.asarray(directions, np.float32),
                               dists=stop).astype(np.int64)


@numba.njit(cache=True)
def _jaw_contacts(faces, starts, travel, reach, normals, anchors):
    """(M,) distance (m) from each jaw's start (M, 3) along its travel (M, 3) to the first
    face hit (``faces``, -1: none); inf where there is no contact: no face, a face met from
    inside (normal . travel >= 0) or beyond ``reach``. The distance is the exact one to the
    face's plane (float64), not embree's float32 one."""
    m = len(faces)
    distance = np.full(m, np.inf)
    for i in range(m):
        f = faces[i]
        if f < 0:
            continue
        den = 0.0
        num = 0.0
        for a in range(3):
            den += travel[i, a] * normals[f, a]
            num += (anchors[f, a] - starts[i, a]) * normals[f, a]
        if not den < 0.0:
            continue
        t = max(num / den, 0.0)
        if t <= reach:
            distance[i] = t
    return distance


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
    todo = np.arange(m)
    for side in (1.0, -1.0):  # the + jaw, moving along -y, then the - jaw, moving along +y
        closing = directions[todo]
        starts = centres[todo] + (side * half) * closing
        travel = -side * closing
        faces = rays.first_faces(starts, travel, half)
        distance = _jaw_contacts(faces, starts, travel, half, rays.normals, rays.anchors)
        entered = np.flatnonzero(np.isfinite(distance))
        todo, distance, closing = todo[entered], distance[entered], closing[entered]
        # the line between the contacts runs along -y from the + contact, +y from the - one
        cosine = side * np.einsum("ij,ij->i", rays.normals[faces[entered]], closing)
        if side > 0:
            u_pos[todo], cos_pos[todo] = half - distance, cosine
        else:
            u_neg[todo], cos_neg[todo] = distance - half, cosine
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
