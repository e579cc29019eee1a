"""``kgdata export nocs``: the released CAMERA layout read back with the released loaders'
conventions (written out here), the z mirror of the models against the NOCS maps, SPD's mug
frame, and bad runs refused before any file is written."""

from __future__ import annotations

import json
import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io as scipy_io
import trimesh
from scipy.spatial import cKDTree
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.config import GraspNetExportConfig, NocsExportConfig, PriorConfig, RenderConfig
from kgdata.errors import KgdataError
from kgdata.export.nocs import material_colours, recolour_mtl
from kgdata.export.stage import run_export_graspnet, run_export_nocs
from kgdata.geometry import backproject_pixels, umeyama
from kgdata.io.models import read_obj as read_kgdata_obj
from kgdata.io.priors import CategoryPrior, write_category
from kgdata.prior.stage import write_aggregates
from kgdata.render.stage import run_render
from tests.conftest import link_sample_meshes

REPO = Path(__file__).resolve().parents[1]
TABLE = REPO / "samples" / "backgrounds" / "table_000"
SUBSET = ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000", "can/can_001",
          "laptop/laptop_000", "mug/mug_000")
#: ShapeNet synsets of the six categories (the released CAMERA meta.txt column 3).
SHAPENET = {"bottle": "02876657", "bowl": "02880940", "camera": "02942699", "can": "02946921",
            "laptop": "03642806", "mug": "03797390"}
CAMERA_K = (577.5, 577.5, 319.5, 239.5)
OPTIONS = NocsExportConfig(remainder="drop", val_fraction=0.5, seed=2)


def synthetic_prior(category: str, points: np.ndarray) -> CategoryPrior:
    deltas = np.zeros((2, len(points), 3), np.float32)
    return CategoryPrior(category, points.astype(np.float32), points.astype(np.float32),
                         np.zeros((2, len(points), 3), np.float32), deltas,
                         np.zeros((len(points), 3)), np.zeros((len(points), 3)),
                         [{"key": "a", "points_sha256": "0"}, {"key": "b", "points_sha256": "1"}],
                         {"options": PriorConfig(points=len(points)).model_dump(mode="json")})


def mug_points(n: int = 4000, seed: int = 0) -> np.ndarray:
    """A mug in the NOCS frame, from geometry: body a cylinder of radius 0.3 and height 0.7
    about y through (0, 0, 0), handle a bar from x = 0.3 to 0.5 (then bbox-centred and scaled
    to diagonal 1)."""
    rng = np.random.default_rng(seed)
    angle, height = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.35, 0.35, n)
    body = np.column_stack([0.3 * np.cos(angle), height, 0.3 * np.sin(angle)])
    handle = np.column_stack([rng.uniform(0.3, 0.5, n // 4), rng.uniform(-0.15, 0.15, n // 4),
                              rng.uniform(-0.03, 0.03, n // 4)])
    points = rng.permutation(np.vstack([body, handle]))
    return (points - MUG_CENTRE) / MUG_DIAGONAL


#: The bbox of that mug before normalisation: x -0.3..0.5, y -0.35..0.35, z -0.3..0.3.
MUG_CENTRE, MUG_DIAGONAL = np.array([0.1, 0.0, 0.0]), float(np.linalg.norm([0.8, 0.7, 0.6]))


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, dict]:
    """A run folder: 24 frames rendered 6 per scene (not CAMERA's 10), and priors."""
    raw = link_sample_meshes(tmp_path_factory.mktemp("raw") / "meshes", SUBSET)
    root = tmp_path_factory.mktemp("run")
    config = RenderConfig(models=[raw], backgrounds=[TABLE], frames=24, frames_per_scene=6,
                          objects=4, min_visible_px=150, seed=4, contact_sheet=False)
    report = run_render(config, root / "scenes", LocalExecutor(2))
    assert report["frames_written"] == 24
    rng = np.random.default_rng(1)
    for name in SHAPENET:
        points = mug_points(32, 3)[:32] if name == "mug" else rng.uniform(-0.3, 0.3, (32, 3))
        write_category(root / "priors" / name, synthetic_prior(name, points))
    return root, report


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


def test_render_warns_when_frames_per_scene_is_not_ten(run):
    _, report = run
    assert any("frames_per_scene = 6" in w for w in report["warnings"]["layout"])
    assert RenderConfig(models=[TABLE], backgrounds=[TABLE]).layout_warnings() == []


# --- SPD's mug frame ------------------------------------------------------------------------

def test_mug_prior_in_spd_frame_maps_back_and_is_body_centred(tmp_path):
    nocs_mug = mug_points()
    priors = tmp_path / "priors"
    write_category(priors / "mug", synthetic_prior("mug", nocs_mug[:1024]))
    write_aggregates(priors, PriorConfig(points=1024))
    spd = np.load(priors / "spd" / "mean_points_emb.npy")[5].astype(np.float64)
    meta = json.loads((priors / "spd" / "mug_meta.json").read_text())
    kgdata_nocs = np.load(priors / "mean_points_emb.npy")[5].astype(np.float64)
    np.testing.assert_allclose(spd / meta["scale"] - np.array(meta["shift"]), kgdata_nocs,
                               atol=1e-6)
    # geometry: the body axis (x = 0 before normalisation, -0.1 / D after) goes to x = 0, so
    # the shift is 0.1 / D; the body then spans x -0.3 / D.., and the origin-centred box
    # 2 * (0.5, 0.35, 0.3) / D is scaled to diagonal 1
    assert abs(meta["shift"][0] - 0.1 / MUG_DIAGONAL) < 0.005
    half = 2 * np.linalg.norm([0.5, 0.35, 0.3])
    assert abs(spd[:, 0].min() + 0.3 / half) < 0.005 and abs(spd[:, 0].max() - 0.5 / half) < 0.005
    assert np.isclose(np.linalg.norm(2 * np.abs(spd).max(0)), 1.0, atol=1e-6)


@pytest.mark.real
def test_mug_prior_frame_matches_the_published_spd_prior(test_data):
    from kgdata.io.priors import spd_mean_points_emb

    published = np.load(test_data / "shape_priors/spd_object_deformnet/mean_points_emb.npy")
    mug = published[5].astype(np.float64)
    low, high = mug.min(0), mug.max(0)
    nocs_mug = (mug - (low + high) / 2) / np.linalg.norm(high - low)  # kgdata's frame
    spd, _, _ = spd_mean_points_emb({"mug": nocs_mug}, len(mug))
    assert abs(spd[5][:, 0].min() - (-0.20)) <= 0.03 and abs(spd[5][:, 0].max() - 0.38) <= 0.03
    chamfer = cKDTree(mug).query(spd[5])[0].mean() + cKDTree(spd[5]).query(mug)[0].mean()
    bbox_centred = cKDTree(mug).query(nocs_mug)[0].mean() + cKDTree(nocs_mug).query(mug)[0].mean()
    print(f"\nChamfer to SPD's mug prior: SPD frame {chamfer:.4f}, bbox-centred {bbox_centred:.4f}")
    assert chamfer < 0.03 < bbox_centred


# --- bad runs: refused before any file is written -----------------------------------------

def _copy_scenes(run_root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(run_root / "scenes", copy / "scenes", symlinks=True)
    return copy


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


def test_cli_exit_codes(run, tmp_path):
    from kgdata_cli.main import app

    runner = CliRunner()
    result = runner.invoke(app, ["export", "nocs", str(run[0]), "--out", str(tmp_path / "a")])
    assert result.exit_code == 2 and not (tmp_path / "a").exists()
    result = runner.invoke(app, ["export", "nocs", str(run[0]), "--out", str(tmp_path / "a"),
                                 "--remainder", "drop", "--link", "copy"])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "a" / "export.json").read_text())["files"]["link"] == 0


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


def test_cli_refuses_a_run_that_is_still_writing(run, tmp_path):
    import fcntl

    from kgdata_cli.main import app

    copy = _copy_scenes(run[0], tmp_path)
    with open(copy / ".kgdata.lock", "w") as handle:  # what kgdata run holds while it works
        handle.write("pid 1 since now\n")
        handle.flush()
        fcntl.flock(handle, fcntl.LOCK_EX)
        result = CliRunner().invoke(app, ["export", "nocs", str(copy), "--out",
                                          str(tmp_path / "a"), "--remainder", "drop"])
    assert result.exit_code == 2 and not (tmp_path / "a").exists()
