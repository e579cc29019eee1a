"""``kgdata.grasp.model_cache``: the model's distance field is built in the NOCS frame."""

from __future__ import annotations

import numpy as np
import trimesh

from kgdata.grasp.model_cache import model_field


def test_model_field_is_built_in_the_nocs_frame():
    mesh = trimesh.creation.box((0.5, 0.4, 0.3))
    field = model_field(mesh)
    lower, upper = field.scaled(0.2).bounds(np.array([[0.0, 0.0, 0.2 * 0.15 + 0.01]]))
    assert lower[0] <= 0.01 <= upper[0] and upper[0] - lower[0] < 0.005
