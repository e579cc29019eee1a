"""``kgdata.pipeline.recipe``: recipes fully checked before any work, errors naming the file and
the key; every shipped recipe validates."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from kgdata.errors import ConfigError
from kgdata.pipeline.recipe import load_recipe
from kgdata_cli.main import app
from tests.conftest import REPO
from tests.run_fixtures import RECIPE

runner = CliRunner()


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
    recipe = load_recipe(recipes / name, tmp_path / "out")
    assert recipe.stages and all(stage in recipe.settings for stage in recipe.stages)


# --- recipes fully checked before any work ----------------------------------------------------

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
