"""SPD's own code (object-deformnet, unmodified) as the judge of ``kgdata export nocs`` and of
``ShardReader.samples("spd")``/``("kgnet")`` on the demo run.

SPD's preprocessing runs on the export laid out as its ``data_dir`` (:mod:`spd_layout`): its
``save_nocs_model_to_file`` samples the exported meshes and computes ``mug_meta``, its CAMERA
annotator recovers every pose by Umeyama from the NOCS map and the depth, its ``PoseDataset``
builds the training tuple and its ``compute_mAP`` scores poses. Where SPD and kgdata compute
the same thing from different random draws (SPD samples the meshes; kgdata's model points are
its own), the tolerances say so.
"""

from __future__ import annotations

import functools
import json
import pickle
import random
from itertools import count
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from kgdata.categories import SPD_ORDER
from kgdata.io import nocs
from kgdata.io.grasps import read_graspness
from kgdata.io.models import read_appearance, read_model, read_obj
from kgdata.io.priors import mug_spd_frame
from kgdata.io.shards import ShardReader
from kgdata.io.trainer import mug_frame_of_size
from kgdata.mesh.appearance import area_weighted_albedo
from tests.contracts.conftest import consumer, run_kgdata
from tests.contracts.spd_layout import Spd, annotate_spd, spd_data_dir

MUG = 6
SYMMETRIC = (1, 2, 4)  # bottle, bowl, can: SPD compares their y axes only


@pytest.fixture(scope="module")
def spd() -> Spd:
    return Spd(consumer("object-deformnet"))


@pytest.fixture(scope="module")
def export(demo_run, spd, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("spd") / "export"
    run_kgdata("export", "nocs", str(demo_run), "--out", str(out))
    return out


@pytest.fixture(scope="module")
def data_dir(spd, export, tmp_path_factory) -> Path:
    """SPD's data_dir over the export, preprocessed and annotated by SPD itself."""
    root = spd_data_dir(export, tmp_path_factory.mktemp("spd") / "data")
    annotate_spd(spd, root)
    return root


@pytest.fixture(scope="module")
def labels(demo_run, export) -> dict[str, dict[int, nocs.NocsInstance]]:
    """kgdata's labels of every exported frame: {``<split>/<folder>/<frame>``: {inst_id:
    instance}}."""
    frames = json.loads((export / "export.json").read_text())["frames"]
    out = {}
    for name, source in frames.items():
        scene, frame = source.split("/")
        path = demo_run / "scenes" / scene / f"{frame}_label.json"
        out[name] = {i.inst_id: i for i in nocs.read_label(path)}
    return out


def spd_labels(data_dir: Path, split: str) -> dict[str, dict]:
    """SPD's ``_label.pkl`` of each frame its annotator listed in ``<split>_list.txt``."""
    names = (data_dir / "CAMERA" / f"{split}_list.txt").read_text().split()
    return {name: pickle.loads((data_dir / "CAMERA" / f"{name}_label.pkl").read_bytes())
            for name in names}


def model_points(demo_run: Path, instance: nocs.NocsInstance) -> np.ndarray:
    """kgdata's model points (N, 3) of an instance, NOCS frame."""
    return read_model(nocs.model_folder(demo_run / "scenes", instance)).points[:, :3]


def rotation_error(a: np.ndarray, b: np.ndarray, class_id: int) -> float:
    """Degrees between rotations (3, 3), y axes only for symmetric classes (SPD's metric)."""
    if class_id in SYMMETRIC:
        cos = np.dot(a[:, 1], b[:, 1])
    else:
        cos = (np.trace(a @ b.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


@functools.cache
def surface(folder: Path) -> cKDTree:
    """A KD-tree of 100,000 area-weighted samples of a kgdata model's surface, NOCS frame."""
    mesh = trimesh.load(folder / "model.obj", process=False, force="mesh")
    return cKDTree(trimesh.sample.sample_surface(mesh, 100_000, seed=0)[0])


def off_surface_95(points: np.ndarray, demo_run: Path, instance: nocs.NocsInstance) -> float:
    """95th percentile of the distances of NOCS-frame points (P, 3) to the instance's kgdata
    model surface (NOCS units)."""
    tree = surface(nocs.model_folder(demo_run / "scenes", instance).resolve())
    return float(np.percentile(tree.query(points)[0], 95))


def mean_chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """The mean nearest-neighbour distance of (N, 3) and (M, 3) points, both ways."""
    return float((cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()) / 2)


def exported_instances(labels) -> dict[str, nocs.NocsInstance]:
    """One labelled instance per exported model id."""
    return {i.model_id: i for frame in labels.values() for i in frame.values() if i.class_id}


# --- 1. shape_data.py: model points and mug_meta -------------------------------------------

def test_spd_samples_every_exported_model_near_kgdata_model_points(data_dir, labels, demo_run):
    sampled = {}
    for split in ("train", "val"):
        sampled.update(pickle.loads((data_dir / "obj_models" / f"camera_{split}.pkl")
                                    .read_bytes()))
    mug_meta = pickle.loads((data_dir / "obj_models" / "mug_meta.pkl").read_bytes())
    instances = exported_instances(labels)
    assert set(sampled) == set(instances)
    for model_id, instance in instances.items():
        points = sampled[model_id]
        assert points.shape == (1024, 3)
        if instance.class_id == MUG:  # SPD's points are in its mug frame: undo it
            shift, scale = mug_meta[model_id]
            points = points / scale - shift
        # SPD flipped the exported (mirrored) mesh back: its points lie on kgdata's model
        assert off_surface_95(points, demo_run, instance) < 0.005, model_id


def test_spd_mug_meta_matches_kgdata_mug_frame(data_dir, labels, demo_run):
    mug_meta = pickle.loads((data_dir / "obj_models" / "mug_meta.pkl").read_bytes())
    mugs = {k: i for k, i in exported_instances(labels).items() if i.class_id == MUG}
    assert mugs and set(mug_meta) == set(mugs)
    for model_id, instance in mugs.items():
        shift, scale = mug_meta[model_id]
        for ours_shift, ours_scale in (mug_frame_of_size(instance.size),
                                       mug_spd_frame(model_points(demo_run, instance))):
            # SPD's extremes come from 1024 sampled points, ours from the bbox or 2048 points
            np.testing.assert_allclose(shift, ours_shift, atol=0.005)
            assert abs(scale / ours_scale - 1) < 0.01


def test_exported_models_have_plain_vertices_and_their_colours_in_the_material(export,
                                                                               labels,
                                                                               demo_run):
    coloured = 0
    for obj in sorted(export.glob("obj_models/*/*/*/model.obj")):
        lines = [line.split() for line in obj.read_text().splitlines() if line.startswith("v ")]
        assert {len(parts) for parts in lines} == {4}, obj  # v x y z, as released
        instance = exported_instances(labels)[obj.parent.name]
        source = nocs.model_folder(demo_run / "scenes", instance)
        if read_obj(source / "model.obj")[2]["colors"] is None:
            continue
        coloured += 1
        vertices, faces, _ = read_obj(source / "model.obj")
        albedo = area_weighted_albedo(vertices, faces, read_appearance(source))
        kd = [line.split()[1:4] for line in (obj.parent / "model.mtl").read_text().splitlines()
              if line.startswith("Kd ")]
        np.testing.assert_allclose(np.asarray(kd, float).mean(axis=0), albedo, atol=0.01)
    assert coloured >= 1  # the demo has vertex-coloured models (mug_002, bowl_002)


# --- 2. pose_data.py: SPD's Umeyama poses against kgdata's labels ------------------------

def test_spd_annotation_recovers_kgdata_poses(data_dir, labels):
    mug_meta = pickle.loads((data_dir / "obj_models" / "mug_meta.pkl").read_bytes())
    worst = np.zeros(3)
    for split in ("train", "val"):
        annotated = spd_labels(data_dir, split)
        assert len(annotated) == 10  # SPD kept every frame of the split
        for name, gts in annotated.items():
            listed = {i for i, inst in labels[name].items() if inst.class_id}
            assert set(gts["instance_ids"]) <= listed
            for k, inst_id in enumerate(gts["instance_ids"]):
                inst = labels[name][inst_id]
                scale = inst.scale
                rotation, translation = inst.sRT[:3, :3] / scale, inst.sRT[:3, 3]
                if inst.class_id == MUG:  # SPD's relabel into its mug frame
                    shift, s0 = mug_meta[inst.model_id]
                    translation, scale = translation - scale * rotation @ shift, scale / s0
                assert gts["class_ids"][k] == inst.class_id
                assert gts["model_list"][k] == inst.model_id
                assert list(gts["bboxes"][k]) == list(inst.bbox)
                errors = (rotation_error(gts["rotations"][k], rotation, inst.class_id),
                          1000 * np.linalg.norm(gts["translations"][k] - translation),
                          100 * abs(gts["scales"][k] / scale - 1))
                worst = np.maximum(worst, errors)
    assert worst[0] < 0.3 and worst[1] < 1.0 and worst[2] < 0.3, worst  # deg, mm, %


# --- 3 and 6. PoseDataset against ShardReader.samples("spd") ------------------------------

@pytest.fixture(scope="module")
def spd_tuples(spd, data_dir, export):
    """SPD's ``PoseDataset`` (CAMERA, evaluation mode) tuples of every instance of every val
    frame: {``<scene>/<frame>/<inst_id>`` of the source frame: tuple}. Its one draw that
    picks the instance (``random.randint``) is steered by seeding ``random``."""
    sources = json.loads((export / "export.json").read_text())["frames"]
    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.chdir(data_dir)  # PoseDataset reads assets/mean_points_emb.npy from the CWD
    try:
        dataset = spd.pose_dataset.PoseDataset("CAMERA", "test", str(data_dir), 1024, 192)
        out = {}
        for index, path in enumerate(dataset.img_list):
            name = path.split("/", 1)[1]
            gts = pickle.loads((data_dir / f"{path}_label.pkl").read_bytes())
            for k, inst_id in enumerate(gts["instance_ids"]):
                n = len(gts["instance_ids"])
                seed = next(s for s in count() if random.Random(s).randint(0, n - 1) == k)
                random.seed(seed)
                np.random.seed(seed)
                out[f"{sources[name]}/{inst_id}"] = tuple(
                    np.asarray(v) for v in dataset[index])
    finally:
        monkeypatch.undo()
    return out


def camera_pixels(points: np.ndarray) -> list[tuple[int, int]]:
    """(row, col) of camera-frame points (P, 3) under CAMERA's intrinsics."""
    fx, fy, cx, cy = 577.5, 577.5, 319.5, 239.5
    cols = np.rint(points[:, 0] * fx / points[:, 2] + cx).astype(int)
    rows = np.rint(points[:, 1] * fy / points[:, 2] + cy).astype(int)
    return list(zip(rows.tolist(), cols.tolist(), strict=True))


def residual_mm(srt: np.ndarray, nocs_points: np.ndarray, points: np.ndarray) -> float:
    """Median distance (mm) between ``sRT · nocs`` and the observed points."""
    posed = nocs_points @ srt[:3, :3].T + srt[:3, 3]
    return float(1000 * np.median(np.linalg.norm(posed - points, axis=1)))


def test_spd_pose_dataset_reads_every_val_instance_and_its_poses_fit(spd_tuples, export):
    prior_stack = np.load(export / "assets" / "mean_points_emb.npy")
    assert len(spd_tuples) >= 10
    for key, (points, rgb, choose, cat_id, _, prior, srt, nocs_points) in spd_tuples.items():
        assert points.shape == (1024, 3) and rgb.shape == (3, 192, 192), key
        assert choose.shape == (1024,) and 0 <= choose.min() and choose.max() < 192 * 192
        np.testing.assert_array_equal(prior, prior_stack[cat_id])
        assert residual_mm(srt, nocs_points, points) < 2.0, key


@pytest.fixture(scope="module")
def kgdata_tuples(demo_run):
    """{key: (spd tuple, reader sample)} of the val shards."""
    reader = ShardReader(demo_run / "shards", split="val")
    samples = reader.samples("spd")
    out = {reader[i]["key"]: (samples[i], reader[i]) for i in range(len(reader))}
    reader.close()
    return out


def test_kgdata_spd_tuples_equal_spd_pose_dataset(spd_tuples, kgdata_tuples):
    assert set(spd_tuples) == set(kgdata_tuples)
    common_points = 0
    for key, theirs in spd_tuples.items():
        ours, sample = kgdata_tuples[key]
        points, rgb, choose, cat_id, model, prior, srt, nocs_points = ours
        class_id = int(cat_id) + 1
        assert int(cat_id) == int(theirs[3]), key
        np.testing.assert_allclose(rgb, theirs[1], rtol=0, atol=1e-5, err_msg=key)
        np.testing.assert_allclose(prior, theirs[5], rtol=0, atol=1e-6, err_msg=key)
        # SPD samples the mesh itself: the same surface, other points (1024 of each)
        np.testing.assert_allclose(2 * np.abs(model).max(0), 2 * np.abs(theirs[4]).max(0),
                                   atol=0.01, err_msg=key)
        assert mean_chamfer(model, theirs[4]) < 0.02, key
        scale, their_scale = np.cbrt(np.linalg.det(srt[:3, :3])), np.cbrt(
            np.linalg.det(theirs[6][:3, :3]))
        assert rotation_error(srt[:3, :3] / scale, theirs[6][:3, :3] / their_scale,
                              class_id) < 0.3, key
        assert 1000 * np.linalg.norm(srt[:3, 3] - theirs[6][:3, 3]) < 1.0, key
        # mugs: SPD's s0 comes from 1024 sampled points, kgdata's from the bbox
        assert abs(scale / their_scale - 1) < (0.01 if class_id == MUG else 0.003), key
        assert residual_mm(srt, nocs_points, points) < 2.0, key
        # the same pixels give the same point, NOCS coordinate and crop index
        theirs_at = {p: i for i, p in enumerate(camera_pixels(theirs[0]))}
        pairs = [(i, theirs_at[tuple(p)]) for i, p in enumerate(sample["pixels"].tolist())
                 if tuple(p) in theirs_at]
        assert pairs, key
        ours_i, theirs_i = np.array(pairs).T
        np.testing.assert_allclose(points[ours_i], theirs[0][theirs_i], atol=1e-6)
        np.testing.assert_array_equal(choose[ours_i], theirs[2][theirs_i])
        np.testing.assert_allclose(nocs_points[ours_i], theirs[7][theirs_i], atol=0.01)
        common_points += len(pairs)
    assert common_points > 1000


# --- 4. compute_mAP: kgdata's tuples as predictions against SPD's ground truth -------------

def test_kgdata_poses_score_full_map_against_spd_ground_truth(spd, data_dir, export, labels,
                                                               kgdata_tuples, tmp_path):
    sources = json.loads((export / "export.json").read_text())["frames"]
    models = pickle.loads((data_dir / "obj_models" / "camera_val.pkl").read_bytes())
    results = []
    for name, gts in spd_labels(data_dir, "val").items():
        keys = [f"{sources[name]}/{i}" for i in gts["instance_ids"]]
        gt_rts = np.stack([np.vstack([np.hstack([s * r, t[:, None]]), [0, 0, 0, 1]]) for s, r, t
                           in zip(gts["scales"], gts["rotations"], gts["translations"],
                                  strict=True)])
        ours = [kgdata_tuples[k][0] for k in keys]
        results.append({
            "gt_class_ids": np.array(gts["class_ids"]), "gt_RTs": gt_rts,
            # SPD's sizes: 2 max |model points| of its own samples (annotate_test_data)
            "gt_scales": np.stack([2 * np.abs(models[m]).max(0) for m in gts["model_list"]]),
            "gt_handle_visibility": np.array([int(labels[name][i].handle_visible is not False)
                                              for i in gts["instance_ids"]]),
            "pred_class_ids": np.array([int(t[3]) + 1 for t in ours]),
            "pred_RTs": np.stack([t[6].astype(np.float64) for t in ours]),
            "pred_scales": np.stack([2 * np.abs(t[4]).max(0) for t in ours]),
            "pred_scores": np.ones(len(ours))})
    iou_aps, pose_aps, _, _ = spd.utils.compute_mAP(
        results, str(tmp_path), degree_thresholds=[5], shift_thresholds=[2],
        iou_3d_thresholds=[0.75])
    present = sorted({int(c) for r in results for c in r["gt_class_ids"]})
    assert MUG in present and len(present) >= 4
    for class_id in present:
        assert iou_aps[class_id, 0] == pytest.approx(1.0), SPD_ORDER[class_id - 1]
        assert pose_aps[class_id, 0, 0] == pytest.approx(1.0), SPD_ORDER[class_id - 1]


# --- 7. kgnet's graspable: the frames' meaning ----------------------------------------------

def test_kgnet_graspable_is_the_frames_graspable_at_the_same_pixels(demo_run):
    reader = ShardReader(demo_run / "shards", split=None)
    samples = reader.samples("kgnet")
    frames: dict[str, dict] = {}
    graspable, labelled = [], 0
    for i in range(len(reader)):
        sample = reader[i]
        scene, frame, _ = sample["key"].split("/")
        path = demo_run / "graspness" / scene / f"{frame}_graspness.npz"
        if f"{scene}/{frame}" not in frames:
            frames[f"{scene}/{frame}"] = read_graspness(path) if path.is_file() else None
        labels_ = frames[f"{scene}/{frame}"]
        ours = samples[i][10]
        rows, cols = sample["pixels"][:, 0], sample["pixels"][:, 1]
        expected = (np.zeros(len(rows), bool) if labels_ is None
                    else labels_["graspable_map"][rows, cols])
        np.testing.assert_array_equal(ours, expected, err_msg=sample["key"])
        graspable.append(ours)
        labelled += labels_ is not None
    reader.close()
    share = np.concatenate(graspable).mean()
    assert labelled and 0.05 < share < 0.95, share
