"""The render stage on samples/: NOCS format read back with the loaders' semantics, poses,
placement, lighting independence, determinism, resume, the layout warning and bad inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import fcl
import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import LightConfig, RenderConfig, VerifyConfig
from kgdata.errors import ConfigError, InputError
from kgdata.geometry import bvh_model
from kgdata.io.models import read_model
from kgdata.render.background import find_backgrounds, load_background
from kgdata.render.stage import run_render
from kgdata.verify import iou_3d
from kgdata.verify.stage import run_verify
from tests.conftest import TABLE
from tests.render_fixtures import frames_of, load_frame, make_config, similarity


def test_render_warns_when_frames_per_scene_is_not_ten(run):
    _, report = run
    assert any("frames_per_scene = 6" in w for w in report["warnings"]["layout"])
    assert RenderConfig(models=[TABLE], backgrounds=[TABLE]).layout_warnings() == []


def test_every_frame_decodes_and_poses_match(rendered):
    out, _, report = rendered
    assert report["frames_written"] >= 3 and not report["failed"]
    camera = json.loads((out / "00000" / "scene_camera.json").read_text())
    k = np.array(camera["K"])
    checked, errors = 0, []
    for prefix in frames_of(out):
        frame = load_frame(prefix)
        h, w = frame["mask"].shape
        assert (w, h) == (640, 480) and frame["depth"].dtype == np.uint16
        ids = [int(m[0]) for m in frame["meta"]]
        assert set(np.unique(frame["mask"])) <= set(ids) | {255}
        assert len(ids) < 20 and all(len(m) == 4 for m in frame["meta"])
        v, u = np.mgrid[0:h, 0:w]
        for inst in frame["label"]["instances"]:
            where = (frame["mask"] == inst["inst_id"]) & (frame["depth"] > 0)
            assert where.sum() == inst["visible_px"]
            if where.sum() < 500:
                continue
            z = frame["depth"][where] / 1000.0
            points = np.column_stack([(u[where] - k[0, 2]) * z / k[0, 0],
                                      (v[where] - k[1, 2]) * z / k[1, 1], z])
            s, r, t = similarity(frame["coord"][where].astype(float), points)
            srt = np.array(inst["sRT"])
            r_true = np.array(inst["R"])
            symmetric = inst["category"] in ("bottle", "bowl", "can")
            angle = (np.arccos(np.clip(r_true[:, 1] @ r[:, 1], -1, 1)) if symmetric else
                     np.arccos(np.clip((np.trace(r_true.T @ r) - 1) / 2, -1, 1)))
            estimate = np.eye(4)
            estimate[:3, :3], estimate[:3, 3] = s * r, t
            iou = iou_3d(srt, estimate, np.array(inst["size"]), symmetric)
            errors.append((np.degrees(angle), np.linalg.norm(t - srt[:3, 3]) * 100,
                           abs(s / inst["scale"] - 1), iou))
            checked += 1
    errors = np.array(errors)
    print(f"\n{checked} instances: max rotation {errors[:, 0].max():.3f} deg, max translation "
          f"{errors[:, 1].max():.3f} cm, max scale error {errors[:, 2].max():.4f}, "
          f"min IoU {errors[:, 3].min():.4f}")
    assert checked >= 8
    assert errors[:, 0].max() < 2.0 and errors[:, 1].max() < 1.0
    assert errors[:, 2].max() < 0.02 and errors[:, 3].min() >= 0.9


def test_format_conventions(rendered):
    out, _, _ = rendered
    frame = load_frame(frames_of(out)[0])
    on = frame["mask"] != 255
    # object depth only in _depth.png; composed = objects over the background
    assert (frame["depth"][~on] == 0).all()
    assert np.array_equal(frame["depth"][on], frame["composed"][on])
    background = load_background(find_backgrounds(TABLE)[0], 640, 480)
    bg_mm = np.round(background.depth * 1000).astype(np.uint16)
    assert np.array_equal(frame["composed"][~on], bg_mm[~on])
    # the background keeps its pixels but for shadows, which only darken it, and the
    # anti-aliased, sensor-blurred rim within 3 px of the objects
    away = ~cv2.dilate(on.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    assert (frame["color"][away] <= background.color[away]).all()
    assert (frame["color"][away] == background.color[away]).all(axis=1).mean() > 0.5
    # objects are in front of the background where they are shown
    assert (frame["composed"][on] <= np.where(bg_mm[on] > 0, bg_mm[on], 65535)).all()
    assert (frame["coord"][on] >= -0.5).all() and (frame["coord"][on] <= 0.5).all()
    for m, inst in zip(frame["meta"], frame["label"]["instances"], strict=True):
        assert [int(m[0]), int(m[1]), m[3]] == [inst["inst_id"], inst["class_id"],
                                                inst["model_id"]]
        assert m[2] == {"bottle": "02876657", "bowl": "02880940", "camera": "02942699",
                        "can": "02946921", "laptop": "03642806", "mug": "03797390"}[
                            inst["category"]]
    assert (out / "00000" / "contact_sheet.png").is_file()


def posed_meshes(label: dict, root: Path) -> list[trimesh.Trimesh]:
    meshes = []
    for inst in label["instances"]:
        mesh = read_model(root / inst["model_path"]).mesh()
        mesh.apply_transform(np.array(inst["sRT"]))
        meshes.append(mesh)
    return meshes


def fcl_object(mesh: trimesh.Trimesh) -> fcl.CollisionObject:
    return fcl.CollisionObject(bvh_model(mesh.vertices, mesh.faces), fcl.Transform())


def test_objects_rest_on_the_plane_without_intersecting(rendered):
    out, _, _ = rendered
    plane = json.loads((out / "00000" / "scene_camera.json").read_text())["plane"]
    truth = json.loads((TABLE / "plane.json").read_text())
    assert np.degrees(np.arccos(np.dot(plane["normal"], truth["normal"]))) < 1.0
    assert abs(plane["offset"] - truth["offset"]) < 0.005
    for prefix in frames_of(out):
        meshes = posed_meshes(json.loads(Path(f"{prefix}_label.json").read_text()), out)
        for mesh in meshes:
            height = mesh.vertices @ np.array(plane["normal"]) + plane["offset"]
            assert abs(height.min()) < 0.002  # bottom within 2 mm of the plane
        objects = [fcl_object(m) for m in meshes]
        for i in range(len(objects)):
            for j in range(i + 1, len(objects)):
                assert not fcl.collide(objects[i], objects[j], fcl.CollisionRequest(),
                                       fcl.CollisionResult()), f"{prefix}: {i} hits {j}"


def test_nocs_map_unchanged_by_lighting(sample_models, rendered, tmp_path):
    out, _, _ = rendered
    dark = LightConfig(ambient=(0.02, 0.05), sun=(0.05, 0.1), point=(0.0, 0.01), tint=0.5)
    run_render(make_config(sample_models, frames=2, lights=dark), tmp_path, LocalExecutor(1))
    for name in ("0000", "0001"):
        for suffix in ("coord.png", "mask.png", "depth.png"):
            assert (tmp_path / "00000" / f"{name}_{suffix}").read_bytes() == (
                out / "00000" / f"{name}_{suffix}").read_bytes()
        assert (tmp_path / "00000" / f"{name}_color.png").read_bytes() != (
            out / "00000" / f"{name}_color.png").read_bytes()


def test_same_seed_same_bytes_any_workers_and_resume(sample_models, rendered, tmp_path):
    out, config, _ = rendered
    config = make_config(sample_models, frames=6, frames_per_scene=2)
    first = tmp_path / "a"
    run_render(config, first, LocalExecutor(1))
    second = tmp_path / "b"
    report = run_render(config, second, LocalExecutor(2))
    assert report["counts"]["done"] == 3
    files = sorted(p.relative_to(first) for p in first.glob("0*/*") if p.name != "scene.json")
    assert len(files) > 20
    for name in files:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    # resume: everything is skipped, a scene without its record is redone identically
    before = (first / "00001" / "0001_color.png").read_bytes()
    (first / "00001" / "scene.json").unlink()
    report = run_render(config, first, LocalExecutor(1))
    assert report["counts"] == {"done": 1, "skipped": 2, "failed": 0}
    assert (first / "00001" / "0001_color.png").read_bytes() == before


def test_depth_noise_is_deterministic_and_small(sample_models, tmp_path):
    config = make_config(sample_models, frames=1, depth_noise="kinect")
    run_render(config, tmp_path / "a", LocalExecutor(1))
    run_render(config, tmp_path / "b", LocalExecutor(1))
    a = cv2.imread(str(tmp_path / "a" / "00000" / "0000_depth.png"), -1).astype(int)
    b = cv2.imread(str(tmp_path / "b" / "00000" / "0000_depth.png"), -1)
    assert np.array_equal(a, b)
    report = run_verify(VerifyConfig(), tmp_path / "a", LocalExecutor(1))
    assert report["instances"] and report["worst"]["translation_cm"] < 2.0


# --- bad inputs -----------------------------------------------------------------------------

def background_copy(tmp_path: Path, name: str) -> Path:
    folder = tmp_path / name
    folder.mkdir()
    for file in ("color.png", "depth.png", "intrinsics.json"):
        shutil.copy(TABLE / file, folder / file)
    return folder


def test_bad_backgrounds_are_reported(sample_models, tmp_path):
    no_depth = background_copy(tmp_path, "no_depth")
    (no_depth / "depth.png").unlink()
    wrong_size = background_copy(tmp_path, "wrong_size")
    depth = cv2.imread(str(TABLE / "depth.png"), -1)
    cv2.imwrite(str(wrong_size / "depth.png"), depth[:240, :320])
    no_plane = background_copy(tmp_path, "no_plane")
    rng = np.random.default_rng(0)
    cv2.imwrite(str(no_plane / "depth.png"), rng.integers(300, 5000, (480, 640), np.uint16))
    with pytest.raises(InputError) as error:
        run_render(make_config(sample_models, backgrounds=[no_depth, wrong_size, no_plane]),
                   tmp_path / "out", LocalExecutor(1))
    text = str(error.value)
    assert "no depth image" in text
    assert "depth is 320x240 but the colour image is 640x480" in text
    assert "no usable table plane" in text
    # a usable background among them: the others are skipped with their reasons
    report = run_render(make_config(sample_models, frames=1, backgrounds=[no_depth, TABLE]),
                        tmp_path / "out2", LocalExecutor(1))
    assert report["frames_written"] == 1
    assert "no depth image" in report["backgrounds_skipped"]["no_depth"]


def test_raw_or_empty_model_folders_are_refused_before_any_work(raw_models, tmp_path):
    with pytest.raises(InputError, match="holds raw meshes, not normalised models: normalise "
                       "them first") as raw:
        run_render(make_config(raw_models), tmp_path / "out", LocalExecutor(1))
    assert str(raw_models) in str(raw.value)
    (tmp_path / "empty" / "can").mkdir(parents=True)
    with pytest.raises(InputError, match="holds no normalised models"):
        run_render(make_config(tmp_path / "empty"), tmp_path / "out", LocalExecutor(1))
    assert not (tmp_path / "out").exists()


def test_missing_models_and_impossible_placement(sample_models, tmp_path):
    with pytest.raises(InputError, match="model folder not found"):
        run_render(make_config(tmp_path / "nowhere"), tmp_path / "out", LocalExecutor(1))
    with pytest.raises(ConfigError, match="no distractor model"):
        run_render(make_config(sample_models, distractors=2), tmp_path / "out", LocalExecutor(1))
    crowded = make_config(sample_models, frames=1, objects=19, size="category",
                          size_jitter=0.0, placement_tries=20, min_objects=19)
    report = run_render(crowded, tmp_path / "out", LocalExecutor(1))
    assert report["counts"]["failed"] == 1 and report["frames_written"] == 0
    assert "could place only" in report["failed"][0]["reason"]
    # without the floor the frame keeps the objects that found room and names the others
    report = run_render(crowded.model_copy(update={"min_objects": 1}), tmp_path / "out1",
                        LocalExecutor(1))
    assert report["frames_written"] == 1
    scene = json.loads((tmp_path / "out1" / "00000" / "scene.json").read_text())
    left_out = [w for w in scene["warnings"] if "left out: no room" in w]
    dropped = [w for w in scene["warnings"] if "dropped" in w]
    kept = len((tmp_path / "out1" / "00000" / "0000_meta.txt").read_text().splitlines())
    assert left_out and 1 <= kept < 19
    assert kept + len(left_out) + len(dropped) == 19
