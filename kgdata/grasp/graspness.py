"""Point-wise graspness (seed paper, eq. 6) and its transfer to observed points.

``s_i = (1/J) sum_j 1(q_ij > q_bar) * 1(collision-free_ij)`` over the J = V*A*D candidates of
point i. With friction labels, a higher quality is a lower mu, so q > q_bar is 0 < mu <= mu_max.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

from kgdata.compiled import listen

listen()  # count this process's compilations of the kernel below

#: Slack for mu levels stored as float32 (0.8 is 0.800000011920929).
_MU_SLACK = 1e-6


def table_graspness(table, hit: np.ndarray, mu_max: float) -> np.ndarray:
    """Graspness of a :class:`~kgdata.grasp.model_cache.CandidateTable`'s label points: the
    share of each point's V*A*D candidates with 0 < mu <= mu_max and no collision (candidates
    outside the table have no force closure or hit the object, so they never count).

    hit: (C,) bool scene collision per candidate. Returns (Np,) float32 in [0, 1].
    """
    counts = _good_counts(table.point, table.score, np.ascontiguousarray(hit, np.bool_),
                          np.float32(mu_max + _MU_SLACK), table.shape[0])
    return (counts / int(np.prod(table.shape[1:]))).astype(np.float32)


@numba.njit(cache=True)
def _good_counts(point, score, hit, limit, n_points):
    """(Np,) int64: per point, its candidates with score <= ``limit`` and no hit, in one
    branch-free pass (numpy's masks and gathers took ~1.4 ms an instance, and so did a branch
    on each candidate, mispredicted)."""
    counts = np.zeros(n_points, np.int64)
    for c in range(len(point)):
        counts[point[c]] += (score[c] <= limit) & (not hit[c])
    return counts


def carry_to_observed(label_points: np.ndarray, label_values: np.ndarray,
                      observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values of the nearest label point: (K, 3), (K,), (M, 3) -> (M,) values, (M,) distances."""
    if not len(observed):
        return np.zeros(0, np.float32), np.zeros(0, np.float32)
    distance, index = cKDTree(label_points).query(observed)
    return (np.asarray(label_values, np.float32)[index], distance.astype(np.float32))
