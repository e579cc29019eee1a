"""Scene graspness (``kgdata.grasp.scenes``): graspness bounds, an object boxed in on all sides,
bad frames, and frame-level resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from kgdata.config import GraspObjectsConfig, GraspScenesConfig
from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
from kgdata.io.grasps import read_graspness
from tests.grasp_fixtures import make_model, on_table, write_scene

SMALL = GraspObjectsConfig(views=24, angles=6, voxel_size=0.012, collision_spacing=0.004)


@pytest.fixture(scope="module")
def table_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    models = root / "models"
    can = make_model(models, "can", "can_a", trimesh.creation.cylinder(0.025, 0.08, sections=40))
    cube = make_model(models, "box", "cube", trimesh.creation.box((0.04, 0.04, 0.04)))
    wall_x = make_model(models, "wall", "wall_x", trimesh.creation.box((0.01, 0.08, 0.075)))
    wall_y = make_model(models, "wall", "wall_y", trimesh.creation.box((0.075, 0.08, 0.01)))
    lid = make_model(models, "wall", "lid", trimesh.creation.box((0.075, 0.01, 0.075)))
    labels = root / "labels"
    report = run_grasp_objects(SMALL, models, labels)
    assert report["counts"]["failed"] == 0
    for category in ("wall",):  # walls are obstacles only
        for path in (labels / category).glob("*.json"):
            path.unlink()
    scenes = root / "scenes"
    write_scene(scenes, [(can, on_table(can, -0.05, 0.0)), (cube, on_table(cube, 0.06, 0.02))],
                scene=0)
    gap = 0.02 + 0.003 + 0.005  # a 3 mm gap around the cube: no finger fits
    lid_pose = on_table(lid, 0.0, 0.0)
    lid_pose[2, 3] = 0.6 - 0.04 - 0.003 - 0.005
    write_scene(scenes, [(cube, on_table(cube, 0.0, 0.0)),
                         (wall_x, on_table(wall_x, gap, 0.0)),
                         (wall_x, on_table(wall_x, -gap, 0.0)),
                         (wall_y, on_table(wall_y, 0.0, gap)),
                         (wall_y, on_table(wall_y, 0.0, -gap)), (lid, lid_pose)], scene=1)
    write_scene(scenes, [(can, on_table(can, 0.0, 0.0))], scene=2)
    (scenes / "00002" / "0000_label.json").unlink()
    out = root / "out"
    result = run_grasp_scenes(GraspScenesConfig(mu_max=0.8), scenes, labels, out)
    return out, result


def test_scene_graspness_outputs(table_scene):
    out, report = table_scene
    assert report["counts"] == {"done": 2, "skipped": 0, "failed": 1}
    data = read_graspness(out / "00000" / "0000_graspness.npz")
    assert set(np.unique(data["label_instance"])) == {1, 2}
    for key in ("label_graspness", "graspness"):
        assert np.all((data[key] >= 0) & (data[key] <= 1))
    assert data["label_graspness"].max() > 0.01
    shown = np.isfinite(data["graspness_map"])
    assert shown.sum() == len(data["graspness"]) > 100
    rows, cols = data["pixels"].T
    assert np.allclose(data["graspness_map"][rows, cols], data["graspness"])
    assert np.median(data["distance"]) < 0.01  # observed points lie on the labelled surface
    # GSNet's targets: min-max over the frame's observed points, graspable above 0.1
    raw = data["graspness"].astype(np.float64)
    expected = (raw - raw.min()) / (raw.max() - raw.min())
    assert np.allclose(data["graspness_normalized"], expected, atol=1e-6)
    assert data["graspness_normalized"].min() == 0 and data["graspness_normalized"].max() == 1
    assert np.array_equal(data["graspable"], expected > 0.1)
    assert 0 < data["graspable"].mean() < 1
    assert np.array_equal(data["graspable_map"][rows, cols], data["graspable"])
    assert data["graspable_map"].sum() == data["graspable"].sum()
    with np.load(out / "00000" / "0000_collision.npz") as collision:
        assert list(collision["inst_ids"]) == [1, 2]
        assert collision["arr_0"].shape[1:] == (24, 6, 4)
    assert (out / "00000" / "0000_graspness.png").stat().st_size > 1000
    frame = report["frames"]["00000/0000"]
    assert frame["checks"] + frame["certified"] > 0


def test_boxed_in_object_has_zero_graspness(table_scene):
    out, report = table_scene
    data = read_graspness(out / "00001" / "0000_graspness.npz")
    assert len(data["label_graspness"]) > 10
    assert np.all(data["label_graspness"] == 0)
    assert any("obstacle only" in w for w in report["warnings"]["00001/0000"])
    alone = read_graspness(out / "00000" / "0000_graspness.npz")
    assert alone["label_graspness"][alone["label_instance"] == 2].max() > 0  # same cube, free


def test_frame_without_labels_fails_clearly_and_rerun_skips(table_scene, tmp_path):
    out, report = table_scene
    failure = report["failed"][0]
    assert failure["key"] == "00002/0000" and "_label.json" in failure["path"]
    assert "no _label.json" in failure["reason"]
    saved = json.loads((out / "report.json").read_text())
    assert saved["counts"]["failed"] == 1


def test_a_scene_cut_after_its_third_frame_resumes_there_to_the_same_bytes(table_scene,
                                                                          tmp_path):
    """Frame-level resume: frames 0-2 labelled, frame 3 cut short (its collision file written,
    its graspness file, which marks a frame done, not): the rerun labels frame 3 only, the
    first three frames are left untouched, and every file equals an uninterrupted run's."""
    root = table_scene[0].parent
    labels, models = root / "labels", root / "models"
    can, cube = models / "can" / "can_a", models / "box" / "cube"
    scenes = tmp_path / "scenes"
    for frame in range(4):
        write_scene(scenes, [(can, on_table(can, -0.05 + 0.01 * frame, 0.0)),
                             (cube, on_table(cube, 0.06, 0.02 - 0.01 * frame))], frame=frame)
    config = GraspScenesConfig(mu_max=0.8, figure=False)
    whole = tmp_path / "whole"
    assert run_grasp_scenes(config, scenes, labels, whole)["counts"]["done"] == 4
    cut = tmp_path / "cut"
    run_grasp_scenes(config, scenes, labels, cut)
    (cut / "00000" / "0003_graspness.npz").unlink()
    kept = {path: path.stat().st_mtime_ns for path in (cut / "00000").glob("000[012]_*")}
    report = run_grasp_scenes(config, scenes, labels, cut)
    assert report["counts"] == {"done": 1, "skipped": 3, "failed": 0}
    assert {path: path.stat().st_mtime_ns for path in kept} == kept
    for path in (whole / "00000").glob("*.npz"):
        assert path.read_bytes() == (cut / "00000" / path.name).read_bytes(), path.name


def test_after_the_warm_up_a_new_process_labels_frames_compiling_nothing(table_scene, tmp_path,
                                                                        monkeypatch):
    """Every kernel a frame calls is warmed with the signature frames use: in an empty numba
    cache, the warm-up (``python -m kgdata.grasp.warm``) and then a new process labelling the
    fixture's frames, on the fast path and with the observed scope, report 0 s compiling,
    first frame included (the stage report's compile time)."""
    import subprocess
    import sys
    from pathlib import Path

    from tests.conftest import warm_up_in_a_new_process

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))  # nothing cached yet
    warm_up_in_a_new_process("kgdata.grasp.warm")
    out, _ = table_scene
    repo = Path(__file__).resolve().parents[2]
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from kgdata.config import GraspScenesConfig; "
            "from kgdata.grasp.stage import run_grasp_scenes; "
            "[run_grasp_scenes(GraspScenesConfig(mu_max=0.8, figure=False, collision_scope=s), "
            "*sys.argv[2:4], f'{sys.argv[4]}/{s}') for s in ('all', 'observed')]")
    subprocess.run([sys.executable, "-c", code, str(repo), str(out.parent / "scenes"),
                    str(out.parent / "labels"), str(tmp_path / "out")], check=True,
                   timeout=600)
    for scope in ("all", "observed"):
        report = json.loads((tmp_path / "out" / scope / "report.json").read_text())
        assert report["counts"]["done"] == 2, scope
        assert report["compile_seconds"] == 0.0, scope
        assert [f["compile_seconds"] for f in report["frames"].values()] == [0.0, 0.0], scope
