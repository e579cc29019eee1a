"""graspnetAPI, unmodified, as the judge of ``kgdata export graspnet``: its ``GraspNet`` loaders
decode the export back to kgdata's own labels, and its ``GraspNetEval.eval_scene`` scores the
export's best ground-truth grasps as a near-perfect prediction.

The full-grid tests (``-m full_grid``) label a small run on GraspNet's 300 views x 12 angles x 4
depths, the only grid graspnetAPI decodes; the demo's coarse grid must be refused by the export
before anything is written.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from tests.conftest import REPO
from tests.contracts.conftest import consumer, run_kgdata

CAMERA = "realsense"

FULL_GRID_RECIPE = """\
# three sample meshes labelled on GraspNet's full grid; one frame of four objects
seed = 3
out = "../out"
stages = ["normalize", "grasp_objects", "render", "grasp_scenes"]

[normalize]
src = "../raw"
points = 1024

[grasp_objects]
views = 300
angles = 12
voxel_size = 0.02

[render]
backgrounds = ["../backgrounds/table_000"]
frames = 1
frames_per_scene = 1
objects = 4

[grasp_scenes]
"""


@pytest.fixture(scope="session")
def graspnet_api():
    """graspnetAPI imported from the consumers' folder (numpy's removed aliases restored, the
    one stand-in the consumers' README allows)."""
    folder = consumer("graspnetAPI")
    for alias, value in (("int", int), ("float", float)):
        if not hasattr(np, alias):
            setattr(np, alias, value)
    if str(folder.parent) not in sys.path:
        sys.path.insert(0, str(folder.parent))
    import graspnetAPI

    return graspnetAPI


@pytest.fixture(scope="module")
def full_grid_run(tmp_path_factory) -> Path:
    """A run of three sample meshes labelled on the full 300 x 12 x 4 grid (one frame)."""
    root = tmp_path_factory.mktemp("full_grid")
    for key in ("mug/mug_000", "bowl/bowl_001", "can/can_001"):
        shutil.copytree(REPO / "samples" / "meshes" / key, root / "raw" / key)
    shutil.copytree(REPO / "samples" / "backgrounds" / "table_000",
                    root / "backgrounds" / "table_000")
    (root / "recipes").mkdir()
    (root / "recipes" / "full.toml").write_text(FULL_GRID_RECIPE)
    run_kgdata("run", str(root / "recipes" / "full.toml"))
    return root / "out"


@pytest.fixture(scope="module")
def full_grid_export(full_grid_run, graspnet_api) -> Path:
    """``kgdata export graspnet`` of the full-grid run (the CLI's defaults)."""
    out = full_grid_run.parent / "graspnet"
    run_kgdata("export", "graspnet", str(full_grid_run), "--out", str(out))
    return out


def scene_ids(export: Path) -> list[int]:
    record = json.loads((export / "export.json").read_text())
    return [int(name.split("_")[1]) for name in sorted(record["scenes"])]


def metric_mesh(export: Path, obj_id: int) -> trimesh.Trimesh:
    return trimesh.load(export / "models" / f"{obj_id:03d}" / "textured.obj", process=False)


@pytest.mark.full_grid
def test_every_graspnet_loader_reads_the_full_grid_export(full_grid_run, full_grid_export,
                                                          graspnet_api):
    export, ids = full_grid_export, scene_ids(full_grid_export)
    api = graspnet_api.GraspNet(str(export), CAMERA, split="custom", sceneIds=ids)
    assert len(api) == 256 * len(ids)
    record = json.loads((export / "export.json").read_text())
    for path in api.loadData()[:4]:  # rgb, depth, label, meta of every annotation
        assert all(Path(p).is_file() for p in path)
    labels = api.loadGraspLabels()
    collisions = api.loadCollisionLabels()
    for scene in ids:
        source_scene, frame = record["scenes"][f"scene_{scene:04d}"].split("/")
        source = full_grid_run / "scenes" / source_scene
        for ann in (0, 255):
            rgb = api.loadRGB(scene, CAMERA, ann)
            np.testing.assert_array_equal(
                rgb, cv2.imread(str(source / f"{frame}_color.png"))[:, :, ::-1])
            depth = api.loadDepth(scene, CAMERA, ann)
            assert depth.dtype == np.uint16 and depth.shape == rgb.shape[:2]
            mask = api.loadMask(scene, CAMERA, ann)
            object_ids = [int(v) for v in (export / "scenes" / f"scene_{scene:04d}" /
                                           "object_id_list.txt").read_text().split()]
            assert set(np.unique(mask)) == {0, *[i + 1 for i in object_ids]}
            x1, y1, x2, y2 = api.loadWorkSpace(scene, CAMERA, ann)
            rows, cols = np.nonzero(mask)
            assert (x1, y1, x2, y2) == (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
            points, _ = api.loadScenePointCloud(scene, CAMERA, ann, format="numpy")
            assert len(points) == (depth > 0).sum()
        # each posed model lies on the depth points its label marks
        cloud, _ = api.loadScenePointCloud(scene, CAMERA, 0, format="numpy", use_mask=False)
        cloud = cloud.reshape(*mask.shape, 3)
        for obj_id, model in zip(object_ids, api.loadSceneModel(scene, CAMERA, 0), strict=True):
            observed = cloud[mask == obj_id + 1]
            gap, _ = cKDTree(np.asarray(model.points)).query(observed)
            assert np.median(gap) < 0.002, obj_id
        grasps = api.loadGrasp(scene, 0, "6d", CAMERA, labels, collisions)
        assert len(grasps) > 1000
        for index, obj_id in enumerate(object_ids):
            points, offsets, mu = labels[obj_id]
            assert mu.shape[1:] == (300, 12, 4)
            with np.load(export / "grasp_label" / f"{obj_id:03d}_labels.npz") as label:
                good = (mu > 0) & (mu <= 0.4) & ~label["collision"]
            good &= ~collisions[f"scene_{scene:04d}"][index]
            mine = grasps[grasps.object_ids == obj_id]
            assert len(mine) == good.sum() > 0
            np.testing.assert_allclose(np.sort(mine.scores), np.sort(1.1 - mu[good]), atol=1e-6)
            np.testing.assert_allclose(np.sort(mine.widths), np.sort(offsets[..., 2][good]),
                                       atol=1e-6)
            # centres back in the object frame lie on its surface
            pose = next(p for o, p in zip(*api_poses(export, scene), strict=True) if o == obj_id)
            local = (mine.translations - pose[:3, 3]) @ pose[:3, :3]
            _, distance, _ = trimesh.proximity.closest_point(metric_mesh(export, obj_id),
                                                             local[:: max(1, len(local) // 500)])
            assert distance.max() < 1e-4


def api_poses(export: Path, scene: int) -> tuple[list[int], list[np.ndarray]]:
    """graspnetAPI's reading of a scene's annotation 0: object ids and (4, 4) poses."""
    from graspnetAPI.utils.utils import get_obj_pose_list
    from graspnetAPI.utils.xmlhandler import xmlReader

    reader = xmlReader(str(export / "scenes" / f"scene_{scene:04d}" / CAMERA / "annotations" /
                           "0000.xml"))
    return get_obj_pose_list(np.eye(4), reader.getposevectorlist())


@pytest.mark.full_grid
def test_graspnet_eval_finds_every_decoded_grasp_filled_and_dexnet_closes_on_nearly_all(
        full_grid_export, graspnet_api):
    from graspnetAPI.utils.eval_utils import collision_detection, voxel_sample_points

    export, ids = full_grid_export, scene_ids(full_grid_export)
    api = graspnet_api.GraspNet(str(export), CAMERA, split="custom", sceneIds=ids)
    evaluation = graspnet_api.GraspNetEval(str(export), CAMERA, split="custom")
    for scene in ids:
        grasps = api.loadGrasp(scene, 0, "6d", CAMERA)
        points, dexnet_models, object_ids = evaluation.get_scene_models(scene, 0)
        _, poses, _, _ = evaluation.get_model_poses(scene, 0)
        for cloud, dexnet_model, obj_id, pose in zip(points, dexnet_models, object_ids, poses,
                                                     strict=True):
            mine = grasps[grasps.object_ids == obj_id].grasp_group_array
            model = voxel_sample_points(cloud, 0.008) @ pose[:3, :3].T + pose[:3, 3]
            _, empty, dexnet_grasps = collision_detection([mine], [model], [dexnet_model],
                                                          [pose], model, return_dexgrasps=True)
            assert not empty[0].any(), (scene, obj_id, empty[0].sum())
            sample = np.random.default_rng(obj_id).choice(len(mine), min(30, len(mine)), False)
            closed = [dexnet_grasps[0][i].close_fingers(dexnet_model, check_approach=False)[0]
                      for i in sample]
            # dex-net's line search steps one SDF spacing: a grasp whose jaw meets the surface
            # within a step of the path's centre may find no contact (the evaluation's AP
            # allows for it; the next test holds that at >= 90 %)
            assert sum(closed) >= 0.9 * len(closed), (scene, obj_id, len(closed) - sum(closed))


@pytest.mark.full_grid
def test_graspnet_eval_scores_the_exports_best_grasps_above_90_percent(full_grid_export,
                                                                       graspnet_api, tmp_path):
    export, ids = full_grid_export, scene_ids(full_grid_export)
    api = graspnet_api.GraspNet(str(export), CAMERA, split="custom", sceneIds=ids)
    for scene in ids:  # the best ground truth as the prediction of every annotation
        grasps = api.loadGrasp(scene, 0, "6d", CAMERA)  # mu <= 0.4, the loader's default
        grasps.sort_by_score()
        folder = tmp_path / f"scene_{scene:04d}" / CAMERA
        folder.mkdir(parents=True)
        grasps[:2000].save_npy(str(folder / "0000.npy"))
        for ann in range(1, 256):
            (folder / f"{ann:04d}.npy").hardlink_to(folder / "0000.npy")
    evaluation = graspnet_api.GraspNetEval(str(export), CAMERA, split="custom")
    for scene in ids:
        accuracy = np.asarray(evaluation.eval_scene(scene, str(tmp_path)))
        print(f"\nscene {scene}: AP {100 * accuracy.mean():.1f} %, per friction "
              f"{np.round(100 * accuracy.mean(axis=(0, 1)), 1)}")
        assert accuracy.mean() >= 0.9, scene


def test_export_refuses_the_demo_grid_before_writing_anything(demo_run, tmp_path):
    out = tmp_path / "graspnet"
    done = subprocess.run([sys.executable, "-m", "kgdata", "export", "graspnet", str(demo_run),
                           "--out", str(out)], cwd=REPO, text=True, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, timeout=600)
    message = " ".join(done.stdout.split())
    assert done.returncode == 2, done.stdout
    for key in ("grasp_objects.views = 300", "grasp_objects.angles = 12", "4 depths"):
        assert key in message
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def demo_export(demo_run, tmp_path_factory) -> Path:
    """The demo's coarse grid exported anyway (``any_grid``, for kgdata's own readers)."""
    from kgdata.batch.executors import LocalExecutor
    from kgdata.config import GraspNetExportConfig
    from kgdata.export.stage import run_export_graspnet

    out = tmp_path_factory.mktemp("demo_export") / "graspnet"
    run_export_graspnet(GraspNetExportConfig(any_grid=True, annotations=1), demo_run, out,
                        LocalExecutor(1))
    return out


def test_demo_export_with_any_grid_keeps_its_grid_which_graspnetapi_cannot_decode(
        demo_export, graspnet_api):
    record = json.loads((demo_export / "export.json").read_text())
    assert record["grid"] == {"views": 30, "angles": 6, "depths": 4}
    api = graspnet_api.GraspNet(str(demo_export), CAMERA, split="custom", sceneIds=[0])
    with pytest.raises(IndexError):
        api.loadGrasp(0, 0, "6d", CAMERA)


def test_graspnet_sees_every_models_surface_within_1_5_mm_of_a_point(demo_export,
                                                                     graspnet_api):
    record = json.loads((demo_export / "export.json").read_text())
    api = graspnet_api.GraspNet(str(demo_export), CAMERA, split="custom", sceneIds=[0])
    ids = sorted(int(i) for i in record["objects"])
    worst = []
    for obj_id, cloud in zip(ids, api.loadObjModels(ids), strict=True):
        mesh = metric_mesh(demo_export, obj_id)
        surface, _ = trimesh.sample.sample_surface(mesh, 20000, seed=obj_id)
        gap, _ = cKDTree(np.asarray(cloud.points)).query(surface)
        worst.append((gap.max(), np.median(gap), record["objects"][f"{obj_id:03d}"]))
    print("\nnearest model point to the surface, worst objects (max, median mm): " + ", ".join(
        f"{key} {1000 * high:.2f} / {1000 * mid:.2f}" for high, mid, key in sorted(worst)[-3:]))
    assert max(high for high, _, _ in worst) <= 0.0015


def test_dexnet_loads_every_models_signed_distance_negative_inside(demo_export,
                                                                   graspnet_api):
    from graspnetAPI.utils.eval_utils import load_dexnet_model

    record = json.loads((demo_export / "export.json").read_text())
    for obj_id in sorted(int(i) for i in record["objects"])[:6]:
        folder = demo_export / "models" / f"{obj_id:03d}"
        model = load_dexnet_model(str(folder / "textured"))
        mesh = metric_mesh(demo_export, obj_id)
        surface, faces = trimesh.sample.sample_surface(mesh, 200, seed=obj_id)
        normals = mesh.face_normals[faces]
        spacing = model.sdf.resolution
        for offset, sign in ((2.0, 1), (-2.0, -1)):  # two nodes out, two nodes in
            probes = surface + offset * spacing * normals
            inside = mesh.contains(probes) if sign < 0 else ~mesh.contains(probes)
            grid = model.sdf.transform_pt_obj_to_grid(probes.T).T
            values = np.array([model.sdf[g] for g in grid[inside]])
            assert (np.sign(values) == sign).mean() > 0.95, (obj_id, offset)
        grid = model.sdf.transform_pt_obj_to_grid(surface.T).T
        assert np.abs([model.sdf[g] for g in grid]).max() < spacing
