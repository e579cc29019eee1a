"""A real Dask cluster: ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1,
started in a folder other than the client's, run a recipe whose paths are relative; every data
file equals a local run's byte for byte, also when one worker is killed mid-stage. Also: the
local and Dask executors give identical outputs, and Dask reruns the unit of a lost worker.

The recipe is the demo's stage list on a reduced input (four sample meshes, four frames, a
coarse grasp grid), so the module stays near a minute on two cores; the paths are relative to
the recipe file and ``--out`` is relative to the client's working folder, as a user types them."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kgdata.batch.executors import DaskExecutor, use_executor
from kgdata.batch.runner import UnitResult, run_batch
from kgdata.pipeline.recipe import load_recipe
from kgdata.pipeline.run import run_recipe
from tests.run_fixtures import data_files, make_project

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """``recipes/small.toml`` with ``raw/`` and ``backgrounds/`` beside it (relative paths)."""
    return make_project(tmp_path_factory.mktemp("project"))


def kgdata_run(project: Path, out: str, *options: str, **popen) -> subprocess.Popen:
    """``kgdata run recipes/small.toml --out OUT ...`` in the project folder (relative paths)."""
    return subprocess.Popen([str(BIN / "kgdata"), "run", "recipes/small.toml", "--out", out,
                             *options], cwd=project, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **popen)


@pytest.fixture(scope="module")
def local(project) -> dict[str, bytes]:
    process = kgdata_run(project, "local", "--workers", "2")
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output[-3000:]
    files = data_files(project / "local")
    assert any(k.endswith(".h5") for k in files) and any(k.endswith("_coord.png") for k in files)
    return files


class Cluster:
    """A scheduler and two workers (no nanny: a killed worker stays dead) in ``folder``."""

    def __init__(self, folder: Path):
        folder.mkdir(parents=True, exist_ok=True)
        common = dict(cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                      start_new_session=True)
        self.scheduler, self.address = self.start_scheduler(folder, common)
        self.workers = [subprocess.Popen(
            [str(BIN / "dask"), "worker", self.address, "--nthreads", "1", "--no-nanny",
             "--no-dashboard", "--name", f"w{k}", "--local-directory", str(folder / f"w{k}")],
            **common) for k in range(2)]
        self.wait_for_workers(2)

    @staticmethod
    def start_scheduler(folder: Path, common: dict, tries: int = 3,
                        timeout: float = 60) -> tuple[subprocess.Popen, str]:
        """A scheduler listening on a free port, and its address. The port can be taken
        between :func:`free_port` and the scheduler's bind, and a client of a scheduler that
        died waits on: a scheduler that exits before it listens is started again on another
        port, and one that never listens fails the fixture with its log."""
        log = folder / "scheduler.log"
        for _ in range(tries):
            port = free_port()
            with log.open("w") as out:
                scheduler = subprocess.Popen(
                    [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                     "--no-dashboard"], **{**common, "stdout": out, "stderr": out})
            deadline = time.monotonic() + timeout
            while scheduler.poll() is None and time.monotonic() < deadline:
                with socket.socket() as sock:
                    if sock.connect_ex(("127.0.0.1", port)) == 0:
                        return scheduler, f"tcp://127.0.0.1:{port}"
                time.sleep(0.1)
            if scheduler.poll() is None:
                os.killpg(scheduler.pid, signal.SIGKILL)
            scheduler.wait()
        raise RuntimeError(f"no dask scheduler listened in {tries} tries: "
                           f"{log.read_text()[-2000:]}")

    def wait_for_workers(self, count: int, timeout: float = 120) -> None:
        from distributed import Client

        with Client(self.address, timeout=timeout) as client:
            client.wait_for_workers(count, timeout=timeout)

    def close(self) -> None:
        for process in [*self.workers, self.scheduler]:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
        for process in [*self.workers, self.scheduler]:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()


@pytest.fixture
def cluster(tmp_path):
    started = Cluster(tmp_path / "elsewhere")  # the workers' working folder is not the client's
    try:
        yield started
    finally:
        started.close()


def test_relative_recipe_on_a_real_cluster_equals_a_local_run(project, local, cluster):
    process = kgdata_run(project, "cluster", "--scheduler", cluster.address)
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output[-3000:]
    files = data_files(project / "cluster")
    assert files.keys() == local.keys()
    differ = [k for k in files if files[k] != local[k]]
    assert not differ, differ[:10]


def test_a_worker_killed_mid_stage_still_gives_identical_bytes(project, local, cluster):
    out = project / "killed"
    process = kgdata_run(project, "killed", "--scheduler", cluster.address)
    deadline = time.monotonic() + 300
    # mid-stage: the grasp label blocks of the first objects are written, others still queued
    while not list(out.glob("grasps/*/*.npz")) and time.monotonic() < deadline:
        assert process.poll() is None, process.stdout.read()[-3000:]
        time.sleep(0.05)
    victim = cluster.workers[0]
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait()
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output[-3000:]
    files = data_files(out)
    assert files.keys() == local.keys()
    differ = [k for k in files if files[k] != local[k]]
    assert not differ, differ[:10]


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
