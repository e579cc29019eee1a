"""``kgdata.grasp.graspness`` and the candidate table's grid indices, against dense grids.

The definitions, written here over whole (Np, V, A, D) grids: a point's graspness is the share
of its V*A*D candidates with 0 < mu <= mu_max and free of the scene; a collision grid is True
everywhere but at the free candidates; a label point's value reaches each observed point from
its nearest label point.
"""

from __future__ import annotations

import numpy as np

from kgdata.grasp.graspness import carry_to_observed, table_graspness
from kgdata.grasp.model_cache import CandidateTable

SHAPE = (40, 6, 4, 3)


def random_grid(seed: int):
    """A dense mu grid (-1: no force closure; some at exactly 0.8, the float32 level) and a
    scene hit grid, and the candidate table of the mu grid's candidates with force closure."""
    rng = np.random.default_rng(seed)
    mu = rng.choice(np.float32([-1.0, 0.2, 0.4, 0.8, 1.2]), SHAPE)
    hit = rng.random(SHAPE) < 0.4
    point, view, angle, depth = np.nonzero(mu > 0)
    table = CandidateTable(
        np.zeros((SHAPE[0], 3), np.float32), SHAPE, point.astype(np.int32),
        (view * SHAPE[2] + angle).astype(np.int32), depth.astype(np.int8),
        np.full(len(point), 0.05, np.float32), mu[point, view, angle, depth],
        np.zeros((SHAPE[1], 3)), np.zeros(SHAPE[2]), np.zeros(SHAPE[3]))
    return mu, hit, table, hit[point, view, angle, depth]


def test_graspness_is_the_share_of_good_free_candidates():
    for seed in range(5):
        mu, hit, table, table_hit = random_grid(seed)
        for mu_max in (0.4, 0.8, 2.0):
            good = (mu > 0) & (mu <= np.float32(mu_max)) & ~hit  # the float32 0.8 level counts
            expected = good.reshape(SHAPE[0], -1).mean(axis=1)
            values = table_graspness(table, table_hit, mu_max)
            assert values.dtype == np.float32
            np.testing.assert_allclose(values, expected, rtol=1e-6)


def test_free_index_marks_the_free_candidates_of_the_grid():
    for seed in range(5):
        mu, hit, table, table_hit = random_grid(seed)
        grid = np.ones(SHAPE, bool)  # the collision grid: True but at the free candidates
        grid.reshape(-1)[table.free_index(table_hit)] = False
        assert (grid == ~((mu > 0) & ~hit)).all()
        assert (np.diff(table.free_index(table_hit)) > 0).all()  # sorted, as SparseBool needs
        assert (table.flat_index == np.flatnonzero(mu > 0)).all()


def test_carry_to_observed_takes_the_nearest_label_point():
    rng = np.random.default_rng(7)
    labels, values = rng.random((50, 3)), rng.random(50).astype(np.float32)
    observed = rng.random((200, 3))
    carried, distance = carry_to_observed(labels, values, observed)
    gaps = np.linalg.norm(observed[:, None] - labels[None], axis=2)
    assert (carried == values[gaps.argmin(axis=1)]).all()
    np.testing.assert_allclose(distance, gaps.min(axis=1), rtol=1e-6)
    empty, none = carry_to_observed(labels, values, np.zeros((0, 3)))
    assert empty.shape == none.shape == (0,)
