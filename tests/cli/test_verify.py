"""``kgdata verify`` fails on an empty or missing folder."""

from __future__ import annotations

import typer
from typer.testing import CliRunner

from kgdata_cli.verify import verify


def test_verify_command_fails_on_an_empty_or_missing_folder(tmp_path):
    app = typer.Typer()
    app.command()(verify)
    result = CliRunner().invoke(app, [str(tmp_path)])
    assert result.exit_code == 1
    result = CliRunner().invoke(app, [str(tmp_path / "missing")])
    assert result.exit_code == 2 and "not found" in result.output
