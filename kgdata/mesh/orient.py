"""Canonical orientation by matching against category templates.

The search has two steps:

1. Among the 24 axis-aligned rotations, pick the one whose points lie closest (symmetric
   Chamfer distance, both NOCS-normalised) to the nearest of the category's canonical
   templates. The templates are a family of procedural instances spanning the category's
   proportions (flat and tall cans, jars and wine bottles), so the nearest one differs from the
   instance in its details, not in its aspect ratio.
2. For categories that are not symmetric about y (camera, laptop, mug), refine the yaw about
   the found up axis: a full turn at ``coarse_yaw_step`` and then around the best angle at
   ``fine_yaw_step``, so that a mug handle at any angle ends up at +x.
"""

from __future__ import annotations

from dataclasses import dataclass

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


def orient_to_templates(points: np.ndarray, templates: list[np.ndarray], symmetric: bool,
                        coarse_yaw_step: float = np.radians(10.0),
                        fine_yaw_step: float = np.radians(2.0)) -> Orientation:
    """Find the rotation that brings ``points`` into the templates' canonical frame.

    Parameters
    ----------
    points
        (N, 3) surface points of the instance in any position, scale and axis order.
    templates
        Canonical surface points of category instances, each (M, 3), NOCS-normalised.
    symmetric
        The category is symmetric about y: only the up axis (and its sign) is searched.

    Returns
    -------
    Orientation with a proper rotation matrix.
    """
    points = nocs_normalize_points(points)
    templates = [nocs_normalize_points(t) for t in templates]
    scores = _template_scores(points, _AXIS_ROTATIONS, templates)
    order = np.argsort(scores, kind="stable")
    best = int(order[0])
    other_up = next(int(i) for i in order if (_SOURCE_UP[i] != _SOURCE_UP[best]).any())
    margin = float(scores[other_up] / max(scores[best], 1e-12))
    rotation = _AXIS_ROTATIONS[best]
    if symmetric:
        return Orientation(rotation, float(scores[best]), margin)

    upright = points @ rotation.T
    coarse = np.arange(0.0, 2 * np.pi, coarse_yaw_step)
    coarse_scores = _template_scores(upright, np.stack([rotation_about_y(a) for a in coarse]),
                                     templates)
    center = coarse[int(np.argmin(coarse_scores))]
    fine = center + np.arange(-coarse_yaw_step, coarse_yaw_step + 1e-9, fine_yaw_step)
    fine_scores = _template_scores(upright, np.stack([rotation_about_y(a) for a in fine]),
                                   templates)
    yaw = rotation_about_y(fine[int(np.argmin(fine_scores))])
    return Orientation(yaw @ rotation, float(fine_scores.min()), margin)
