"""``kgdata export graspnet``: the GraspNet-1Billion layout decoded back to grasps on the scene,
and runs with missing stages or unlabelled objects refused."""

from __future__ import annotations

import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io as scipy_io
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import GraspNetExportConfig
from kgdata.errors import KgdataError
from kgdata.export.stage import run_export_graspnet

# --- kgdata export graspnet -------------------------------------------------------------------

def generate_views(n: int) -> np.ndarray:
    """GraspNet's approach templates: a Fibonacci sphere, golden-ratio azimuth steps."""
    phi = (np.sqrt(5) - 1) / 2
    i = np.arange(n)
    z = (2 * i + 1) / n - 1
    return np.column_stack([np.sqrt(1 - z ** 2) * np.cos(2 * i * np.pi * phi),
                            np.sqrt(1 - z ** 2) * np.sin(2 * i * np.pi * phi), z])


def viewpoint_to_matrix(towards: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """GraspNet's ``batch_viewpoint_params_to_matrix``: x along ``towards``, y horizontal
    (``(-t_y, t_x, 0)``, or (0, 1, 0) when vertical), then the in-plane angle about x."""
    x = towards / np.linalg.norm(towards, axis=1, keepdims=True)
    y = np.column_stack([-x[:, 1], x[:, 0], np.zeros(len(x))])
    y[np.linalg.norm(y, axis=1) == 0] = [0, 1, 0]
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    c, s = np.cos(angle), np.sin(angle)
    r1 = np.zeros((len(x), 3, 3))
    r1[:, 0, 0], r1[:, 1, 1], r1[:, 1, 2], r1[:, 2, 1], r1[:, 2, 2] = 1, c, -s, s, c
    return np.stack([x, y, z], axis=-1) @ r1


def quat_wxyz_to_matrix(q) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@pytest.fixture(scope="module")
def grasp_run(tmp_path_factory) -> Path:
    """Ray-cast frames of labelled objects on a table, with kgdata's grasp stages run."""
    from kgdata.config import GraspObjectsConfig, GraspScenesConfig
    from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
    from tests.grasp_fixtures import make_model, on_table, write_scene

    root = tmp_path_factory.mktemp("grasp_run")
    models = root / "models"
    can = make_model(models, "can", "can_a", trimesh.creation.cylinder(0.03, 0.09, sections=40))
    box = make_model(models, "box", "box_a", trimesh.creation.box((0.06, 0.05, 0.05)))
    small = GraspObjectsConfig(views=24, angles=6, voxel_size=0.012, collision_spacing=0.004)
    report = run_grasp_objects(small, models, root / "grasps", LocalExecutor(1))
    assert report["counts"]["failed"] == 0
    scenes = root / "scenes"
    write_scene(scenes, [(can, on_table(can, -0.05, 0.0)), (box, on_table(box, 0.06, 0.02, 0.4))],
                scene=0, frame=0)
    write_scene(scenes, [(box, on_table(box, -0.05, -0.03, 1.1)),
                         (can, on_table(can, 0.05, 0.03))], scene=0, frame=1)
    write_scene(scenes, [(box, on_table(box, -0.06, 0.0, 0.2)),
                         (box, on_table(box, 0.06, 0.01, 2.0))], scene=1, frame=0)
    report = run_grasp_scenes(GraspScenesConfig(mu_max=0.8, figure=False), scenes,
                              root / "grasps", root / "graspness")
    assert report["counts"]["failed"] == 0
    return root


def test_graspnet_export_decodes_to_grasps_on_the_scene(grasp_run, tmp_path):
    out = tmp_path / "graspnet"
    record = run_export_graspnet(GraspNetExportConfig(any_grid=True), grasp_run, out)
    assert len(record["scenes"]) == 3 and len(record["objects"]) == 3  # box twice in scene 2
    checked, crossing, surface = 0, 0, []
    for scene in sorted(record["scenes"]):
        cam = out / "scenes" / scene / "realsense"
        meta = scipy_io.loadmat(cam / "meta" / "0000.mat")
        ids = meta["cls_indexes"].flatten().astype(int)
        object_list = [int(v) for v in (out / "scenes" / scene / "object_id_list.txt")
                       .read_text().split()]
        assert list(ids - 1) == object_list and float(meta["factor_depth"][0, 0]) == 1000.0
        k = meta["intrinsic_matrix"]
        np.testing.assert_allclose(np.load(cam / "camK.npy"), k)
        xml_objects = ET.parse(cam / "annotations" / "0000.xml").getroot()
        depth = cv2.imread(str(cam / "depth" / "0000.png"), cv2.IMREAD_UNCHANGED)
        seg = cv2.imread(str(cam / "label" / "0000.png"), cv2.IMREAD_UNCHANGED)
        assert cv2.imread(str(cam / "rgb" / "0000.png")).shape == (*depth.shape, 3)
        v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
        z = depth / 1000.0
        cloud = np.stack([(u - k[0, 2]) * z / k[0, 0], (v - k[1, 2]) * z / k[1, 1], z], -1)
        graspness = np.load(out / "graspness" / scene / "realsense" / "0000.npy")
        assert graspness.shape == ((depth > 0).sum(), 1)
        source_scene, source_frame = record["scenes"][scene].split("/")
        with np.load(grasp_run / "graspness" / source_scene /
                     f"{source_frame}_graspness.npz") as source:
            key = next(k for k in ("graspness_normalized_map", "graspness_map")
                       if k in source.files)
            expected = np.nan_to_num(source[key][depth > 0], nan=0.0)
        np.testing.assert_array_equal(graspness[:, 0], expected)
        assert graspness.max() > 0
        with np.load(out / "collision_label" / scene / "collision_labels.npz") as collisions:
            scene_collision = [collisions[f"arr_{i}"] for i in range(len(collisions.files))]
        assert len(scene_collision) == len(ids)
        for i, obj_idx in enumerate(ids):
            pose = meta["poses"][:, :, i]
            entry = xml_objects[i]
            assert int(entry.find("obj_id").text) == obj_idx - 1
            q = np.array([float(t) for t in entry.find("ori_in_world").text.split()])
            np.testing.assert_allclose(quat_wxyz_to_matrix(q), pose[:, :3], atol=1e-6)
            mesh = trimesh.load(out / "models" / f"{obj_idx - 1:03d}" / "nontextured.ply",
                                process=False)
            mesh.apply_transform(np.vstack([pose, [0, 0, 0, 1]]))
            # the posed model lies on the exported depth points of its label
            observed = cloud[seg == obj_idx]
            surface.append(np.median(np.abs(trimesh.proximity.signed_distance(
                mesh, observed[:: max(1, len(observed) // 300)]))))
            with np.load(out / "grasp_label" / f"{obj_idx - 1:03d}_labels.npz") as label:
                points, offsets = label["points"], label["offsets"]
                scores, collision = label["scores"], label["collision"]
            n, n_views, n_angles, n_depths = scores.shape
            good = (scores > 0) & ~collision & ~scene_collision[i]
            p, vi, a, d = np.nonzero(good)
            views = np.broadcast_to(generate_views(n_views)[None, :, None, None],
                                    (n, n_views, n_angles, n_depths, 3))[good]
            rotations = pose[:, :3] @ viewpoint_to_matrix(-views, offsets[..., 0][good])
            centres = points[p] @ pose[:, :3].T + pose[:, 3]
            depths, widths = offsets[..., 1][good], offsets[..., 2][good]
            tips = centres + depths[:, None] * rotations[:, :, 0]
            start = tips - widths[:, None] / 2 * rotations[:, :, 1]
            hits, rays, _ = mesh.ray.intersects_location(
                start, np.repeat(rotations[:, :, 1][:, None], 1, 1)[:, 0], multiple_hits=False)
            reach = np.linalg.norm(hits - start[rays], axis=1) <= widths[rays] + 1e-6
            crossing += len(set(rays[reach].tolist()))
            checked += len(p)
    print(f"\n{checked} collision-free grasps: fingertip line crosses the object in "
          f"{crossing / checked:.4f}; model-to-depth median {max(surface) * 1000:.2f} mm")
    assert checked > 200 and crossing / checked >= 0.99
    assert max(surface) < 0.002


def test_the_evaluators_label_check_reads_blocks_and_marks_what_the_whole_label_would(
        grasp_run, tmp_path, monkeypatch):
    """The check of a label against graspnetAPI's evaluation reads it 3 points at a time: the
    label it writes is the one computed on the whole arrays (every member equal, the rejected
    candidates marked colliding). A 1 cm jaw margin makes it reject some candidates, not all."""
    import kgdata.export.graspnet as graspnet
    from kgdata.io.models import read_model
    from kgdata.io.npz import write_npz

    model = read_model(grasp_run / "models" / "can" / "can_a")
    mesh = trimesh.Trimesh(np.asarray(model.mesh().vertices) * model.metric_diagonal,
                           model.mesh().faces, process=False)
    points = graspnet.dense_model_points(mesh.vertices, mesh.faces, graspnet.MODEL_POINT_COVER)
    labels = grasp_run / "grasps" / "can" / "can_a.npz"
    monkeypatch.setattr(graspnet, "LABEL_BLOCK_POINTS", 3)
    write_npz(tmp_path / "label.npz", graspnet.evaluator_label(labels, mesh, points, 0.01))

    with np.load(labels) as source:
        whole = {name: source[name] for name in source.files}
    valid, centres, rotations, offsets = graspnet.valid_candidates(whole)
    rejected = (graspnet.evaluator_empty(centres, rotations, offsets,
                                         graspnet.evaluator_points(points))
                | graspnet.jaws_meet_short(mesh, centres, rotations, offsets, 0.01))
    assert 0 < rejected.sum() < len(rejected)
    expected = dict(whole, collision=whole["collision"].copy())
    expected["collision"][valid] = rejected
    with np.load(tmp_path / "label.npz") as written:
        assert written.files == list(whole)
        for name, array in expected.items():
            assert written[name].dtype == array.dtype and np.array_equal(written[name], array), name


def test_graspnet_export_refuses_missing_stages_and_unlabelled_objects(grasp_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(grasp_run, copy, symlinks=True)
    shutil.rmtree(copy / "graspness")
    with pytest.raises(KgdataError, match="grasp scenes"):
        run_export_graspnet(GraspNetExportConfig(any_grid=True), copy, tmp_path / "a")
    shutil.copytree(grasp_run / "graspness", copy / "graspness")
    (copy / "grasps" / "can" / "can_a.json").unlink()
    with pytest.raises(KgdataError, match="no grasp labels"):
        run_export_graspnet(GraspNetExportConfig(any_grid=True), copy, tmp_path / "a")
    assert not (tmp_path / "a").exists() and not list(tmp_path.glob(".a*"))
    record = run_export_graspnet(GraspNetExportConfig(unlabelled="background", annotations=3,
                                                      any_grid=True),
                                 copy, tmp_path / "a")
    assert record["background_instances"] and list(record["objects"].values()) == \
        ["box/box_a", "box/box_a"]
    cam = tmp_path / "a" / "scenes" / "scene_0000" / "realsense"
    assert np.load(cam / "camera_poses.npy").shape == (3, 4, 4)
    for kind, ext in (("rgb", "png"), ("depth", "png"), ("label", "png"), ("meta", "mat")):
        first, third = cam / kind / f"0000.{ext}", cam / kind / f"0002.{ext}"
        assert os.stat(first).st_ino == os.stat(third).st_ino
