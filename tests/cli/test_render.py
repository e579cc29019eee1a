"""``kgdata render`` (and ``verify``) on the command line, with models given or taken from a
recipe's normalize stage."""

from __future__ import annotations

import shutil

import typer

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig
from kgdata.normalize.stage import run_normalize
from tests.conftest import REPO, TABLE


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
    link_sample_meshes(tmp_path / "raw", ("can/can_001",))
    link_sample_meshes(tmp_path / "run" / "models", ("can/can_001",))  # raw, not normalised
    result = runner.invoke(app, command)
    words = " ".join(result.output.split())
    assert result.exit_code == 2 and "holds raw meshes, not normalised models" in words, words
    shutil.rmtree(tmp_path / "run" / "models")
    run_normalize(NormalizeConfig(), tmp_path / "raw", tmp_path / "run" / "models",
                  LocalExecutor(1))
    result = runner.invoke(app, command)
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "out").glob("00000/*_label.json"))) == 1


def test_render_and_verify_commands(sample_models, tmp_path):
    import typer
    from typer.testing import CliRunner

    from kgdata_cli.render import render
    from kgdata_cli.verify import verify

    app = typer.Typer()
    app.command("render")(render)
    app.command("verify")(verify)
    runner = CliRunner()
    out = tmp_path / "out"
    result = runner.invoke(app, ["render", "--recipe", str(REPO / "recipes" / "demo_render.toml"),
                                 "--models", str(sample_models), "--out", str(out), "--frames", "2",
                                 "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert len(list(out.glob("00000/*_label.json"))) == 2
    result = runner.invoke(app, ["verify", str(out)])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["render", "--out", str(out), "--models", str(sample_models),
                                 "--backgrounds", str(TABLE), "--objects", "25"])
    assert result.exit_code == 2 and "objects" in result.output and "19" in result.output
