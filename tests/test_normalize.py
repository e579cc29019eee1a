"""The normalize stage on generated inputs: geometry, units, orientation, bad inputs, resume."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.geometry import (
    axis_aligned_rotations,
    chamfer_distance,
    nocs_normalize_points,
    rotation_about_y,
    rotation_from_up_front,
)
from kgdata.io.models import read_model
from kgdata.normalize.stage import run_normalize
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance
from kgdata_cli.main import app

runner = CliRunner()


def export(mesh: trimesh.Trimesh, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def flat(text: str) -> str:
    """Terminal output with rich's line wrapping undone."""
    return " ".join(text.split())


def tree_digest(root: Path, names=("model.obj", "bbox.txt", "points.npy", "meta.json")) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.name in names}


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


def write_bad_inputs(root: Path) -> None:
    good = trimesh.creation.box([0.05, 0.1, 0.05])
    export(good, root / "can" / "good" / "good.obj")
    obj = trimesh.exchange.obj.export_obj(good, header=None)
    (root / "can" / "truncated").mkdir(parents=True)
    (root / "can" / "truncated" / "t.obj").write_text(obj[: obj.index("f ")])
    (root / "can" / "nan").mkdir()
    (root / "can" / "nan" / "n.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    (root / "can" / "empty").mkdir()
    (root / "can" / "empty" / "e.obj").write_bytes(b"")
    (root / "can" / "flat").mkdir()
    (root / "can" / "flat" / "f.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    (root / "can" / "nomesh").mkdir()
    (root / "can" / "nomesh" / "readme.txt").write_text("no mesh here")
    (root / "can" / "notamesh").mkdir()
    (root / "can" / "notamesh" / "x.ply").write_bytes(b"\x00\x01garbage" * 10)


def test_bad_inputs_fail_clearly_and_good_ones_come_out(tmp_path):
    src = tmp_path / "src"
    write_bad_inputs(src)
    out = tmp_path / "out"
    result = runner.invoke(app, ["normalize", str(src), "--out", str(out), "--workers", "1"])
    assert result.exit_code == 1, result.output
    report = json.loads((out / "report.json").read_text())
    assert report["done"] == ["can/good"]
    failures = {f["key"]: f for f in report["failed"]}
    expected = {
        "can/truncated": ("t.obj", "no triangles"),
        "can/nan": ("n.obj", "NaN"),
        "can/empty": ("e.obj", "empty"),
        "can/flat": ("f.obj", "zero surface area"),
        "can/nomesh": ("nomesh", "no mesh files"),
        "can/notamesh": ("x.ply", "cannot be read"),
    }
    assert set(failures) == set(expected)
    for key, (file_name, words) in expected.items():
        assert failures[key]["path"].endswith(file_name), failures[key]
        assert words in failures[key]["reason"], failures[key]
    assert (out / "can" / "good" / "meta.json").is_file()


def test_strict_stops_at_first_failure(tmp_path):
    src = tmp_path / "src"
    write_bad_inputs(src)
    result = runner.invoke(app, ["normalize", str(src), "--out", str(tmp_path / "o"),
                                 "--workers", "1", "--strict"])
    assert result.exit_code == 1
    assert "stopped (--strict)" in flat(result.output)


def test_missing_source_and_empty_folder(tmp_path):
    result = runner.invoke(app, ["normalize", str(tmp_path / "nope"), "--out", str(tmp_path)])
    assert result.exit_code == 2 and "does not exist" in flat(result.output)
    (tmp_path / "empty").mkdir()
    result = runner.invoke(app, ["normalize", str(tmp_path / "empty"), "--out", str(tmp_path)])
    assert result.exit_code == 2 and "no instance folders or mesh files" in flat(result.output)


def test_bad_option_names_the_key(tmp_path):
    result = runner.invoke(app, ["normalize", str(tmp_path), "--out", str(tmp_path),
                                 "--units", "inch"])
    assert result.exit_code == 2 and "units" in flat(result.output)
    result = runner.invoke(app, ["normalize", str(tmp_path), "--out", str(tmp_path),
                                 "--up", "+q"])
    assert result.exit_code == 2 and "up" in flat(result.output)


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


def test_killed_run_resumes_without_redoing(tmp_path):
    src = tmp_path / "src"
    for k in range(8):
        export(generate_instance("bowl", unit_rng(3, "kill", k)), src / "bowl" / f"b{k}.obj")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "kgdata", "normalize", str(src), "--out", str(out),
               "--workers", "1"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               cwd=Path(__file__).resolve().parents[1], start_new_session=True)
    deadline = time.monotonic() + 120
    while len(list(out.glob("bowl/*/meta.json"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    finished = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("bowl/*/meta.json")}
    assert 2 <= len(finished) < 8, "the kill landed mid-batch"
    assert not [p for p in out.rglob("*") if p.is_file() and p.name.startswith(".")
                and p.parent.name in finished], "no temporary files inside finished instances"
    report = run_normalize(NormalizeConfig(), src, out, LocalExecutor(1))
    assert set(report["skipped"]) == {f"bowl/{name}" for name in finished}
    assert len(report["done"]) == 8 - len(finished)
    assert finished == {n: (out / "bowl" / n / "meta.json").stat().st_mtime_ns for n in finished}
    reference = tmp_path / "reference"
    run_normalize(NormalizeConfig(), src, reference, LocalExecutor(2))
    assert tree_digest(out) == tree_digest(reference)


def test_cli_help_and_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("kgdata ")
    for command in (["--help"], ["normalize", "--help"], ["samples", "--help"]):
        result = runner.invoke(app, command)
        assert result.exit_code == 0, result.output
    help_text = runner.invoke(app, ["normalize", "--help"], terminal_width=200).output
    for option in ("--out", "--category", "--units", "--orient", "--up", "--front", "--points",
                   "--mesh-glob", "--workers", "--strict"):
        assert option in help_text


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
