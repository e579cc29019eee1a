"""``kgdata.batch.executors``: units leave the client with absolute paths."""

from __future__ import annotations

from pathlib import Path

from kgdata.pipeline.recipe import load_recipe


def test_units_leave_the_client_with_absolute_paths(tmp_path, monkeypatch):
    from kgdata.batch.executors import absolute_paths
    from kgdata.config import NormalizeConfig, RenderConfig
    from kgdata.mesh.load import InstanceSource
    from kgdata.normalize.instance import NormalizeUnit

    monkeypatch.chdir(tmp_path)
    unit = NormalizeUnit(InstanceSource("mug", "a", Path("raw/mug/a")), Path("out"),
                         NormalizeConfig())
    moved = absolute_paths(unit)
    assert moved.source.root == tmp_path / "raw/mug/a" and moved.out_dir == tmp_path / "out"
    config = RenderConfig(models=[Path("m")], backgrounds=[Path("/b")])
    assert absolute_paths(config).models == [tmp_path / "m"]
    assert absolute_paths(("k", unit))[1].out_dir.is_absolute()
    recipe = tmp_path / "recipes" / "r.toml"
    recipe.parent.mkdir()
    (tmp_path / "raw").mkdir()
    recipe.write_text('out = "../o"\nstages = ["normalize"]\n[normalize]\nsrc = "../raw"\n')
    loaded = load_recipe(Path("recipes/r.toml"), Path("elsewhere"))
    assert loaded.out == tmp_path / "elsewhere"
    assert loaded.settings["normalize"][0] == tmp_path / "raw"
