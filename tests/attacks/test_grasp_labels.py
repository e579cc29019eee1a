"""Attacks on the object labels that ``kgdata grasp scenes`` reads: a label file swapped or
copied into another model's place, a label of an older model under the same name, values off
their documented meaning, and a GraspNet export's ``grasp_label`` folder given as the labels.
Each is refused, naming the files, and nothing of the user's is changed."""

from __future__ import annotations

import json
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import GraspObjectsConfig, GraspScenesConfig
from kgdata.errors import InputError
from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
from tests.grasp_fixtures import make_model, on_table, write_scene
from tests.run_fixtures import data_files

COARSE = GraspObjectsConfig(views=12, angles=4, voxel_size=0.02, collision_spacing=0.006)


def set_input_hash(model: Path, digest: str) -> None:
    meta = json.loads((model / "meta.json").read_text())
    (model / "meta.json").write_text(json.dumps({**meta, "input_hash": digest}))


@pytest.fixture(scope="module")
def labelled(tmp_path_factory) -> Path:
    """Two cans and a bowl, labelled, and one frame showing all three."""
    root = tmp_path_factory.mktemp("labels_attack")
    models = root / "models"
    tall = make_model(models, "can", "can_tall", trimesh.creation.cylinder(0.03, 0.10, sections=24))
    short = make_model(models, "can", "can_short", trimesh.creation.cylinder(0.035, 0.06,
                                                                            sections=24))
    bowl = make_model(models, "bowl", "bowl_a", trimesh.creation.box((0.08, 0.04, 0.08)))
    for model, digest in ((tall, "1" * 64), (short, "2" * 64), (bowl, "3" * 64)):
        set_input_hash(model, digest)
    assert run_grasp_objects(COARSE, models, root / "grasps",
                             LocalExecutor(1))["counts"]["failed"] == 0
    write_scene(root / "scenes", [(tall, on_table(tall, -0.07, 0.0)),
                                  (short, on_table(short, 0.0, 0.03)),
                                  (bowl, on_table(bowl, 0.08, 0.0))])
    return root


def replace_label(grasps: Path, target: str, source: str) -> None:
    """Put ``source``'s label files (npz and record) in ``target``'s place."""
    for suffix in (".npz", ".json"):
        shutil.copyfile(grasps / f"{source}{suffix}", grasps / f"{target}{suffix}")


def swap_cans(run: Path) -> None:
    grasps = run / "grasps"
    for suffix in (".npz", ".json"):
        tall, short = grasps / f"can/can_tall{suffix}", grasps / f"can/can_short{suffix}"
        tall.rename(grasps / "swap")
        short.rename(tall)
        (grasps / "swap").rename(short)


def relabel_model(run: Path) -> None:
    set_input_hash(run / "models" / "can" / "can_tall", "4" * 64)  # the model changed since


def rewrite_member(run: Path, member: str, change: Callable[[np.ndarray], np.ndarray]) -> None:
    """Rewrite one array of can_tall's label npz."""
    path = run / "grasps" / "can" / "can_tall.npz"
    with np.load(path) as data:
        arrays = {name: data[name] for name in data.files}
    arrays[member] = change(arrays[member])
    np.savez(path, **arrays)
    assert zipfile.is_zipfile(path)


#: (case, how to spoil the run, words the failure must say, files it must name)
CASES = [
    ("two cans' labels swapped", swap_cans, "not of can/can_tall",
     ["grasps/can/can_tall.npz", "models/can/can_tall"]),
    ("a bowl's label in a can's place",
     lambda run: replace_label(run / "grasps", "can/can_short", "bowl/bowl_a"),
     "the label of bowl/bowl_a, not of can/can_short", ["grasps/can/can_short.npz"]),
    ("a label of an older model", relabel_model, "another model",
     ["grasps/can/can_tall.npz", "models/can/can_tall/meta.json"]),
    ("scores multiplied by 5", lambda run: rewrite_member(run, "scores", lambda s: 5 * s),
     "not mu labels", ["grasps/can/can_tall.npz"]),
    ("scores that are not on the friction grid",
     lambda run: rewrite_member(run, "scores", lambda s: np.where(s > 0, s + 0.05, s)),
     "not mu labels", ["grasps/can/can_tall.npz"]),
    ("collision stored as bytes",
     lambda run: rewrite_member(run, "collision", lambda c: c.astype(np.uint8)),
     "collision: stored as uint8", ["grasps/can/can_tall.npz"]),
]


@pytest.mark.parametrize(("case", "spoil", "words", "named"), CASES, ids=[c[0] for c in CASES])
def test_a_label_that_is_not_the_models_is_refused_naming_the_files(labelled, tmp_path, case,
                                                                    spoil, words, named):
    run = tmp_path / "run"
    shutil.copytree(labelled, run)
    for scene_label in (run / "scenes").rglob("*_label.json"):  # models relative to this copy
        text = scene_label.read_text().replace(str(labelled), str(run))
        scene_label.write_text(text)
    spoil(run)
    before = data_files(run)
    report = run_grasp_scenes(GraspScenesConfig(figure=False), run / "scenes", run / "grasps",
                              tmp_path / "graspness", LocalExecutor(1))
    assert report["counts"]["failed"] == 1
    failure = report["failed"][0]
    message = f"{failure['path']}: {failure['reason']}"
    assert words in message
    for name in named:
        assert str(run / name) in message
    assert data_files(run) == before


def test_an_unspoilt_copy_labels_its_frame(labelled, tmp_path):
    report = run_grasp_scenes(GraspScenesConfig(figure=False), labelled / "scenes",
                              labelled / "grasps", tmp_path / "graspness", LocalExecutor(1))
    assert report["counts"] == {"done": 1, "skipped": 0, "failed": 0}


def test_a_graspnet_grasp_label_folder_is_not_taken_for_kgdata_labels(labelled, tmp_path):
    exported = tmp_path / "export" / "grasp_label"
    exported.mkdir(parents=True)
    for number, key in enumerate(("can/can_tall", "can/can_short", "bowl/bowl_a")):
        shutil.copyfile(labelled / "grasps" / f"{key}.npz", exported / f"{number:03d}_labels.npz")
    with pytest.raises(InputError, match="GraspNet layout's grasp_label folder") as error:
        run_grasp_scenes(GraspScenesConfig(figure=False), labelled / "scenes", exported,
                         tmp_path / "graspness", LocalExecutor(1))
    assert str(exported) in str(error.value)
    assert not (tmp_path / "graspness").exists()
