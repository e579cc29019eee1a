"""``kgdata --help`` and ``--version``."""

from __future__ import annotations

from typer.testing import CliRunner

from kgdata_cli.main import app

runner = CliRunner()


def test_cli_help_and_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("kgdata ")
    for command in (["--help"], ["normalize", "--help"], ["samples", "--help"]):
        result = runner.invoke(app, command)
        assert result.exit_code == 0, result.output
    help_text = runner.invoke(app, ["normalize", "--help"], terminal_width=200).output
    for option in ("--out", "--category", "--units", "--orient", "--up", "--front", "--points",
                   "--mesh-glob", "--workers", "--strict"):
        assert option in help_text
