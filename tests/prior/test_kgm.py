"""``kgdata.prior.kgm``: Lloyd's k-means equals scikit-learn's from the same start."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.prior.kgm import lloyd_kmeans
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance


@pytest.mark.parametrize("iterations", [3, 300])
def test_lloyd_kmeans_equals_scikit_learn_kmeans_from_the_same_start(iterations):
    KMeans = pytest.importorskip("sklearn.cluster").KMeans
    rng = unit_rng(0, "test", "kmeans")
    # a category-like pool: noisy surface points of a few shapes, K centres from a mean shape
    points = np.concatenate([generate_instance("mug", unit_rng(0, "kmeans", k)).sample(1500, seed=k)
                             for k in range(3)]) + rng.normal(0, 0.002, (4500, 3))
    start = generate_instance("mug", unit_rng(1, "kmeans", 0)).sample(64, seed=7)
    ours = lloyd_kmeans(points, start, iterations, rng)
    theirs = KMeans(len(start), init=start, n_init=1, max_iter=iterations, tol=0.0,
                    algorithm="lloyd").fit(points).cluster_centers_
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)
