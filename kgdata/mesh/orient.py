"""Canonical orientation by matching against category templates.

The search has two steps:

1. Among the 24 axis-aligned rotations, pick the one whose points lie closest (symmetric
   Chamfer distance, both NOCS-normalised) to the nearest of the category's canonical
   templates. The templates are a family of procedural instances spanning the category's
   proportions (flat and tall cans, jars and wine bottles), so the nearest one differs from the
   instance in its details, not in its aspect ratio.
2. For categories that are not symmetric about y (camera, laptop, mug), find the yaw about
   the up axis: the footprint gives the canonical axes up to a quarter turn
   (:func:`footprint_yaws`) and the templates pick among the candidates, so that a mug handle
   at any angle ends up at +x and a box-like camera is not left at 45°. The object's best
   mirror plane competes too, and finally refines the yaw: mugs, laptops and cameras are
   (nearly) symmetric under z -> -z in their canonical frame (:func:`mirror_refined_yaw`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from kgdata.geometry import axis_aligned_rotations, nocs_normalize_points, rotation_about_y

_AXIS_ROTATIONS = axis_aligned_rotations()
#: Source axis (in source coordinates) that each axis-aligned rotation takes to canonical +y.
_SOURCE_UP = np.round(_AXIS_ROTATIONS[:, 1, :]).astype(int)


@dataclass(frozen=True)
class Orientation:
    """Result of an orientation search.

    Attributes
    ----------
    rotation
        (3, 3) float64 rotation from the source axes to the canonical frame.
    score
        Symmetric Chamfer distance of the chosen orientation to the nearest template
        (in units of the normalised shape).
    margin
        Score of the best orientation with a *different* up axis divided by ``score``
        (> 1; close to 1 means the choice was uncertain).
    """

    rotation: np.ndarray
    score: float
    margin: float


def _template_scores(points: np.ndarray, rotations: np.ndarray, templates: list[np.ndarray],
                     ) -> np.ndarray:
    """Symmetric Chamfer of ``rotations @ points`` to the nearest template: (R,) float64.

    One KD-tree per template and one for the points answer every rotation: the reverse
    direction queries the templates rotated back (``R^T t``) against the unrotated points.
    """
    points_tree = cKDTree(points)
    best = np.full(len(rotations), np.inf)
    for template in templates:
        template_tree = cKDTree(template)
        for index, rotation in enumerate(rotations):
            forward = template_tree.query(points @ rotation.T)[0].mean()
            backward = points_tree.query(template @ rotation)[0].mean()
            best[index] = min(best[index], 0.5 * (forward + backward))
    return best


def footprint_yaws(points: np.ndarray) -> tuple[float, float, float]:
    """Candidate yaws (rad) about y that align an upright object's footprint with x and z.

    Canonical frames are aligned with the object: a camera body or a laptop base with its
    tight box, a mug with the line through its handle. The candidates align the minimum-area
    rectangle of the xz footprint (right for boxes), its principal axes, and the direction of
    the footprint point farthest from the median (a round body with a handle, whose
    minimum-area rectangle may be diagonal when the handle is short). Each is right up to a
    quarter turn.

    Parameters
    ----------
    points
        (N, 3) upright points (y up).
    """
    footprint = points[:, [0, 2]]
    angle = np.radians(cv2.minAreaRect(np.ascontiguousarray(footprint, dtype=np.float32))[2])
    # the sign convention of OpenCV's angle has changed between versions: keep the tighter one
    signed = (angle, -angle)
    areas = [np.prod(np.ptp(points @ rotation_about_y(a).T, axis=0)[[0, 2]]) for a in signed]
    box_yaw = signed[int(np.argmin(areas))]
    centred = footprint - footprint.mean(axis=0)
    major = np.linalg.eigh(centred.T @ centred)[1][:, -1]  # (x, z) of the major axis
    principal_yaw = np.arctan2(major[1], major[0])  # rotation_about_y(a) takes it onto +x
    offsets = footprint - np.median(footprint, axis=0)
    farthest = offsets[int(np.argmax(np.einsum("ij,ij->i", offsets, offsets)))]
    return float(box_yaw), float(principal_yaw), float(np.arctan2(farthest[1], farthest[0]))


def mirror_asymmetry(points: np.ndarray) -> float:
    """Mean distance from upright (N, 3) points mirrored z -> -z (about their bbox centre) to
    the nearest original point: 0 for a shape symmetric about the xy plane."""
    centred = points - [0.0, 0.0, 0.5 * (points[:, 2].min() + points[:, 2].max())]
    return float(cKDTree(centred).query(centred * [1.0, 1.0, -1.0])[0].mean())


def mirror_refined_yaw(points: np.ndarray, span: float, step: float) -> float:
    """Yaw (rad) in [-span, span] that makes upright ``points`` most mirror-symmetric about xy.

    Mugs, laptops and cameras are (nearly) symmetric under z -> -z in their canonical frame:
    the plane through a mug's handle and axis, or the middle of a laptop. Template Chamfer is
    flat in small yaw changes; self-symmetry is sharp.

    Parameters
    ----------
    points
        (N, 3) upright points.
    """
    angles = np.arange(-span, span + 1e-9, step)
    scores = [mirror_asymmetry(points @ rotation_about_y(a).T) for a in angles]
    return float(angles[int(np.argmin(scores))])


def yaw_aligned_candidates(points: np.ndarray) -> np.ndarray:
    """Candidate rotations for an asymmetric category: (K, 3, 3) float64.

    The source may be turned about its up axis by any angle, so axis-aligned rotations alone
    can mistake the up axis of a box-like object. For each of the six source axes as up, the
    footprint candidates of :func:`footprint_yaws` at the four quarter turns.
    """
    candidates = []
    for up_index in np.unique(_SOURCE_UP, axis=0, return_index=True)[1]:
        upright = points @ _AXIS_ROTATIONS[up_index].T
        candidates += [rotation_about_y(base + k * np.pi / 2) @ _AXIS_ROTATIONS[up_index]
                       for base in footprint_yaws(upright) for k in range(4)]
    return np.stack(candidates)


def orient_to_templates(points: np.ndarray, templates: list[np.ndarray],
                        symmetric: bool) -> Orientation:
    """Find the rotation that brings ``points`` into the templates' canonical frame.

    Parameters
    ----------
    points
        (N, 3) surface points of the instance in any position, scale and axis order.
    templates
        Canonical surface points of category instances, each (M, 3), NOCS-normalised.
    symmetric
        The category is symmetric about y: only the 24 axis-aligned rotations are searched
        (their yaw does not matter); otherwise the candidates of
        :func:`yaw_aligned_candidates`, then :func:`mirror_refined_yaw`.

    Returns
    -------
    Orientation with a proper rotation matrix.
    """
    points = nocs_normalize_points(points)
    templates = [nocs_normalize_points(t) for t in templates]
    rotations = _AXIS_ROTATIONS if symmetric else yaw_aligned_candidates(points)
    scores = _template_scores(points, rotations, templates)
    order = np.argsort(scores, kind="stable")
    best = int(order[0])
    source_up = np.round(rotations[:, 1, :]).astype(int)  # source axis taken to canonical +y
    other_up = next(int(i) for i in order if (source_up[i] != source_up[best]).any())
    margin = float(scores[other_up] / max(scores[best], 1e-12))
    rotation, score = rotations[best], float(scores[best])
    if not symmetric:
        rotation, score = _best_mirror_plane(points, rotation, templates)
    return Orientation(rotation, score, margin)


def _best_mirror_plane(points: np.ndarray, rotation: np.ndarray,
                       templates: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Yaw ``rotation`` so that the canonical xy plane is the object's best mirror plane.

    A mug's only mirror plane holds its handle, wherever the footprint's extremes point. The
    quarter turns of ``rotation`` and of the best mirror plane compete on template score plus
    mirror asymmetry (both mean distances in the normalised frame): the first tells the handle,
    lens or user side, the second the exact line. The winner is refined.
    """
    upright = points @ rotation.T
    mirror = mirror_refined_yaw(upright, span=np.pi / 2, step=np.radians(2.0))
    turns = np.stack([rotation_about_y(base + k * np.pi / 2) @ rotation
                      for base in (0.0, mirror) for k in range(4)])
    combined = _template_scores(points, turns, templates) + np.array(
        [mirror_asymmetry(points @ turn.T) for turn in turns])
    rotation = turns[int(np.argmin(combined))]
    fine = mirror_refined_yaw(points @ rotation.T, span=np.radians(3.0), step=np.radians(0.5))
    rotation = rotation_about_y(fine) @ rotation
    return rotation, float(_template_scores(points, rotation[None], templates)[0])
