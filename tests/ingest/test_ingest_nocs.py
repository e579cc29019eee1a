"""``kgdata ingest nocs`` on the released CAMERA25 / REAL275 frames of the shared data."""

from __future__ import annotations

import filecmp
import os
import pickle
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import IngestNocsConfig, ShardConfig, VerifyConfig
from kgdata.errors import InputError
from kgdata.ingest.fit import pose_difference, similarity_matrix
from kgdata.ingest.stage import run_ingest_nocs
from kgdata.io.nocs import read_label
from kgdata.io.nocs_release import read_ground_truth
from kgdata.io.priors import write_category
from kgdata.shard.stage import run_shard
from kgdata.verify.stage import run_verify
from tests import conftest
from tests.prior_fixtures import synthetic_prior

RELEASED = conftest.test_data_root() / "nocs_released"
SPD = conftest.test_data_root().parent / "consumers" / "object-deformnet"
pytestmark = pytest.mark.skipif(not RELEASED.is_dir(),
                                reason=f"released NOCS frames not found at {RELEASED}")
REAL_INTRINSICS = np.array([[591.0125, 0, 322.525], [0, 590.16775, 244.11084], [0, 0, 1]])


@pytest.fixture(scope="module")
def ingested(tmp_path_factory) -> tuple[Path, dict]:
    """Every shared released frame ingested in this process."""
    out = tmp_path_factory.mktemp("ingest") / "run"
    return out, run_ingest_nocs(IngestNocsConfig(), RELEASED, out, LocalExecutor(1))


def released_tree(root: Path, parts=("CAMERA", "Real", "camera_full_depths", "gts")) -> Path:
    """A data root of links to the shared release's folders."""
    root.mkdir(parents=True, exist_ok=True)
    for part in parts:
        (root / part).symlink_to(RELEASED / part)
    return root


def symmetric(instance) -> bool:
    return instance.category in ("bottle", "bowl", "can") or instance.handle_visible is False


def test_camera_val_fits_match_the_ground_truth_pickles_within_1_deg_1_cm_1_percent(ingested):
    _, report = ingested
    compared = [i for i in report["instances"]
                if i["frame"].startswith("30000/") and "fit_vs_ground_truth" in i]
    with_colour = [p for p in sorted((RELEASED / "gts" / "val").glob("*.pkl"))
                   if (RELEASED / "CAMERA" / "val" / "00000" /
                       f"{p.stem[-4:]}_color.png").is_file()]
    assert len(compared) == sum(len(read_ground_truth(p)["gt_RTs"]) for p in with_colour) == 23
    for instance in compared:
        difference = instance["fit_vs_ground_truth"]
        assert difference["rotation_deg"] <= 1.0, instance
        assert difference["translation_cm"] <= 1.0, instance
        assert difference["scale_error"] <= 0.01, instance


def test_frames_with_ground_truth_are_labelled_with_its_poses(ingested):
    out, _ = ingested
    truth = read_ground_truth(RELEASED / "gts" / "val" / "results_val_00000_0000.pkl")
    labels = {i.inst_id: i for i in read_label(out / "scenes" / "30000" / "0000_label.json")}
    assert np.allclose(labels[1].sRT, truth["gt_RTs"][0])
    assert np.allclose(labels[2].sRT, truth["gt_RTs"][1])
    assert np.allclose(labels[1].size, truth["gt_scales"][0])


def spd_real_fits(split: str, runs: int = 5) -> tuple[list[int], list[list[np.ndarray]]]:
    """SPD's own ``process_data`` + ``align_nocs_to_depth`` on the shared REAL frame of
    ``split``, ``runs`` times (its RANSAC draws from numpy's global generator)."""
    if not SPD.is_dir():
        pytest.skip(f"SPD's code not found at {SPD}")
    sys.path[:0] = [str(SPD / "lib"), str(SPD / "preprocess")]
    try:
        import align
        import pose_data
        from utils import load_depth
    finally:
        del sys.path[:2]
    stem = str(RELEASED / "Real" / split / "scene_1" / "0000")
    depth = load_depth(stem)
    masks, coords, _, instance_ids, _, _ = pose_data.process_data(stem, depth)
    fits = []
    for seed in range(runs):
        np.random.seed(seed)
        scales, rotations, translations, _, _ = align.align_nocs_to_depth(
            masks, coords, depth, REAL_INTRINSICS, instance_ids, stem)
        fits.append([similarity_matrix(s, r, t)
                     for s, r, t in zip(scales, rotations, translations, strict=True)])
    return instance_ids, fits


def test_real_train_poses_equal_spds_align_nocs_to_depth_within_its_run_to_run_spread(ingested):
    out, _ = ingested
    instance_ids, fits = spd_real_fits("train")
    labels = {i.inst_id: i for i in read_label(out / "scenes" / "40001" / "0000_label.json")}
    assert sorted(labels) == sorted(instance_ids) == [1, 2, 3, 4, 5]
    for place, inst_id in enumerate(instance_ids):
        for fit in fits:
            difference = pose_difference(fit[place], labels[inst_id].sRT,
                                         symmetric(labels[inst_id]))
            assert difference["rotation_deg"] <= 1.0, (inst_id, difference)
            assert difference["translation_cm"] <= 0.1, (inst_id, difference)
            assert difference["scale_error"] <= 0.004, (inst_id, difference)


def test_a_real_frame_with_ground_truth_takes_it_and_records_how_far_the_fit_is(ingested):
    out, report = ingested
    truth = read_ground_truth(RELEASED / "gts" / "real_test" /
                              "results_real_test_scene_1_0000.pkl")["gt_RTs"]
    labels = read_label(out / "scenes" / "45001" / "0000_label.json")
    assert [i.inst_id for i in labels] == [1, 2, 3, 4, 5]
    for label, pose in zip(labels, truth, strict=True):
        assert np.allclose(label.sRT, pose)
    recorded = [i for i in report["instances"] if i["frame"] == "45001/0000"]
    assert all(i["pose_source"] == "ground_truth" for i in recorded)
    worst = max(i["fit_vs_ground_truth"]["rotation_deg"] for i in recorded)
    assert 1.0 < worst < 10.0  # real depth: SPD's fit is off NOCS's truth by up to 7.8 deg


def test_the_two_camera_frames_without_a_colour_image_are_recorded_and_skipped(ingested):
    out, report = ingested
    assert {f["key"] for f in report["failed"]} == {"30000/0006", "30000/0008"}
    assert all(f["path"].endswith("_color.png") for f in report["failed"])
    assert report["counts"]["done"] == 20
    assert not (out / "scenes" / "30000" / "0006_label.json").exists()


def test_ingested_frames_pass_verify(ingested):
    out, _ = ingested
    strict = run_verify(VerifyConfig(), out / "scenes", LocalExecutor(1))
    assert strict["frames"] == 20
    # NOCS's truth of the real test frame is not a depth fit: only it may miss the tight
    # tolerances, and it passes within what real depth allows (7.8 deg, 3.2 cm, 12 %)
    assert [f["key"] for f in strict["failed"]] in ([], ["45001/0000"])
    real_depth = VerifyConfig(max_rotation=10.0, max_translation=4.0, max_scale=0.15,
                              min_iou=0.5)
    assert run_verify(real_depth, out / "scenes", LocalExecutor(1))["ok"]


def write_box_models(root: Path) -> None:
    """``obj_models/val/<synset>/<model_id>/model.obj`` for every labelled line of the shared
    val metas: unit cubes (every NOCS value lies in them) shifted along z by 0.01 per class id,
    so that a mirror shows."""
    for meta in sorted((RELEASED / "CAMERA" / "val" / "00000").glob("*_meta.txt")):
        for line in meta.read_text().splitlines():
            _, class_id, synset, model_id = line.split()
            folder = root / "obj_models" / "val" / synset / model_id
            if int(class_id) and not folder.exists():
                folder.mkdir(parents=True)
                box = trimesh.creation.box([1.0, 1.0, 1.0])
                box.vertices[:, 2] += 0.01 * int(class_id)
                (folder / "model.obj").write_text(trimesh.exchange.obj.export_obj(
                    box, include_normals=False, include_texture=False))


def test_shard_runs_on_ingested_frames_when_models_exist(tmp_path):
    root = released_tree(tmp_path / "release")
    write_box_models(root)
    report = run_ingest_nocs(IngestNocsConfig(splits=("camera/val",), model_points=1024),
                             root, tmp_path / "run", LocalExecutor(1))
    assert report["models"]["counts"]["failed"] == 0 and report["models"]["counts"]["done"] > 0
    assert report["model_absent"] == sum(i["category"] == "distractor"
                                         for i in report["instances"])
    label = read_label(tmp_path / "run" / "scenes" / "30000" / "0001_label.json")
    mug = next(i for i in label if i.category == "mug")
    folder = tmp_path / "run" / "scenes" / mug.model_path
    written = trimesh.load(folder / "model.obj", process=False, force="mesh")
    source = trimesh.load(root / "obj_models" / "val" / mug.synset / mug.model_id /
                          "model.obj", process=False, force="mesh")
    assert np.allclose(written.vertices, source.vertices * [1, 1, -1])  # mirrored back
    assert np.allclose(mug.size, [1.0, 1.0, 1.0]) and not mug.model_path.startswith("/")
    rng = np.random.default_rng(0)
    for name in ("bottle", "bowl", "camera", "can", "laptop", "mug"):
        write_category(tmp_path / "priors" / name,
                       synthetic_prior(name, rng.uniform(-0.3, 0.3, (32, 3))))
    shards = run_shard(ShardConfig(val_fraction=0.0, model_points=1024),
                       tmp_path / "run" / "scenes", tmp_path / "priors", tmp_path / "shards",
                       LocalExecutor(1))
    assert shards["failed"] == [] and shards["samples"]["train"] > 20


class CallsOsSystem:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_a_pickle_holding_anything_but_containers_and_arrays_is_refused_unread(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "results_val_00000_0000.pkl"
    path.write_bytes(pickle.dumps({"gt_RTs": np.eye(4)[None], "x": CallsOsSystem(marker)}))
    with pytest.raises(InputError, match="refused global (posix|os|nt).system"):
        read_ground_truth(path)
    assert not marker.exists()


def copied_frame(root: Path, frame: str) -> Path:
    """``root/CAMERA/val/00000`` holding copies of shared val frames ``0000`` and ``frame``."""
    scene = root / "CAMERA" / "val" / "00000"
    scene.mkdir(parents=True)
    for stem in sorted({"0000", frame}):
        for path in (RELEASED / "CAMERA" / "val" / "00000").glob(f"{stem}_*"):
            shutil.copy(path, scene / path.name)
    return scene


def class_id_nine(scene: Path) -> Path:
    meta = scene / "0001_meta.txt"
    meta.write_text(meta.read_text().replace("2 3 02942699", "2 9 02942699"))
    return meta


def mask_id_without_meta_line(scene: Path) -> Path:
    meta = scene / "0001_meta.txt"
    meta.write_text("".join(line + "\n" for line in meta.read_text().splitlines()
                            if not line.startswith("7 ")))
    return scene / "0001_mask.png"


def coord_of_another_size(scene: Path) -> Path:
    coord = scene / "0001_coord.png"
    cv2.imwrite(str(coord), cv2.resize(cv2.imread(str(coord), cv2.IMREAD_UNCHANGED), (320, 240)))
    return coord


def corrupt_depth(scene: Path) -> Path:
    depth = scene / "0001_depth.png"
    depth.write_bytes(b"not a png")
    return depth


@pytest.mark.parametrize("spoil, reason", [
    (class_id_nine, "class id 9 is outside 0-6"),
    (mask_id_without_meta_line, "mask ids [7] have no line in 0001_meta.txt"),
    (coord_of_another_size, "coord is 320x240, the colour image is 640x480"),
    (corrupt_depth, "cannot be decoded"),
])
def test_a_bad_frame_fails_naming_its_file_and_the_others_go_on(tmp_path, spoil, reason):
    scene = copied_frame(tmp_path / "release", "0001")
    bad = spoil(scene)
    report = run_ingest_nocs(IngestNocsConfig(), tmp_path / "release", tmp_path / "run",
                             LocalExecutor(1))
    assert report["done"] == ["30000/0000"]
    [failure] = report["failed"]
    assert failure["key"] == "30000/0001" and failure["path"] == str(bad)
    assert reason in failure["reason"]


def test_a_tree_not_in_nocs_layout_is_refused_naming_it(tmp_path):
    (tmp_path / "release" / "camera" / "val").mkdir(parents=True)
    with pytest.raises(InputError, match="not NOCS's layout"):
        run_ingest_nocs(IngestNocsConfig(), tmp_path / "release", tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_an_output_inside_the_input_tree_is_refused_before_anything_is_written(tmp_path):
    root = released_tree(tmp_path / "release")
    with pytest.raises(InputError, match="inside the released data"):
        run_ingest_nocs(IngestNocsConfig(), root, root / "CAMERA" / "run")
    assert not (RELEASED / "CAMERA" / "run").exists()


def tree_files(folder: Path) -> list[Path]:
    return sorted(p.relative_to(folder) for p in folder.rglob("*") if p.is_file())


def test_the_output_is_byte_identical_on_1_and_2_workers(tmp_path, ingested):
    out, _ = ingested
    two = tmp_path / "two"
    run_ingest_nocs(IngestNocsConfig(), RELEASED, two, LocalExecutor(2))
    files = tree_files(out / "scenes")
    assert files == tree_files(two / "scenes") and len(files) == 20 * 8 + 4
    _, mismatch, errors = filecmp.cmpfiles(out / "scenes", two / "scenes",
                                           [str(p) for p in files], shallow=False)
    assert mismatch == [] and errors == []


def test_a_resumed_run_redoes_nothing(ingested):
    out, first = ingested
    again = run_ingest_nocs(IngestNocsConfig(), RELEASED, out, LocalExecutor(1))
    assert again["counts"] == {"done": 0, "skipped": 20, "failed": 2}
    assert again["instances"] == first["instances"]
