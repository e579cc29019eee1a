"""The ``kgdata`` application: registers one thin module per command."""

from __future__ import annotations

from typing import Annotated

import typer

import kgdata
from kgdata_cli.export import app as export_app
from kgdata_cli.grasp import app as grasp_app
from kgdata_cli.ingest import app as ingest_app
from kgdata_cli.normalize import normalize
from kgdata_cli.prior import app as prior_app
from kgdata_cli.render import render
from kgdata_cli.run import run
from kgdata_cli.samples import samples
from kgdata_cli.shard import shard
from kgdata_cli.verify import verify

app = typer.Typer(
    name="kgdata",
    help="Training data and prior knowledge for knowledge-guided category-level 6D pose and "
         "graspability estimation: NOCS models, categorical priors, CAMERA-style scenes, "
         "GraspNet-style labels, HDF5 shards.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"kgdata {kgdata.__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """kgdata command line."""


# in pipeline order, as `kgdata --help` lists them
app.command("samples")(samples)
app.command("normalize")(normalize)
app.add_typer(prior_app, name="prior")
app.add_typer(grasp_app, name="grasp")
app.add_typer(ingest_app, name="ingest")
app.command("render")(render)
app.command("verify")(verify)
app.command("shard")(shard)
app.add_typer(export_app, name="export")
app.command("run")(run)
