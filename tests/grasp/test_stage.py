"""The grasp objects stage end to end: label files, their grid, reruns."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.grasp.candidates import fibonacci_views, inplane_angles
from kgdata.grasp.force_closure import FRICTION_LEVELS
from kgdata.grasp.stage import run_grasp_objects
from kgdata.io.grasps import iter_label_blocks, read_grasp_labels
from tests.grasp_fixtures import SMALL, make_model

# --- the stage --------------------------------------------------------------------------------

def test_grasp_objects_stage(tmp_path):
    models = tmp_path / "models"
    make_model(models, "can", "can_a", trimesh.creation.cylinder(0.03, 0.1, sections=48))
    leaky = trimesh.creation.box((0.04, 0.05, 0.06))
    leaky.update_faces(np.arange(len(leaky.faces)) != 0)
    make_model(models, "box", "leaky", leaky)
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    make_model(models, "box", "flat", trimesh.Trimesh(
        np.vstack([flat.vertices, [[0, 1e-9, 0]]]), [[0, 1, 2], [0, 1, 3]], process=False))
    out = tmp_path / "labels"
    report = run_grasp_objects(SMALL, models, out, LocalExecutor(1))
    assert report["counts"] == {"done": 2, "skipped": 0, "failed": 1}
    assert report["failed"][0]["key"] == "box/flat"
    assert "no surface area" in report["failed"][0]["reason"]
    assert any("not watertight" in w for w in report["warnings"]["box/leaky"])
    labels = read_grasp_labels(out / "can" / "can_a.npz")
    n = len(labels.points)
    assert labels.offsets.shape == (n, 24, 6, 4, 3) and labels.collision.dtype == bool
    assert set(np.unique(labels.scores)) <= {-1.0, *FRICTION_LEVELS.astype(np.float32)}
    assert np.allclose(labels.offsets[0, 0, :, 0, 0], inplane_angles(6))
    assert np.allclose(labels.offsets[0, 0, 0, :, 1], SMALL.depths)
    blocks = list(iter_label_blocks(out / "can" / "can_a.npz", 7))
    assert np.array_equal(np.concatenate([b.scores for b in blocks]), labels.scores)
    with np.load(out / "can" / "can_a.npz") as data:  # GraspNet's loader reads it this way
        assert {"points", "offsets", "collision", "scores"} <= set(data.files)
        assert np.allclose(data["views"], fibonacci_views(24))  # and it describes itself
        assert np.allclose(data["depths"], SMALL.depths)
        assert json.loads(str(data["gripper"]))["name"] == "graspnet"
    summary = json.loads((out / "summary.json").read_text())
    free = int(((labels.scores > 0) & ~labels.collision).sum())
    assert summary["instances"]["can/can_a"]["collision_free"] == free > 0
    assert sum(summary["instances"]["can/can_a"]["per_mu"].values()) == free
    assert (out / "can" / "can_a.png").is_file()
    first = (out / "can" / "can_a.npz").read_bytes()
    orphan = out / "can" / ".can_a.parts"  # as a run killed after writing the record leaves
    orphan.mkdir()
    (orphan / "0000000-abc.npz").write_bytes(b"")
    again = run_grasp_objects(SMALL, models, out, LocalExecutor(1))
    assert not orphan.exists()
    assert again["counts"] == {"done": 0, "skipped": 2, "failed": 1}
    assert (out / "can" / "can_a.npz").read_bytes() == first
