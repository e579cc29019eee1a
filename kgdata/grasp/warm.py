"""Compile the grasp stages' kernels into numba's on-disk cache (:mod:`kgdata.compiled`), so no
later process pays for it: ``python -m kgdata.grasp.warm`` (``bash .ci/setup`` runs it).

Each kernel is run once on a small box through the code path a stage calls it by, so the
cached signatures are the stages' own: the grasp-objects labels (contacts, box point counts),
a scene collision on the fast path (:func:`~kgdata.grasp.scene_collision.scene_status`), a
candidate table's graspness and its collision grid written as ``grasp scenes`` writes it
(:mod:`kgdata.io.deflate`). A second run loads everything from the cache and compiles nothing.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import trimesh

from kgdata.compiled import compile_seconds, warm_up
from kgdata.config import GraspObjectsConfig
from kgdata.grasp.candidates import grasp_rotations
from kgdata.grasp.collision import SceneCollider
from kgdata.grasp.graspness import table_graspness
from kgdata.grasp.gripper import gripper_geometry, load_gripper
from kgdata.grasp.labels import label_points, prepare_object
from kgdata.grasp.model_cache import GRID_SPACING, CandidateTable, model_field
from kgdata.io.npz import write_npz
from kgdata.mesh.triangle_grid import triangle_grid


def warm() -> float:
    """Run every grasp kernel once; returns the seconds spent compiling (0.0 when all were
    cached already)."""
    compiled = compile_seconds()
    config = GraspObjectsConfig(views=4, angles=2, voxel_size=0.03)
    geometry = gripper_geometry(load_gripper(config.gripper))
    box = trimesh.creation.box((0.06, 0.06, 0.1))
    obj = prepare_object(box, config, np.random.default_rng(0))
    label_points(obj, obj.grasp_points[:2], config, geometry)
    # the stage's fast path: an obstacle beside the grasped box, on a table
    field = model_field(box).scaled(1.0)
    grid = triangle_grid(box.vertices, box.faces, GRID_SPACING * 0.1)
    beside = np.eye(4)
    beside[:3, 3] = [0.08, 0.0, 0.0]
    collider = SceneCollider(geometry, [(box, beside)], (np.array([0.0, 0.0, 1.0]), 0.05),
                             fields=[field], grids=[grid])
    rotations = grasp_rotations(np.eye(3), np.zeros(2)).reshape(-1, 3, 3)
    index = np.arange(len(rotations), dtype=np.int32)
    collider.collide(rotations, np.zeros((len(rotations), 3)), np.full(len(index), 0.05),
                     np.full(len(index), 0.02), rotation_index=index,
                     origin_index=np.zeros(len(index), np.int32))
    # a frame's outputs from a candidate table of the cache's dtypes
    table = CandidateTable(np.zeros((2, 3), np.float32), (2, 1, 2, 1),
                           np.array([0, 1], np.int32), np.array([0, 1], np.int32),
                           np.zeros(2, np.int8), np.full(2, 0.05, np.float32),
                           np.array([0.2, 0.9], np.float32), np.eye(3)[:1], np.zeros(2),
                           np.zeros(1))
    hit = np.array([False, True])
    table_graspness(table, hit, 0.4)
    with tempfile.TemporaryDirectory() as folder:
        write_npz(Path(folder) / "warm.npz", [table.collision_grid("arr_0", hit)])
    return compile_seconds() - compiled


if __name__ == "__main__":
    warm_up("grasp kernels", warm)
