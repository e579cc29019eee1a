"""Dense correspondence between point sets of one category.

Closest points in one direction lose thin parts: a mug handle sampled by few reference points
gets no partner from the reference side. Both functions here therefore take the other
direction into account: :func:`bidirectional_targets` averages the closest point of each
source point with the target points that have it as their closest source point, and
:func:`matched_targets` makes the correspondence one-to-one (an optimal assignment), so every
source point and every chosen target point is used exactly once.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from kgdata.mesh.sample import farthest_point_indices


def bidirectional_targets(source: np.ndarray, target: np.ndarray,
                          target_tree: cKDTree | None = None,
                          values: np.ndarray | None = None) -> np.ndarray:
    """Correspondence of every source point on ``target``, closest points both ways.

    Parameters
    ----------
    source
        (Ns, 3) points, e.g. the reference shape.
    target
        (Nt, 3) points of one aligned instance, same units.
    target_tree
        KD-tree of ``target`` when the caller has it.
    values
        (Nt, D) values carried by the target points (default: ``target`` itself), e.g. the
        same instance in another frame.

    Returns
    -------
    (Ns, D) float64: for source point j, the mean value of its closest target point and of
    every target point whose closest source point is j.
    """
    tree = target_tree if target_tree is not None else cKDTree(target)
    forward = tree.query(source)[1]
    reverse = cKDTree(source).query(target)[1]
    values = target if values is None else values
    sums = values[forward].astype(np.float64)
    counts = np.ones(len(source))
    np.add.at(sums, reverse, values)
    np.add.at(counts, reverse, 1.0)
    return sums / counts[:, None]


def matched_targets(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """One-to-one correspondence of ``source`` onto evenly spread ``target`` points.

    ``len(source)`` target points are chosen by farthest point sampling (they cover the whole
    target, thin parts included), then paired with the source points by the assignment of
    least total squared distance (``scipy.optimize.linear_sum_assignment``).

    Parameters
    ----------
    source
        (Ns, 3) points.
    target
        (Nt, 3) points, Nt >= Ns.

    Returns
    -------
    (Ns, 3) float64: the target point matched to each source point (distinct points).
    """
    chosen = target[farthest_point_indices(target, len(source))].astype(np.float64)
    cost = ((source[:, None, :] - chosen[None, :, :]) ** 2).sum(axis=2)
    row, col = linear_sum_assignment(cost)
    matched = np.empty_like(chosen)
    matched[row] = chosen[col]
    return matched
