"""Attacks on the exports: an ``--out`` that is, holds or lies inside the run, ``--force`` on a
folder that is no export of that kind, files and links in its place. Every case is refused
before anything is written, and the run's files are byte-identical afterwards."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import trimesh

from kgdata.batch.executors import LocalExecutor
from kgdata.config import (
    GraspNetExportConfig,
    GraspObjectsConfig,
    GraspScenesConfig,
    NocsExportConfig,
)
from kgdata.errors import KgdataError
from kgdata.export.stage import run_export_graspnet, run_export_nocs
from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
from tests.grasp_fixtures import make_model, on_table, write_scene
from tests.run_fixtures import data_files

NOCS = NocsExportConfig(val_fraction=0.0, seed=0)
GRASPNET = GraspNetExportConfig(annotations=1, any_grid=True)  # a coarse grid, quick


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A run of 10 ray-cast frames (one CAMERA folder) with models, labels and graspness."""
    root = tmp_path_factory.mktemp("attack_run") / "run"
    models = root / "models"
    can = make_model(models, "can", "can_a", trimesh.creation.cylinder(0.03, 0.09, sections=24))
    box = make_model(models, "bowl", "box_a", trimesh.creation.box((0.06, 0.05, 0.05)))
    coarse = GraspObjectsConfig(views=12, angles=4, voxel_size=0.02, collision_spacing=0.006)
    assert run_grasp_objects(coarse, models, root / "grasps",
                             LocalExecutor(1))["counts"]["failed"] == 0
    for frame in range(10):
        write_scene(root / "scenes", [(can, on_table(can, -0.05, 0.01 * frame)),
                                      (box, on_table(box, 0.06, 0.0, 0.3 * frame))],
                    scene=0, frame=frame)
    report = run_grasp_scenes(GraspScenesConfig(figure=False), root / "scenes", root / "grasps",
                              root / "graspness", LocalExecutor(1))
    assert report["counts"]["failed"] == 0
    return root


def export(kind: str, run: Path, out: Path, force: bool) -> dict:
    if kind == "nocs":
        return run_export_nocs(NOCS.model_copy(update={"force": force}), run, out,
                               LocalExecutor(1))
    return run_export_graspnet(GRASPNET.model_copy(update={"force": force}), run, out,
                               LocalExecutor(1))


def user_folder(parent: Path) -> Path:
    """A folder of the user's that is no export."""
    folder = parent / "mine"
    folder.mkdir()
    (folder / "precious.txt").write_text("not kgdata's")
    return folder


def other_export(parent: Path) -> Path:
    """A folder that records an export of another format."""
    folder = parent / "other"
    folder.mkdir()
    (folder / "export.json").write_text(json.dumps({"format": "kgdata-export-elsewhere/1"}))
    return folder


def lying_record(parent: Path) -> Path:
    """A folder whose export.json is not JSON."""
    folder = parent / "lying"
    folder.mkdir()
    (folder / "export.json").write_text("{ not json")
    return folder


def link_to_run(parent: Path, run: Path) -> Path:
    (parent / "link").symlink_to(run, target_is_directory=True)
    return parent / "link"


def plain_file(parent: Path) -> Path:
    (parent / "file").write_text("a file where the export would go")
    return parent / "file"


#: (case, output folder from (scratch folder, run), words the error must say)
CASES = [
    ("out is the run", lambda tmp, run: run, "is its input"),
    ("out inside the run", lambda tmp, run: run / "exported", "lies inside its input"),
    ("out inside the scenes", lambda tmp, run: run / "scenes" / "00000" / "x", "lies inside"),
    ("out is the grasp labels", lambda tmp, run: run / "grasps", "its input"),
    ("out holds the run", lambda tmp, run: run.parent, "contains its input"),
    ("out links to the run", lambda tmp, run: link_to_run(tmp, run), "is its input"),
    ("force on a user's folder", lambda tmp, run: user_folder(tmp), "not a kgdata export"),
    ("force on another export", lambda tmp, run: other_export(tmp), "an export of"),
    ("force on a lying export.json", lambda tmp, run: lying_record(tmp), "not a kgdata export"),
    ("force on a file", lambda tmp, run: plain_file(tmp), "not a folder"),
]


@pytest.mark.parametrize("kind", ["nocs", "graspnet"])
@pytest.mark.parametrize(("case", "make_out", "words"), CASES, ids=[c[0] for c in CASES])
def test_an_export_never_destroys_what_it_did_not_make(run, tmp_path, kind, case, make_out,
                                                       words):
    out = make_out(tmp_path, run)
    before_run = data_files(run)
    before_scratch = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(KgdataError, match=words) as error:
        export(kind, run, out, force=True)
    assert str(out) in str(error.value)
    assert data_files(run) == before_run
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before_scratch
    assert not list(out.parent.glob(f".{out.name}.*"))  # no staging folder left


@pytest.mark.parametrize("kind", ["nocs", "graspnet"])
def test_force_replaces_an_export_of_the_same_kind_and_refuses_the_other_kind(run, tmp_path,
                                                                              kind):
    out = tmp_path / "export"
    export(kind, run, out, force=False)
    first = json.loads((out / "export.json").read_text())
    with pytest.raises(KgdataError, match="exists"):
        export(kind, run, out, force=False)
    export(kind, run, out, force=True)
    assert json.loads((out / "export.json").read_text())["format"] == first["format"]
    other = "graspnet" if kind == "nocs" else "nocs"
    before = data_files(out)
    with pytest.raises(KgdataError, match=f"this folder is an export of {first['format']}"):
        export(other, run, out, force=True)
    assert data_files(out) == before


def bowl_label_in_the_cans_place(run: Path) -> tuple[Path, Path]:
    for suffix in (".npz", ".json"):
        shutil.copyfile(run / "grasps" / "bowl" / f"box_a{suffix}",
                        run / "grasps" / "can" / f"can_a{suffix}")
    return run / "grasps", run / "graspness"


def graspnet_label_folder(run: Path) -> tuple[Path, Path]:
    folder = run.parent / "elsewhere" / "grasp_label"
    folder.mkdir(parents=True)
    shutil.copyfile(run / "grasps" / "can" / "can_a.npz", folder / "000_labels.npz")
    return folder, run / "graspness"


@pytest.mark.parametrize(("case", "spoil", "words"), [
    ("a bowl's label in the can's place", bowl_label_in_the_cans_place,
     "the label of bowl/box_a, not of can/can_a"),
    ("a GraspNet grasp_label folder as the labels", graspnet_label_folder,
     "GraspNet layout's grasp_label folder"),
])
def test_graspnet_export_refuses_labels_that_are_not_the_models(run, tmp_path, case, spoil,
                                                                words):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    for label in (copy / "scenes").rglob("*_label.json"):  # models of the copy
        label.write_text(label.read_text().replace(str(run), str(copy)))
    labels, graspness = spoil(copy)
    out = tmp_path / "export"
    with pytest.raises(KgdataError, match=words):
        run_export_graspnet(GRASPNET, copy, out, LocalExecutor(1), labels_dir=labels,
                            graspness_dir=graspness)
    assert not out.exists() and not list(tmp_path.glob(".export.*"))


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def junk(path: Path) -> None:
    path.write_bytes(b"GIF89a not a png at all")


@pytest.mark.parametrize("image", ["coord", "mask", "depth", "color", "composed"])
@pytest.mark.parametrize("spoil", [truncate, junk], ids=["truncated", "not a png"])
def test_nocs_export_refuses_an_image_that_does_not_decode(run, tmp_path, image, spoil):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    bad = copy / "scenes" / "00000" / f"0003_{image}.png"
    spoil(bad)
    out = tmp_path / "export"
    with pytest.raises(KgdataError) as error:
        export("nocs", copy, out, force=False)
    assert str(bad) in str(error.value)
    assert not out.exists() and not list(tmp_path.glob(".export.*"))


def test_nocs_export_of_a_run_without_priors_says_what_is_missing(run, tmp_path):
    record = export("nocs", run, tmp_path / "export", force=False)
    assert not (tmp_path / "export" / "assets").exists()
    assert any("no priors" in w and "mean_points_emb.npy" in w for w in record["warnings"])
    exported = json.loads((tmp_path / "export" / "export.json").read_text())
    assert exported["warnings"] == record["warnings"]
