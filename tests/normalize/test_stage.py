"""The normalize stage on generated inputs: the NOCS frame, units, given axes, reruns, bad
meshes named."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.errors import InputError
from kgdata.geometry import chamfer_distance, nocs_normalize_points, rotation_from_up_front
from kgdata.io.models import read_model
from kgdata.normalize.stage import run_normalize
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance
from tests.conftest import REPO
from tests.normalize_fixtures import export, tree_digest

# --- bad meshes named -------------------------------------------------------------------------

def test_bad_meshes_are_named(tmp_path):
    from kgdata.config import NormalizeConfig
    from kgdata.normalize.stage import run_normalize

    raw = tmp_path / "raw"
    obj = (REPO / "samples" / "meshes" / "bowl" / "bowl_001" / "model.obj").read_bytes()
    (raw / "bowl" / "cut").mkdir(parents=True)
    cut = obj[: len(obj) * 2 // 3]  # cut inside a face reference, as a transfer stops
    (raw / "bowl" / "cut" / "model.obj").write_bytes(cut[: cut.rindex(b"/") + 1])
    (raw / "bowl" / "flat").mkdir()
    (raw / "bowl" / "flat" / "model.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (raw / "bowl" / "fine").mkdir()
    (raw / "bowl" / "fine" / "model.obj").write_bytes(obj)
    config = NormalizeConfig(points=256)
    report = run_normalize(config, raw, tmp_path / "models", LocalExecutor(1), figure=False)
    reasons = {f["key"]: (f["path"], f["reason"]) for f in report["failed"]}
    assert set(reasons) == {"bowl/cut", "bowl/flat"} and report["done"] == ["bowl/fine"]
    assert reasons["bowl/cut"][0].endswith("cut/model.obj")
    assert "truncated" in reasons["bowl/cut"][1]
    assert "no volume" in reasons["bowl/flat"][1]
    (raw / "bowl" / "fine copy").mkdir()
    (raw / "bowl" / "fine_copy").mkdir()
    for name in ("fine copy", "fine_copy"):
        (raw / "bowl" / name / "model.obj").write_bytes(obj)
    with pytest.raises(InputError, match="one model id 'fine_copy'"):
        run_normalize(config, raw, tmp_path / "models2", LocalExecutor(1), figure=False)
    shutil.rmtree(raw / "bowl" / "fine copy")
    with pytest.raises(InputError, match="inside the source folder"):
        run_normalize(config, raw, raw / "models", LocalExecutor(1), figure=False)
    assert not (raw / "models").exists()


@pytest.fixture
def mug_tree(tmp_path):
    """Three mugs in mixed units and axes, and a laptop, as a small source tree."""
    src = tmp_path / "src"
    for k, (units, up) in enumerate([("m", "+y"), ("cm", "+z"), ("mm", "-x")]):
        mesh = generate_instance("mug", unit_rng(7, "test", k))
        to_source = np.eye(4)
        to_source[:3, :3] = rotation_from_up_front(up).T * {"m": 1, "cm": 100, "mm": 1000}[units]
        export(mesh.copy().apply_transform(to_source), src / "mug" / f"mug_{k}" / "mesh.obj")
    export(generate_instance("laptop", unit_rng(7, "test", 9)), src / "laptop" / "lap.ply")
    return src


def test_nocs_frame_units_and_transform(mug_tree, tmp_path):
    out = tmp_path / "out"
    report = run_normalize(NormalizeConfig(), mug_tree, out, LocalExecutor(1))
    assert report["counts"] == {"done": 4, "skipped": 0, "failed": 0}
    for k, units in enumerate(["m", "cm", "mm"]):
        model = read_model(out / "mug" / f"mug_{k}")
        truth = generate_instance("mug", unit_rng(7, "test", k))
        assert model.meta["units"]["units"] == units
        # NOCS scale equals the true metric bbox diagonal of the canonical instance
        assert model.metric_diagonal == pytest.approx(np.linalg.norm(truth.extents), rel=1e-3)
        # raw_to_nocs maps the raw file's vertices onto model.obj's vertices
        raw = trimesh.load(mug_tree / "mug" / f"mug_{k}" / "mesh.obj", process=False)
        mapped = trimesh.transform_points(raw.vertices, np.array(model.meta["raw_to_nocs"]))
        nocs = model.mesh()
        assert np.abs(mapped.min(0) - nocs.vertices.min(0)).max() < 1e-6
        assert np.abs(mapped.max(0) - nocs.vertices.max(0)).max() < 1e-6
        # the canonical frame of the generator (y up, handle at +x) is recovered
        reference = nocs_normalize_points(truth.sample(4096, seed=0))
        found = sum(chamfer_distance(model.points[:, :3], reference))
        mirrored = sum(chamfer_distance(model.points[:, :3], reference * [-1, 1, 1]))
        assert found < 0.03 and found < 0.3 * mirrored, (found, mirrored)
    assert read_model(out / "laptop" / "lap").meta["instance"] == "lap"


def test_given_axes_and_units(tmp_path):
    box = trimesh.creation.box([40.0, 60.0, 200.0])  # mm, z up, x front
    export(box, tmp_path / "src" / "bottle" / "tall" / "tall.stl")
    out = tmp_path / "out"
    run_normalize(NormalizeConfig(units="mm", up="+z", front="+x"), tmp_path / "src", out,
                  LocalExecutor(1))
    model = read_model(out / "bottle" / "tall")
    np.testing.assert_allclose(model.meta["metric_extents"], [0.04, 0.2, 0.06], atol=1e-9)
    assert model.meta["units"] == {"units": "mm", "scale_to_m": 0.001, "source": "given"}
    assert model.meta["orientation"]["method"] == "given"


def test_reruns_are_byte_identical_and_skip_unchanged(mug_tree, tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    run_normalize(NormalizeConfig(), mug_tree, first, LocalExecutor(2))
    run_normalize(NormalizeConfig(), mug_tree, second, LocalExecutor(1))
    assert tree_digest(first) == tree_digest(second) and tree_digest(first)
    stamps = {p: p.stat().st_mtime_ns for p in first.rglob("meta.json")}
    report = run_normalize(NormalizeConfig(), mug_tree, first, LocalExecutor(1))
    assert report["counts"]["skipped"] == 4 and report["counts"]["done"] == 0
    assert stamps == {p: p.stat().st_mtime_ns for p in first.rglob("meta.json")}
    report = run_normalize(NormalizeConfig(points=256), mug_tree, first, LocalExecutor(1))
    assert report["counts"]["done"] == 4, "changed options redo the work"
