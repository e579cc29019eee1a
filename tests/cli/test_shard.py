"""``kgdata shard`` on the command line."""

from __future__ import annotations

from typer.testing import CliRunner

from kgdata.io.shards import read_index


def test_command_line(scenes, priors, tmp_path):
    import typer

    from kgdata_cli.shard import shard

    app = typer.Typer()
    app.command()(shard)
    result = CliRunner().invoke(app, [str(scenes), "--priors", str(priors), "--out",
                                      str(tmp_path / "s"), "--points", "64", "--model-points",
                                      "64", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert read_index(tmp_path / "s")["counts"]["samples"] > 0
    bad = CliRunner().invoke(app, [str(scenes), "--priors", str(priors), "--out",
                                   str(tmp_path / "t"), "--compression", "zip"])
    assert bad.exit_code == 2 and "compression" in bad.output
