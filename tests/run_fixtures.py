"""A small project for the whole-pipeline tests (cluster, faults, attacks): the demo's stages
on four sample meshes, four frames and a coarse grasp grid, every path relative to the recipe,
and how to compare two runs' data files. Its clean run (``reference``) is made once per session
(a plugin of tests/conftest.py) for the tests in several folders that copy, damage or resume it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from kgdata.config import ShardConfig

REPO = Path(__file__).resolve().parents[1]
#: Files that record a run (timings, hosts, absolute paths of the run) rather than its data.
RECORDS = {"report.json", "run.json", "run.log", "index.html", "scene.json", "summary.json",
           ".kgdata.lock"}
RECIPE = """\
# the demo's stages on four sample meshes; every path relative to this file
seed = 5
out = "../out"
stages = ["normalize", "prior", "grasp_objects", "render", "grasp_scenes", "shard", "verify"]

[normalize]
src = "../raw"
points = 1024

[prior]
points = 256

[grasp_objects]
views = 12
angles = 4
voxel_size = 0.02

[render]
backgrounds = ["../backgrounds/table_000"]
frames = 4
frames_per_scene = 2
objects = 2

[grasp_scenes]

[shard]
model_points = 512

[verify]
"""


def make_project(root: Path) -> Path:
    """``root/recipes/small.toml`` with ``raw/`` and ``backgrounds/`` beside it."""
    for key in ("mug/mug_000", "mug/mug_001", "bowl/bowl_001", "bowl/bowl_002"):
        shutil.copytree(REPO / "samples" / "meshes" / key, root / "raw" / key)
    shutil.copytree(REPO / "samples" / "backgrounds" / "table_000",
                    root / "backgrounds" / "table_000")
    (root / "recipes").mkdir()
    (root / "recipes" / "small.toml").write_text(RECIPE)
    return root


def data_files(root: Path, working_folders: bool = True) -> dict[str, bytes]:
    """Every data file under ``root`` by relative path, raw bytes (records keep paths relative
    to the output root, so no rewriting): records and hidden files left out, and with
    ``working_folders=False`` also the hidden folders of unfinished units (grasp label parts)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in RECORDS and not p.name.startswith(".")
            and (working_folders
                 or not any(part.startswith(".") for part in p.relative_to(root).parts))}


BIN = Path(sys.executable).parent
#: The shard stage's options on the reduced run.
SHARD = ShardConfig(points=64, model_points=64, seed=5)


def assert_same(files: dict[str, bytes], reference: dict[str, bytes]) -> None:
    assert sorted(files) == sorted(reference)
    differ = [k for k in files if files[k] != reference[k]]
    assert not differ, differ[:10]


def kgdata(*args: str, cwd: Path, **popen) -> subprocess.Popen:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.Popen([str(BIN / "kgdata"), *args], cwd=cwd, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **popen)


@pytest.fixture(scope="session")
def project(tmp_path_factory) -> Path:
    return make_project(tmp_path_factory.mktemp("project"))


@pytest.fixture(scope="session")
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
