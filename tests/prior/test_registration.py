"""``kgdata.prior.registration``: the similarity fit recovers a known transform."""

from __future__ import annotations

import numpy as np

from kgdata.geometry import rotation_about_y
from kgdata.prior.registration import Similarity, fit_similarity


def test_similarity_fit_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 3))
    for about_y, rotation in ((True, rotation_about_y(0.7)),
                              (False, np.linalg.qr(rng.normal(size=(3, 3)))[0])):
        rotation = rotation * np.sign(np.linalg.det(rotation))
        truth = Similarity(1.3, rotation, np.array([0.1, -0.2, 0.3]))
        fit = fit_similarity(points, truth.apply(points), about_y=about_y)
        np.testing.assert_allclose(fit.apply(points), truth.apply(points), atol=1e-9)
