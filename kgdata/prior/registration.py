"""Similarity registration of point sets: closed-form fits and ICP with scale.

A similarity maps ``x`` to ``scale * R @ x + t``. For categories symmetric about y the rotation
is restricted to rotations about y, so alignment cannot tip an instance off its upright axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from kgdata.geometry import umeyama


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * rotation @ x + translation``.

    Attributes
    ----------
    scale
        Isotropic scale (dimensionless).
    rotation
        (3, 3) float64 proper rotation.
    translation
        (3,) float64, in the target's units.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def identity(cls) -> Similarity:
        return cls(1.0, np.eye(3), np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (N, 3) points."""
        return self.scale * points @ self.rotation.T + self.translation

    @property
    def angle_deg(self) -> float:
        """Rotation angle in degrees."""
        cosine = np.clip((np.trace(self.rotation) - 1.0) / 2.0, -1.0, 1.0)
        return float(np.degrees(np.arccos(cosine)))


def fit_similarity(source: np.ndarray, target: np.ndarray, about_y: bool = False) -> Similarity:
    """Least-squares similarity taking paired ``source`` points onto ``target`` (Umeyama).

    Parameters
    ----------
    source, target
        (N, 3) paired points, N >= 3.
    about_y
        Restrict the rotation to rotations about +y (closed form for the angle).

    Returns
    -------
    The similarity minimising ``sum |scale R source_k + t - target_k|^2``
    (:func:`kgdata.geometry.umeyama`).
    """
    return Similarity(*umeyama(source, target, about_y))


def icp_similarity(source: np.ndarray, target: np.ndarray, about_y: bool,
                   init: Similarity | None = None, iterations: int = 30,
                   target_tree: cKDTree | None = None, tol: float = 1e-6,
                   ) -> tuple[Similarity, float]:
    """Align ``source`` to ``target`` by ICP with scale, closest points in both directions.

    Each iteration pairs every source point with its closest target point and every target
    point with its closest source point (so a part present in only one of the sets still pulls),
    then refits the similarity in closed form.

    Parameters
    ----------
    source, target
        (N, 3) and (M, 3) points in the same units.
    about_y
        Rotation only about y (categories symmetric about y).
    init
        Starting similarity (default identity).
    iterations
        At most this many refits.
    target_tree
        KD-tree of ``target`` when the caller has it.
    tol
        Stop when the symmetric Chamfer distance improves by less than this.

    Returns
    -------
    similarity
        Source -> target.
    chamfer
        Symmetric Chamfer distance (mean of both directions) after alignment.
    """
    tree = target_tree if target_tree is not None else cKDTree(target)
    current = init or Similarity.identity()
    best, best_chamfer = current, np.inf
    for _ in range(iterations + 1):
        moved = current.apply(source)
        forward_d, forward_i = tree.query(moved)
        reverse_d, reverse_i = cKDTree(moved).query(target)
        chamfer = float(forward_d.mean() + reverse_d.mean()) / 2.0
        improved = best_chamfer - chamfer
        if chamfer < best_chamfer:
            best, best_chamfer = current, chamfer
        if improved < tol:
            break
        current = fit_similarity(np.concatenate([source, source[reverse_i]]),
                                 np.concatenate([target[forward_i], target]), about_y)
    return best, best_chamfer
