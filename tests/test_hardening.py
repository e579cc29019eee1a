"""Nothing lost, nothing bad accepted (issue 12): the files kgdata deletes, disk full, broken
frames, recipes checked before work, bad meshes, untrusted shards and priors, the lock of the
output tree, tracebacks in the records, and kill -9 at many moments of every stage.

Every test runs on one reduced recipe (the demo's stages on four sample meshes, four frames, a
coarse grasp grid); its clean run is made once per module and is the reference the resumed
and damaged runs are compared with.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor, use_executor
from kgdata.config import ShardConfig, VerifyConfig
from kgdata.errors import ConfigError, InputError
from kgdata.io import nocs
from kgdata.io.lock import RunLocked
from kgdata.io.shards import ShardReader
from kgdata.pipeline.recipe import load_recipe
from kgdata.pipeline.run import run_recipe
from kgdata.shard.stage import run_shard
from kgdata.verify.stage import run_verify
from kgdata_cli.main import app
from tests.run_fixtures import RECIPE, data_files, make_project

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
runner = CliRunner()
SHARD = ShardConfig(points=64, model_points=64, seed=5)


def assert_same(files: dict[str, bytes], reference: dict[str, bytes]) -> None:
    assert sorted(files) == sorted(reference)
    differ = [k for k in files if files[k] != reference[k]]
    assert not differ, differ[:10]


def kgdata(*args: str, cwd: Path, **popen) -> subprocess.Popen:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.Popen([str(BIN / "kgdata"), *args], cwd=cwd, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **popen)


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    return make_project(tmp_path_factory.mktemp("project"))


@pytest.fixture(scope="module")
def reference(project) -> dict[str, bytes]:
    """The clean run's data files (``project/reference``)."""
    process = kgdata("run", "recipes/small.toml", "--out", "reference", "--workers", "2",
                     cwd=project)
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output[-3000:]
    return data_files(project / "reference", working_folders=False)


def copy_tree(project: Path, tmp_path: Path, parts=("models", "priors", "scenes")) -> Path:
    """A copy of parts of the reference output (labels name models relative to it)."""
    out = tmp_path / "out"
    for part in parts:
        shutil.copytree(project / "reference" / part, out / part)
    return out


# --- 1. never delete what kgdata did not write ----------------------------------------------

def test_shard_removes_only_its_own_shards_and_its_temp_files(project, reference, tmp_path):
    out = copy_tree(project, tmp_path)
    shards = out / "shards"
    shards.mkdir()
    (shards / "experiment-00001.h5").write_bytes(b"a user's own file")
    (shards / "train-00042.h5").write_bytes(b"named like a shard, but not kgdata's")
    (shards / ".train-00000.abcd1234.tmp.h5").write_bytes(b"left by a killed write")
    small = SHARD.model_copy(update={"per_shard": 2})
    first = run_shard(small, out / "scenes", out / "priors", shards, LocalExecutor(1))
    many = {s["name"] for s in json.loads((shards / "index.json").read_text())["shards"]}
    assert first["counts"]["failed"] == 0 and len(many) > 1
    run_shard(SHARD, out / "scenes", out / "priors", shards, LocalExecutor(1))
    index = json.loads((shards / "index.json").read_text())
    assert len(index["shards"]) < len(many)
    kept = {p.name for p in shards.iterdir()}
    assert {"experiment-00001.h5", "train-00042.h5"} <= kept
    assert not [n for n in kept if ".tmp" in n]
    assert kept - {"experiment-00001.h5", "train-00042.h5", "index.json", "report.json"} == \
        {s["name"] for s in index["shards"]}


def test_shards_of_an_interrupted_run_are_still_known(project, reference, tmp_path):
    out = copy_tree(project, tmp_path)
    shards = out / "shards"
    shards.mkdir()
    # a run killed after withdrawing its index: only the journal knows its shard names
    (shards / "val-00003.h5").write_bytes(b"an old shard")
    (shards / ".kgdata-shards.json").write_text(json.dumps({"shards": ["val-00003.h5"]}))
    (shards / "val-00004.h5").write_bytes(b"not listed anywhere: not ours")
    run_shard(SHARD, out / "scenes", out / "priors", shards, LocalExecutor(1))
    names = {p.name for p in shards.iterdir()}
    assert "val-00003.h5" not in names and "val-00004.h5" in names
    assert ".kgdata-shards.json" not in names


def test_a_run_cleans_the_temp_files_of_interrupted_writes(project, reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(project / "reference", out)
    temps = [out / "models" / "mug" / "mug_000" / ".points.abcd1234.tmp.npy",
             out / "scenes" / "00000" / ".0000_color.k2j4h5g6.tmp.png",
             out / "graspness" / "00000" / ".0000_graspness.q1w2e3r4.tmp.npz"]
    for temp in temps:
        temp.write_bytes(b"half a file")
    (out / "scenes" / "00000" / "notes.tmp.txt").write_text("the user's")
    with use_executor(LocalExecutor(1)):
        summary = run_recipe(load_recipe(project / "recipes" / "small.toml", out))
    assert summary["failed"] == 0
    assert not any(t.exists() for t in temps)
    assert (out / "scenes" / "00000" / "notes.tmp.txt").exists()
    assert_same(data_files(out, working_folders=False),
                {**reference, "scenes/00000/notes.tmp.txt": b"the user's"})


# --- 2. disk full ----------------------------------------------------------------------------

STAGE_NAMES = ("normalize", "prior", "grasp_objects", "render", "grasp_scenes", "shard",
               "verify")


@pytest.fixture
def small_disk(project, reference, tmp_path):
    """A tmpfs of 60 % of the reduced run's bytes, so the disk fills in the middle of the run;
    skipped where mounting is not allowed."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    total = sum(-(-p.stat().st_size // 4096) * 4096
                for p in (project / "reference").rglob("*") if p.is_file())
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={int(0.6 * total) // 4096 * 4}k",
                           "tmpfs", str(mount)], capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_disk_full_one_clear_line_a_failed_record_and_an_identical_resume(
        project, reference, small_disk):
    out = small_disk / "out"
    process = kgdata("run", "recipes/small.toml", "--out", str(out), "--workers", "1",
                     cwd=project)
    output, _ = process.communicate(timeout=600)
    assert process.returncode != 0
    assert "Traceback" not in output and "Logging error" not in output, output[-3000:]
    lines = [line for line in output.splitlines() if "No space left on device" in line]
    assert lines, output[-3000:]
    for line in lines:  # each names the stage and the file
        assert any(stage in line for stage in STAGE_NAMES) and str(out) in line, line
    summary = json.loads((out / "run.json").read_text()) if (out / "run.json").is_file() \
        else {"stages": {}}
    failed = [(stage, f) for stage, record in summary["stages"].items()
              for f in record["failed"]]
    for stage, failure in failed:
        assert "cannot write" in failure["reason"] or "No space" in failure["reason"], failure
        report = out / {"normalize": "models", "prior": "priors", "grasp_objects": "grasps",
                        "render": "scenes", "grasp_scenes": "graspness",
                        "shard": "shards"}[stage] / ("summary.json" if stage == "grasp_objects"
                                                     else "report.json")
        if report.is_file():  # a unit that failed is never recorded done
            done = json.loads(report.read_text()).get("done", [])
            assert failure["key"] not in done
    assert not list(out.rglob(".*.tmp*")), "no temporary file is left behind"
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_disk)], check=True)
    resumed = kgdata("run", "recipes/small.toml", "--out", str(out), "--workers", "1",
                     cwd=project)
    output, _ = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, output[-3000:]
    assert_same(data_files(out, working_folders=False), reference)


# --- 3. verify sees every broken frame; shard packs only sound ones ---------------------------

def _write_png(path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", image)
    assert ok
    path.write_bytes(data.tobytes())


def _damage(scene: Path, kind: str) -> str:
    """Break frame 0001 of ``scene`` one way; returns words the report must contain."""
    def file(suffix: str) -> Path:
        return nocs.frame_path(scene, 1, suffix)

    mask = cv2.imread(str(file("mask")))
    ids = [i for i in np.unique(mask[:, :, 2]) if i != 255]
    if kind in ("meta", "mask", "coord", "depth", "label"):
        file(kind).unlink()
        return "missing"
    if kind == "jpeg":
        ok, data = cv2.imencode(".jpg", cv2.imread(str(file("color"))))
        file("color").write_bytes(data.tobytes())
        return "not a PNG"
    if kind == "zero_depth":
        depth = cv2.imread(str(file("depth")), cv2.IMREAD_UNCHANGED)
        depth[mask[:, :, 2] == ids[0]] = 0
        _write_png(file("depth"), depth)
        return "depth is 0"
    if kind == "stray_id":
        mask[:20, :20] = 17
        _write_png(file("mask"), mask)
        return "not in meta.txt"
    coord = cv2.imread(str(file("coord")))
    where = mask[:, :, 2] == ids[0]
    if kind == "noisy_nocs":
        coord[where] = np.random.default_rng(0).integers(0, 256, (int(where.sum()), 3))
        _write_png(file("coord"), coord)
        return "noisy NOCS"
    if kind == "nocs_out_of_box":
        coord[where] = np.array([250, 5, 250], np.uint8)  # corners of the unit cube
        _write_png(file("coord"), coord)
        return "outside its box"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["meta", "mask", "coord", "depth", "label", "jpeg",
                                  "zero_depth", "stray_id", "noisy_nocs", "nocs_out_of_box"])
def test_verify_reports_and_shard_refuses_a_broken_frame(project, reference, tmp_path, kind):
    out = copy_tree(project, tmp_path)
    words = _damage(out / "scenes" / "00000", kind)
    report = run_verify(VerifyConfig(), out / "scenes", LocalExecutor(1))
    assert report["frames"] == 4
    problems = {f["key"]: "; ".join(f["problems"]) for f in report["failed"]}
    assert list(problems) == ["00000/0001"] and words in problems["00000/0001"], problems
    shards = run_shard(SHARD, out / "scenes", out / "priors", out / "shards", LocalExecutor(1))
    refused = [f for f in shards["failed"] if f["key"] == "00000/0001"]
    assert len(refused) == 1 and refused[0]["path"], shards["failed"]
    keys = {s["key"] for s in ShardReader(out / "shards", split=None)}
    assert keys and not any(k.startswith("00000/0001/") for k in keys)


# --- 4. recipes fully checked before any work -------------------------------------------------

def recipe_with(section: str, key: str, value: str) -> str:
    """:data:`RECIPE` with ``key = value`` in ``[section]`` (replacing the recipe's own)."""
    lines, current, done = [], None, False
    for line in RECIPE.splitlines():
        if line.startswith("["):
            current = line.strip("[]")
        elif current == section and line.split("=")[0].strip() == key:
            continue
        lines.append(line)
        if line == f"[{section}]":
            lines.append(f"{key} = {value}")
            done = True
    if not done:
        lines += [f"[{section}]", f"{key} = {value}"]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(("section", "key", "value"), [
    ("render", "frames", "true"),
    ("grasp_objects", "views", '"8"'),
    ("grasp_objects", "voxel_size", '"0.02"'),
    ("render", "contact_sheet", "1"),
    ("render.plane", "stride", "2.5"),
    ("grasp_objects", "gripper", '"robotiq-9000"'),
    ("grasp_objects", "gripper", '"grippers/missing.toml"'),
    ("grasp_scenes", "gripper", '"nope"'),
    ("render", "backgrounds", '["../raw"]'),
    ("render", "categories", '["teapot"]'),
    ("shard", "model_points", "4096"),
    ("prior", "points", "2048"),
    ("prior", "reference", '"nowhere.npy"'),
])
def test_recipe_errors_name_the_file_and_the_key_before_any_work(project, tmp_path, section,
                                                                  key, value):
    recipe = project / "recipes" / f"bad-{section}-{key}.toml"
    recipe.write_text(recipe_with(section, key, value))
    with pytest.raises(ConfigError) as error:
        load_recipe(recipe, tmp_path / "out")
    message = str(error.value)
    assert message.startswith(str(recipe)) and f"{section}.{key}:" in message, message
    assert not (tmp_path / "out").exists()


def test_a_stage_without_its_input_is_refused_before_any_work(project, tmp_path):
    recipe = project / "recipes" / "shard-only.toml"
    recipe.write_text('out = "../nowhere"\nstages = ["shard"]\n[shard]\n')
    with pytest.raises(ConfigError, match="stages: shard reads .*scenes"):
        load_recipe(recipe, tmp_path / "out")


# --- 5. bad meshes named ----------------------------------------------------------------------

def test_bad_meshes_are_named(tmp_path):
    from kgdata.config import NormalizeConfig
    from kgdata.normalize.stage import run_normalize

    raw = tmp_path / "raw"
    obj = (REPO / "samples" / "meshes" / "bowl" / "bowl_001" / "model.obj").read_bytes()
    (raw / "bowl" / "cut").mkdir(parents=True)
    cut = obj[: len(obj) * 2 // 3]  # cut inside a face reference, as a transfer stops
    (raw / "bowl" / "cut" / "model.obj").write_bytes(cut[: cut.rindex(b"/") + 1])
    (raw / "bowl" / "flat").mkdir()
    (raw / "bowl" / "flat" / "model.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (raw / "bowl" / "fine").mkdir()
    (raw / "bowl" / "fine" / "model.obj").write_bytes(obj)
    config = NormalizeConfig(points=256)
    report = run_normalize(config, raw, tmp_path / "models", LocalExecutor(1), figure=False)
    reasons = {f["key"]: (f["path"], f["reason"]) for f in report["failed"]}
    assert set(reasons) == {"bowl/cut", "bowl/flat"} and report["done"] == ["bowl/fine"]
    assert reasons["bowl/cut"][0].endswith("cut/model.obj")
    assert "truncated" in reasons["bowl/cut"][1]
    assert "no volume" in reasons["bowl/flat"][1]
    (raw / "bowl" / "fine copy").mkdir()
    (raw / "bowl" / "fine_copy").mkdir()
    for name in ("fine copy", "fine_copy"):
        (raw / "bowl" / name / "model.obj").write_bytes(obj)
    with pytest.raises(InputError, match="one model id 'fine_copy'"):
        run_normalize(config, raw, tmp_path / "models2", LocalExecutor(1), figure=False)
    shutil.rmtree(raw / "bowl" / "fine copy")
    with pytest.raises(InputError, match="inside the source folder"):
        run_normalize(config, raw, raw / "models", LocalExecutor(1), figure=False)
    assert not (raw / "models").exists()


# --- 6. ShardReader and prior update treat files as untrusted ---------------------------------

def _shard_copy(project: Path, tmp_path: Path) -> Path:
    out = tmp_path / "shards"
    shutil.copytree(project / "reference" / "shards", out)
    return out


@pytest.mark.parametrize(("name", "field"), [("../reference/shards/train-00000.h5", "name"),
                                             ("/etc/passwd", "name"), ("sub/x.h5", "name"),
                                             (".hidden.h5", "name")])
def test_index_shard_names_must_be_plain_files_in_the_folder(project, reference, tmp_path,
                                                             name, field):
    out = _shard_copy(project, tmp_path)
    index = json.loads((out / "index.json").read_text())
    index["shards"][0]["name"] = name
    (out / "index.json").write_text(json.dumps(index))
    with pytest.raises(InputError, match=r"index\.json: shards\[0\]\.name"):
        ShardReader(out, split=None)


def _edit_shard(out: Path, edit) -> Path:
    index = json.loads((out / "index.json").read_text())
    path = out / index["shards"][0]["name"]
    with h5py.File(path, "r+") as h5:
        edit(h5)
    return path


def test_hdf5_links_are_not_followed(project, reference, tmp_path):
    out = _shard_copy(project, tmp_path)
    outside = tmp_path / "outside.h5"
    with h5py.File(outside, "w") as h5:
        h5["rgb"] = np.zeros((1, 4, 4, 3), np.uint8)

    def link(h5):
        del h5["rgb"]
        h5["rgb"] = h5py.ExternalLink(str(outside), "rgb")

    path = _edit_shard(out, link)
    reader = ShardReader(out, split=None)
    with pytest.raises(InputError, match="rgb: a ExternalLink") as error:
        reader[0]
    assert str(path) in str(error.value)


@pytest.mark.parametrize(("field", "value", "words"), [("class_id", 0, "class_id: 0"),
                                                       ("class_id", 9, "class_id: 9"),
                                                       ("model_index", 99, "model_index: 99")])
def test_class_ids_and_model_indices_are_range_checked(project, reference, tmp_path, field,
                                                       value, words):
    out = _shard_copy(project, tmp_path)

    def edit(h5):
        data = h5[field][()]
        data[0] = value
        h5[field][...] = data

    path = _edit_shard(out, edit)
    reader = ShardReader(out, split=None)
    with pytest.raises(InputError, match=words) as error:
        reader[0]
    assert str(path) in str(error.value)


def test_a_class_without_its_prior_is_an_error_not_another_categorys_prior(
        project, reference, tmp_path):
    out = _shard_copy(project, tmp_path)

    def edit(h5):
        h5["class_id"][...] = np.full(h5["class_id"].shape, 3, np.uint8)  # camera: no prior

    _edit_shard(out, edit)
    with pytest.raises(InputError, match="no prior for camera"):
        ShardReader(out, split=None)[0]


def test_prior_update_names_nan_and_malformed_models(project, reference, tmp_path):
    from kgdata.prior.stage import run_prior_update

    out = copy_tree(project, tmp_path, ("models", "priors"))
    for name, damage in (("mug_nan", "nan"), ("mug_bad", "meta")):
        shutil.copytree(out / "models" / "mug" / "mug_000", out / "models" / "mug" / name)
        if damage == "nan":
            points = np.load(out / "models" / "mug" / name / "points.npy")
            points[3, 1] = np.nan
            np.save(out / "models" / "mug" / name / "points.npy", points)
        else:
            meta = json.loads((out / "models" / "mug" / name / "meta.json").read_text())
            meta["metric_diagonal"] = "large"
            (out / "models" / "mug" / name / "meta.json").write_text(json.dumps(meta))
    report = run_prior_update(out / "models", out / "priors", LocalExecutor(1))
    assert report["counts"]["failed"] == 1
    failure = report["failed"][0]
    assert failure["key"] == "mug" and "mug_" in failure["path"]
    assert "NaN" in failure["reason"] or "malformed" in failure["reason"]
    shutil.rmtree(out / "models" / "mug" / "mug_bad")
    np.save(out / "priors" / "mug" / "model.npy",
            np.full_like(np.load(out / "priors" / "mug" / "model.npy"), np.nan))
    report = run_prior_update(out / "models", out / "priors", LocalExecutor(1))
    assert any(f["path"].endswith("mug/model.npy") and "NaN" in f["reason"]
               for f in report["failed"]), report["failed"]


# --- 7. one lock for the whole output tree ----------------------------------------------------

LOCKED = "a kgdata run is writing"


def library_stage_calls(project: Path, out: Path) -> list:
    """Every stage's library entry point, writing into ``out`` (a run's tree)."""
    from kgdata.config import (
        GraspNetExportConfig,
        GraspObjectsConfig,
        GraspScenesConfig,
        NocsExportConfig,
        NormalizeConfig,
        PriorConfig,
        RenderConfig,
        ShardConfig,
    )
    from kgdata.export.stage import run_export_graspnet, run_export_nocs
    from kgdata.grasp.stage import run_grasp_objects, run_grasp_scenes
    from kgdata.normalize.stage import run_normalize
    from kgdata.prior.stage import run_prior
    from kgdata.render.stage import run_render
    from kgdata.shard.stage import run_shard

    one = LocalExecutor(1)
    render = RenderConfig(models=[out / "models"], backgrounds=[project / "backgrounds"],
                          frames=1)
    return [
        lambda: run_normalize(NormalizeConfig(), project / "raw", out / "models", one),
        lambda: run_prior(PriorConfig(points=64), out / "models", out / "priors", one),
        lambda: run_grasp_objects(GraspObjectsConfig(), out / "models", out / "grasps", one),
        lambda: run_render(render, out / "scenes", one),
        lambda: run_grasp_scenes(GraspScenesConfig(), out / "scenes", out / "grasps",
                                 out / "graspness", one),
        lambda: run_shard(ShardConfig(), out / "scenes", out / "priors", out / "shards", one),
        lambda: run_export_nocs(NocsExportConfig(), out, out.parent / "nocs-export", one),
        lambda: run_export_graspnet(GraspNetExportConfig(), out, out.parent / "gn-export", one),
    ]


def test_stage_commands_are_refused_inside_a_running_run(project, reference, tmp_path):
    out = copy_tree(project, tmp_path)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom pathlib import Path\n"
         "from kgdata.io.lock import run_lock\n"
         "with run_lock(Path(sys.argv[1])):\n    print('locked', flush=True)\n"
         "    time.sleep(120)\n", str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        result = runner.invoke(app, ["shard", str(out / "scenes"), "--priors",
                                     str(out / "priors"), "--out", str(out / "shards")])
        assert result.exit_code == 2 and LOCKED in " ".join(result.output.split())
        assert not (out / "shards").exists()
        result = runner.invoke(app, ["normalize", str(project / "raw"), "--out",
                                     str(out / "models")])
        assert result.exit_code == 2 and LOCKED in " ".join(result.output.split())
        before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
        for stage_call in library_stage_calls(project, out):  # the library checks it too
            with pytest.raises(RunLocked):
                stage_call()
        assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before
        second = runner.invoke(app, ["run", str(project / "recipes" / "small.toml"), "--out",
                                     str(out / "nested")])
        assert second.exit_code == 2 and LOCKED in " ".join(second.output.split())
    finally:
        holder.kill()
        holder.wait()


# --- 8. unexpected errors keep their traceback ------------------------------------------------

def _boom(unit):
    raise ZeroDivisionError("a bug in a unit")


def test_unexpected_errors_keep_their_traceback_in_the_records(project, reference, tmp_path,
                                                                 monkeypatch):
    import kgdata.pipeline.run as run_module
    import kgdata.prior.stage as prior_stage

    out = copy_tree(project, tmp_path, ("models",))
    recipe = project / "recipes" / "prior-only.toml"
    recipe.write_text('out = "../nowhere"\nstages = ["prior"]\n[prior]\npoints = 256\n')
    monkeypatch.setattr(prior_stage, "build_category", _boom)
    with use_executor(LocalExecutor(1)):
        summary = run_recipe(load_recipe(recipe, out))
    failure = summary["stages"]["prior"]["failed"][0]
    assert "ZeroDivisionError" in failure["reason"] and "Traceback" in failure["traceback"]
    assert "_boom" in failure["traceback"]
    assert "Traceback" in (out / "run.log").read_text()
    assert "_boom" in json.loads((out / "priors" / "report.json").read_text()
                                 )["failed"][0]["traceback"]

    def broken_stage(recipe, callbacks):
        raise KeyError("a bug in a stage")

    monkeypatch.setitem(run_module.STAGES, "prior", broken_stage)
    result = runner.invoke(app, ["run", str(recipe), "--out", str(out)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "stage prior: unexpected KeyError" in " ".join(result.output.split())
    record = json.loads((out / "run.json").read_text())["stages"]["prior"]
    assert "broken_stage" in record["failed"][0]["traceback"]
    assert "broken_stage" in (out / "run.log").read_text()


# --- 9. paths: absolute before a unit leaves, relative in the records -------------------------

def test_records_do_not_depend_on_the_output_folder(project, reference, tmp_path):
    """Same bytes whatever --out is (relative or absolute, anywhere): data files hold no path
    of the output tree."""
    for name, data in reference.items():  # input paths (raw meshes, backgrounds) may appear
        assert str(project / "reference").encode() not in data, name
        assert b"reference/" not in data, name


def test_units_leave_the_client_with_absolute_paths(tmp_path, monkeypatch):
    from kgdata.batch.executors import absolute_paths
    from kgdata.config import NormalizeConfig, RenderConfig
    from kgdata.mesh.load import InstanceSource
    from kgdata.normalize.instance import NormalizeUnit

    monkeypatch.chdir(tmp_path)
    unit = NormalizeUnit(InstanceSource("mug", "a", Path("raw/mug/a")), Path("out"),
                         NormalizeConfig())
    moved = absolute_paths(unit)
    assert moved.source.root == tmp_path / "raw/mug/a" and moved.out_dir == tmp_path / "out"
    config = RenderConfig(models=[Path("m")], backgrounds=[Path("/b")])
    assert absolute_paths(config).models == [tmp_path / "m"]
    assert absolute_paths(("k", unit))[1].out_dir.is_absolute()
    recipe = tmp_path / "recipes" / "r.toml"
    recipe.parent.mkdir()
    (tmp_path / "raw").mkdir()
    recipe.write_text('out = "../o"\nstages = ["normalize"]\n[normalize]\nsrc = "../raw"\n')
    loaded = load_recipe(Path("recipes/r.toml"), Path("elsewhere"))
    assert loaded.out == tmp_path / "elsewhere"
    assert loaded.settings["normalize"][0] == tmp_path / "raw"


# --- the fault-injection suite: kill -9 of the whole process group at many moments -----------

#: (stage, a file whose first new appearance is the moment to kill)
MOMENTS = [
    ("normalize", "models/*/*/points.npy"),
    ("normalize", "models/*/*/meta.json"),
    ("normalize", "models/overview.png"),
    ("prior", "priors/*/model.npy"),
    ("prior", "priors/*/instances.json"),
    ("grasp_objects", "grasps/*/*.npz"),
    ("grasp_objects", "grasps/*/*.json"),
    ("render", "scenes/00000/0000_color.png"),
    ("render", "scenes/00000/0001_label.json"),
    ("render", "scenes/00001/0000_meta.txt"),
    ("grasp_scenes", "graspness/00000/0000_collision.npz"),
    ("grasp_scenes", "graspness/00001/*_graspness.npz"),
    ("shard", "shards/.kgdata-shards.json"),
    ("shard", "shards/*.h5"),
    ("verify", "run.json:shard"),  # run.json records the shard stage: verify is running
]


def _arrived(out: Path, pattern: str, before: set) -> bool:
    if ":" in pattern:
        name, stage = pattern.split(":")
        try:
            return f'"{stage}":' in (out / name).read_text()
        except OSError:
            return False
    return bool(set(out.glob(pattern)) - before)


def test_kill_the_process_group_at_many_moments_and_resume_to_the_same_bytes(
        project, reference):
    out = project / "killed"
    killed = []
    for stage, pattern in MOMENTS:
        before = set() if ":" in pattern else set(out.glob(pattern))
        # one worker: the files come in one order, so every moment comes (with several, a
        # scene can be finished before the moment of its neighbour is reached)
        process = kgdata("run", "recipes/small.toml", "--out", "killed", "--workers", "1",
                         cwd=project, start_new_session=True)
        deadline = time.monotonic() + 300
        while process.poll() is None and time.monotonic() < deadline:
            if _arrived(out, pattern, before):
                break
            time.sleep(0.01)
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            killed.append(stage)
        output, _ = process.communicate()
        if stage != "verify":  # verify takes a tenth of a second: that kill may come late
            assert process.returncode == -signal.SIGKILL, f"{stage} {pattern}: " + output[-2000:]
        leftovers = [p for p in out.rglob("*") if p.is_file() and ".tmp" in p.name]
        assert all(p.name.startswith(".") for p in leftovers), leftovers  # never a final name
    assert killed[:14] == [stage for stage, _ in MOMENTS[:14]], killed
    final = kgdata("run", "recipes/small.toml", "--out", "killed", "--workers", "2",
                   cwd=project)
    output, _ = final.communicate(timeout=600)
    assert final.returncode == 0, output[-3000:]
    assert_same(data_files(out, working_folders=False), reference)
