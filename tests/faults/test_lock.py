"""One lock for the whole output tree: a second run is refused, and so is every stage command and
library entry point inside a running run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.io.lock import RunLocked, run_lock
from kgdata_cli.main import app
from tests.run_fixtures import copy_tree


def test_second_run_on_one_folder_is_refused(tmp_path):
    with run_lock(tmp_path):
        with pytest.raises(RunLocked, match="another kgdata run is writing here"):
            with run_lock(tmp_path):
                pass
    with run_lock(tmp_path):  # released when the first run ends
        pass


runner = CliRunner()


# --- one lock for the whole output tree -------------------------------------------------------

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
