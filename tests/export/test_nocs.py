"""``kgdata export nocs``: the released CAMERA layout read back with the released loaders'
conventions (written out here), the z mirror of the models against the NOCS maps, SPD's mug
frame priors, and bad runs refused before any file is written."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from kgdata.config import NocsExportConfig
from kgdata.errors import KgdataError
from kgdata.export.nocs import material_colours, recolour_mtl
from kgdata.export.stage import run_export_nocs
from kgdata.geometry import backproject_pixels, umeyama
from kgdata.io.models import read_obj as read_kgdata_obj
from tests.export_fixtures import SHAPENET, _copy_scenes

CAMERA_K = (577.5, 577.5, 319.5, 239.5)
OPTIONS = NocsExportConfig(remainder="drop", val_fraction=0.5, seed=2)


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("export") / "data"
    return out, run_export_nocs(OPTIONS, run[0], out)


# --- the released loaders' conventions, as their code reads the files --------------------

def load_camera_frame(prefix: str) -> dict:
    """NOCS ``load_image/load_depth/load_mask/load_coord`` and SPD ``load_depth`` semantics."""
    color = cv2.imread(prefix + "_color.png")[:, :, :3][:, :, ::-1]
    depth = cv2.imread(prefix + "_depth.png", -1)
    if depth.ndim == 3:
        depth = np.uint16(depth[:, :, 1] * 256) + np.uint16(depth[:, :, 2])
    mask = cv2.imread(prefix + "_mask.png")[:, :, 2]
    coord = cv2.imread(prefix + "_coord.png")[:, :, :3][:, :, (2, 1, 0)].astype(np.float64) / 255
    coord[:, :, 2] = 1 - coord[:, :, 2]
    meta = [line.strip().split(" ") for line in open(prefix + "_meta.txt")]
    return {"color": color, "depth": depth, "mask": mask, "coord": coord - 0.5, "meta": meta}


def composed_path(data_root: Path, name: str) -> Path:
    """Where ``load_composed_depth`` looks: CAMERA/ -> camera_full_depths/."""
    return data_root / "camera_full_depths" / f"{name}_composed.png"


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``v`` and ``f`` lines, as the SPD/NOCS OBJ loaders parse them."""
    vertices, faces = [], []
    for line in open(path):
        parts = line.split()
        if parts and parts[0] == "v":
            vertices.append([float(v) for v in parts[1:4]])
        elif parts and parts[0] == "f":
            faces.append([int(p.split("/")[0]) - 1 for p in parts[1:4]])
    return np.array(vertices), np.array(faces)


def test_every_folder_has_ten_frames_and_the_lists_name_them(exported, run):
    out, record = exported
    listed_total = 0
    for split in ("train", "val"):
        folders = sorted((out / "CAMERA" / split).iterdir()) if (out / "CAMERA" / split).is_dir() \
            else []
        assert [f.name for f in folders] == [f"{n:05d}" for n in range(len(folders))]
        for folder in folders:
            assert sorted(p.name[:4] for p in folder.glob("*_meta.txt")) == \
                [f"{n:04d}" for n in range(10)]
        if folders:
            lines = (out / "CAMERA" / f"{split}_list_all.txt").read_text().split()
            # SPD's create_img_list: frame i of the split is folder i // 10, image i % 10
            assert lines == [f"{split}/{i // 10:05d}/{i % 10:04d}"
                             for i in range(10 * len(folders))]
            listed_total += len(lines)
    # every rendered frame is exported once or listed as dropped (the last, partial folder)
    sources = list(record["frames"].values())
    assert len(sources) == len(set(sources)) == listed_total
    assert len(sources) + len(record["dropped"]) == 24
    assert len(record["dropped"]) <= 18
    for split in ("train", "val"):
        assert sum(name.startswith(split) for name in record["frames"]) % 10 == 0
    assert not list(out.parent.glob(".*partial*"))


def test_exported_frames_decode_and_recover_every_pose(exported, run):
    out, record = exported
    scenes = run[0] / "scenes"
    checked, worst = 0, [0.0, 0.0]
    for name, source in record["frames"].items():
        frame = load_camera_frame(str(out / "CAMERA" / name))
        assert frame["depth"].dtype == np.uint16 and frame["mask"].shape == (480, 640)
        composed = cv2.imread(str(composed_path(out, name)), -1)
        assert composed.dtype == np.uint16 and composed.shape == (480, 640)
        on = frame["depth"] > 0
        assert np.array_equal(composed[on], frame["depth"][on]) and (composed > 0).sum() > on.sum()
        label = json.loads((scenes / f"{source}_label.json").read_text())["instances"]
        assert [m[:2] for m in frame["meta"]] == [[str(i["inst_id"]), str(i["class_id"])]
                                                  for i in label]
        v, u = np.mgrid[0:480, 0:640]
        fx, fy, cx, cy = CAMERA_K
        for meta, inst in zip(frame["meta"], label, strict=True):
            assert meta[2] == SHAPENET[inst["category"]] and meta[3] == inst["model_id"]
            where = (frame["mask"] == inst["inst_id"]) & on
            if where.sum() < 500:
                continue
            z = frame["depth"][where] / 1000.0
            points = backproject_pixels(v[where], u[where], z, fx, fy, cx, cy)
            s, r, t = umeyama(frame["coord"][where], points)
            r_true = np.array(inst["R"])
            if inst["category"] in ("bottle", "bowl", "can"):
                angle = np.arccos(np.clip(r_true[:, 1] @ r[:, 1], -1, 1))
            else:
                angle = np.arccos(np.clip((np.trace(r_true.T @ r) - 1) / 2, -1, 1))
            error_cm = np.linalg.norm(t - np.array(inst["t"])) * 100
            worst = [max(worst[0], np.degrees(angle)), max(worst[1], error_cm)]
            assert abs(s / inst["scale"] - 1) < 0.01
            checked += 1
    print(f"\n{checked} instances: max rotation {worst[0]:.3f} deg, translation {worst[1]:.3f} cm")
    assert checked >= 40 and worst[0] <= 0.3 and worst[1] <= 0.1


def test_frame_files_are_linked_not_duplicated(exported, run):
    out, record = exported
    name, source = next(iter(record["frames"].items()))
    for suffix in ("color", "depth", "mask", "coord"):
        a, b = out / "CAMERA" / f"{name}_{suffix}.png", run[0] / "scenes" / f"{source}_{suffix}.png"
        assert os.stat(a).st_ino == os.stat(b).st_ino
    assert record["files"]["copy"] == 0 and record["files"]["link"] == 5 * len(record["frames"])


def test_models_are_mirrored_in_z_as_released(exported, run):
    out, record = exported
    scenes = run[0] / "scenes"
    models = {}
    for split in ("train", "val"):
        for obj in (out / "obj_models" / split).glob("*/*/model.obj"):
            models[obj.parent.name] = obj
            synset, model_id = obj.parent.parent.name, obj.parent.name
            category = model_id.rsplit("_", 1)[0]
            assert synset == SHAPENET[category]
            exported_v, exported_f = read_obj(obj)
            source_v, source_f = read_obj(scenes / "models" / "meshes" / category / model_id /
                                          "model.obj")
            # the released preprocessing's flip gives kgdata's NOCS-frame model back
            np.testing.assert_allclose(exported_v * [1, 1, -1], source_v, atol=1e-6)
            assert np.array_equal(exported_f, source_f[:, ::-1])
            source = scenes / "models" / "meshes" / category / model_id
            assert {len(line.split()) for line in obj.read_text().splitlines()
                    if line.startswith("v ")} == {4}  # v x y z: SPD reads every number
            vertices, faces, extra = read_kgdata_obj(source / "model.obj")
            for file in [*source.glob("model.mtl"), *source.glob("texture_*.png")]:
                if file.name == "model.mtl" and extra["colors"] is not None:
                    colours = material_colours(vertices, faces, extra["colors"],
                                               extra["face_material"])
                    assert (obj.parent / file.name).read_text() == recolour_mtl(
                        file.read_text(), colours)  # the vertex colours, carried in Kd
                else:
                    assert (obj.parent / file.name).read_bytes() == file.read_bytes()
            bbox = np.loadtxt(obj.parent / "bbox.txt")
            np.testing.assert_allclose(bbox, [exported_v.max(0), exported_v.min(0)], atol=1e-9)
    assert set(models) >= {"camera_000", "mug_000", "laptop_000"}
    for split in ("train", "val"):  # SPD's preprocessing lists every synset folder of a split
        assert all((out / "obj_models" / split / s).is_dir() for s in SHAPENET.values())
        assert (out / "CAMERA" / f"{split}_list_all.txt").is_file()
    # the camera is not mirror-symmetric in z: an export without the mirror would fail above
    source_v, _ = read_obj(scenes / "models" / "meshes" / "camera" / "camera_000" / "model.obj")
    mirror_gap = cKDTree(source_v).query(source_v * [1, 1, -1])[0].max()
    assert mirror_gap > 0.02
    # and against the NOCS map: the observed NOCS points of a camera lie on the z-flipped
    # exported model, not on the exported model as it is
    mesh = trimesh.load(models["camera_000"], process=False, force="mesh")
    surface = trimesh.sample.sample_surface(mesh, 40000, seed=0)[0]
    flipped, unflipped = cKDTree(surface * [1, 1, -1]), cKDTree(surface)
    for name in record["frames"]:
        frame = load_camera_frame(str(out / "CAMERA" / name))
        rows = [m for m in frame["meta"] if m[3] == "camera_000"]
        if rows and (frame["mask"] == int(rows[0][0])).sum() > 1500:
            nocs = frame["coord"][frame["mask"] == int(rows[0][0])]
            near, far = flipped.query(nocs)[0], unflipped.query(nocs)[0]
            assert np.percentile(near, 95) < 0.01 < np.percentile(far, 95)
            break
    else:
        pytest.fail("no frame shows the camera model")


def test_spd_frame_priors_are_written_with_the_export(exported, run):
    out, _ = exported
    stack = np.load(out / "assets" / "mean_points_emb.npy")
    mug = np.load(run[0] / "priors" / "mug" / "model.npy").astype(np.float64)
    # SPD's mug_meta definition, written out: shift x so that the body axis is at 0, then
    # scale by the diagonal of the origin-centred box
    shift = np.array([(mug[:, 2].min() - mug[:, 2].max()) / 2 - mug[:, 0].min(), 0, 0])
    scale = 1 / np.linalg.norm(2 * np.abs(mug + shift).max(0))
    np.testing.assert_allclose(stack[5], scale * (mug + shift), atol=1e-6)
    bottle = np.load(run[0] / "priors" / "bottle" / "model.npy")
    np.testing.assert_array_equal(stack[0], bottle)


# --- bad runs: refused before any file is written -----------------------------------------

def _refused(run_root: Path, out: Path, config: NocsExportConfig, words: str) -> None:
    with pytest.raises(KgdataError, match=words):
        run_export_nocs(config, run_root, out)
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))


def test_bad_runs_are_refused_before_anything_is_written(run, tmp_path):
    root = run[0]
    out = tmp_path / "out" / "data"
    (tmp_path / "out").mkdir()
    _refused(tmp_path, out, OPTIONS, "render stage is missing")
    _refused(root, out, NocsExportConfig(val_fraction=0.5, seed=2), "not a multiple of 10")
    _refused(root, out, NocsExportConfig(repack=False), "exactly 10")
    copy = _copy_scenes(root, tmp_path)
    camera = copy / "scenes" / "00001" / "scene_camera.json"
    settings = json.loads(camera.read_text())
    camera.write_text(json.dumps({**settings, "fx": 600.0}))
    _refused(copy, out, OPTIONS, "mixed intrinsics")
    camera.write_text(json.dumps(settings))
    label = copy / "scenes" / "00002" / "0003_label.json"
    data = json.loads(label.read_text())
    data["instances"][0].update(category="teapot", synset="00000000")
    label.write_text(json.dumps(data))
    _refused(copy, out, OPTIONS, "teapot")
    teapot = OPTIONS.model_copy(update={"synsets": {"teapot": "04398044"}})
    record = run_export_nocs(teapot, copy, out)
    assert (out / "export.json").is_file() and record["frames"]
    _refused(copy, tmp_path / "fresh", teapot.model_copy(update={"remainder": "error"}), "drop")
    with pytest.raises(KgdataError, match="exists"):
        run_export_nocs(teapot, copy, out)
    before = (out / "export.json").read_bytes()
    run_export_nocs(teapot.model_copy(update={"force": True}), copy, out)
    assert (out / "export.json").read_bytes() != before  # replaced (its timings differ)
    (copy / "scenes" / "00003" / "0001_label.json").unlink()
    _refused(copy, tmp_path / "other", teapot, "incomplete")
