"""``kgdata run``: recipe validation, the lock, resume after kill -9, local vs Dask executors."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from kgdata.batch.executors import DaskExecutor, use_executor
from kgdata.batch.runner import UnitResult, run_batch
from kgdata.errors import ConfigError
from kgdata.io.lock import RunLocked, run_lock
from kgdata.io.shards import ShardReader
from kgdata.pipeline.recipe import load_recipe
from kgdata.pipeline.run import run_recipe
from kgdata_cli.main import app
from tests.run_fixtures import data_files, make_project

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


@pytest.fixture
def small_recipe(tmp_path) -> Path:
    """Every stage on four sample meshes: two scenes of two frames, a coarse grasp grid."""
    return make_project(tmp_path / "project") / "recipes" / "small.toml"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "words"), [
    ('out = "o"\nstages = ["normalize", "paint"]\n[normalize]\nsrc = "."', "stages: unknown stage"),
    ('out = "o"\ncolour = 1\n[normalize]\nsrc = "."', "colour: unknown key"),
    ('out = "o"\n[normalize]\nsrc = "."\npoints = "many"', "normalize.points"),
    ('out = "o"\n[normalize]\nsrc = "nowhere"', "normalize.src"),
    ('out = "o"\n[normalize]\nsrc = "."\n[render]\nbackgrounds = ["nowhere"]',
     "render.backgrounds"),
    ('out = "o"\n[render]\nmodels = ["."]\nbackgrounds = ["."]\nframes = -1', "render.frames"),
    ('[normalize]\nsrc = "."', "out: no output folder"),
])
def test_bad_recipes_fail_before_any_work_naming_the_key(tmp_path, text, words):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=words.replace(".", r"\.")):
        load_recipe(path)
    result = runner.invoke(app, ["run", str(path)])
    assert result.exit_code == 2 and words in " ".join(result.output.split())
    assert not (tmp_path / "o").exists(), "nothing was written"


def test_second_run_on_one_folder_is_refused(tmp_path):
    with run_lock(tmp_path):
        with pytest.raises(RunLocked, match="another kgdata run is writing here"):
            with run_lock(tmp_path):
                pass
    with run_lock(tmp_path):  # released when the first run ends
        pass


def test_local_and_dask_executors_give_identical_outputs(small_recipe, tmp_path):
    local = run_recipe(load_recipe(small_recipe, tmp_path / "local"))
    assert local["failed"] == 0
    with DaskExecutor(n_workers=2) as executor, use_executor(executor):
        distributed = run_recipe(load_recipe(small_recipe, tmp_path / "dask"))
    assert distributed["failed"] == 0
    assert data_files(tmp_path / "local") == data_files(tmp_path / "dask")
    assert len([k for k in data_files(tmp_path / "local") if k.endswith("_coord.png")]) == 4


def _die_once(unit: str) -> UnitResult:
    marker = Path(unit)
    if not marker.exists():
        marker.write_text("died")
        os.kill(os.getpid(), signal.SIGKILL)  # the worker is lost mid-task
    return UnitResult(marker.name, "done")


def test_dask_reruns_the_unit_of_a_lost_worker(tmp_path):
    units = [(f"u{k}", str(tmp_path / f"u{k}")) for k in range(3)]
    with DaskExecutor(n_workers=2) as executor, use_executor(executor):
        results = run_batch(_die_once, units)
    assert [r.status for r in results] == ["done"] * 3


def test_killed_runs_resume_to_the_same_bytes(small_recipe, tmp_path):
    reference = tmp_path / "reference"
    assert run_recipe(load_recipe(small_recipe, reference))["failed"] == 0
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "kgdata", "run", str(small_recipe), "--out", str(out),
               "--workers", "1"]
    # kill -9 as soon as each stage has written its first output: each rerun resumes what the
    # last one left
    for pattern in ("models/*/*/meta.json", "priors/*/model.npy", "grasps/*/*.npz",
                    "scenes/00000/0000_label.json", "graspness/00000/*", "shards/*.h5"):
        process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 120
        while not list(out.glob(pattern)) and time.monotonic() < deadline:
            if process.poll() is not None:
                break
            time.sleep(0.02)
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    result = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert data_files(out) == data_files(reference)


def test_demo_recipe_end_to_end_then_verify(tmp_path):
    out = tmp_path / "demo"
    result = runner.invoke(app, ["run", str(REPO / "recipes" / "demo.toml"), "--out", str(out),
                                 "--json"])
    assert result.exit_code == 0, result.output[-3000:]
    summary = json.loads(result.stdout[result.stdout.index("{"):])
    assert list(summary["stages"]) == ["normalize", "prior", "grasp_objects", "render",
                                       "grasp_scenes", "shard", "verify"]
    for name, record in summary["stages"].items():
        assert record["counts"]["failed"] == 0, (name, record["failed"])
        assert record["counts"]["done"] > 0, name
    assert (out / "index.html").is_file() and (out / "run.log").is_file()
    reader = ShardReader(out / "shards")
    assert len(reader) > 0 and np.isfinite(reader[0]["graspness"]).any()
    verified = runner.invoke(app, ["verify", str(out / "scenes")])
    assert verified.exit_code == 0, verified.output[-2000:]


@pytest.mark.parametrize("name", ["demo.toml", "grasp.toml", "camera25.toml",
                                  "demo_render.toml"])
def test_shipped_recipes_validate(name, tmp_path):
    """Every recipe in recipes/ validates (camera25 once its input folders exist)."""
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    shutil.copy(REPO / "recipes" / name, recipes / name)
    shutil.copytree(REPO / "samples", tmp_path / "samples")
    (tmp_path / "data" / "meshes").mkdir(parents=True)
    # a background folder must hold intrinsics.json and colour/depth pairs
    shutil.copytree(REPO / "samples" / "backgrounds" / "table_000",
                    tmp_path / "data" / "backgrounds")
    if name == "demo_render.toml":
        from kgdata.pipeline.recipe import stage_config
        assert stage_config(recipes / name, "render").frames > 0
        return
    recipe = load_recipe(recipes / name, tmp_path / "out")
    assert recipe.stages and all(stage in recipe.settings for stage in recipe.stages)
