"""``kgdata grasp``: ``gripper show`` prints and draws; parallel blocks are identical."""

from __future__ import annotations

import json

import trimesh
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor
from kgdata.grasp.stage import run_grasp_objects
from kgdata_cli.grasp import app as grasp_app
from tests.grasp_fixtures import SMALL, make_model

runner = CliRunner()


def test_gripper_show_prints_and_draws(tmp_path):
    toml = tmp_path / "wide.toml"
    toml.write_text('kind = "box"\nmax_width = 0.14\nfinger_length = 0.05\n')
    result = runner.invoke(grasp_app, ["gripper", "show", str(toml), "--picture",
                                       str(tmp_path / "wide.png")])
    assert result.exit_code == 0, result.output
    printed = json.loads(result.stdout[: result.stdout.rindex("}") + 1])
    assert printed["config"]["max_width"] == 0.14 and printed["config"]["name"] == "wide"
    assert (tmp_path / "wide.png").stat().st_size > 1000
    assert runner.invoke(grasp_app, ["gripper", "show", "nope"]).exit_code == 2


def test_grasp_objects_cli_parallel_blocks_are_identical(tmp_path):
    models = tmp_path / "models"
    make_model(models, "can", "can_a", trimesh.creation.cylinder(0.03, 0.08, sections=32))
    one, two = tmp_path / "one", tmp_path / "two"
    run_grasp_objects(SMALL, models, one, LocalExecutor(1))
    result = runner.invoke(grasp_app, ["objects", str(models), "--out", str(two), "--views",
                                       "24", "--angles", "6", "--voxel-size", "0.02",
                                       "--block-points", "5", "--workers", "2"])
    assert result.exit_code == 0, result.output
    assert (one / "can" / "can_a.npz").read_bytes() == (two / "can" / "can_a.npz").read_bytes()
    bad = runner.invoke(grasp_app, ["objects", str(models), "--out", str(two), "--depths",
                                    "0.03,0.01"])
    assert bad.exit_code == 2 and "ascending" in bad.output
