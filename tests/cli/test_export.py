"""``kgdata export nocs`` on the command line: its exit codes, and a run that is still writing
refused."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from tests.export_fixtures import _copy_scenes


def test_cli_exit_codes(run, tmp_path):
    from kgdata_cli.main import app

    runner = CliRunner()
    result = runner.invoke(app, ["export", "nocs", str(run[0]), "--out", str(tmp_path / "a")])
    assert result.exit_code == 2 and not (tmp_path / "a").exists()
    result = runner.invoke(app, ["export", "nocs", str(run[0]), "--out", str(tmp_path / "a"),
                                 "--remainder", "drop", "--link", "copy"])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "a" / "export.json").read_text())["files"]["link"] == 0


def test_cli_refuses_a_run_that_is_still_writing(run, tmp_path):
    import fcntl

    from kgdata_cli.main import app

    copy = _copy_scenes(run[0], tmp_path)
    with open(copy / ".kgdata.lock", "w") as handle:  # what kgdata run holds while it works
        handle.write("pid 1 since now\n")
        handle.flush()
        fcntl.flock(handle, fcntl.LOCK_EX)
        result = CliRunner().invoke(app, ["export", "nocs", str(copy), "--out",
                                          str(tmp_path / "a"), "--remainder", "drop"])
    assert result.exit_code == 2 and not (tmp_path / "a").exists()
