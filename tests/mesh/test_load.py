"""``kgdata.mesh.load``: every mesh format loads to the same model, scene nodes are merged with
their transforms."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.io.models import read_model
from kgdata.normalize.stage import run_normalize
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance
from tests.normalize_fixtures import export


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".off", ".glb", ".gltf", ".dae"])
def test_every_format_loads_to_the_same_model(suffix, tmp_path):
    mesh = generate_instance("bowl", unit_rng(5, "formats", 0))
    export(mesh, tmp_path / "src" / "bowl" / "b" / f"bowl{suffix}")
    out = tmp_path / "out"
    report = run_normalize(NormalizeConfig(), tmp_path / "src", out, LocalExecutor(1))
    assert report["done"] == ["bowl/b"], report["failed"]
    model = read_model(out / "bowl" / "b")
    assert model.meta["faces"] == len(mesh.faces)
    assert model.metric_diagonal == pytest.approx(np.linalg.norm(mesh.extents), rel=1e-4)


def test_scene_nodes_are_merged_with_their_transforms(tmp_path):
    body = trimesh.creation.cylinder(radius=0.03, height=0.1)
    cap = trimesh.creation.cylinder(radius=0.01, height=0.02)
    scene = trimesh.Scene()
    scene.add_geometry(body, node_name="body")
    scene.add_geometry(cap, node_name="cap", transform=trimesh.transformations.translation_matrix(
        [0.0, 0.0, 0.06]))
    path = tmp_path / "src" / "bottle" / "two_nodes.glb"
    path.parent.mkdir(parents=True)
    scene.export(path)
    out = tmp_path / "out"
    run_normalize(NormalizeConfig(up="+z"), tmp_path / "src", out, LocalExecutor(1))
    meta = read_model(out / "bottle" / "two_nodes").meta
    assert meta["metric_extents"][1] == pytest.approx(0.12, abs=1e-6)  # 0.1 body + cap on top
