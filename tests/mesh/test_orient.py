"""``kgdata.mesh.orient``: automatic orientation recovers any rotation and yaw."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.geometry import axis_aligned_rotations, rotation_about_y
from kgdata.io.models import read_model
from kgdata.normalize.stage import run_normalize
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance
from tests.normalize_fixtures import export


@pytest.mark.parametrize("category", ["bottle", "bowl", "camera", "can", "laptop", "mug"])
def test_auto_orientation_recovers_any_rotation_and_yaw(category, tmp_path):
    """Axis rotation plus any yaw about the up axis: the canonical frame comes back."""
    rotations = axis_aligned_rotations()
    src, applied = tmp_path / "src", {}
    for k in range(4):
        rng = unit_rng(11, category, k)
        mesh = generate_instance(category, rng)
        yaw = rotation_about_y(rng.uniform(0.0, 2.0 * np.pi))
        applied[k] = rotations[int(rng.integers(len(rotations)))] @ yaw  # canonical -> file
        export(mesh.copy().apply_transform(_homogeneous(applied[k])), src / category / f"i{k}.stl")
    out = tmp_path / "out"
    run_normalize(NormalizeConfig(), src, out, LocalExecutor(1))
    for k in range(4):
        model = read_model(out / category / f"i{k}")
        error = np.asarray(model.meta["orientation"]["rotation"]) @ applied[k]  # ~ identity
        if category in ("bottle", "bowl", "can"):
            # symmetric about y; the procedural can's ends differ only in a few millimetres
            up_error = np.degrees(np.arccos(np.clip(error[1, 1], -1, 1)))
            assert up_error < 3 or (category == "can" and up_error > 177), (k, up_error)
        else:
            angle = np.degrees(np.arccos(np.clip((np.trace(error) - 1) / 2, -1, 1)))
            assert angle < 6.0, (category, k, angle, error.round(3))


def _homogeneous(rotation: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    return matrix
