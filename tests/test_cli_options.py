"""Command-line options take their defaults and help from the config models' fields."""

from __future__ import annotations

import pytest
import typer

from kgdata.config import (
    GraspNetExportConfig,
    GraspObjectsConfig,
    NocsExportConfig,
    NormalizeConfig,
    PriorConfig,
    ShardConfig,
    VerifyConfig,
)
from kgdata_cli.export import graspnet, nocs
from kgdata_cli.grasp import objects
from kgdata_cli.normalize import normalize
from kgdata_cli.prior import build
from kgdata_cli.progress import field_docs
from kgdata_cli.shard import shard
from kgdata_cli.verify import verify


def options(function) -> dict:
    app = typer.Typer()
    app.command()(function)
    return {p.name: p for p in typer.main.get_command(app).params}


@pytest.mark.parametrize(("function", "model"), [
    (normalize, NormalizeConfig), (build, PriorConfig), (verify, VerifyConfig),
    (shard, ShardConfig), (objects, GraspObjectsConfig), (nocs, NocsExportConfig),
    (graspnet, GraspNetExportConfig)])
def test_options_of_config_fields_repeat_the_field(function, model):
    shared = {name: param for name, param in options(function).items()
              if name in model.model_fields}
    assert len(shared) >= 5
    for name, param in shared.items():
        default = model.model_fields[name].default
        if isinstance(default, tuple) and isinstance(param.default, str):  # comma-separated
            default = ",".join(str(v) for v in default)
        assert param.default == default or (param.default is None and default is None), name
        assert param.help.startswith(field_docs(model)[name]), name


def test_field_docs_read_the_attributes_section():
    docs = field_docs(PriorConfig)
    assert docs["points"] == "Np, points of the categorical model and rows of the DPM."
    assert docs["gpa_iterations"] == docs["kmeans_iterations"]  # one entry for several
    assert set(docs) == set(PriorConfig.model_fields)


def test_render_takes_a_pipeline_recipes_models_from_its_normalize_stage(tmp_path):
    from typer.testing import CliRunner

    from kgdata_cli.render import render
    from tests.conftest import REPO, link_sample_meshes

    recipe = tmp_path / "recipe.toml"
    recipe.write_text('out = "run"\nstages = ["normalize", "render"]\n[normalize]\n'
                      'src = "raw"\n[render]\nbackgrounds = ["%s"]\nframes = 1\n'
                      'frames_per_scene = 1\nobjects = 1\nmin_visible_px = 100\n'
                      % (REPO / "samples" / "backgrounds" / "table_000"))
    (tmp_path / "raw").mkdir()
    app = typer.Typer()
    app.command("render")(render)
    app.command("other")(lambda: None)
    runner = CliRunner()
    command = ["render", "--recipe", str(recipe), "--out", str(tmp_path / "out"),
               "--workers", "1"]
    result = runner.invoke(app, command)
    assert result.exit_code == 2 and "normalize stage" in result.output, result.output
    link_sample_meshes(tmp_path / "run" / "models", ("can/can_001",))  # as if normalised
    result = runner.invoke(app, command)
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "out").glob("00000/*_label.json"))) == 1
