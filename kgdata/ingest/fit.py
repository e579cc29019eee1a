"""Poses of released frames: the NOCS map aligned to the depth, and ground truth matched to it.

The fit is the definition SPD's ``preprocess/pose_data.py`` labels its training frames with
(``lib/align.py``, after NOCS): a RANSAC similarity, written here over
:func:`kgdata.geometry.umeyama`.

1. The source is an instance's NOCS points (diagonal-1 units), the target its back-projected
   depth (m). The inlier threshold of a hypothesis of scale ``s`` is
   ``s · inlier_share · d``, ``d`` twice the largest distance of a source point from the
   source centroid.
2. Up to ``iterations`` hypotheses, each the Umeyama similarity of ``sample`` points drawn
   with replacement; the best is the first with the most inliers; the draws stop after
   hypothesis ``i`` (0-based) once ``1 − (1 − r⁵)^i > confidence``, ``r`` the best inlier
   share so far.
3. A best share under ``min_inliers`` is no fit; otherwise the result is the Umeyama
   similarity of the best hypothesis's inliers.

Draws come from the frame's own generator (:func:`kgdata.seeding.unit_rng`), so the fit is
the same on every run and worker; SPD's draws come from numpy's global generator, so two of
its runs differ by about 1°, 1 mm and 0.4 % on a real frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kgdata.geometry import umeyama
from kgdata.verify.checks import rotation_error_deg

#: RANSAC constants of the definition (module docstring).
ITERATIONS = 128
SAMPLE = 5
INLIER_SHARE = 0.1
CONFIDENCE = 0.99
#: A ground-truth pose belongs to an instance when it explains its points to within this
#: share of its scale (median distance): far looser than any fit, far tighter than the
#: distance between two objects.
GT_MATCH_SHARE = 0.25


@dataclass(frozen=True)
class Fit:
    """A similarity NOCS -> camera and how well it explains the points.

    Attributes
    ----------
    sRT
        (4, 4) float64, metres.
    inlier_share
        Share of the points within the winning hypothesis's threshold.
    residual
        Median distance (m) between the fitted NOCS points and the observed ones, all points.
    """

    sRT: np.ndarray
    inlier_share: float
    residual: float

    @property
    def scale(self) -> float:
        return float(np.cbrt(np.linalg.det(self.sRT[:3, :3])))


def similarity_matrix(scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(4, 4) ``[[s·R, t], [0, 1]]``."""
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = scale * rotation, translation
    return matrix


def point_distances(srt: np.ndarray, source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(N,) distances between ``srt`` applied to (N, 3) ``source`` and (N, 3) ``target``."""
    return np.linalg.norm(source @ srt[:3, :3].T + srt[:3, 3] - target, axis=1)


def ransac_similarity(source: np.ndarray, target: np.ndarray, rng: np.random.Generator,
                      min_inliers: float = INLIER_SHARE) -> Fit | None:
    """The RANSAC similarity of the module docstring, or ``None`` when it finds no fit.

    source: (N, 3) NOCS points; target: (N, 3) camera points (m), N >= ``SAMPLE``.
    """
    diameter = 2.0 * float(np.linalg.norm(source - source.mean(axis=0), axis=1).max())
    draws = rng.integers(len(source), size=(ITERATIONS, SAMPLE))
    best_share, best_inliers = 0.0, None
    for iteration, drawn in enumerate(draws):
        scale, rotation, translation = umeyama(source[drawn], target[drawn])
        hypothesis = similarity_matrix(scale, rotation, translation)
        inliers = point_distances(hypothesis, source, target) < scale * INLIER_SHARE * diameter
        share = float(inliers.mean())
        if share > best_share:
            best_share, best_inliers = share, inliers
        if 1.0 - (1.0 - best_share ** SAMPLE) ** iteration > CONFIDENCE:
            break
    if best_inliers is None or best_share < min_inliers or best_inliers.sum() < 3:
        return None
    srt = similarity_matrix(*umeyama(source[best_inliers], target[best_inliers]))
    return Fit(srt, best_share, float(np.median(point_distances(srt, source, target))))


def pose_difference(srt_true: np.ndarray, srt_est: np.ndarray, symmetric: bool,
                    ) -> dict[str, float]:
    """``rotation_deg`` (symmetric: between the y axes), ``translation_cm`` and
    ``scale_error`` (relative) of an estimate against a reference, both (4, 4) sRT."""
    s_true = float(np.cbrt(np.linalg.det(srt_true[:3, :3])))
    s_est = float(np.cbrt(np.linalg.det(srt_est[:3, :3])))
    return {"rotation_deg": rotation_error_deg(srt_true[:3, :3] / s_true,
                                               srt_est[:3, :3] / s_est, symmetric),
            "translation_cm": float(np.linalg.norm(srt_true[:3, 3] - srt_est[:3, 3]) * 100.0),
            "scale_error": abs(s_est / s_true - 1.0)}


def match_ground_truth(instances: list[tuple[int, np.ndarray, np.ndarray]],
                       poses: np.ndarray, class_ids: np.ndarray | None) -> dict[int, int]:
    """Which ground-truth pose belongs to which instance: ``{place in instances: row of poses}``.

    instances: ``(class_id, nocs (N, 3), points (N, 3) m)`` each; poses: (n, 4, 4); class_ids:
    (n,) or ``None`` (REAL test gives poses only). Each pose goes to the instance it explains
    best (median distance), one to one, best pairs first, when that distance is under
    ``GT_MATCH_SHARE`` of its scale and the classes agree.
    """
    pairs = []
    for place, (class_id, source, target) in enumerate(instances):
        for row, srt in enumerate(poses):
            if class_ids is not None and int(class_ids[row]) != class_id:
                continue
            scale = float(np.cbrt(np.linalg.det(srt[:3, :3])))
            distance = float(np.median(point_distances(srt, source, target)))
            if scale > 0 and distance < GT_MATCH_SHARE * scale:
                pairs.append((distance, place, row))
    matched: dict[int, int] = {}
    for _, place, row in sorted(pairs):
        if place not in matched and row not in matched.values():
            matched[place] = row
    return matched
