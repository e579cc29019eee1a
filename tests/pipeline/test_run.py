"""``kgdata.pipeline.run``: the demo recipe end to end, tracebacks kept in the records, records
that do not depend on the output folder."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from kgdata.batch.executors import LocalExecutor, use_executor
from kgdata.io.shards import ShardReader
from kgdata.pipeline.recipe import load_recipe
from kgdata.pipeline.run import run_recipe
from kgdata_cli.main import app
from tests.conftest import REPO
from tests.run_fixtures import copy_tree

runner = CliRunner()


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


# --- unexpected errors keep their traceback ---------------------------------------------------

def _boom(unit):
    raise ZeroDivisionError("a bug in a unit")


def test_unexpected_errors_keep_their_traceback_in_the_records(project, reference, tmp_path,
                                                                 monkeypatch):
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

    def broken_stage(*args, **kwargs):
        raise KeyError("a bug in a stage")

    monkeypatch.setattr(prior_stage, "run_prior", broken_stage)  # the registry's entry point
    result = runner.invoke(app, ["run", str(recipe), "--out", str(out)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "stage prior: unexpected KeyError" in " ".join(result.output.split())
    record = json.loads((out / "run.json").read_text())["stages"]["prior"]
    assert "broken_stage" in record["failed"][0]["traceback"]
    assert "broken_stage" in (out / "run.log").read_text()


# --- paths: absolute before a unit leaves, relative in the records ----------------------------

def test_records_do_not_depend_on_the_output_folder(project, reference, tmp_path):
    """Same bytes whatever --out is (relative or absolute, anywhere): data files hold no path
    of the output tree."""
    for name, data in reference.items():  # input paths (raw meshes, backgrounds) may appear
        assert str(project / "reference").encode() not in data, name
        assert b"reference/" not in data, name
