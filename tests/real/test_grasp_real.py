"""Grasp labels on real data: a scanned mug with the Franka hand mesh gripper, end to end."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import GraspObjectsConfig, GraspScenesConfig, NormalizeConfig
from kgdata.grasp.gripper import gripper_geometry, load_gripper
from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
from kgdata.io.grasps import read_grasp_labels, read_graspness
from kgdata.normalize.stage import run_normalize
from tests.grasp_fixtures import FRANKA_TOML, make_model, on_table, write_scene

pytestmark = pytest.mark.real



@pytest.fixture
def franka(test_data, tmp_path):
    path = tmp_path / "franka.toml"
    path.write_text(FRANKA_TOML.format(root=test_data / "grippers" / "panda_contact_graspnet"))
    return path


def test_franka_mesh_gripper_geometry(franka):
    geometry = gripper_geometry(load_gripper(franka))
    # fingertips 11.22 cm in front of the hand origin, the hand's back 2.59 cm behind it
    surface = geometry.surface(0.08)
    assert surface.bounds[0][0] == pytest.approx(-0.1122 - 0.0259, abs=1e-3)
    assert surface.bounds[1][1] == pytest.approx(0.104, abs=1e-3)  # the hand is 20 cm wide
    plus, minus = geometry.solids[1], geometry.solids[2]
    assert plus.y[0] == pytest.approx(0.0, abs=1e-3) and plus.alpha == (1.0, 1.0)
    assert minus.y[1] == pytest.approx(0.0, abs=1e-3) and minus.alpha == (-1.0, -1.0)


def test_real_mug_scene_with_franka_end_to_end(test_data, franka, tmp_path):
    src = test_data / "meshes" / "mug" / "objectsim_grab_mug.stl"
    models = tmp_path / "models"
    report = run_normalize(NormalizeConfig(category="mug", points=512), src, models,
                           LocalExecutor(1))
    assert report["counts"]["done"] == 1
    make_model(models, "can", "obstacle", trimesh.creation.cylinder(0.03, 0.1, sections=32))
    config = GraspObjectsConfig(gripper=str(franka), views=60, angles=6, voxel_size=0.01)
    labels = run_grasp_objects(config, models, tmp_path / "labels", LocalExecutor(2))
    assert labels["counts"]["failed"] == 0
    mug_key = next(k for k in labels["instances"] if k.startswith("mug/"))
    mug = models / mug_key
    mug_labels = read_grasp_labels(tmp_path / "labels" / f"{mug_key}.npz")
    assert ((mug_labels.scores > 0) & ~mug_labels.collision).any()
    assert mug_labels.offsets[..., 2].max() <= 0.08 + 1e-6
    obstacle = models / "can" / "obstacle"
    write_scene(tmp_path / "scenes", [(mug, on_table(mug, -0.04, 0.0, yaw=0.5)),
                                      (obstacle, on_table(obstacle, 0.06, 0.01))])
    result = run_grasp_scenes(GraspScenesConfig(mu_max=0.8), tmp_path / "scenes",
                              tmp_path / "labels", tmp_path / "out")
    assert result["counts"]["done"] == 1, result["failed"]
    data = read_graspness(tmp_path / "out" / "00000" / "0000_graspness.npz")
    assert np.all((data["label_graspness"] >= 0) & (data["label_graspness"] <= 1))
    assert len(data["graspness"]) > 50 and np.isfinite(data["graspness_map"]).sum() > 50
    assert data["label_graspness"].max() > 0
