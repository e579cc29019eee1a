"""``kgdata.shapes.templates``: the canonical orientation templates."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import cKDTree

from kgdata.categories import SPD_ORDER
from kgdata.shapes.procedural import CATEGORIES
from kgdata.shapes.templates import canonical_templates, has_template

# --- templates ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", CATEGORIES)
def test_templates_are_nocs_normalised(name):
    templates = canonical_templates(name)
    assert has_template(name) and len(templates) >= 4
    for t in templates:
        assert t.shape == (2048, 3) and t.dtype == np.float32 and not t.flags.writeable
        lo, hi = t.min(axis=0).astype(float), t.max(axis=0).astype(float)
        assert np.abs((lo + hi) / 2).max() < 1e-6
        assert abs(np.linalg.norm(hi - lo) - 1.0) < 1e-6
    assert canonical_templates(name)[0] is templates[0]  # cached
    assert canonical_templates(name, n_points=256)[0].shape == (256, 3)


def test_templates_of_unknown_category_are_empty():
    assert canonical_templates("teapot") == [] and not has_template("teapot")


def _axis_rotations() -> np.ndarray:
    """(24, 3, 3) proper rotations permuting and flipping the axes; index 0 is identity."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            r = np.zeros((3, 3))
            r[range(3), perm] = signs
            if np.linalg.det(r) > 0:
                out.append(r)
    return np.array(out)


@pytest.mark.real
def test_templates_orient_the_spd_prior_as_published(test_data):
    """Oriented against each template family, the SPD prior keeps its own orientation."""
    prior = np.load(test_data / "shape_priors/spd_object_deformnet/mean_points_emb.npy")
    rotations = _axis_rotations()
    for name, points in zip(SPD_ORDER, prior, strict=True):
        lo, hi = points.min(axis=0), points.max(axis=0)
        points = (points - (lo + hi) / 2) / np.linalg.norm(hi - lo)
        tree = cKDTree(points)
        scores = np.full(len(rotations), np.inf)
        for t in canonical_templates(name):
            t_tree = cKDTree(t)
            for i, r in enumerate(rotations):
                chamfer = t_tree.query(points @ r.T)[0].mean() + tree.query(t @ r)[0].mean()
                scores[i] = min(scores[i], chamfer)
        # symmetric categories: any rotation that keeps y (can: also y flipped) is the same
        if name in ("bottle", "bowl"):
            same = rotations[:, 1, 1] == 1
        elif name == "can":
            same = np.abs(rotations[:, 1, 1]) == 1
        else:
            same = np.arange(len(rotations)) == 0
        assert scores[same].min() * 1.05 < scores[~same].min(), name
