"""Kill -9 and resume: the temp files of interrupted writes are cleaned, and a run (or a normalize)
killed at many moments of every stage resumes to an uninterrupted run's bytes.

The reduced recipe's clean run (``reference``, tests/run_fixtures.py) is made once per session
and is the reference the resumed runs are compared with."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from kgdata.batch.executors import LocalExecutor, use_executor
from kgdata.config import NormalizeConfig
from kgdata.normalize.stage import run_normalize
from kgdata.pipeline.recipe import load_recipe
from kgdata.pipeline.run import run_recipe
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance
from tests.conftest import REPO
from tests.normalize_fixtures import export, tree_digest
from tests.run_fixtures import assert_same, data_files, kgdata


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


def test_killed_run_resumes_without_redoing(tmp_path):
    src = tmp_path / "src"
    for k in range(8):
        export(generate_instance("bowl", unit_rng(3, "kill", k)), src / "bowl" / f"b{k}.obj")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "kgdata", "normalize", str(src), "--out", str(out),
               "--workers", "1"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               cwd=Path(__file__).resolve().parents[2], start_new_session=True)
    deadline = time.monotonic() + 120
    while len(list(out.glob("bowl/*/meta.json"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    finished = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("bowl/*/meta.json")}
    assert 2 <= len(finished) < 8, "the kill landed mid-batch"
    assert not [p for p in out.rglob("*") if p.is_file() and p.name.startswith(".")
                and p.parent.name in finished], "no temporary files inside finished instances"
    report = run_normalize(NormalizeConfig(), src, out, LocalExecutor(1))
    assert set(report["skipped"]) == {f"bowl/{name}" for name in finished}
    assert len(report["done"]) == 8 - len(finished)
    assert finished == {n: (out / "bowl" / n / "meta.json").stat().st_mtime_ns for n in finished}
    reference = tmp_path / "reference"
    run_normalize(NormalizeConfig(), src, reference, LocalExecutor(2))
    assert tree_digest(out) == tree_digest(reference)
