"""``kgdata prior build`` and ``update``."""

from __future__ import annotations

from typer.testing import CliRunner

from kgdata_cli.prior import app
from tests.prior_fixtures import NP

runner = CliRunner()


def test_cli_build_and_update(models, tmp_path):
    out = tmp_path / "priors"
    result = runner.invoke(app, [str(models), "--out", str(out), "--points", str(NP),
                                 "--categories", "can", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert (out / "can" / "model.npy").is_file() and (out / "priors.h5").is_file()
    result = runner.invoke(app, ["update", str(out), str(models), "--workers", "1"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, [str(tmp_path / "nothing"), "--out", str(out)])
    assert result.exit_code == 2
